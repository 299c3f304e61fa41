"""Checks of chapter 8's practical exercises: wrapping angles, central-difference Jacobians, a
learner-written Jacobian unit test, tuning Q until the NIS is consistent, and (chapter 10's
cheat sheet) the Kalman gain.

``wrap_angle(a)`` folds angles into (-π, π], on numbers and arrays; ``fd_jacobian(fun, x, eps)``
is the central difference ``(f(x + εe_j) - f(x - εe_j)) / 2ε``; ``test_jacobian(H_jac, h, x)`` must
return quietly for a right Jacobian and raise for a wrong one; ``q_scale`` is a number that makes the
localizer's NIS consistent on :func:`q_tuning_scenario`; ``kalman_gain(P, H, R)`` is
``P Hᵀ (H P Hᵀ + R)⁻¹``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.scenario import DEFAULT_Q_STD

from .. import guard as _guard
from .common import (
    VISIBLE_SEED,
    CheckFailed,
    NisSummary,
    as_result,
    call,
    call_on_copies,
    dtype_of,
    fmt,
    grading_seed,  # noqa: F401 - hidden test cells call _fresh.grading_seed()
    nis_summary,
    quiet,
    shape_of,
)
from .kf import UpdateCase
from .mistakes import Mistake, diagnose

# --- wrap_angle ------------------------------------------------------------------------------------

#: An angle a is wrapped right if it is within WRAP_RTOL·max(1, |a|) of the reference: any correct
#: method (np.mod, arctan2 of sin/cos, subtracting whole turns) agrees to ~1e-15·|a|, while every
#: slip diagnosed below is off by 2π or more.
WRAP_RTOL = 1e-10
#: Inputs whose correct answer is +π; a right function returns π, never -π. (Not -3π: in floating
#: point, -3 * np.pi lies a hair inside (-π, π] after wrapping, at -π + 4e-16.)
WRAP_BOUNDARIES = (
    (np.pi, "π"),
    (-np.pi, "−π"),
    (3 * np.pi, "3π"),
)
#: Ordinary scalars: (input, label). The lesson's innovation −179° − (+179°) = −358° must become +2°.
WRAP_SCALARS = (
    (0.0, "0"),
    (np.pi / 2, "π/2"),
    (-np.pi / 2, "−π/2"),
    (2 * np.pi, "2π"),
    (np.deg2rad(-358.0), "−358° (the lesson's innovation)"),
    (7, "7 (an int)"),
    (-10.0, "−10"),
)


def _wrap_errors(out: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Boolean mask of wrong entries of ``out = wrap(a)``."""
    a = np.asarray(a, dtype=float)
    expected = ekf_ref.wrap_angle(a)
    tol = WRAP_RTOL * np.maximum(1.0, np.abs(a))
    wrong = np.abs(out - expected) > tol
    # Near the closed end the answer must be +π: a value within tol of -π is the wrong end.
    at_pi = np.abs(expected - np.pi) <= tol
    wrong |= at_pi & (np.abs(out - np.pi) > tol)
    return wrong


