"""Checks of the measurement update and its gain: chapter 1's linear ``kf_update(x, P, z, H, R) -> (x,
P)``, chapter 5's ``scalar_ekf_update(x, P, z, z_pred, H, R) -> (x_new, P_new, K)`` for one bearing and
``ekf_update(x, P, z, R, h, H_jac) -> (x_new, P_new)`` for range-bearing sightings, and chapter 10's
``kalman_gain(P, H, R)``.

Each is compared with the reference at the lesson's numbers and at random inputs (sensors that read
two quantities at once, where S⁻¹ on the wrong side of the gain shows; bearings across ±π from either
side), and a wrong answer is matched against the update's classic mistakes: ``K = P Hᵀ S``, S without
R, ``S⁻¹`` on the wrong side, a flipped innovation, ``(I + K H) P``, an innovation wrapped into
[0, 2π) or not at all, ...
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

import ekf_ref

from .common import (
    VISIBLE_SEED,
    CheckFailed,
    as_result,
    call,
    call_on_copies,
    call_unchanged,
    dtype_of,
    failure,
    fmt,
    is_symmetric,
    poses_close,
    random_spd,
    shape_of,
    unpack_state,
)
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .jacobian import random_measurement_points
from .mistakes import diagnose
from .models import LESSON_LANDMARK, LESSON_POSE
from .predict import CART_DT, CART_P, CART_Q_DENSITY, CART_X, kf_verdict
from .reference_use import RULES
from .update_mistakes import (
    EKF_UPDATE_COVARIANCE_MISTAKES,
    EKF_UPDATE_MEAN_MISTAKES,
    GAIN_MISTAKES,
    KF_UPDATE_COVARIANCE_MISTAKES,
    KF_UPDATE_MEAN_MISTAKES,
    SCALAR_COVARIANCE_MISTAKES,
    SCALAR_GAIN_MISTAKES,
    SCALAR_MEAN_MISTAKES,
    Linearized,
    ScalarUpdate,
    UpdateCase,
    near,
)

# --- kf_update (chapter 1) ----------------------------------------------------------------------------

CART_Z = np.array([3.3])
CART_R = np.array([[0.4**2]])


def random_update_case(rng: np.random.Generator, kind: str):
    """(x, P, z, H, R): ``kind`` "cv" measures position of a 1-D or 2-D constant-velocity state;
    "square" measures two quantities of a two-element state through a random invertible H (a
    radar reading position and Doppler velocity), where S⁻¹ on the wrong side changes the numbers."""
    if kind == "cv":
        dims = int(rng.integers(1, 3))
        H = ekf_ref.cv_H(dims)
    else:
        H = np.eye(2) + rng.uniform(-0.5, 0.5, (2, 2))
    m, n = H.shape
    x = rng.normal(0, 3, n)
    P = random_spd(rng, n, ridge=0.05)
    R = random_spd(rng, m, 0.7, ridge=0.05)
    z = H @ x + rng.normal(0, 1.5, m)
    return x, P, z, H, R


#: What to say of a wrong update that no mistake explains: x, an asymmetric P, P.
KF_UPDATE_TEXTS = (
    "x̂ = x̂⁻ + K (z − H x̂⁻) with K = P Hᵀ S⁻¹ and S = H P Hᵀ + R",
    "P is not symmetric: use (I − K H) P⁻ with the right K, or the Joseph form, and symmetrize",
    "P = (I − K H) P⁻",
)


def check_kf_update(candidate: Callable, *, seed: int | None = None, name: str = "kf_update") -> None:
    """A learner's ``kf_update(x, P, z, H, R) -> (x, P)``: the lesson's cart, then random updates."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    x0, P0 = ekf_ref.kf_predict(CART_X, CART_P, ekf_ref.cv_F(CART_DT), ekf_ref.cv_Q(CART_DT, CART_Q_DENSITY))
    cases = [("the lesson's cart", (x0, P0, CART_Z, ekf_ref.cv_H(), CART_R))]
    for k in range(1, 13):
        kind = "square" if k % 3 == 0 else "cv"
        what = "a position-and-velocity sensor" if kind == "square" else "a position sensor"
        cases.append((f"random case {k}, {what} (seed {seed})", random_update_case(rng, kind)))
    for label, (x, P, z, H, R) in cases:
        out = call_unchanged(
            candidate, name, (x, P, z, H, R), ("x", "P", "z", "H", "R"), RULES["check_kf_update"]
        )
        x_new, P_new = unpack_state(out, x.shape[0], name)
        ref = ekf_ref.kf_update(x, P, z, H, R)
        kf_verdict(
            name, label, UpdateCase(x, P, z, H, R), (x_new, P_new), ref, KF_UPDATE_MEAN_MISTAKES,
            KF_UPDATE_COVARIANCE_MISTAKES, KF_UPDATE_TEXTS,
        )  # fmt: skip
        if not is_symmetric(P_new):
            raise CheckFailed(
                f"{name} on {label}: P is not symmetric (symmetrize it, or use the Joseph form)"
            )
    print(f"✓ {name} matches the Kalman update on the lesson's cart and 12 random ones (seed {seed})")


