"""Checks of the finite differences a learner writes: chapter 0's slope column, chapter 5's forward
difference ``forward_jacobian(fun, x, eps)`` and chapter 8's central difference ``fd_jacobian(fun, x,
eps=1e-5)``.

``slope_column(xs, y)`` is the change in range per metre of ``x`` between consecutive rows of the
table: for positions ``xs`` (1-D, increasing) along the line at height ``y`` it returns the
``len(xs) - 1`` values ``(r(xs[i+1]) - r(xs[i])) / (xs[i+1] - xs[i])``. The Jacobians are checked on
random smooth functions whose exact Jacobians are known, at several steps ε and shapes, and a wrong one
is compared with the other difference quotients (one-sided, a wrong divisor, an ignored ε, nudges that
are never undone, a transposed result); a one-sided difference is told by how its error shrinks with ε.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from ..errors import CheckFailed, failure
from ..kernel.callbacks import build
from ..kernel.gate import as_result, shape_of
from ..wire import Callback, Foreign
from .common import fmt, lowest_dtype
from .kit import Answer, Case, Compare, FunctionCheck, Tol, check, shown
from .mistakes import Mistake, diagnose, within
from .models import LESSON_LANDMARK, LESSON_POSE, TABLE_Y
from .reference_use import RULES
from .transport import Fn

# --- slope_column (chapter 0) -------------------------------------------------------------------------

#: Distances are compared to 1e-9 relative: any formula that is right is right to rounding error,
#: and every mistake diagnosed below is off by centimetres or more at the probed points.
SLOPE_RTOL = 1e-9
SLOPE_ATOL = 1e-9
SLOPE_TOL = Tol(SLOPE_ATOL, SLOPE_RTOL)


def reference_slope_column(xs, y) -> np.ndarray:
    """``(r(xs[i+1]) - r(xs[i])) / (xs[i+1] - xs[i])`` for consecutive positions: (n - 1,)."""
    xs = np.asarray(xs, dtype=float)
    return np.diff(ekf_ref.range_to(xs, y)) / np.diff(xs)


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


def _slope_answer(value, case: Case, name: str) -> Answer:
    """The gate of a column: n − 1 numbers for n positions, the usual miscounts named."""
    n = case.data.xs.shape[0]
    if value is not None and not isinstance(value, (str, bytes, dict, set, Foreign)):
        shape = shape_of(value)
        if shape == (n,):
            raise CheckFailed(
                f"{name} returned {n} values for {n} positions, expected {n - 1}: there is one change per "
                "pair of consecutive rows (no value for the first row — leave it out rather than padding "
                "with 0 or NaN)"
            )
        if shape == (n - 2,) and n > 2:
            raise CheckFailed(
                f"{name} returned {n - 2} values for {n} positions, expected {n - 1}: an off-by-one in the "
                f"loop? Pairs run from (xs[0], xs[1]) to (xs[{n - 2}], xs[{n - 1}])"
            )
    return Answer((as_result(value, (n - 1,), name, "array"),), lowest_dtype(value))


def random_rows(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Increasing positions with uneven steps (0.2 to 2.5 m) and a random height y ≠ 0."""
    n = int(rng.integers(3, 9))
    xs = rng.uniform(-10, 5) + np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 2.5, n - 1))])
    y = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 6.0))
    return xs, y


def slope_cases(seed: int) -> list[Case]:
    """The lesson's rows x = 0, 1, 2, 3, then uneven random rows."""
    rng = np.random.default_rng(seed)
    rows = [("the lesson's table", np.array([0.0, 1.0, 2.0, 3.0]), TABLE_Y)]
    rows += [(f"random uneven rows (seed {seed})", *random_rows(rng)) for _ in range(10)]
    return [Case(label, (xs, y), SlopeCase(xs, y)) for label, xs, y in rows]


def _returned(got, want, name: str) -> str:
    yours, expected = shown(got, want)
    return f"{name} returned {yours}, expected {expected}"