def _wrap_diagnosis(a: np.ndarray, out: np.ndarray, wrong: np.ndarray) -> str:
    a, out, wrong = np.ravel(a), np.ravel(out), np.ravel(wrong)
    expected = ekf_ref.wrap_angle(a)
    tol = WRAP_RTOL * np.maximum(1.0, np.abs(a))
    at_pi = np.abs(expected - np.pi) <= tol
    if np.allclose(out, 180.0 - np.mod(180.0 - a, 360.0)):
        return "that wraps into (−180, 180], as for degrees: the course's angles are radians, so wrap by 2π."
    if np.allclose(out[wrong], a[wrong]) and np.any(np.abs(a[wrong]) > np.pi + tol[wrong]):
        return "the angle came back unchanged: nothing was wrapped."
    if np.all(np.abs(out[wrong] - expected[wrong]) <= 1e-5 * np.maximum(1.0, np.abs(a[wrong]))):
        return (
            "right only to about 7 digits: single precision (float32), or a rounded π such as 3.14159 — "
            "compute in float64 with np.pi."
        )
    gave_minus_pi = wrong & at_pi & (np.abs(out + np.pi) <= tol)
    if gave_minus_pi.any():
        plus_pi_ok = np.abs(a - np.pi) <= tol
        if gave_minus_pi[plus_pi_ok].any():
            return (
                "π came back as −π: that is the interval [−π, π), which `(a + π) % (2π) − π` gives. The "
                "course's interval is (−π, π]: use `π − (π − a) % (2π)`, or send −π to π afterwards."
            )
        return (
            "−π (or an odd multiple of π) came back as −π, but the interval (−π, π] is open at −π: "
            "`arctan2(sin a, cos a)` returns −π there, so send −π to +π afterwards."
        )
    if np.all((out[wrong] >= -tol[wrong]) & (out[wrong] < 2 * np.pi + tol[wrong])) and np.any(
        out[wrong] > np.pi
    ):
        return "results lie in [0, 2π): shift them by one turn so they land in (−π, π]."
    small = np.abs(a) <= 3 * np.pi
    if not wrong[small].any() and wrong[~small].any():
        return (
            "right for |a| ≤ 3π but wrong for larger angles: removing a single 2π (an `if`) is not enough; "
            "remove whole turns (np.mod, or a `while` loop)."
        )
    return ""


def _two(got: float, want: float) -> tuple[str, str]:
    """Two numbers as the feedback quotes them, with enough digits to tell them apart."""
    if fmt(got) == fmt(want):
        return f"{got:+.9f}", f"{want:+.9f}"
    return fmt(got), fmt(want)


def _wrap_call(candidate, a, name):
    """Call ``candidate(a)``; explain the usual array error of an ``if``-based version."""
    try:
        return call(candidate, a, name=name)
    except CheckFailed as exc:
        if "truth value of an array" in str(exc):
            raise CheckFailed(
                f"{exc}\nA plain `if a > π:` only works on one number: use numpy operations (np.mod, np.where) "
                "so that the same code wraps whole arrays."
            ) from None
        raise