# --- scalar_ekf_update (chapter 5) --------------------------------------------------------------------


def _scalar_reference(x, P, z, z_pred, H, R):
    y = ekf_ref.wrap_angle(z - z_pred)
    S = H * P * H + R
    K = P * H / S
    return x + K * y, (1 - K * H) * P, K


def _scalar_cases(seed: int) -> list[tuple[str, tuple]]:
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
    return cases


def _scalar_close(a, b) -> bool:
    return near(float(np.ravel(a)[0]), float(np.ravel(b)[0]))


def near_angle(got: float, want: float) -> bool:
    """``near``, comparing as angles: the state of this update is a heading, and a learner may wrap
    x_new into (−π, π] or leave it as x + K y (the same heading)."""
    return abs(ekf_ref.wrap_angle(got - want)) <= 1e-6 * max(1, abs(want))


def _scalar_heading_close(a, b) -> bool:
    return near_angle(float(np.ravel(a)[0]), float(np.ravel(b)[0]))


def _scalar_exact(a, b) -> bool:
    return abs(float(np.ravel(a)[0]) - float(np.ravel(b)[0])) < 1e-9


#: What to say of a wrong part of the scalar update that no mistake explains.
SCALAR_TEXTS = {
    "x_new": "x_new = x + K y with y = wrap(z − z_pred)",
    "P_new": "P_new = (1 − K·H)·P",
    "K": "K = P·H / S with S = H·P·H + R",
}


def check_scalar_update(
    candidate: Callable, *, seed: int | None = None, name: str = "scalar_ekf_update"
) -> None:
    """A learner's ``scalar_ekf_update(x, P, z, z_pred, H, R) -> (x_new, P_new, K)`` for a bearing.

    Every case is run first; the first wrong part (K before x_new before P_new: a wrong K makes the
    others wrong too) is then explained by the mistake that reproduces it at every case.
    """
    seed = VISIBLE_SEED if seed is None else seed
    cases = _scalar_cases(seed)
    answers = []
    for label, args in cases:
        out = call(candidate, *args, name=name, forbid=RULES["check_scalar_update"])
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
        if near(got[1], want[2]) and near(got[2], want[1]) and not near(got[1], want[1]):
            raise CheckFailed(
                f"{name} on {label}: it returned (x_new, K, P_new); return them in the order (x_new, P_new, K)"
            )
        answers.append((got, want))
    # K first: with K wrong, x_new and P_new are wrong too, and only K's hint says why
    for i, what, mistakes in (
        (2, "K", SCALAR_GAIN_MISTAKES),
        (0, "x_new", SCALAR_MEAN_MISTAKES),
        (1, "P_new", SCALAR_COVARIANCE_MISTAKES),
    ):
        same = near_angle if what == "x_new" else near
        bad = [k for k, (g, w) in enumerate(answers) if not same(g[i], w[i])]
        if not bad:
            continue
        k = bad[0]
        (label, args), (g, w) = cases[k], answers[k]
        hint = diagnose(
            [np.array([a[0][i]]) for a in answers],
            [np.array([a[1][i]]) for a in answers],
            [ScalarUpdate.of(*a) for _, a in cases],
            mistakes,
            close=_scalar_heading_close if what == "x_new" else _scalar_exact,
            right=_scalar_heading_close if what == "x_new" else _scalar_close,
            across=True,
        )
        raise failure(
            f"{name}: {what} is wrong on {label} — {hint or SCALAR_TEXTS[what]}",
            f"{name}{tuple(round(float(a), 4) for a in args)}: {what} is {fmt(g[i])}, expected {fmt(w[i])}",
        )
    print(
        f"✓ {name} reproduces K = −0.8, correction +0.102, P = 0.008 and {len(cases) - 1} more cases (seed {seed})"
    )


