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
from .common import fmt, lowest_dtype, worst_entry
from .difference_mistakes import (
    FD_ABS_TOL,
    FD_BACKWARD,
    FD_DEFAULT_EPS,
    FD_FORWARD,
    FD_KIND_MISTAKES,
    FD_ROUND_TOL,
    FD_TRANSPOSED,
    FORWARD_DIFFERENCE_MISTAKES,
    LESSON_DIFFERENCE_MISTAKES,
    LESSON_FORWARD_DIFFERENCE,
    SLOPE_MISTAKES,
    Difference,
    Quotient,
    SlopeCase,
    central_measured,
    difference_quotient,
    ignored_eps,
    lesson_measured,
    single_rounding,
    single_text,
    slip_mistakes,
    within_rounding,
)
from .kit import Answer, Case, Compare, FunctionCheck, Tol, check, shown
from .mistakes import diagnose, within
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
        if not hint and dtype != np.dtype(float) and abs(J[0, 0] - expected) <= single_rounding(5.0, 1e-3):
            hint = single_text(dtype, "ε = 0.001")
        yours, want = shown(J[0, 0], expected, 6)
        raise failure(
            f"{fn.name} at the lesson's pose with ε = 0.001: " + (hint or lesson_measured(float(J[0, 0]))),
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
    i, j = worst_entry(got, want)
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
    hint = diagnose(got, want, c, FORWARD_DIFFERENCE_MISTAKES, close=Tol(1e-9, 1e-6).close, right=right)
    scale = float(np.max(np.abs(c.fun(x.astype(float)))))
    if not hint and lowest_dtype(value) != np.dtype(float):
        if np.all(np.abs(got - want) <= tol + single_rounding(scale, eps)):
            hint = single_text(lowest_dtype(value), f"ε = {eps:.1e}")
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


#: The loop's slips of a central difference (negated, a column skipped, all coordinates nudged at once).
FD_SLIP_MISTAKES = slip_mistakes("central")


# --- fd_jacobian (chapter 8) --------------------------------------------------------------------------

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


def _fd_verdict(fn: Fn, out, case: _TestFunction, x, eps, where: str) -> np.ndarray:
    """One case of :func:`check_fd_jacobian`: the central difference with the step given (the default
    where ``eps`` is None) to rounding, or a diagnosed CheckFailed; returns the answer."""
    args = (case.cb, x) if eps is None else (case.cb, x, eps)
    eps_used, xf = FD_DEFAULT_EPS if eps is None else eps, x.astype(float)
    value = fn.answer(out, args, f" on {where}", "nudge a copy of x, never x itself")
    got = as_result(value, (np.asarray(case.fun(xf)).size, xf.size), fn.name, "matrix")
    ref, true = difference_quotient(case.fun, xf, eps_used, "central"), case.jac(xf)
    scale = float(np.max(np.abs(case.fun(xf))))
    if Tol(FD_ABS_TOL + FD_ROUND_TOL * (1.0 + scale) / eps_used, 0.0).close(got, ref, lowest_dtype(value)):
        return got
    i, j = worst_entry(got, ref)
    eps_text = "the default ε" if eps is None else f"ε = {eps:g}"
    numbers = (
        f"At x = {np.round(xf, 3).tolist()} with {eps_text}: entry [{i}, {j}] is {got[i, j]:+.8f}, the central "
        f"difference (f(x + εe_j) − f(x − εe_j)) / 2ε is {ref[i, j]:+.8f} (true slope {true[i, j]:+.8f})"
    )
    mistakes = [*FD_KIND_MISTAKES, ignored_eps(scale), FD_TRANSPOSED, *FD_SLIP_MISTAKES]
    close = lambda a, b: within_rounding(a, b, eps_used, scale)  # noqa: E731
    hint = diagnose(got, ref, Quotient(case.fun, xf, eps_used, eps is not None), mistakes, close=close)
    if hint:
        order = _fd_order_text(fn, case, xf) if hint in (FD_FORWARD, FD_BACKWARD) else ""
        raise failure(f"{fn.name} on {where}: {hint}", numbers, order)
    if lowest_dtype(value) != np.dtype(float) and np.all(
        np.abs(got - ref) <= FD_ABS_TOL + single_rounding(scale, 2 * eps_used)
    ):
        raise failure(f"{fn.name} on {where}: {single_text(lowest_dtype(value), '2ε')}", numbers)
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
    raise failure(f"{fn.name} on {where}: {central_measured(got, ref, true, eps, eps_text)}", numbers)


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