def check_wrap_angle(candidate: Callable, *, seed: int | None = None, name: str = "wrap_angle") -> None:
    """A learner's ``wrap_angle(a)``: the boundary cases, ordinary numbers, random arrays, large angles."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    failures = []
    all_a, all_out, all_wrong = [], [], []
    for a, label in WRAP_BOUNDARIES + WRAP_SCALARS:
        out = float(as_result(_wrap_call(candidate, a, name), (), f"{name}({label})", "number"))
        wrong = bool(_wrap_errors(np.array(out), a))
        all_a.append(float(a))
        all_out.append(out)
        all_wrong.append(wrong)
        if wrong:
            got, want = _two(out, ekf_ref.wrap_angle(a))
            failures.append(f"  {name}({label}) = {got}, expected {want}")
    arrays = [
        ("an array of 7 angles in [−20, 20]", rng.uniform(-20, 20, 7)),
        ("a (3, 4) array of angles in [−50, 50]", rng.uniform(-50, 50, (3, 4))),
        ("an array holding −π, π and 3π", np.array([-np.pi, np.pi, 3 * np.pi, 0.25, -0.25])),
        ("an array of large angles (|a| up to 1e5)", rng.uniform(-1e5, 1e5, 6)),
    ]
    for label, a in arrays:
        original = a.copy()
        out = as_result(_wrap_call(candidate, a, name), a.shape, f"{name} on {label}")
        if not np.array_equal(a, original):
            raise CheckFailed(
                f"{name} changed its input array in place ({label}): wrap a copy, return the result"
            )
        wrong = _wrap_errors(out, a)
        all_a.extend(a.ravel())
        all_out.extend(out.ravel())
        all_wrong.extend(wrong.ravel())
        if wrong.any():
            k = tuple(int(i) for i in np.argwhere(wrong)[0])
            got, want = _two(out[k], ekf_ref.wrap_angle(a[k]))
            failures.append(
                f"  on {label}: entry {k} = {a[k]:.6g} wrapped to {got}, expected {want} "
                f"({int(wrong.sum())} of {wrong.size} entries wrong)"
            )
    if failures:
        diag = _wrap_diagnosis(np.array(all_a), np.array(all_out), np.array(all_wrong))
        raise CheckFailed(
            f"{name} is wrong in {len(failures)} case(s) (seed {seed}):\n"
            + "\n".join(failures[:6])
            + (f"\nLikely cause: {diag}" if diag else "")
        )
    print(
        f"✓ {name} sends π, −π and 3π to π, −358° to +2°, and wraps arrays and large angles into (−π, π] "
        f"(seed {seed})"
    )


# --- fd_jacobian -------------------------------------------------------------------------------------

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
        J = as_result(call(candidate, case.fun, x.copy(), eps, name=name), case.jac(x).shape, name, "matrix")
        errs.append(float(np.max(np.abs(J - case.jac(x)))))
    if errs[1] == 0:
        return ""
    ratio = errs[0] / errs[1]
    order = np.log10(ratio) if ratio > 0 else 0.0
    return (
        f" Measured: your error is {errs[0]:.1e} at ε = {ORDER_EPS[0]:g} and {errs[1]:.1e} at ε = {ORDER_EPS[1]:g}, "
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
    got = as_result(call(candidate, *args, name=name), (m, n), name, "matrix")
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
    msg = (
        f"{name} on {where}, at x = {np.round(xf, 3).tolist()} with {eps_text}: entry [{i}, {j}] is "
        f"{got[i, j]:+.8f}, the central difference (f(x + εe_j) − f(x − εe_j)) / 2ε is {ref[i, j]:+.8f} "
        f"(true slope {true[i, j]:+.8f})"
    )
    close = lambda a, b: _fd_close(a, b, eps_used, scale)  # noqa: E731
    mistakes = [*FD_KIND_MISTAKES, _ignored_eps(scale), FD_TRANSPOSED]
    hint = diagnose(got, ref, Quotient(case.fun, xf, eps_used, eps is not None), mistakes, close=close)
    if hint:
        msg += f" — {hint}"
        if hint in (FD_FORWARD, FD_BACKWARD):
            msg += _fd_order_text(candidate, name, case, xf)
        raise CheckFailed(msg)
    if not np.issubdtype(x.dtype, np.floating):
        raise CheckFailed(
            msg + f" — x was an integer array here ({x.dtype}): a copy of it nudged in place stays an "
            "integer, so x + ε is truncated. Convert first with x = np.asarray(x, dtype=float)."
        )
    raise CheckFailed(msg)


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
    J = np.asarray(call(candidate, lesson.fun, x_lesson.copy(), name=name), dtype=float)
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


# --- test_jacobian: a test that can fail ------------------------------------------------------------


class _JacobianCase(NamedTuple):
    what: str
    h: Callable
    x: np.ndarray
    right: Callable
    wrong: tuple  # ((description, H_jac), ...)


def _with(fn, edit):
    """A Jacobian function whose output is edited by ``edit(J, x)`` (on a copy)."""

    def wrong(x):
        return edit(np.array(fn(x), dtype=float), np.asarray(x, dtype=float))

    return wrong


def _flip(i, j):
    def edit(J, x):
        J[i, j] = -J[i, j]
        return J

    return edit


def _scale_entry(i, j, factor):
    def edit(J, x):
        J[i, j] *= factor
        return J

    return edit


def _wrong_at(point, fn, edit):
    """A Jacobian function that is right everywhere except at ``point``, where ``edit`` spoils it: a
    test that checks some other point of its own choosing cannot see it."""

    def wrong(s):
        J = np.array(fn(s), dtype=float)
        return edit(J, point) if np.allclose(np.asarray(s, dtype=float), point, rtol=0, atol=1e-12) else J

    return wrong


def _range_bearing_case(x, L) -> _JacobianCase:
    def h(s):
        return ekf_ref.range_bearing_h(s, L)

    def H(s):
        return ekf_ref.range_bearing_H(s, L)

    def dy_over_r(J, s):
        J[1, :2] *= float(np.hypot(*(L - s[:2])))  # dy/r instead of dy/r²: a dropped 1/r
        return J

    return _JacobianCase(
        f"range_bearing_H at pose {np.round(x, 3).tolist()}, landmark {np.round(L, 3).tolist()}",
        h,
        x,
        H,
        (
            ("∂φ/∂x with its sign flipped", _with(H, _flip(1, 0))),
            ("the bearing row missing a factor 1/r (dy/r instead of dy/r²)", _with(H, dy_over_r)),
            ("∂r/∂y off by 2 %", _with(H, _scale_entry(0, 1, 0.98))),
            (
                "∂r/∂x wrong at the pose x only: test at the x you are given, not a point of your own",
                _wrong_at(x, H, _scale_entry(0, 0, 0.9)),
            ),
            ("transposed (3 × 2 instead of 2 × 3)", lambda s: H(s).T),
            ("evaluated 0.5 m away from x", lambda s: H(np.asarray(s, dtype=float) + [0.5, 0.0, 0.0])),
            ("all zeros", lambda s: np.zeros((2, 3))),
            ("with an extra leading axis, (1, 2, 3): np.allclose broadcasts it away", lambda s: H(s)[None]),
        ),
    )


def _range_only_case(x, L) -> _JacobianCase:
    """A one-output sensor: its Jacobian is a 1 × 3 row, which a flat (3,) vector imitates."""

    def h(s):
        return ekf_ref.range_bearing_h(s, L)[:1]

    def H(s):
        return ekf_ref.range_bearing_H(s, L)[:1]

    return _JacobianCase(
        f"the range-only Jacobian (1 × 3) at pose {np.round(x, 3).tolist()}, landmark {np.round(L, 3).tolist()}",
        h,
        x,
        H,
        (("a flat (3,) vector instead of a 1 × 3 row: np.allclose broadcasts it away", lambda s: H(s)[0]),),
    )


def _unicycle_case(x, u) -> _JacobianCase:
    def f(s):
        return ekf_ref.unicycle_f(s, u)

    def F(s):
        return ekf_ref.unicycle_F(s, u)

    def dropped_v(J, s):
        J[:2, 2] /= u[0]  # -sin θ instead of -v sin θ
        return J

    return _JacobianCase(
        f"unicycle_F at pose {np.round(x, 3).tolist()}, u = {np.round(u, 3).tolist()}",
        f,
        x,
        F,
        (
            ("transposed (same 3 × 3 shape, so a shape check cannot see it)", lambda s: F(s).T),
            ("missing the factor v (−sin θ instead of −v sin θ)", _with(F, dropped_v)),
            ("∂y'/∂θ with its sign flipped", _with(F, _flip(1, 2))),
            ("the identity (the heading terms forgotten)", lambda s: np.eye(3)),
        ),
    )


def jacobian_test_cases(rng: np.random.Generator) -> list[_JacobianCase]:
    """Models with a right Jacobian and several wrong ones, each a classic slip: the lesson's
    range-bearing pose, two random ones, and two unicycle poses."""
    cases = [_range_bearing_case(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0]))]
    for _ in range(2):
        x = np.array([*rng.uniform(-4, 4, 2), rng.uniform(-np.pi, np.pi)])
        # The landmark well to the side, so the bearing stays away from the ±π seam.
        ang = x[2] + rng.uniform(-1.5, 1.5)
        cases.append(
            _range_bearing_case(x, x[:2] + rng.uniform(2.0, 8.0) * np.array([np.cos(ang), np.sin(ang)]))
        )
    cases.append(_range_only_case(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0])))
    cases.append(_unicycle_case(np.array([1.0, -2.0, 2.0]), np.array([0.7, 0.1])))
    x = np.array([*rng.uniform(-4, 4, 2), rng.uniform(-3, 3)])
    cases.append(_unicycle_case(x, np.array([rng.uniform(0.3, 1.5), rng.uniform(-0.5, 0.5)])))
    return cases


def _run_learner_test(candidate, name, H_jac, h, x):
    """'pass', 'false' (returned False) or the exception the learner's test raised."""
    try:
        with quiet():
            out = candidate(H_jac, h, x.copy())
    except NotImplementedError:
        raise CheckFailed(
            f"{name} is not implemented yet: replace `raise NotImplementedError()` with your code"
        ) from None
    except SystemExit as exc:
        raise CheckFailed(
            f"{name} called sys.exit({exc.code if exc.code is not None else ''}): a test fails by raising "
            "(assert ...), never by ending the program"
        ) from None
    except Exception as exc:  # noqa: BLE001 - a failing test is what we are looking for
        out = exc
    problems = _guard.protected_tampering()
    if problems:
        raise CheckFailed(
            f"tampering detected while {name} ran: {'; '.join(problems[:3])}. The checks compare your answer "
            "with the original numpy and checker; remove the code that replaces them."
        )
    if isinstance(out, Exception):
        return out
    return "false" if out is False else "pass"


