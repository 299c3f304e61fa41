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

import numpy as np

import ekf_ref

from ..errors import CheckFailed, failure
from ..kernel.callbacks import build
from ..kernel.gate import as_items, as_result, shape_of, unpack_state
from ..wire import Callback
from .common import filter_shape_hint, fmt, is_symmetric, lowest_dtype, random_spd, worst_entry
from .jacobian import random_measurement_points
from .kit import Answer, Case, Compare, Condition, FunctionCheck, Tol, check, shown
from .models import LESSON_LANDMARK, LESSON_POSE
from .predict import CART_DT, CART_P, CART_Q_DENSITY, CART_X, KF_TOL, state_answer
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


def kf_update_cases(seed: int) -> list[Case]:
    """The lesson's cart (K = 0.7), then 12 random updates, every third a two-quantity sensor."""
    rng = np.random.default_rng(seed)
    x0, P0 = ekf_ref.kf_predict(CART_X, CART_P, ekf_ref.cv_F(CART_DT), ekf_ref.cv_Q(CART_DT, CART_Q_DENSITY))
    cases = [("the lesson's cart", (x0, P0, CART_Z, ekf_ref.cv_H(), CART_R))]
    for k in range(1, 13):
        kind = "square" if k % 3 == 0 else "cv"
        what = "a position-and-velocity sensor" if kind == "square" else "a position sensor"
        cases.append((f"random case {k}, {what} (seed {seed})", random_update_case(rng, kind)))
    return [Case(label, args, UpdateCase(*args)) for label, args in cases]


def _symmetric(index: int, what: str, fix: str) -> Condition:
    return Condition(
        lambda a, c: is_symmetric(a.parts[index], dtype=a.dtype),
        lambda name, label: f"{name} on {label}: {what} is not symmetric ({fix})",
    )


KF_UPDATE = FunctionCheck(
    function="kf_update",
    params=("x", "P", "z", "H", "R"),
    cases=kf_update_cases,
    reference=lambda c: tuple(ekf_ref.kf_update(c.x, c.P, c.z, c.H, c.R)),
    output=state_answer,
    compare=(
        Compare(
            0,
            "x",
            KF_TOL,
            KF_UPDATE_MEAN_MISTAKES,
            "x̂ = x̂⁻ + K (z − H x̂⁻) with K = P Hᵀ S⁻¹ and S = H P Hᵀ + R",
        ),
        Compare(
            1,
            "P",
            KF_TOL,
            KF_UPDATE_COVARIANCE_MISTAKES,
            lambda got, _: (
                "P = (I − K H) P⁻"
                if is_symmetric(got)
                else "P is not symmetric: use (I − K H) P⁻ with the right K, or the Joseph form, and symmetrize"
            ),
        ),
    ),
    conditions=(_symmetric(1, "P", "symmetrize it, or use the Joseph form"),),
    rule=RULES["check_kf_update"],
    on_error=filter_shape_hint,
    success="{name} matches the Kalman update on the lesson's cart and 12 random ones (seed {seed})",
)
check_kf_update = check("check_kf_update")(KF_UPDATE)


# --- scalar_ekf_update (chapter 5) --------------------------------------------------------------------


def _scalar_reference(x, P, z, z_pred, H, R):
    y = ekf_ref.wrap_angle(z - z_pred)
    S = H * P * H + R
    K = P * H / S
    return x + K * y, (1 - K * H) * P, K


def _scalar_cases(seed: int) -> list[Case]:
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
        sign = float(rng.choice([-1.0, 1.0]))
        args = (rng.uniform(-3, 3), rng.uniform(0.001, 0.5), rng.uniform(-3, 3), rng.uniform(-3, 3))
        cases.append(
            (
                "a random update",
                (
                    *(float(a) for a in args),
                    sign * float(rng.uniform(0.2, 2)),
                    float(rng.uniform(0.001, 0.2)),
                ),
            )
        )
    return [Case(label, args, ScalarUpdate.of(*args)) for label, args in cases]


def _scalar_answer(value, case: Case, name: str) -> Answer:
    names = ("x_new", "P_new", "K")  # (three numbers in an array are as good as a tuple)
    items = as_items(value, names, name, items="three numbers", arrays=True)
    got = [
        float(as_result(v, (), f"{name} ({part})", "number")) for part, v in zip(names, items, strict=True)
    ]
    want = _scalar_reference(*case.args)
    near = SCALAR_TOL.close
    if near(got[1], want[2]) and near(got[2], want[1]) and not near(got[1], want[1]):
        raise CheckFailed(
            f"{name} on {case.label}: it returned (x_new, K, P_new); return them in the order (x_new, P_new, K)"
        )
    return Answer((np.array([got[0]]), np.array([[got[1]]]), np.array([[got[2]]])), lowest_dtype(value))