SLOPE_COLUMN = FunctionCheck(
    function="slope_column",
    params=("xs", "y"),
    cases=slope_cases,
    reference=lambda c: (reference_slope_column(c.xs, c.y),),
    output=_slope_answer,
    compare=(
        Compare(
            0,
            "",
            SLOPE_TOL,
            SLOPE_MISTAKES,
            "each value is (r(xs[i+1]) − r(xs[i])) / (xs[i+1] − xs[i]), with r = √(x² + y²)",
            detail=_returned,
        ),
    ),
    rule=RULES["check_slope_column"],
    in_place={"xs": "compute the column into a new array"},
    success="{name} gives the table's +0.162, +0.443, +0.637 per metre and {more} uneven random tables (seed {seed})",
)
check_slope_column = check("check_slope_column")(SLOPE_COLUMN)


# --- forward_jacobian (chapter 5) ---------------------------------------------------------------------

#: Forward differences with step ε are off the true slope by about ε·|f''|/2; the test functions
#: below have |f''| ≤ ~5 on the sampled region, so 5ε bounds a correct answer's error with margin,
#: while a wrong step divisor (ε vs 2ε) or a swapped index misses by far more.
FD_TOL_PER_EPS = 5.0


def _worst(got, want) -> tuple[int, int]:
    """The entry where ``got`` is furthest from ``want``."""
    return tuple(int(i) for i in np.unravel_index(np.argmax(np.abs(got - want)), np.shape(want)))


def _test_function(rng: np.random.Generator) -> tuple[Callback, Callable]:
    """A smooth R³ → R² function with random coefficients (as a callback) and its exact Jacobian."""
    a, b, c = rng.uniform(-1.5, 1.5, (3, 3))

    def jac(x):
        row0 = a * np.cos(x) + np.array([x[1], x[0], 0.0])
        row1 = -np.sin(b @ x) * b + c
        return np.vstack([row0, row1])

    return Callback("fd_test_fun", a=a, b=b, c=c), jac


def _wide_jac(x):
    """The Jacobian of the callback ``fd_wide_fun``, R² → R³."""
    return np.array([[x[1], x[0]], [np.cos(x[0]), 0.0], [0.0, 2.0 * x[1]]])


def forward_cases(seed: int) -> list[tuple[str, tuple, Callable]]:
    """(what, (fun, x, eps), exact Jacobian) of 8 random functions, one from R² to R³ and one at an
    integer x (a copy of it nudged in place stays an integer and truncates x + ε)."""
    rng, cases = np.random.default_rng(seed), []
    for trial in range(8):
        fun, jac = _test_function(rng)
        x = rng.uniform(-1, 1, 3)
        cases.append((f"trial {trial}", (fun, x, float(10 ** rng.uniform(-6, -3))), jac))
    cases.append(("R² to R³", (Callback("fd_wide_fun"), rng.uniform(-1, 1, 2), 1e-4), _wide_jac))
    fun, jac = _test_function(rng)
    return cases + [("an integer x", (fun, np.array([1, -1, 0]), 1e-4), jac)]


def _forward_lesson(fn: Fn, out, args) -> None:
    """The lesson's hand computation: ∂r/∂x at the lesson's pose with ε = 0.001."""
    value = fn.returned(out, args)
    J, dtype = as_result(value, (2, 3), fn.name, "matrix"), lowest_dtype(value)
    expected = LESSON_FORWARD_DIFFERENCE
    if not Tol(1e-6, 0.0).close(J[0, 0], expected, dtype):
        hint = diagnose(J[0, 0], expected, None, LESSON_DIFFERENCE_MISTAKES, close=within(1e-10))
        yours, want = shown(J[0, 0], expected, 6)
        raise failure(
            f"{fn.name} at the lesson's pose with ε = 0.001: "
            + (hint or _lesson_difference_measured(float(J[0, 0]))),
            f"∂r/∂x is {yours}, expected {want} = (r(2.001) − r(2)) / 0.001",
        )


#: What a forward difference of a fixed 2 × 3 size is told on the function from R² to R³.
FIXED_SIZE = (
    "{name} on a function from R² to R³: J is 3 × 2 there (m outputs × n inputs): size J from f(x) and x, "
    "and loop over x.size, not a fixed (2, 3)"
)