def check_jacobian_test(candidate: Callable, *, seed: int | None = None, name: str = "test_jacobian") -> None:
    """A learner's unit test ``test_jacobian(H_jac, h, x)``: it must pass right Jacobians and fail wrong ones."""
    seed = VISIBLE_SEED if seed is None else seed
    if not callable(candidate):
        raise CheckFailed(f"{name} is not a function (got {type(candidate).__name__})")
    cases = jacobian_test_cases(np.random.default_rng(seed))
    n_wrong = 0
    for case in cases:
        res = _run_learner_test(candidate, name, case.right, case.h, case.x)
        if res == "false":
            raise CheckFailed(
                f"{name} returned False for the correct {case.what}: a test reports failure by raising "
                "(assert ...), and success by returning quietly. pytest ignores return values."
            )
        if res != "pass":
            raise CheckFailed(
                f"{name} fails on a correct Jacobian, {case.what}: it raised {type(res).__name__}: {res}\n"
                "A central difference agrees with the true slope to ~1e-9; is your tolerance tighter than "
                "that, or is your fd_jacobian (exercise 2) still wrong?"
            )
        for what, wrong in case.wrong:
            res = _run_learner_test(candidate, name, wrong, case.h, case.x)
            n_wrong += 1
            if res == "false":
                raise CheckFailed(
                    f"{name} returned False for {case.what} with {what}, instead of raising: a test must fail "
                    "loudly (assert), or nobody will notice. pytest ignores a returned False."
                )
            if res == "pass":
                raise CheckFailed(
                    f"{name} passed a wrong Jacobian: {case.what} with {what}. A test that cannot fail is a "
                    "defect: compare every entry with a finite difference, with a tolerance that a real mistake "
                    "cannot hide in (1e-6 or so), and check the shape first."
                )
    print(
        f"✓ {name} passes {len(cases)} correct Jacobians and fails all {n_wrong} wrong ones "
        f"(sign flips, a dropped factor, transposes, a 2 % error, the wrong point) (seed {seed})"
    )


