"""Checks of chapter 5's update exercises: the forward-difference Jacobian, the scalar bearing
update and the full range-bearing update."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .common import VISIBLE_SEED, CheckFailed, as_result, call, call_on_copies, fmt, poses_close, shape_of
from .jacobian import LESSON_LANDMARK, LESSON_POSE, random_measurement_points
from .mistakes import Mistake, diagnose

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

    J = as_result(call(candidate, rng_h, LESSON_POSE.copy(), 1e-3, name=name), (2, 3), name, "matrix")
    expected = LESSON_FORWARD_DIFFERENCE
    if abs(J[0, 0] - expected) > 1e-6:
        hint = diagnose(J[0, 0], expected, None, LESSON_DIFFERENCE_MISTAKES, close=_within(1e-7))
        raise CheckFailed(
            f"{name}: ∂r/∂x at the lesson's pose with ε = 0.001 is {J[0, 0]:.6f}, expected {expected:.6f} "
            f"= (r(2.001) − r(2)) / 0.001{f' — {hint}' if hint else ''}"
        )
    rng = np.random.default_rng(seed)
    for trial in range(8):
        fun, jac = _test_functions(rng)
        x = rng.uniform(-1, 1, 3)
        eps = float(10 ** rng.uniform(-6, -3))
        got = as_result(call(candidate, fun, x.copy(), eps, name=name), (2, 3), name, "matrix")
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
            raise CheckFailed(
                f"{name}: on a test function at x = {np.round(x, 3).tolist()} with ε = {eps:.1e}, entry [{i}, {j}] is "
                f"{fmt(got[i, j])}, the true slope is {fmt(jac(x)[i, j])}{f' — {hint}' if hint else ''} "
                f"(seed {seed}, trial {trial})"
            )
    # Another shape, R² → R³: J is m × n for any fun, not the lesson's 2 × 3.
    x = rng.uniform(-1, 1, 2)
    fixed_size = (
        " — for a function from R² to R³ J is 3 × 2 (m outputs × n inputs): size J from f(x) and x, "
        "and loop over x.size, not a fixed (2, 3)"
    )
    try:
        out = call(candidate, _wide_fun, x.copy(), 1e-4, name=name)
    except CheckFailed as exc:
        raise CheckFailed(f"{exc}{fixed_size}") from None
    if shape_of(out) != (3, 2):
        raise CheckFailed(
            f"{name}: for a function from R² to R³ at x = {np.round(x, 3).tolist()} it returned shape "
            f"{shape_of(out)}, expected (3, 2){fixed_size}"
        )
    got = as_result(out, (3, 2), name, "matrix")
    bad = np.abs(got - _wide_jac(x)) > FD_TOL_PER_EPS * 1e-4 + 1e-6
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise CheckFailed(
            f"{name}: on a function from R² to R³ at x = {np.round(x, 3).tolist()} with ε = 1e-4, entry "
            f"[{i}, {j}] is {fmt(got[i, j])}, the true slope is {fmt(_wide_jac(x)[i, j])}"
        )
    # A pose given as integers: a copy nudged in place stays an integer array and truncates x + ε.
    fun, jac = _test_functions(rng)
    x_int = np.array([1, -1, 0])
    got = as_result(call(candidate, fun, x_int.copy(), 1e-4, name=name), (2, 3), name, "matrix")
    bad = np.abs(got - jac(x_int.astype(float))) > FD_TOL_PER_EPS * 1e-4 + 1e-6
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise CheckFailed(
            f"{name}: at the integer x = [1, -1, 0] (dtype {x_int.dtype}) with ε = 1e-4, entry [{i}, {j}] is "
            f"{fmt(got[i, j])}, the true slope is {fmt(jac(x_int.astype(float))[i, j])} — a copy of an integer "
            "x nudged in place stays an integer, so x + ε is truncated: convert first with "
            "x = np.asarray(x, dtype=float)"
        )
    print(
        f"✓ {name} reproduces the lesson's −0.600 and matches 8 random functions, one from R² to R³ and an "
        f"integer x (seed {seed})"
    )


class Linearized(NamedTuple):
    """An EKF update's inputs: x (n,), P (n, n), z (m,), R (m, m), h and H_jac; and what the right
    update derives from them: H = H_jac(x), the gain K."""

    x: np.ndarray
    P: np.ndarray
    z: np.ndarray
    R: np.ndarray
    h: Callable
    H_jac: Callable

    @property
    def H(self) -> np.ndarray:
        return self.H_jac(self.x)

    @property
    def K(self) -> np.ndarray:
        return ekf_ref.ekf_update(*self).K

    @property
    def eye(self) -> np.ndarray:
        return np.eye(self.P.shape[0])


def _mod_residual(zz, zp):
    y = np.subtract(zz, zp)
    y[1] = np.mod(y[1], 2 * np.pi)
    return y


#: Ways to get the EKF update's mean wrong (compared to 1e-6).
EKF_UPDATE_MEAN_MISTAKES = [
    Mistake(
        "the bearing innovation must be wrapped into (−π, π] (angle-wrap bug)",
        lambda c: ekf_ref.ekf_update(*c, residual=ekf_ref.subtract_residual).x,
    ),
    Mistake(
        lambda c: (
            f"the bearing innovation came out as {float(np.mod(c.z[1] - c.h(c.x)[1], 2 * np.pi)):+.3f} rad: "
            "np.mod wraps into [0, 2π), so a small negative surprise becomes almost 2π; wrap into (−π, π] "
            "(ekf_ref.wrap_angle)"
        ),
        lambda c: ekf_ref.ekf_update(*c, residual=_mod_residual).x,
    ),
]
#: Ways to get the covariance update wrong once the mean (so S and K) is right.
EKF_UPDATE_COVARIANCE_MISTAKES = [
    Mistake("the sign in (I − K H) is flipped: P⁺ = (I − K H) P", lambda c: (c.eye + c.K @ c.H) @ c.P),
    Mistake(
        "the Joseph form is missing its + K R Kᵀ term",
        lambda c: (c.eye - c.K @ c.H) @ c.P @ (c.eye - c.K @ c.H).T,
    ),
    Mistake(
        "P⁺ = (I − K H) P multiplies P; P − K H subtracts a gain from a covariance", lambda c: c.P - c.K @ c.H
    ),
    Mistake("P_new is the prior P: the update must shrink it", lambda c: c.P),
]


def _allclose_6(a, b) -> bool:
    return bool(np.allclose(a, b, atol=1e-6))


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


def _within(tol: float):
    return lambda a, b: abs(a - b) < tol


#: The lesson's hand computation of ∂r/∂x: (r(2.001) − r(2)) / 0.001 = (4.999400 − 5) / 0.001.
LESSON_FORWARD_DIFFERENCE = (np.hypot(5 - 2.001, 4) - 5.0) / 1e-3
#: What the two usual slips give there (compared to 1e-7, the first to 5e-5: 2ε is off by a factor).
LESSON_DIFFERENCE_MISTAKES = [
    Mistake("did you divide by 2ε?", lambda _: LESSON_FORWARD_DIFFERENCE / 2, close=_within(0.5e-4)),
    Mistake(
        "that is a central difference (r(x + ε) − r(x − ε)) / 2ε; this exercise asks for the forward one, "
        "(r(x + ε) − r(x)) / ε, the lesson's hand computation",
        lambda _: (np.hypot(5 - 2.001, 4) - np.hypot(5 - 1.999, 4)) / 2e-3,
    ),
]


def _scalar_reference(x, P, z, z_pred, H, R):
    y = ekf_ref.wrap_angle(z - z_pred)
    S = H * P * H + R
    K = P * H / S
    return x + K * y, (1 - K * H) * P, K


def _handles_mirror(candidate, args, name) -> bool:
    """Whether the learner gets the mirror image of this ±π case right (z and z_pred negated): a
    wrap written for one side of ±π only."""
    x, P, z, zp, H, R = args
    mirror = (x, P, -z, -zp, H, R)
    try:
        out = call(candidate, *mirror, name=name)
        return abs(float(out[0]) - _scalar_reference(*mirror)[0]) <= 1e-6 * max(1, abs(x))
    except Exception:  # noqa: BLE001 - only a hint: any failure means "no"
        return False


def _near(got: float, want: float) -> bool:
    return abs(got - want) <= 1e-6 * max(1, abs(want))


class ScalarUpdate(NamedTuple):
    """A scalar update's inputs, and the gain K = P H / S of the right update."""

    x: float
    P: float
    z: float
    z_pred: float
    H: float
    R: float

    @property
    def S(self) -> float:
        return self.H * self.P * self.H + self.R

    @property
    def K(self) -> float:
        return self.P * self.H / self.S