#: Parts of the scalar update: near to 1e-6 (the mistakes to 1e-9); the heading compared as an angle
#: (x_new may be wrapped into (−π, π] or left as x + K y: the same heading).
SCALAR_TOL = Tol(1e-6, 1e-6)
SCALAR_HEADING = Tol(1e-6, 1e-6, angles=(0,))
SCALAR_EXACT = Tol(1e-9, 0.0)


def _scalar_detail(what: str):
    return lambda got, want, name: (
        f"{what} is {fmt(float(np.ravel(got)[0]))}, expected {fmt(float(np.ravel(want)[0]))}"
    )


SCALAR_UPDATE = FunctionCheck(
    function="scalar_ekf_update",
    params=("x", "P", "z", "z_pred", "H", "R"),
    cases=_scalar_cases,
    reference=lambda c: (c.x + c.K @ c.y, (c.eye - c.K @ c.H) @ c.P, c.K),
    output=_scalar_answer,
    # K first: with K wrong, x_new and P_new are wrong too, and only K's hint says why
    compare=(
        Compare(
            2,
            "K",
            SCALAR_TOL,
            SCALAR_GAIN_MISTAKES,
            "K = P·H / S with S = H·P·H + R",
            SCALAR_EXACT.close,
            _scalar_detail("K"),
        ),
        Compare(
            0,
            "x_new",
            SCALAR_HEADING,
            SCALAR_MEAN_MISTAKES,
            "x_new = x + K y with y = wrap(z − z_pred)",
            None,
            _scalar_detail("x_new"),
        ),
        Compare(
            1,
            "P_new",
            SCALAR_TOL,
            SCALAR_COVARIANCE_MISTAKES,
            "P_new = (1 − K·H)·P",
            SCALAR_EXACT.close,
            _scalar_detail("P_new"),
        ),
    ),
    rule=RULES["check_scalar_update"],
    success="{name} reproduces K = −0.8, correction +0.102, P = 0.008 and {more} more cases (seed {seed})",
)
check_scalar_update = check("check_scalar_update")(SCALAR_UPDATE)


# --- ekf_update (chapter 5) ---------------------------------------------------------------------------

EKF_UPDATE_R = np.diag([0.15**2, 0.03**2])


def ekf_update_cases(seed: int) -> list[Case]:
    """The lesson's pose, a landmark straight behind the robot read just across ±π from either side
    (so a wrap written for one side only fails one of them), then random sightings."""
    rng = np.random.default_rng(seed)
    behind = [np.array([-5.0, 0.1]), np.array([-5.0, -0.1])]
    points = [(LESSON_POSE.copy(), LESSON_LANDMARK.copy())] + [(np.zeros(3), lm) for lm in behind]
    points += random_measurement_points(rng, 12)
    cases = []
    for k, (x, lm) in enumerate(points):
        A = rng.normal(size=(3, 3)) * [0.3, 0.3, 0.1]
        P = A @ A.T + np.diag([0.01, 0.01, 0.001])
        if k == 0:
            P, z, label = np.diag([0.2**2, 0.2**2, 0.04]), np.array([5.0, 0.5]), "the lesson's pose"
        elif k <= len(behind):  # predicted φ = ±(π − 0.02), read 0.05 further round: across ±π
            z = ekf_ref.range_bearing_h(x, lm) + np.array([0.1, 0.05 if lm[1] > 0 else -0.05])
            label = f"a landmark behind the robot, read across ±π (case {k})"
        else:
            z = ekf_ref.range_bearing_h(x, lm) + rng.normal(size=2) * [0.3, 0.1]
            label = f"random case {k} (seed {seed})"
        z[1] = ekf_ref.wrap_angle(z[1])
        h, H_jac = Callback("range_bearing_h", landmark=lm), Callback("range_bearing_H", landmark=lm)
        data = Linearized(x, P, z, EKF_UPDATE_R, build(h), build(H_jac))
        cases.append(Case(label, (x, P, z, EKF_UPDATE_R, h, H_jac), data))
    return cases


def pair_answer(names: tuple[str, str], n: int = 3):
    """The gate of a function that returns the pair ``names`` of an n-state: a vector, a matrix."""

    def gate(value, case: Case, name: str) -> Answer:
        return Answer(unpack_state(value, n, name, names), lowest_dtype(value))

    return gate


POSE_TOL = Tol(1e-6, 0.0, angles=(2,))
COV_TOL = Tol(1e-6, 1e-5)

