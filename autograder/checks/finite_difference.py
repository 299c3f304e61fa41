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

from .common import VISIBLE_SEED, CheckFailed, as_result, call, failure, fmt, fmt_array, shape_of
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .mistakes import Mistake, diagnose, within
from .models import LESSON_LANDMARK, LESSON_POSE, TABLE_Y
from .reference_use import RULES

# --- slope_column (chapter 0) -------------------------------------------------------------------------

#: Distances are compared to 1e-9 relative: any formula that is right is right to rounding error,
#: and every mistake diagnosed below is off by centimetres or more at the probed points.
SLOPE_RTOL = 1e-9
SLOPE_ATOL = 1e-9


def _slope_close(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= SLOPE_ATOL + SLOPE_RTOL * np.abs(b)))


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


def _check_slope_case(candidate, name, xs, y, label):
    n = xs.shape[0]
    out = call(candidate, xs.copy(), y, name=name, forbid=RULES["check_slope_column"])
    if out is not None and not isinstance(out, (str, bytes, dict, set)):
        shape = shape_of(out)
        if shape == (n,):
            raise CheckFailed(
                f"{name} returned {n} values for {n} positions, expected {n - 1}: there is one change per "
                "pair of consecutive rows (no value for the first row — leave it out rather than "
                "padding with "
                "0 or NaN)"
            )
        if shape == (n - 2,) and n > 2:
            raise CheckFailed(
                f"{name} returned {n - 2} values for {n} positions, expected {n - 1}: an off-by-one in "
                "the loop? "
                f"Pairs run from (xs[0], xs[1]) to (xs[{n - 2}], xs[{n - 1}])"
            )
    got = as_result(out, (n - 1,), name, "array")
    expected = reference_slope_column(xs, y)
    if not _slope_close(got, expected):
        hint = diagnose(got, expected, SlopeCase(xs, y), SLOPE_MISTAKES, close=_slope_close)
        raise failure(
            f"{name} is wrong on {label}: "
            + (hint or "each value is (r(xs[i+1]) − r(xs[i])) / (xs[i+1] − xs[i]), with r = √(x² + y²)"),
            f"{name}(xs = {fmt_array(xs)}, y = {y:.4g}) returned {fmt_array(got)}, expected {fmt_array(expected)}",
        )


