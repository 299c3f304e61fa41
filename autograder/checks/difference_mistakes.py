"""What a wrong difference quotient usually is: the catalogues of the finite-difference checks
(:mod:`.finite_difference`), for chapter 0's slope column, chapter 5's forward difference (at the
lesson's hand computation and on random functions) and chapter 8's central difference, with the
difference quotients of several kinds they are computed from (:func:`difference_quotient`), and what
to say of a wrong answer that none of them reproduces.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .mistakes import Mistake, within

# --- the slope column (chapter 0) ---------------------------------------------------------------------


class SlopeCase(NamedTuple):
    """Positions xs (n,) along the line at height y, and the ranges r (n,) and steps (n - 1,) there."""

    xs: np.ndarray
    y: float

    @property
    def r(self) -> np.ndarray:
        return ekf_ref.range_to(self.xs, self.y)

    @property
    def steps(self) -> np.ndarray:
        return np.diff(self.xs)


#: Wrong columns: changes not divided by their steps, the local slope instead, ...
SLOPE_MISTAKES = [
    Mistake(
        "these are the changes in range, not divided by the steps xs[i+1] − xs[i]: the column is per "
        "metre of x, and these steps are not all 1 m",
        lambda c: np.diff(c.r),
    ),
    Mistake(
        "the sign is flipped: each value is the later row minus the earlier one, r(xs[i+1]) − r(xs[i])",
        lambda c: -(np.diff(c.r) / c.steps),
    ),
    Mistake(
        "these are the changes of x² + y², the squared distance: is your range missing its square root?",
        lambda c: np.diff(c.xs**2 + c.y**2) / c.steps,
    ),
    Mistake(
        "each step is divided by the first step only: the steps between rows differ, divide each change by "
        "its own step",
        lambda c: np.diff(c.r) / c.steps[0],
    ),
    Mistake(
        "these are the local slopes x / r at the later rows; the column asks for the change between "
        "consecutive rows (the local slope is chapter 3's subject)",
        lambda c: c.xs[1:] / c.r[1:],
    ),
    Mistake(
        "these are the local slopes x / r at the earlier rows; the column asks for the change between "
        "consecutive rows (the local slope is chapter 3's subject)",
        lambda c: c.xs[:-1] / c.r[:-1],
    ),
    Mistake(
        "these are the right values rounded: return them unrounded",
        lambda c: np.round(np.diff(c.r) / c.steps, 2),
    ),
]


# --- difference quotients, and the slips of a loop that computes one --------------------------------


def difference_quotient(fun, x, eps, kind):
    """Reference differences of several kinds, for diagnosis (x is float)."""
    f0 = np.asarray(fun(x), dtype=float)
    J = np.empty((f0.size, x.size))
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = eps
        if kind == "central":
            J[:, j] = (fun(x + e) - fun(x - e)) / (2 * eps)
        elif kind == "forward":
            J[:, j] = (fun(x + e) - f0) / eps
        elif kind == "backward":
            J[:, j] = (f0 - fun(x - e)) / eps
        elif kind == "central_over_eps":
            J[:, j] = (fun(x + e) - fun(x - e)) / eps
        elif kind == "forward_over_2eps":
            J[:, j] = (fun(x + e) - f0) / (2 * eps)
    return J


def slipped_quotient(fun, x, eps, kind, slip):
    """The difference quotient of ``kind`` as a loop's slip computes it: ``"negated"`` (the two values
    subtracted the wrong way round), ``"first column"`` or ``"last column"`` (a loop that skips it,
    leaving the zeros it started with), ``"all at once"`` (every coordinate nudged together, x + ε)."""
    if slip == "all at once":
        f0, ones = np.asarray(fun(x), dtype=float), np.full(x.size, eps)
        col = {
            "forward": (np.asarray(fun(x + ones)) - f0) / eps,
            "central": (np.asarray(fun(x + ones)) - np.asarray(fun(x - ones))) / (2 * eps),
        }[kind]
        return np.column_stack([col] * x.size)
    J = difference_quotient(fun, x, eps, kind)
    if slip == "negated":
        return -J
    J[:, 0 if slip == "first column" else -1] = 0.0
    return J


#: What each slip of :func:`slipped_quotient` is told (``{formula}``: the quotient asked for).
SLIP_TEXT = {
    "negated": "every entry has the wrong sign: the nudged-up value comes first, column j is {formula}",
    "first column": "column 0 is all zeros: the loop skips j = 0 (`range(1, n)`?); loop over every "
    "column, range(x.size)",
    "last column": "the last column is all zeros: the loop stops one short (`range(n - 1)`?); loop over "
    "every column, range(x.size)",
    "all at once": "every column is the same: all coordinates are nudged at once (x + ε); column j nudges "
    "coordinate j only, x + ε e_j, and is {formula}",
}

_FORMULA = {"forward": "(f(x + ε e_j) − f(x)) / ε", "central": "(f(x + εe_j) − f(x − εe_j)) / 2ε"}


def slip_mistakes(kind: str) -> list[Mistake]:
    """The loop's slips of :func:`slipped_quotient` for a quotient of ``kind``, over a case with
    ``fun``, ``x`` and ``eps`` (a :class:`Difference` or a :class:`Quotient`)."""
    return [
        Mistake(
            text.format(formula=_FORMULA[kind]),
            lambda c, slip=slip: slipped_quotient(c.fun, c.x, c.eps, kind, slip),
            lambda c, slip=slip: slip in ("negated", "first column") or c.x.size > 1,
        )
        for slip, text in SLIP_TEXT.items()
    ]


#: float32's relative rounding (2⁻²³): a difference quotient in single precision is off by about
#: this times |f| / ε.
SINGLE_EPS = float(np.finfo(np.float32).eps)


def single_rounding(scale: float, eps: float) -> float:
    """How far a difference quotient of a function of size ``scale`` at step ``eps`` can be off when
    computed in single precision (with a margin of 8 roundings)."""
    return 8 * SINGLE_EPS * (1.0 + scale) / eps


def single_text(dtype, step: str) -> str:
    """What a difference quotient in single precision is told (``step``: what it divides by)."""
    return (
        f"it came back as {dtype}: single precision keeps about 7 digits of f, and the difference "
        f"quotient divides their rounding by {step}, which leaves only a few: compute in float64 "
        "(x = np.asarray(x, dtype=float))"
    )


# --- the forward difference (chapter 5) ---------------------------------------------------------------


class Difference(NamedTuple):
    """A finite difference asked of the learner: ``fun`` at ``x`` with step ``eps`` (and ``jac``, the
    exact Jacobian of fun)."""

    fun: Callable
    x: np.ndarray
    eps: float
    jac: Callable

    def nudged(self, j: int) -> np.ndarray:
        """x + ε(e₀ + … + e_j): where column j lands when earlier nudges are never undone."""
        x = self.x
        return x + self.eps * np.r_[np.ones(j + 1), np.zeros(x.size - j - 1)]


def _kept_nudges_vs_start(c: Difference) -> np.ndarray:
    f0 = np.asarray(c.fun(c.x))
    return np.column_stack([(np.asarray(c.fun(c.nudged(j))) - f0) / c.eps for j in range(c.x.size)])


def _kept_nudges_vs_previous(c: Difference) -> np.ndarray:
    steps = [c.x, *(c.nudged(j) for j in range(c.x.size))]
    return np.column_stack(
        [(np.asarray(c.fun(b)) - np.asarray(c.fun(a))) / c.eps for a, b in zip(steps, steps[1:])]
    )


_KEPT_NUDGES = (
    "each column must nudge one coordinate of the original x: yours keeps the earlier nudges "
    "(undo the nudge, or nudge a fresh copy of x, before the next column)"
)


#: A difference loop that never undoes its nudges (column j then differences at x + ε(e₀ + … + e_j),
#: against f(x) or against the previous column's point), or columns in the wrong order.
FORWARD_DIFFERENCE_MISTAKES = [
    Mistake(
        "rows must be outputs and columns inputs",
        lambda c: c.jac(c.x)[:, ::-1],
        close=lambda a, b: bool(np.allclose(a, b, atol=1e-2)),
    ),
    Mistake(_KEPT_NUDGES, _kept_nudges_vs_start),
    Mistake(_KEPT_NUDGES, _kept_nudges_vs_previous),
    *slip_mistakes("forward"),
]


#: The lesson's hand computation of ∂r/∂x: (r(2.001) − r(2)) / 0.001 = (4.999400 − 5) / 0.001.
LESSON_FORWARD_DIFFERENCE = (np.hypot(5 - 2.001, 4) - 5.0) / 1e-3


def _r(x: float) -> float:
    """The lesson's range along x: from (x, 1) to the landmark (5, 5)."""
    return float(np.hypot(5 - x, 4))