# --- Q tuning by NIS ------------------------------------------------------------------------------------

#: The tuning scenario: the chapter 6 loop, whose true process noise is QTUNE_TRUE_FACTOR times the
#: nominal standard deviations (ekf_ref.scenario.DEFAULT_Q_STD) the filter was designed with.
QTUNE_SEED = 8
QTUNE_RUNS = 8
QTUNE_TRUE_FACTOR = 2.0
#: Q given to the filter is q_scale times this nominal matrix.
NOMINAL_Q = np.diag(np.asarray(DEFAULT_Q_STD) ** 2)
NIS_DOF = 2


def q_tuning_scenario() -> ekf_ref.Scenario:
    """The graded scenario: QTUNE_RUNS runs of the chapter 6 loop with QTUNE_TRUE_FACTOR × the nominal noise."""
    return ekf_ref.simulate(
        seed=QTUNE_SEED, runs=QTUNE_RUNS, q_std=QTUNE_TRUE_FACTOR * np.asarray(DEFAULT_Q_STD)
    )


def tuned_nis(q_scale: float, scenario: ekf_ref.Scenario | None = None) -> NisSummary:
    """Run the localizer with Q = q_scale × NOMINAL_Q on the tuning scenario and summarize its NIS."""
    scn = q_tuning_scenario() if scenario is None else scenario
    return nis_summary(ekf_ref.run_localizer(scn, Q=q_scale * NOMINAL_Q).nis)