def _forward_verdict(fn: Fn, out, what: str, args, jac, seed: int) -> None:
    """One random case of :func:`forward_cases`: right to what a forward difference can be."""
    fun, x, eps = args
    want, tol = jac(x.astype(float)), FD_TOL_PER_EPS * eps + 1e-6
    wide, where = want.shape == (3, 2), f"At x = {np.round(x, 3).tolist()} with ε = {eps:.1e}"
    try:
        value = fn.returned(out, args)
    except CheckFailed as exc:
        raise (failure(FIXED_SIZE.format(name=fn.name), str(exc)) if wide else exc) from None
    if wide and shape_of(value) != want.shape:
        raise failure(
            FIXED_SIZE.format(name=fn.name), f"{where} it returned shape {shape_of(value)}, expected (3, 2)"
        )
    got = as_result(value, want.shape, fn.name, "matrix")
    if Tol(tol, 0.0).close(got, want, lowest_dtype(value)):
        return
    i, j = _worst(got, want)
    numbers = f"{where}, entry [{i}, {j}] is {fmt(got[i, j])}, the true slope is {fmt(want[i, j])}"
    if wide:
        raise failure(
            f"{fn.name} is wrong on a function from R² to R³ (a shape unlike the lesson's 2 × 3)", numbers
        )
    if x.dtype.kind == "i":
        raise failure(
            f"{fn.name} is wrong at the integer x = [1, -1, 0]: a copy of an integer x nudged in place stays an "
            "integer, so x + ε is truncated: convert first with x = np.asarray(x, dtype=float)",
            f"With x of dtype {x.dtype}: " + numbers,
        )
    right = lambda g, w: bool(np.all(np.abs(g - w) <= tol))  # noqa: E731
    c = Difference(build(fun), x, eps, jac)
    hint = diagnose(got, want, c, FORWARD_DIFFERENCE_MISTAKES, close=_forward_close, right=right)
    raise failure(
        f"{fn.name} is wrong on a random test function: "
        + (hint or f"entry [{i}, {j}] is off the true slope by more than a forward difference can be"),
        f"{numbers} (seed {seed}, {what})",
    )


@check("check_forward_jacobian", ("forward_jacobian",))
def check_forward_jacobian(learner, seed: int, names=("forward_jacobian",)) -> str:
    """A learner's ``forward_jacobian(fun, x, eps)``: the lesson's r(2.001) check, then random functions."""
    fn = Fn(learner, names[0], ("fun", "x", "eps"), RULES["check_forward_jacobian"])
    lesson = (Callback("range_bearing_h", landmark=LESSON_LANDMARK), LESSON_POSE, 1e-3)
    cases = forward_cases(seed)
    outs = fn.each([lesson, *(args for _, args, _ in cases)])
    _forward_lesson(fn, outs[0], lesson)
    for (what, args, jac), out in zip(cases, outs[1:], strict=True):
        _forward_verdict(fn, out, what, args, jac, seed)
    return (
        f"✓ {fn.name} reproduces the lesson's −0.600 and matches 8 random functions, one from R² to R³ and an "
        f"integer x (seed {seed})"
    )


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
]


def _forward_close(a, b) -> bool:
    return bool(np.allclose(a, b, rtol=1e-6, atol=1e-9))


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
        "that is the exact slope −0.6 (the analytic derivative?); this exercise asks for the forward "
        "difference (r(x + ε) − r(x)) / ε with the ε given",
        lambda _: LESSON_TRUE_SLOPE,
        close=within(1e-12),
    ),
]


def _lesson_difference_measured(got: float) -> str:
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


# --- fd_jacobian (chapter 8) --------------------------------------------------------------------------

#: The default step the exercise asks for.
FD_DEFAULT_EPS = 1e-5
#: A central difference with step ε computed by any ordering of the same arithmetic agrees with the
#: reference to rounding, ~1e-16·|f|/ε; FD_ROUND_TOL·(1 + |f|)/ε bounds that with a wide margin,
#: while the slips diagnosed below (one-sided, wrong divisor, wrong ε) are off by ≥ 1e-6 even at
#: ε = 1e-5, and by ≥ 1e-3 at ε = 1e-2.
FD_ROUND_TOL = 1e-12
FD_ABS_TOL = 1e-9
#: The two steps used to measure the error order: a central difference's error shrinks by ~100
#: between them, a one-sided one's by ~10.
ORDER_EPS = (1e-2, 1e-3)


class _TestFunction(NamedTuple):
    """A function to differentiate: as the learner's function is handed it (``cb``), as the judge
    computes with it (``fun``, built from the same description), its exact Jacobian, a description."""

    cb: Callback
    fun: Callable
    jac: Callable
    text: str