#: The slope it approximates, d r / d x at x = 2: −(5 − 2) / 5.
LESSON_TRUE_SLOPE = -0.6


#: Steps a function that ignores its eps argument might have hard-coded.
HARD_CODED_STEPS = (1e-2, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)


#: What the usual slips give there. Compared to 1e-10 (a difference quotient computed in another
#: order agrees to ~1e-13), the first to 5e-5 (2ε is off by a factor): the central difference at
#: ε = 0.001 is only 8e-9 from the true slope, and a forward difference with a step of 1e-6 is
#: 6e-8 from it, so a looser match would call that one "central" too.
LESSON_DIFFERENCE_MISTAKES = [
    Mistake("did you divide by 2ε?", lambda _: LESSON_FORWARD_DIFFERENCE / 2, close=within(0.5e-4)),
    Mistake(
        "your ∂r/∂x is ε times the slope: the change r(x + ε) − r(x) was not divided by ε (column j is "
        "(f(x + ε e_j) − f(x)) / ε)",
        lambda _: LESSON_FORWARD_DIFFERENCE * 1e-3,
        close=lambda got, alt: abs(got - alt) <= 1e-3 * abs(alt),
    ),
    Mistake(
        "that is a central difference (r(x + ε) − r(x − ε)) / 2ε; this exercise asks for the forward one, "
        "(r(x + ε) − r(x)) / ε, the lesson's hand computation",
        lambda _: (_r(2.001) - _r(1.999)) / 2e-3,
    ),
    *(
        Mistake(
            f"that is a {kind} difference with ε = {step:g}, not with the ε = 0.001 given: the eps argument "
            "is ignored (a hard-coded step?)",
            (lambda _, step=step: (_r(2 + step) - _r(2)) / step)
            if kind == "forward"
            else (lambda _, step=step: (_r(2 + step) - _r(2 - step)) / (2 * step)),
        )
        for step in HARD_CODED_STEPS
        for kind in ("forward", "central")
    ),
    Mistake(
        "that is a backward difference (r(x) − r(x − ε)) / ε; this exercise asks for the forward one, "
        "(r(x + ε) − r(x)) / ε, the lesson's hand computation",
        lambda _: (_r(2.0) - _r(1.999)) / 1e-3,
    ),
    Mistake(SLIP_TEXT["negated"].format(formula=_FORMULA["forward"]), lambda _: -LESSON_FORWARD_DIFFERENCE),
    Mistake(
        "your ∂r/∂x, in column 0, is 0: " + SLIP_TEXT["first column"].split(": ", 1)[1],
        lambda _: 0.0,
        close=within(1e-12),
    ),
    Mistake(
        SLIP_TEXT["all at once"].format(formula=_FORMULA["forward"]),
        # x and y both nudged: the range to (5, 5) from (2.001, 1.001); θ does not move it
        lambda _: (np.hypot(5 - 2.001, 5 - 1.001) - 5.0) / 1e-3,
    ),
    Mistake(
        "that is the exact slope −0.6 (the analytic derivative?); this exercise asks for the forward "
        "difference (r(x + ε) − r(x)) / ε with the ε given",
        lambda _: LESSON_TRUE_SLOPE,
        close=within(1e-12),
    ),
]