# --- ekf_update (chapter 5) ---------------------------------------------------------------------------


def _pose_6(a, b) -> bool:
    return poses_close(a, b, atol=1e-6)


def _allclose_6(a, b) -> bool:
    return bool(np.allclose(a, b, atol=1e-6))


def _ekf_update_points(rng):
    # The lesson's pose, then a landmark straight behind the robot read just across ±π from either
    # side (so a wrap written for one side only fails one of them), then random cases.
    behind = [np.array([-5.0, 0.1]), np.array([-5.0, -0.1])]
    points = (
        [(LESSON_POSE.copy(), LESSON_LANDMARK.copy())]
        + [(np.zeros(3), lm) for lm in behind]
        + random_measurement_points(rng, 12)
    )
    return points, len(behind)


def check_ekf_update(candidate: Callable, *, seed: int | None = None, name: str = "ekf_update") -> None:
    """A learner's ``ekf_update(x, P, z, R, h, H_jac) -> (x_new, P_new)`` for range-bearing sightings.

    Every case is run first; a wrong mean (then a wrong covariance) is explained by the mistake of
    the update's catalogue that reproduces the answers at every case (a wrap on one side of ±π only
    is right at one of the two sightings across ±π and wrong at the other).
    """
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    points, n_behind = _ekf_update_points(rng)
    R = np.diag([0.15**2, 0.03**2])
    cases, answers, wheres = [], [], []
    for k, (x, lm) in enumerate(points):
        A = rng.normal(size=(3, 3)) * [0.3, 0.3, 0.1]
        P = A @ A.T + np.diag([0.01, 0.01, 0.001])
        if k == 0:
            P = np.diag([0.2**2, 0.2**2, 0.04])
            z = np.array([5.0, 0.5])
        elif k <= n_behind:  # predicted φ = ±(π − 0.02), read 0.05 further round: across ±π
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
        out, changed = call_on_copies(candidate, args, name=name, forbid=RULES["check_ekf_update"])
        if changed:
            arg = changed[0]
            raise CheckFailed(
                f"{name} changed its argument {arg} in place (e.g. `{arg} += ...` or `{arg} -= ...`): "
                f"the caller's {arg} is the prior and must stay as it was; build new arrays "
                f"(`x_new = x + K @ y`) and return them"
            )
        if not isinstance(out, (tuple, list)) or len(out) < 2:
            raise CheckFailed(f"{name} must return (x_new, P_new), got {type(out).__name__}")
        if len(out) != 2:  # the exercise asks for the pair
            raise CheckFailed(
                f"{name} must return (x_new, P_new), got a {type(out).__name__} of {len(out)} items: return "
                "exactly the two"
            )
        x_new = as_result(out[0], (3,), f"{name} (x_new)", "vector")
        P_new = as_result(out[1], (3, 3), f"{name} (P_new)", "matrix")
        cases.append(Linearized(x, P, z, R, h, H_jac))
        answers.append((x_new, P_new, ekf_ref.ekf_update(x, P, z, R, h, H_jac)))
        wheres.append(
            "the lesson's pose"
            if k == 0
            else f"a landmark behind the robot, read across ±π (case {k})"
            if k <= n_behind
            else f"random case {k} (seed {seed})"
        )
    bad_x = [k for k, (g, _, ref) in enumerate(answers) if not _pose_6(g, ref.x)]
    if bad_x:
        k = bad_x[0]
        hint = diagnose(
            [a[0] for a in answers],
            [a[2].x for a in answers],
            cases,
            EKF_UPDATE_MEAN_MISTAKES,
            close=_pose_6,
            right=_pose_6,
            across=True,
        )
        raise failure(
            f"{name}: x_new is wrong at {wheres[k]} — "
            + (hint or "x_new = x + K y, with y = z − h(x) (bearing wrapped), S = H P Hᵀ + R, K = P Hᵀ S⁻¹"),
            f"x_new = {np.round(answers[k][0], 4).tolist()}, expected {np.round(answers[k][2].x, 4).tolist()}",
        )
    asymmetric = [k for k, (_, g, _) in enumerate(answers) if not np.allclose(g, g.T, atol=1e-9)]
    bad_P = [k for k, (_, g, ref) in enumerate(answers) if not np.allclose(g, ref.P, atol=1e-6)]
    hint = None
    if bad_P:
        hint = diagnose(
            [a[1] for a in answers],
            [a[2].P for a in answers],
            cases,
            EKF_UPDATE_COVARIANCE_MISTAKES,
            close=_allclose_6,
            across=True,
        )
    if asymmetric and not hint:
        raise CheckFailed(
            f"{name} at {wheres[asymmetric[0]]}: P_new is not symmetric (use the Joseph form, or symmetrize)"
        )
    if bad_P:
        k = bad_P[0]
        raise failure(
            f"{name}: P_new differs from the expected posterior at {wheres[k]} — "
            + (
                hint
                or "x_new is right, so S and K are: check the covariance update, P⁺ = (I − K H) P (or the "
                "Joseph form)"
            ),
            f"P_new is off by up to {np.max(np.abs(answers[k][1] - answers[k][2].P)):.3g}",
        )
    print(
        f"✓ {name} matches the reference update at {len(points)} cases, incl. bearings near ±π (seed {seed})"
    )