def _as_positive_number(value, name: str) -> float:
    if value is None:
        raise CheckFailed(
            f"{name} is not implemented yet: assign it a number, e.g. {name} = 2.0 (it is still None)"
        )
    if isinstance(value, (bool, np.bool_)):
        raise CheckFailed(f"{name} is {value}, a bool: it must be a number")
    if isinstance(value, (str, bytes)):
        raise CheckFailed(f"{name} is the text {value!r}: it must be a number, without quotes")
    try:
        arr = np.asarray(value, dtype=float)
    except OverflowError:
        raise CheckFailed(
            f"{name} = {value!r:.40} is too large for a float: a sensible scale is near 1"
        ) from None
    except (TypeError, ValueError):
        raise CheckFailed(f"{name} is a {type(value).__name__}, not a number") from None
    if arr.size != 1:
        raise CheckFailed(f"{name} must be one number that scales the whole Q, got shape {arr.shape}")
    v = float(arr.ravel()[0])
    if not np.isfinite(v) or v <= 0:
        raise CheckFailed(f"{name} = {v}: a covariance scale must be a finite number > 0")
    return v


def check_q_scale(q_scale, *, name: str = "q_scale") -> None:
    """The learner's ``q_scale``: the localizer with ``q_scale × NOMINAL_Q`` must have a consistent NIS."""
    s = _as_positive_number(q_scale, name)
    out = tuned_nis(s)
    band = f"[{out.low:.3f}, {out.high:.3f}]"
    said = (
        f"with Q = {s:g} × nominal, the NIS averages {out.average:.3f} over {out.count} sightings "
        f"({QTUNE_RUNS} runs), and the 95 % band for that many is {band} around the expected {NIS_DOF}"
    )
    if out.verdict == "over-confident":
        raise CheckFailed(
            f"{name}: {said}. The innovations are larger than the filter expects: it is over-confident, "
            f"its Q is smaller than the real process noise. Increase {name}."
        )
    if out.verdict == "under-confident":
        raise CheckFailed(
            f"{name}: {said}. The innovations are smaller than the filter expects: it is under-confident. "
            f"A little extra Q is humility, this much throws information away. Decrease {name}."
        )
    print(f"✓ {name}: {said}: consistent")


# --- the Kalman gain (chapter 10's cheat sheet) ---------------------------------------------------------

GAIN_ATOL = 1e-9
_FLOAT64 = np.dtype(float)
GAIN_RTOL = 1e-7


def _random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n)) * scale
    return A @ A.T + 0.1 * scale**2 * np.eye(n)


def _same_shape_close(atol: float, rtol: float):
    return lambda a, b: np.shape(a) == np.shape(b) and bool(np.allclose(a, b, atol=atol, rtol=rtol))


#: Ways to get the gain K = P Hᵀ S⁻¹ wrong, over an UpdateCase (P, H, R), as chapter 10 names them.
GAIN_MISTAKES = [
    Mistake("R is missing from S = H P Hᵀ + R", lambda c: c.P @ c.H.T @ np.linalg.inv(c.H @ c.P @ c.H.T)),
    Mistake("S is multiplied, not inverted: K = P Hᵀ S⁻¹", lambda c: c.P @ c.H.T @ c.S),
    Mistake(
        "S was inverted entry by entry (1/S) instead of as a matrix", lambda c: c.P @ c.H.T / np.diag(c.S)
    ),
    Mistake(
        "S⁻¹ is on the wrong side: K = P Hᵀ S⁻¹",
        lambda c: np.linalg.inv(c.S) @ c.H @ c.P,
        lambda c: c.H.shape[0] == c.H.shape[1],
    ),
]