def lesson_measured(got: float) -> str:
    """What to say of a lesson value that no slip reproduces: what was measured, and the candidates."""
    off_forward, off_true = got - LESSON_FORWARD_DIFFERENCE, got - LESSON_TRUE_SLOPE
    if abs(off_true) < abs(off_forward) / 10:
        return (
            f"measured: your ∂r/∂x is {abs(off_true):.1e} from the true slope −0.6 but "
            f"{abs(off_forward):.1e} from the forward difference with ε = 0.001. Most likely the eps "
            "argument is ignored (a smaller, hard-coded step), or the slope is not a forward difference at all"
        )
    return (
        f"measured: your ∂r/∂x is {abs(off_forward):.1e} from the forward difference with ε = 0.001 and "
        f"{abs(off_true):.1e} from the true slope −0.6; column j is (f(x + ε e_j) − f(x)) / ε"
    )


# --- the central difference (chapter 8) ---------------------------------------------------------------

#: The default step the exercise asks for.
FD_DEFAULT_EPS = 1e-5


#: A central difference with step ε computed by any ordering of the same arithmetic agrees with the
#: reference to rounding, ~1e-16·|f|/ε; FD_ROUND_TOL·(1 + |f|)/ε bounds that with a wide margin,
#: while the slips diagnosed below (one-sided, wrong divisor, wrong ε) are off by ≥ 1e-6 even at
#: ε = 1e-5, and by ≥ 1e-3 at ε = 1e-2.
FD_ROUND_TOL = 1e-12