#: Ways to get x_new wrong (compared with _near).
SCALAR_MEAN_MISTAKES = [
    Mistake(
        "np.mod wraps the innovation into [0, 2π): a small negative surprise becomes almost 2π; wrap into "
        "(−π, π] (ekf_ref.wrap_angle)",
        lambda c: c.x + c.K * np.mod(c.z - c.z_pred, 2 * np.pi),
        lambda c: not _near(c.x + c.K * np.mod(c.z - c.z_pred, 2 * np.pi), c.x + c.K * (c.z - c.z_pred)),
    ),
    Mistake(
        "the innovation has the wrong sign: y = z − z_pred, measurement minus prediction",
        lambda c: c.x - c.K * ekf_ref.wrap_angle(c.z - c.z_pred),
    ),
]
#: Ways to get P_new or K wrong (compared to 1e-9).
SCALAR_COVARIANCE_MISTAKES = [
    Mistake("P_new = (1 − K·H)·P: check the sign", lambda c: (1 + c.P * c.H / c.S * c.H) * c.P),
]
SCALAR_GAIN_MISTAKES = [
    Mistake("K = P·H / S: the Jacobian entry H belongs in the numerator", lambda c: c.P / c.S),
]


def check_scalar_update(
    candidate: Callable, *, seed: int | None = None, name: str = "scalar_ekf_update"
) -> None:
    """A learner's ``scalar_ekf_update(x, P, z, z_pred, H, R) -> (x_new, P_new, K)`` for a bearing."""
    seed = VISIBLE_SEED if seed is None else seed
    lesson_pred = float(np.arctan2(4, 3) - 0.3)
    cases = [
        ("the lesson's update", (0.3, 0.04, 0.50, lesson_pred, -1.0, 0.01)),
        # A bearing measured just past ±π while the prediction is just short of the other side: the
        # innovation is tiny, and only a residual wrapped at both ends sees that.
        ("a bearing across ±π (z = −3.13, predicted +3.13)", (0.3, 0.04, -3.13, 3.13, -1.0, 0.01)),
        ("a bearing across ±π (z = +3.13, predicted −3.13)", (0.3, 0.04, 3.13, -3.13, -1.0, 0.01)),
    ]
    rng = np.random.default_rng(seed)
    for _ in range(10):
        cases.append(
            (
                "a random update",
                (
                    rng.uniform(-3, 3),
                    rng.uniform(0.001, 0.5),
                    rng.uniform(-3, 3),
                    rng.uniform(-3, 3),
                    rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 2),
                    rng.uniform(0.001, 0.2),
                ),
            )
        )
    wrapped_ok = False  # an innovation outside (−π, π] was already handled right
    for label, args in cases:
        out = call(candidate, *args, name=name)
        if isinstance(out, np.ndarray) and out.shape == (3,):
            out = list(out)  # three numbers, in an array: as good as a tuple
        if not isinstance(out, (tuple, list)) or len(out) != 3:
            raise CheckFailed(
                f"{name} must return three numbers (x_new, P_new, K), got {type(out).__name__} {out!r:.80}"
            )
        got = [
            float(as_result(v, (), f"{name} (item {i} of the result)", "number")) for i, v in enumerate(out)
        ]
        want = _scalar_reference(*args)
        if _near(got[1], want[2]) and _near(got[2], want[1]) and not _near(got[1], want[1]):
            raise CheckFailed(
                f"{name} on {label}: it returned (x_new, K, P_new); return them in the order (x_new, P_new, K)"
            )
        # K first: with K wrong, x_new and P_new are wrong too, and only K's hint says why
        for i in (2, 0, 1):
            what, g, w = ("x_new", "P_new", "K")[i], got[i], want[i]
            if not _near(g, w):
                case = ScalarUpdate(*args)
                if what == "x_new":
                    hint = diagnose(g, w, case, SCALAR_MEAN_MISTAKES, close=_near)
                    if hint is None and abs(case.z - case.z_pred) > np.pi:
                        x, P, z, zp, H, R = args
                        unwrapped = x + case.K * (z - zp)
                        one_side = (
                            wrapped_ok or abs(g - unwrapped) >= 1e-6 or _handles_mirror(candidate, args, name)
                        )
                        hint = (
                            f"the innovation z − z_pred = {z - zp:+.3f} lies outside (−π, π] and must be "
                            "wrapped: subtract 2π above π, add 2π below −π (angle-wrap bug"
                            + ("; yours handles one side only?)" if one_side else ")")
                        )
                else:
                    mistakes = SCALAR_COVARIANCE_MISTAKES if what == "P_new" else SCALAR_GAIN_MISTAKES
                    hint = diagnose(g, w, case, mistakes, close=_within(1e-9), right=_near)
                raise CheckFailed(
                    f"{name}{tuple(round(float(a), 4) for a in args)} on {label}: {what} is {fmt(g)}, "
                    f"expected {fmt(w)}{f' — {hint}' if hint else ''}"
                )
        wrapped_ok = wrapped_ok or abs(args[2] - args[3]) > np.pi
    print(
        f"✓ {name} reproduces K = −0.8, correction +0.102, P = 0.008 and {len(cases) - 1} more cases (seed {seed})"
    )