def random_rows(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Increasing positions with uneven steps (0.2 to 2.5 m) and a random height y ≠ 0."""
    n = int(rng.integers(3, 9))
    xs = rng.uniform(-10, 5) + np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 2.5, n - 1))])
    y = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 6.0))
    return xs, y


def check_slope_column(candidate: Callable, *, seed: int | None = None, name: str = "slope_column") -> None:
    """A learner's ``slope_column(xs, y)``: the lesson's rows x = 0, 1, 2, 3, then uneven random rows."""
    seed = VISIBLE_SEED if seed is None else seed
    _check_slope_case(candidate, name, np.array([0.0, 1.0, 2.0, 3.0]), TABLE_Y, "the lesson's table")
    rng = np.random.default_rng(seed)
    for _ in range(10):
        xs, y = random_rows(rng)
        _check_slope_case(candidate, name, xs, y, f"random uneven rows (seed {seed})")
    print(
        f"✓ {name} gives the table's +0.162, +0.443, +0.637 per metre and 10 uneven random tables "
        f"(seed {seed})"
    )


# --- forward_jacobian (chapter 5) ---------------------------------------------------------------------

#: Forward differences with step ε are off the true slope by about ε·|f''|/2; the test functions
#: below have |f''| ≤ ~5 on the sampled region, so 5ε bounds a correct answer's error with margin,
#: while a wrong step divisor (ε vs 2ε) or a swapped index misses by far more.
FD_TOL_PER_EPS = 5.0


def _test_functions(rng: np.random.Generator):
    """Smooth R³ → R² functions with random coefficients and their exact Jacobians."""
    a, b, c = rng.uniform(-1.5, 1.5, (3, 3))

    def fun(x):
        return np.array([a @ np.sin(x) + x[0] * x[1], np.cos(b @ x) + c @ x])

    def jac(x):
        row0 = a * np.cos(x) + np.array([x[1], x[0], 0.0])
        row1 = -np.sin(b @ x) * b + c
        return np.vstack([row0, row1])

    return fun, jac


def check_forward_jacobian(
    candidate: Callable, *, seed: int | None = None, name: str = "forward_jacobian"
) -> None:
    """A learner's ``forward_jacobian(fun, x, eps)``: the lesson's r(2.001) check, then random functions."""
    seed = VISIBLE_SEED if seed is None else seed
    lm = LESSON_LANDMARK

    def rng_h(x):
        return ekf_ref.range_bearing_h(x, lm)

    rule = RULES["check_forward_jacobian"]
    J = as_result(
        call(candidate, rng_h, LESSON_POSE.copy(), 1e-3, name=name, forbid=rule), (2, 3), name, "matrix"
    )
    expected = LESSON_FORWARD_DIFFERENCE
    if abs(J[0, 0] - expected) > 1e-6:
        hint = diagnose(J[0, 0], expected, None, LESSON_DIFFERENCE_MISTAKES, close=within(1e-10))
        raise failure(
            f"{name} at the lesson's pose with ε = 0.001: "
            + (hint or _lesson_difference_measured(float(J[0, 0]))),
            f"∂r/∂x is {J[0, 0]:.6f}, expected {expected:.6f} = (r(2.001) − r(2)) / 0.001",
        )
    rng = np.random.default_rng(seed)
    for trial in range(8):
        fun, jac = _test_functions(rng)
        x = rng.uniform(-1, 1, 3)
        eps = float(10 ** rng.uniform(-6, -3))
        got = as_result(call(candidate, fun, x.copy(), eps, name=name, forbid=rule), (2, 3), name, "matrix")
        bad = np.abs(got - jac(x)) > FD_TOL_PER_EPS * eps + 1e-6
        if bad.any():
            i, j = np.argwhere(bad)[0]
            hint = diagnose(
                got,
                jac(x),
                Difference(fun, x, eps, jac),
                FORWARD_DIFFERENCE_MISTAKES,
                close=_forward_close,
                right=lambda g, w, eps=eps: bool(np.all(np.abs(g - w) <= FD_TOL_PER_EPS * eps + 1e-6)),
            )
            raise failure(
                f"{name} is wrong on a random test function: "
                + (
                    hint or f"entry [{i}, {j}] is off the true slope by more than a forward difference can be"
                ),
                f"At x = {np.round(x, 3).tolist()} with ε = {eps:.1e}, entry [{i}, {j}] is {fmt(got[i, j])}, the "
                f"true slope is {fmt(jac(x)[i, j])} (seed {seed}, trial {trial})",
            )
    # Another shape, R² → R³: J is m × n for any fun, not the lesson's 2 × 3.
    x = rng.uniform(-1, 1, 2)
    fixed_size = (
        f"{name} on a function from R² to R³: J is 3 × 2 there (m outputs × n inputs): size J from f(x) "
        "and x, and loop over x.size, not a fixed (2, 3)"
    )
    try:
        out = call(candidate, _wide_fun, x.copy(), 1e-4, name=name, forbid=rule)
    except CheckFailed as exc:
        raise failure(fixed_size, str(exc)) from None
    if shape_of(out) != (3, 2):
        raise failure(
            fixed_size,
            f"At x = {np.round(x, 3).tolist()} it returned shape {shape_of(out)}, expected (3, 2)",
        )
    got = as_result(out, (3, 2), name, "matrix")
    bad = np.abs(got - _wide_jac(x)) > FD_TOL_PER_EPS * 1e-4 + 1e-6
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise failure(
            f"{name} is wrong on a function from R² to R³ (a shape unlike the lesson's 2 × 3)",
            f"At x = {np.round(x, 3).tolist()} with ε = 1e-4, entry [{i}, {j}] is {fmt(got[i, j])}, the true "
            f"slope is {fmt(_wide_jac(x)[i, j])}",
        )
    # A pose given as integers: a copy nudged in place stays an integer array and truncates x + ε.
    fun, jac = _test_functions(rng)
    x_int = np.array([1, -1, 0])
    got = as_result(call(candidate, fun, x_int.copy(), 1e-4, name=name, forbid=rule), (2, 3), name, "matrix")
    bad = np.abs(got - jac(x_int.astype(float))) > FD_TOL_PER_EPS * 1e-4 + 1e-6
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise failure(
            f"{name} is wrong at the integer x = [1, -1, 0]: a copy of an integer x nudged in place stays an "
            "integer, so x + ε is truncated: convert first with x = np.asarray(x, dtype=float)",
            f"With x of dtype {x_int.dtype} and ε = 1e-4, entry [{i}, {j}] is {fmt(got[i, j])}, the true slope "
            f"is {fmt(jac(x_int.astype(float))[i, j])}",
        )
    print(
        f"✓ {name} reproduces the lesson's −0.600 and matches 8 random functions, one from R² to R³ and an "
        f"integer x (seed {seed})"
    )


def _wide_fun(x):
    """R² → R³, a shape unlike the lesson's."""
    return np.array([x[0] * x[1], np.sin(x[0]), x[1] ** 2])


def _wide_jac(x):
    return np.array([[x[1], x[0]], [np.cos(x[0]), 0.0], [0.0, 2.0 * x[1]]])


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

    def fun(x):
        x = np.asarray(x, dtype=float)
        return A @ np.sin(x) + B @ (x * x) + c * np.exp(d @ x)

    def jac(x):
        x = np.asarray(x, dtype=float)
        return A * np.cos(x) + 2 * B * x + np.outer(c, d) * np.exp(d @ x)

    return _TestFunction(fun, jac, f"a random smooth function R^{n} → R^{m}")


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


def _fd_order_text(candidate, name, case: _TestFunction, x) -> str:
    """How the learner's error shrinks from ORDER_EPS[0] to ORDER_EPS[1] on ``case``."""
    errs = []
    for eps in ORDER_EPS:
        J = as_result(
            call(candidate, case.fun, x.copy(), eps, name=name, forbid=RULES["check_fd_jacobian"]),
            case.jac(x).shape,
            name,
            "matrix",
        )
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


def _fd_case(candidate, name, case: _TestFunction, x, eps, where):
    """Run one case; raise a diagnosed CheckFailed if it is wrong."""
    x = np.asarray(x)
    x_before = x.copy()
    args = (case.fun, x) if eps is None else (case.fun, x, eps)
    eps_used = FD_DEFAULT_EPS if eps is None else eps
    xf = x.astype(float)
    m, n = np.asarray(case.fun(xf)).size, xf.size
    got = as_result(
        call(candidate, *args, name=name, forbid=RULES["check_fd_jacobian"]), (m, n), name, "matrix"
    )
    if not np.array_equal(x, x_before):
        raise CheckFailed(f"{name} changed its input x on {where}: nudge a copy of x, never x itself")
    ref = _fd(case.fun, xf, eps_used, "central")
    scale = float(np.max(np.abs(case.fun(xf))))
    if _fd_close(got, ref, eps_used, scale):
        return
    true = case.jac(xf)
    bad = np.argwhere(np.abs(got - ref) > FD_ABS_TOL + FD_ROUND_TOL * (1 + scale) / eps_used)
    i, j = bad[0]
    eps_text = "the default ε" if eps is None else f"ε = {eps:g}"
    numbers = (
        f"At x = {np.round(xf, 3).tolist()} with {eps_text}: entry [{i}, {j}] is {got[i, j]:+.8f}, the central "
        f"difference (f(x + εe_j) − f(x − εe_j)) / 2ε is {ref[i, j]:+.8f} (true slope {true[i, j]:+.8f})"
    )
    close = lambda a, b: _fd_close(a, b, eps_used, scale)  # noqa: E731
    mistakes = [*FD_KIND_MISTAKES, _ignored_eps(scale), FD_TRANSPOSED]
    hint = diagnose(got, ref, Quotient(case.fun, xf, eps_used, eps is not None), mistakes, close=close)
    if hint:
        order = _fd_order_text(candidate, name, case, xf) if hint in (FD_FORWARD, FD_BACKWARD) else ""
        raise failure(f"{name} on {where}: {hint}", numbers, order)
    if not np.issubdtype(x.dtype, np.floating):
        raise failure(
            f"{name} on {where}: x was an integer array here ({x.dtype}): a copy of it nudged in place stays "
            "an integer, so x + ε is truncated. Convert first with x = np.asarray(x, dtype=float)",
            numbers,
        )
    off_true, off_central = float(np.max(np.abs(got - true))), float(np.max(np.abs(got - ref)))
    if eps is not None and off_true < 0.1 * float(np.max(np.abs(ref - true))):
        measured = (
            f"measured: your result is {off_true:.1e} from the exact slope but {off_central:.1e} from the "
            f"central difference with ε = {eps:g}. Most likely the eps argument is ignored (a smaller, "
            "hard-coded step), or the result is not a difference quotient at all"
        )
    else:
        measured = (
            f"it is not the central difference with {eps_text} (measured: {off_central:.1e} off it, "
            f"{off_true:.1e} off the exact slope): column j is (f(x + εe_j) − f(x − εe_j)) / 2ε"
        )
    raise failure(f"{name} on {where}: {measured}", numbers)


def check_fd_jacobian(candidate: Callable, *, seed: int | None = None, name: str = "fd_jacobian") -> None:
    """A learner's ``fd_jacobian(fun, x, eps=1e-5)``: the lesson's H, then random functions and steps."""
    seed = VISIBLE_SEED if seed is None else seed
    lm = np.array([5.0, 5.0])
    lesson = _TestFunction(
        lambda s: ekf_ref.range_bearing_h(s, lm),
        lambda s: ekf_ref.range_bearing_H(s, lm),
        "the lesson's range-bearing h (pose (2, 1, 0.3), landmark (5, 5))",
    )
    x_lesson = np.array([2.0, 1.0, 0.3])
    _fd_case(candidate, name, lesson, x_lesson, None, lesson.text)
    J = np.asarray(
        call(candidate, lesson.fun, x_lesson.copy(), name=name, forbid=RULES["check_fd_jacobian"]),
        dtype=float,
    )
    if not np.allclose(J, lesson.jac(x_lesson), atol=1e-8):
        raise CheckFailed(
            f"{name} on {lesson.text} does not reproduce the analytic H (−0.600, −0.800, 0 / ...)"
        )
    rng = np.random.default_rng(seed)
    shapes = [(2, 3), (3, 3), (1, 4), (3, 2), (2, 2)]
    steps = [1e-2, 1e-3, 1e-4, None, 1e-2]
    for k, ((m, n), eps) in enumerate(zip(shapes, steps)):
        case = random_smooth_function(rng, m, n)
        x = rng.uniform(-1.5, 1.5, n)
        _fd_case(candidate, name, case, x, eps, f"{case.text} (seed {seed}, trial {k})")
    case = random_smooth_function(rng, 2, 3)
    _fd_case(candidate, name, case, np.array([1, -1, 0]), 1e-3, f"{case.text} with an integer x")
    print(
        f"✓ {name} reproduces the lesson's H and the central difference of {len(shapes) + 1} random "
        f"functions at ε from 1e-2 to 1e-5 (seed {seed})"
    )