FD_ABS_TOL = 1e-9


def within_rounding(a, b, eps, scale) -> bool:
    return bool(np.all(np.abs(a - b) <= FD_ABS_TOL + FD_ROUND_TOL * (1.0 + scale) / eps))


class Quotient(NamedTuple):
    """A difference quotient asked of the learner: ``fun`` at the float ``x`` with step ``eps`` (the
    default where none was ``given``)."""

    fun: Callable
    x: np.ndarray
    eps: float
    given: bool


def _kind(kind: str) -> Callable:
    return lambda c: difference_quotient(c.fun, c.x, c.eps, kind)


FD_FORWARD = "you used a forward difference (f(x + εe_j) − f(x)) / ε, which is only first-order accurate."


FD_BACKWARD = "you used a backward difference (f(x) − f(x − εe_j)) / ε, which is only first-order accurate."


#: Other difference quotients than the central one, at the step given.
FD_KIND_MISTAKES = [
    Mistake(FD_FORWARD, _kind("forward")),
    Mistake(FD_BACKWARD, _kind("backward")),
    Mistake(
        "you divided the central difference by ε instead of 2ε (the two points are 2ε apart).",
        _kind("central_over_eps"),
    ),
    Mistake(
        "you divided a one-sided difference by 2ε: the two points are only ε apart.",
        _kind("forward_over_2eps"),
    ),
]


FD_TRANSPOSED = Mistake(
    "transposed: column j is the nudge of input j, row i is output i.",
    lambda c: difference_quotient(c.fun, c.x, c.eps, "central").T,
    lambda c: np.asarray(c.fun(c.x)).size == c.x.size,
)


def ignored_eps(scale: float) -> Mistake:
    """A central difference at the default step where another was given (compared to the rounding of
    a difference at that default step, for a function of size ``scale``)."""
    return Mistake(
        "you ignored the eps argument: your result is a difference with some other step (a hard-coded ε?), "
        "not with the ε you were given.",
        lambda c: difference_quotient(c.fun, c.x, FD_DEFAULT_EPS, "central"),
        lambda c: c.given,
        close=lambda a, b: within_rounding(a, b, FD_DEFAULT_EPS, scale),
    )


def central_measured(got, ref, true, eps, eps_text: str) -> str:
    """What to say of a wrong difference no slip explains: how far it is from what."""
    off_true, off_central = float(np.max(np.abs(got - true))), float(np.max(np.abs(got - ref)))
    if eps is not None and off_true < 0.1 * float(np.max(np.abs(ref - true))):
        return (
            f"measured: your result is {off_true:.1e} from the exact slope but {off_central:.1e} from the "
            f"central difference with ε = {eps:g}. Most likely the eps argument is ignored (a smaller, "
            "hard-coded step), or the result is not a difference quotient at all"
        )
    return (
        f"it is not the central difference with {eps_text} (measured: {off_central:.1e} off it, "
        f"{off_true:.1e} off the exact slope): column j is (f(x + εe_j) − f(x − εe_j)) / 2ε"
    )