# --- kalman_gain (chapter 10) -------------------------------------------------------------------------

GAIN_ATOL = 1e-9
_FLOAT64 = np.dtype(float)
GAIN_RTOL = 1e-7


def _same_shape_close(atol: float, rtol: float):
    return lambda a, b: np.shape(a) == np.shape(b) and bool(np.allclose(a, b, atol=atol, rtol=rtol))


def _gain_hints(P, H, R, K, dtype=_FLOAT64) -> str | None:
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
    return hint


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
                random_spd(rng, n),
                rng.normal(size=(m, n)),
                random_spd(rng, m, 0.5),
            )
        )
    for what, P, H, R in cases:
        n, m = P.shape[0], H.shape[0]
        try:
            out, changed = call_on_copies(
                candidate, {"P": P, "H": H, "R": R}, name=name, forbid=RULES["check_kalman_gain"]
            )
        except CheckFailed as exc:
            if any(word in str(exc) for word in ("matmul", "aligned")):
                raise failure(
                    f"{name} raised an error on {what} — a product with mismatched shapes: with n states and "
                    "m measurements, P is n × n, H is m × n, S = H P Hᵀ + R is m × m and K = P Hᵀ S⁻¹ is "
                    "n × m (S⁻¹ multiplies from the right)",
                    str(exc),
                ) from None
            if "broadcast" not in str(exc):
                raise
            raise failure(
                f"{name} raised an error on {what} — `/ S` divides entry by entry, which only works when S is "
                "1 × 1; K = P Hᵀ S⁻¹ needs the matrix inverse: np.linalg.solve(S, H @ P).T",
                str(exc),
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
            hint = _gain_hints(P, H, R, K, dtype) or "K = P Hᵀ S⁻¹ with S = H P Hᵀ + R"
            raise failure(f"{name} is wrong on {what}: {hint}", f"K[{i}, {j}] = {got}, expected {want}")
    print(f"✓ {name} reproduces K = −0.8 of the bearing update and {len(cases) - 1} more gains (seed {seed})")