def random_smooth_function(rng: np.random.Generator, m: int, n: int) -> _TestFunction:
    """An R^n → R^m function with random coefficients, its exact Jacobian, and a short description.

    f(x) = A sin(x) + B (x ∘ x) + c exp(d·x): all three terms have non-zero second and third
    derivatives, so one-sided and central differences differ measurably.
    """
    A = rng.uniform(-1.5, 1.5, (m, n))
    B = rng.uniform(-1.0, 1.0, (m, n))
    c = rng.uniform(-1.0, 1.0, m)
    d = rng.uniform(-0.8, 0.8, n)

    def jac(x):
        x = np.asarray(x, dtype=float)
        return A * np.cos(x) + 2 * B * x + np.outer(c, d) * np.exp(d @ x)

    cb = Callback("fd_smooth_fun", A=A, B=B, c=c, d=d)
    return _TestFunction(cb, build(cb), jac, f"a random smooth function R^{n} → R^{m}")


def _fd(fun, x, eps, kind):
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


def _fd_close(a, b, eps, scale) -> bool:
    return bool(np.all(np.abs(a - b) <= FD_ABS_TOL + FD_ROUND_TOL * (1.0 + scale) / eps))


def _fd_order_text(fn: Fn, case: _TestFunction, x) -> str:
    """How the learner's error shrinks from ORDER_EPS[0] to ORDER_EPS[1] on ``case`` (one more request)."""
    calls = [(case.cb, x, eps) for eps in ORDER_EPS]
    errs = []
    for args, out in zip(calls, fn.each(calls), strict=True):
        J = as_result(fn.returned(out, args), case.jac(x).shape, fn.name, "matrix")
        errs.append(float(np.max(np.abs(J - case.jac(x)))))
    if errs[1] == 0:
        return ""
    ratio = errs[0] / errs[1]
    order = np.log10(ratio) if ratio > 0 else 0.0
    return (
        f"Measured: your error is {errs[0]:.1e} at ε = {ORDER_EPS[0]:g} and {errs[1]:.1e} at ε = {ORDER_EPS[1]:g}, "
        f"{ratio:.0f}× smaller for a 10× smaller step (error ∝ ε^{order:.1f}); a central difference's error "
        "falls ~100× (∝ ε²), a one-sided one's only ~10× (∝ ε)."
    )


class Quotient(NamedTuple):
    """A difference quotient asked of the learner: ``fun`` at the float ``x`` with step ``eps`` (the
    default where none was ``given``)."""

    fun: Callable
    x: np.ndarray
    eps: float
    given: bool


def _kind(kind: str) -> Callable:
    return lambda c: _fd(c.fun, c.x, c.eps, kind)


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
    lambda c: _fd(c.fun, c.x, c.eps, "central").T,
    lambda c: np.asarray(c.fun(c.x)).size == c.x.size,
)


def _ignored_eps(scale: float) -> Mistake:
    """A central difference at the default step where another was given (compared to the rounding of
    a difference at that default step, for a function of size ``scale``)."""
    return Mistake(
        "you ignored the eps argument: your result is a difference with some other step (a hard-coded ε?), "
        "not with the ε you were given.",
        lambda c: _fd(c.fun, c.x, FD_DEFAULT_EPS, "central"),
        lambda c: c.given,
        close=lambda a, b: _fd_close(a, b, FD_DEFAULT_EPS, scale),
    )