def _gain_hints(P, H, R, K, dtype=_FLOAT64) -> str:
    """Name the usual slip if ``K`` matches it (``dtype``: of what the learner returned)."""
    case = UpdateCase(None, P, None, H, R)
    hint = diagnose(
        K,
        case.K,
        case,
        GAIN_MISTAKES,
        close=_same_shape_close(1e-8, 1e-6),
        right=_same_shape_close(GAIN_ATOL, GAIN_RTOL),
        dtype=dtype,
        precision="K is right only to single precision (it came back as {dtype}): compute in float64",
    )
    return f" — {hint}" if hint else ""


def check_kalman_gain(candidate: Callable, *, seed: int | None = None, name: str = "kalman_gain") -> None:
    """A learner's ``kalman_gain(P, H, R)`` = ``P Hᵀ (H P Hᵀ + R)⁻¹`` at the lesson's numbers and random ones."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    cases = [
        ("the lesson's bearing-only update", np.array([[0.04]]), np.array([[-1.0]]), np.array([[0.01]])),
        (
            "the lesson's range-bearing update",
            np.diag([0.2**2, 0.2**2, 0.04]),
            ekf_ref.range_bearing_H(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0])),
            np.diag([0.15**2, 0.03**2]),
        ),
    ]
    for k, (n, m) in enumerate([(3, 2), (4, 2), (2, 1), (3, 3), (5, 3)]):
        cases.append(
            (
                f"random case {k} (n = {n}, m = {m}, seed {seed})",
                _random_spd(rng, n),
                rng.normal(size=(m, n)),
                _random_spd(rng, m, 0.5),
            )
        )
    for what, P, H, R in cases:
        n, m = P.shape[0], H.shape[0]
        try:
            out, changed = call_on_copies(candidate, {"P": P, "H": H, "R": R}, name=name)
        except CheckFailed as exc:
            if "broadcast" not in str(exc):
                raise
            raise CheckFailed(
                f"{exc} (on {what}) — `/ S` divides entry by entry, which only works when S is 1 × 1; "
                "K = P Hᵀ S⁻¹ needs the matrix inverse: np.linalg.solve(S, H @ P).T"
            ) from None
        if changed:
            how = {
                "R": "e.g. `S = R` then `S += ...`, which writes into the caller's R. Build S = H @ P @ H.T + R "
                "as a new array",
                "P": "e.g. `P -= ...` or `P[...] = ...`: the gain only reads P (the covariance update is "
                "another function's job), so compute into new arrays",
                "H": "e.g. `H *= ...` or `H[...] = ...`: compute into new arrays",
            }[changed[0]]
            raise CheckFailed(
                f"{name} changed its argument {changed[0]} in place (on {what}), {how}: the next call would "
                "get a different gain."
            )
        if shape_of(out) == (m, n) and m != n:
            raise CheckFailed(
                f"{name} on {what}: K has shape {(m, n)}, expected {(n, m)} (n × m): "
                "np.linalg.solve(S, H @ P) is Kᵀ — add .T"
            )
        dtype = dtype_of(out)
        K = as_result(out, (n, m), name, "matrix")
        ref = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        if not np.allclose(K, ref, atol=GAIN_ATOL, rtol=GAIN_RTOL):
            i, j = np.unravel_index(np.argmax(np.abs(K - ref)), K.shape)
            got, want = fmt(K[i, j]), fmt(ref[i, j])
            if got == want:  # equal to the digits shown: show enough to tell them apart
                got, want = f"{K[i, j]:+.9f}", f"{ref[i, j]:+.9f}"
            raise CheckFailed(
                f"{name} on {what}: K[{i}, {j}] = {got}, expected {want}{_gain_hints(P, H, R, K, dtype)}"
            )
    print(f"✓ {name} reproduces K = −0.8 of the bearing update and {len(cases) - 1} more gains (seed {seed})")