def check_ekf_update(candidate: Callable, *, seed: int | None = None, name: str = "ekf_update") -> None:
    """A learner's ``ekf_update(x, P, z, R, h, H_jac) -> (x_new, P_new)`` for range-bearing sightings."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    # The lesson's pose, then a landmark straight behind the robot read just across ±π from either
    # side (so a wrap written for one side only fails one of them), then random cases.
    behind = [np.array([-5.0, 0.1]), np.array([-5.0, -0.1])]
    points = (
        [(LESSON_POSE.copy(), LESSON_LANDMARK.copy())]
        + [(np.zeros(3), lm) for lm in behind]
        + random_measurement_points(rng, 12)
    )
    R = np.diag([0.15**2, 0.03**2])
    for k, (x, lm) in enumerate(points):
        A = rng.normal(size=(3, 3)) * [0.3, 0.3, 0.1]
        P = A @ A.T + np.diag([0.01, 0.01, 0.001])
        if k == 0:
            P = np.diag([0.2**2, 0.2**2, 0.04])
            z = np.array([5.0, 0.5])
        elif k <= len(behind):  # predicted φ = ±(π − 0.02), read 0.05 further round: across ±π
            z = ekf_ref.range_bearing_h(x, lm) + np.array([0.1, 0.05 if lm[1] > 0 else -0.05])
            z[1] = ekf_ref.wrap_angle(z[1])
        else:
            z = ekf_ref.range_bearing_h(x, lm) + rng.normal(size=2) * [0.3, 0.1]
            z[1] = ekf_ref.wrap_angle(z[1])

        def h(s, lm=lm):
            return ekf_ref.range_bearing_h(s, lm)

        def H_jac(s, lm=lm):
            return ekf_ref.range_bearing_H(s, lm)

        args = {"x": x, "P": P, "z": z, "R": R, "h": h, "H_jac": H_jac}
        out, changed = call_on_copies(candidate, args, name=name)
        if changed:
            arg = changed[0]
            raise CheckFailed(
                f"{name} changed its argument {arg} in place (e.g. `{arg} += ...` or `{arg} -= ...`): "
                f"the caller's {arg} is the prior and must stay as it was; build new arrays "
                f"(`x_new = x + K @ y`) and return them"
            )
        if not isinstance(out, (tuple, list)) or len(out) < 2:
            raise CheckFailed(f"{name} must return (x_new, P_new), got {type(out).__name__}")
        x_new = as_result(out[0], (3,), f"{name} (x_new)", "vector")
        P_new = as_result(out[1], (3, 3), f"{name} (P_new)", "matrix")
        ref = ekf_ref.ekf_update(x, P, z, R, h, H_jac)
        where = (
            "the lesson's pose"
            if k == 0
            else f"a landmark behind the robot, read across ±π (case {k})"
            if k <= len(behind)
            else f"random case {k} (seed {seed})"
        )
        case = Linearized(x, P, z, R, h, H_jac)
        if not poses_close(x_new, ref.x, atol=1e-6):
            hint = diagnose(
                x_new,
                ref.x,
                case,
                EKF_UPDATE_MEAN_MISTAKES,
                close=_allclose_6,
                right=lambda g, w: poses_close(g, w, atol=1e-6),
            )
            raise CheckFailed(
                f"{name} at {where}: x_new = {np.round(x_new, 4).tolist()}, expected {np.round(ref.x, 4).tolist()}"
                f"{f' — {hint}' if hint else ''}"
            )
        if not np.allclose(P_new, P_new.T, atol=1e-9):
            raise CheckFailed(
                f"{name} at {where}: P_new is not symmetric (use the Joseph form, or symmetrize)"
            )
        if not np.allclose(P_new, ref.P, atol=1e-6):
            raise CheckFailed(
                f"{name} at {where}: P_new differs from the expected posterior by up to "
                f"{np.max(np.abs(P_new - ref.P)):.3g} — "
                + (
                    diagnose(P_new, ref.P, case, EKF_UPDATE_COVARIANCE_MISTAKES, close=_allclose_6)
                    or "x_new is right, so S and K are: check the covariance update, P⁺ = (I − K H) P (or the "
                    "Joseph form)"
                )
            )
    print(
        f"✓ {name} matches the reference update at {len(points)} cases, incl. bearings near ±π (seed {seed})"
    )