def _fd_verdict(fn: Fn, out, case: _TestFunction, x, eps, where: str) -> np.ndarray:
    """One case of :func:`check_fd_jacobian`: the central difference with the step given (the default
    where ``eps`` is None) to rounding, or a diagnosed CheckFailed; returns the answer."""
    args = (case.cb, x) if eps is None else (case.cb, x, eps)
    eps_used, xf = FD_DEFAULT_EPS if eps is None else eps, x.astype(float)
    value = fn.answer(out, args, f" on {where}", "nudge a copy of x, never x itself")
    got = as_result(value, (np.asarray(case.fun(xf)).size, xf.size), fn.name, "matrix")
    ref, true = _fd(case.fun, xf, eps_used, "central"), case.jac(xf)
    scale = float(np.max(np.abs(case.fun(xf))))
    if Tol(FD_ABS_TOL + FD_ROUND_TOL * (1.0 + scale) / eps_used, 0.0).close(got, ref, lowest_dtype(value)):
        return got
    i, j = _worst(got, ref)
    eps_text = "the default ε" if eps is None else f"ε = {eps:g}"
    numbers = (
        f"At x = {np.round(xf, 3).tolist()} with {eps_text}: entry [{i}, {j}] is {got[i, j]:+.8f}, the central "
        f"difference (f(x + εe_j) − f(x − εe_j)) / 2ε is {ref[i, j]:+.8f} (true slope {true[i, j]:+.8f})"
    )
    mistakes = [*FD_KIND_MISTAKES, _ignored_eps(scale), FD_TRANSPOSED]
    close = lambda a, b: _fd_close(a, b, eps_used, scale)  # noqa: E731
    hint = diagnose(got, ref, Quotient(case.fun, xf, eps_used, eps is not None), mistakes, close=close)
    if hint:
        order = _fd_order_text(fn, case, xf) if hint in (FD_FORWARD, FD_BACKWARD) else ""
        raise failure(f"{fn.name} on {where}: {hint}", numbers, order)
    if lowest_dtype(value) != np.dtype(float):
        raise failure(
            f"{fn.name} on {where}: it came back as {lowest_dtype(value)}, and is not right even to single precision: compute in float64",
            numbers,
        )
    if not np.issubdtype(x.dtype, np.floating):
        raise failure(
            f"{fn.name} on {where}: x was an integer array here ({x.dtype}): a copy of it nudged in place stays "
            "an integer, so x + ε is truncated. Convert first with x = np.asarray(x, dtype=float)",
            numbers,
        )
    raise failure(f"{fn.name} on {where}: {_fd_measured(got, ref, true, eps, eps_text)}", numbers)


def _fd_measured(got, ref, true, eps, eps_text: str) -> str:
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


def fd_cases(seed: int) -> list[tuple[_TestFunction, np.ndarray, float | None, str]]:
    """(function, x, ε or None for the default, where) of the lesson's h, random functions of five
    shapes and steps, and one at an integer x."""
    lm = np.array([5.0, 5.0])
    h = Callback("range_bearing_h", landmark=lm)
    lesson = _TestFunction(
        h,
        build(h),
        lambda s: ekf_ref.range_bearing_H(s, lm),
        "the lesson's range-bearing h (pose (2, 1, 0.3), landmark (5, 5))",
    )
    cases = [(lesson, np.array([2.0, 1.0, 0.3]), None, lesson.text)]
    rng = np.random.default_rng(seed)
    for k, ((m, n), eps) in enumerate(
        zip([(2, 3), (3, 3), (1, 4), (3, 2), (2, 2)], [1e-2, 1e-3, 1e-4, None, 1e-2])
    ):
        case = random_smooth_function(rng, m, n)
        cases.append((case, rng.uniform(-1.5, 1.5, n), eps, f"{case.text} (seed {seed}, trial {k})"))
    case = random_smooth_function(rng, 2, 3)
    return cases + [(case, np.array([1, -1, 0]), 1e-3, f"{case.text} with an integer x")]


@check("check_fd_jacobian", ("fd_jacobian",))
def check_fd_jacobian(learner, seed: int, names=("fd_jacobian",)) -> str:
    """A learner's ``fd_jacobian(fun, x, eps=1e-5)``: the lesson's H, then random functions and steps."""
    fn = Fn(learner, names[0], ("fun", "x", "eps"), RULES["check_fd_jacobian"])
    cases = fd_cases(seed)
    calls = [(c.cb, x) if eps is None else (c.cb, x, eps) for c, x, eps, _ in cases]
    answers = [_fd_verdict(fn, out, *case) for case, out in zip(cases, fn.each(calls), strict=True)]
    lesson, x_lesson = cases[0][0], cases[0][1]
    if not Tol(1e-8, 1e-5).close(answers[0], lesson.jac(x_lesson)):
        raise CheckFailed(
            f"{fn.name} on {lesson.text} does not reproduce the analytic H (−0.600, −0.800, 0 / ...)"
        )
    return (
        f"✓ {fn.name} reproduces the lesson's H and the central difference of {len(cases) - 1} random "
        f"functions at ε from 1e-2 to 1e-5 (seed {seed})"
    )