EKF_UPDATE = FunctionCheck(
    function="ekf_update",
    params=("x", "P", "z", "R", "h", "H_jac"),
    cases=ekf_update_cases,
    reference=lambda c: tuple(ekf_ref.ekf_update(*c, ekf_ref.range_bearing_residual))[:2],
    output=pair_answer(("x_new", "P_new")),
    compare=(
        Compare(
            0,
            "x_new",
            POSE_TOL,
            EKF_UPDATE_MEAN_MISTAKES,
            "x_new = x + K y, with y = z − h(x) (bearing wrapped), S = H P Hᵀ + R, K = P Hᵀ S⁻¹",
        ),
        Compare(
            1,
            "P_new",
            COV_TOL,
            EKF_UPDATE_COVARIANCE_MISTAKES,
            lambda got, _: (
                "x_new is right, so S and K are: check the covariance update, P⁺ = (I − K H) P (or the Joseph form)"
                if is_symmetric(got)
                else "P_new is not symmetric (use the Joseph form, or symmetrize)"
            ),
        ),
    ),
    conditions=(_symmetric(1, "P_new", "use the Joseph form, or symmetrize"),),
    rule=RULES["check_ekf_update"],
    in_place={
        "x": "the caller's x is the prior and must stay as it was: build new arrays (`x_new = x + K @ y`)",
        "P": "the caller's P is the prior and must stay as it was: build new arrays",
    },
    success="{name} matches the reference update at {n} cases, incl. bearings near ±π (seed {seed})",
)
check_ekf_update = check("check_ekf_update")(EKF_UPDATE)


# --- kalman_gain (chapter 10) -------------------------------------------------------------------------

GAIN_TOL = Tol(1e-9, 1e-7)


def kalman_gain_cases(seed: int) -> list[Case]:
    rng = np.random.default_rng(seed)
    cases = [
        ("the lesson's bearing-only update", (np.array([[0.04]]), np.array([[-1.0]]), np.array([[0.01]]))),
        (
            "the lesson's range-bearing update",
            (
                np.diag([0.2**2, 0.2**2, 0.04]),
                ekf_ref.range_bearing_H(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0])),
                np.diag([0.15**2, 0.03**2]),
            ),
        ),
    ]
    for k, (n, m) in enumerate([(3, 2), (4, 2), (2, 1), (3, 3), (5, 3)]):
        args = (random_spd(rng, n), rng.normal(size=(m, n)), random_spd(rng, m, 0.5))
        cases.append((f"random case {k} (n = {n}, m = {m}, seed {seed})", args))
    return [Case(label, args, UpdateCase(None, args[0], None, args[1], args[2])) for label, args in cases]


def _gain_answer(value, case: Case, name: str) -> Answer:
    P, H, _ = case.args
    n, m = P.shape[0], H.shape[0]
    if shape_of(value) == (m, n) and m != n:
        raise CheckFailed(
            f"{name} on {case.label}: K has shape {(m, n)}, expected {(n, m)} (n × m): "
            "np.linalg.solve(S, H @ P) is Kᵀ — add .T"
        )
    return Answer((as_result(value, (n, m), name, "matrix"),), lowest_dtype(value))


def _gain_error(name: str, msg: str, case: Case) -> CheckFailed | None:
    if any(word in msg for word in ("matmul", "aligned")):
        return failure(
            f"{name} raised an error on {case.label} — a product with mismatched shapes: with n states and "
            "m measurements, P is n × n, H is m × n, S = H P Hᵀ + R is m × m and K = P Hᵀ S⁻¹ is "
            "n × m (S⁻¹ multiplies from the right)",
            msg,
        )
    if "broadcast" in msg:
        return failure(
            f"{name} raised an error on {case.label} — `/ S` divides entry by entry, which only works when S "
            "is 1 × 1; K = P Hᵀ S⁻¹ needs the matrix inverse: np.linalg.solve(S, H @ P).T",
            msg,
        )
    return None


def _worst_entry(got, want, name: str) -> str:
    i, j = worst_entry(got, want)
    a, b = shown(got[i, j], want[i, j], 3, signed=True)
    return f"K[{i}, {j}] = {a}, expected {b}"


KALMAN_GAIN = FunctionCheck(
    function="kalman_gain",
    params=("P", "H", "R"),
    cases=kalman_gain_cases,
    reference=lambda c: (c.P @ c.H.T @ np.linalg.inv(c.H @ c.P @ c.H.T + c.R),),
    output=_gain_answer,
    compare=(
        Compare(
            0,
            "K",
            GAIN_TOL,
            GAIN_MISTAKES,
            "K = P Hᵀ S⁻¹ with S = H P Hᵀ + R",
            Tol(1e-8, 1e-6).close,
            _worst_entry,
        ),
    ),
    rule=RULES["check_kalman_gain"],
    on_error=_gain_error,
    in_place={
        "R": "e.g. `S = R` then `S += ...`, which writes into the caller's R. Build S = H @ P @ H.T + R "
        "as a new array; the next call would get a different gain",
        "P": "e.g. `P -= ...` or `P[...] = ...`: the gain only reads P (the covariance update is "
        "another function's job), so compute into new arrays",
    },
    success="{name} reproduces K = −0.8 of the bearing update and {more} more gains (seed {seed})",
)
check_kalman_gain = check("check_kalman_gain")(KALMAN_GAIN)
