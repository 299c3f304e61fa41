"""Check of chapter 6's whole EKF step: ``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac) -> (x_new,
P_new, y, S)``, predict then update, against :func:`ekf_ref.ekf_step`.

Random ticks (a third with the landmark behind the robot *after* its move, so the bearing innovation
crosses ±π), a landmark read across ±π from either side, a tick without a sighting (``z = None``),
and a made-up motion and measurement model (a step that calls the unicycle itself fails there). A
wrong step is replayed under each classic mistake of the predict and the update, and the one that
reproduces every case is named: first the step's own (the predict, h and H at the wrong state, the
wrap), then the whole update catalogue of :mod:`.update_mistakes` applied to the predicted state.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import ekf_ref

from ..errors import CheckFailed, failure
from ..kernel.callbacks import build
from ..kernel.gate import as_items, as_result, as_state
from ..wire import Callback
from .common import fmt_array, fmt_matrix, is_symmetric, lowest_dtype, random_spd
from .harness import STEP_PARAMS, H_of, h_of
from .jacobian import random_measurement_points
from .kit import SINGLE_RTOL, Tol, check, shown
from .mistakes import Mistake, diagnose
from .predict import ATOL, LESSON_P, LESSON_Q, LESSON_U, RTOL, smooth_model
from .reference_use import RULES
from .transport import Fn
from .update_mistakes import (
    EKF_UPDATE_COVARIANCE_MISTAKES,
    EKF_UPDATE_MEAN_MISTAKES,
    Linearized,
    lower_only,
    upper_only,
)

#: The step's parts are compared at the predict's tolerance; a pose with its heading modulo a turn.
STEP_TOL = Tol(ATOL, RTOL)
POSE_TOL = Tol(ATOL, RTOL, angles=(2,))


class StepCase(NamedTuple):
    label: str
    x: np.ndarray
    P: np.ndarray
    u: np.ndarray
    z: np.ndarray | None
    Q: np.ndarray
    R: np.ndarray
    landmark: np.ndarray


STEP_R = np.diag([0.15**2, 0.03**2])


def step_cases(seed: int, n: int = 10) -> list[StepCase]:
    """Random step inputs: a third with the landmark behind the robot *after* the move (bearing near
    ±π), one with no sighting (z = None)."""
    rng = np.random.default_rng(seed)
    out = []
    for k, (x_after, lm) in enumerate(random_measurement_points(rng, n)):
        u = np.array([rng.uniform(0.2, 1.0), rng.uniform(-0.3, 0.3)])
        # Back out the pose before the move so that the landmark sits where random_measurement_points
        # put it relative to the *predicted* pose (behind it, for every third case).
        th0 = ekf_ref.wrap_angle(x_after[2] - u[1])
        x0 = np.array([x_after[0] - u[0] * np.cos(th0), x_after[1] - u[0] * np.sin(th0), th0])
        P = random_spd(rng, 3, [0.3, 0.3, 0.1])
        Q = random_spd(rng, 3, [0.05, 0.05, 0.02])
        z = ekf_ref.range_bearing_h(x_after, lm) + rng.normal(size=2) * [0.2, 0.05]
        z[1] = ekf_ref.wrap_angle(z[1])
        label = f"random case {k}" + (
            " (landmark behind the robot: bearing near ±180°)" if k % 3 == 0 else ""
        )
        out.append(StepCase(label, x0, P, u, z, Q, STEP_R.copy(), lm))
    # A landmark straight behind the pose after the move, read just across ±180° from either side:
    # a step that never wraps (or wraps one side only) fails one of them at every seed.
    for side, label in ((1.0, "from above"), (-1.0, "from below")):
        u = np.array([0.5, 0.1])
        th0 = -u[1]
        x0 = np.array([-u[0] * np.cos(th0), -u[0] * np.sin(th0), th0])  # lands on (0, 0), heading 0
        lm = np.array([-5.0, 0.1 * side])
        z = ekf_ref.range_bearing_h(np.zeros(3), lm) + np.array([0.1, 0.05 * side])
        z[1] = ekf_ref.wrap_angle(z[1])
        out.append(
            StepCase(
                f"a landmark behind the robot after the move, read across ±180° {label}",
                x0,
                random_spd(rng, 3, [0.3, 0.3, 0.1]),
                u,
                z,
                random_spd(rng, 3, [0.05, 0.05, 0.02]),
                STEP_R.copy(),
                lm,
            )
        )
    x = np.array([2.0, 1.0, 0.3])
    out.append(
        StepCase(
            "a tick without a sighting (z = None)",
            x,
            LESSON_P,
            LESSON_U,
            None,
            LESSON_Q,
            STEP_R,
            np.array([5.0, 5.0]),
        )
    )
    return out


#: How a bearing innovation can be wrapped: right, not at all, into [0, 2π), on one side of ±π only.
_WRAPS = {
    True: ekf_ref.wrap_angle,
    False: lambda b: b,
    "mod": lambda b: np.mod(b, 2 * np.pi),
    "lower": lower_only,
    "upper": upper_only,
}


def _step_variant(
    c: StepCase,
    *,
    F_at_pred=False,
    q=1.0,
    lin_at_prior=False,
    h_at_prior=False,
    H_at_prior=False,
    wrap=True,
    predict=True,
    flip=1.0,
    correct_prior=False,
):
    """One step under a named mistake; returns (x, P, y, S)."""
    f, F_jac = ekf_ref.unicycle_f, ekf_ref.unicycle_F
    if predict:
        x_pred = f(c.x, c.u)
        F = F_jac(x_pred if F_at_pred else c.x, c.u)
        P_pred = F @ c.P @ F.T + q * c.Q
    else:
        x_pred, P_pred = c.x, c.P
    if c.z is None:
        return x_pred, P_pred, None, None
    h_at = c.x if lin_at_prior or h_at_prior else x_pred
    H_at = c.x if lin_at_prior or H_at_prior else x_pred
    y = flip * (c.z - ekf_ref.range_bearing_h(h_at, c.landmark))
    y[1] = _WRAPS[wrap](y[1])
    H = ekf_ref.range_bearing_H(H_at, c.landmark)
    S = H @ P_pred @ H.T + c.R
    K = np.linalg.solve(S, H @ P_pred).T
    A = np.eye(3) - K @ H
    base = c.x if correct_prior else x_pred
    return base + K @ y, A @ P_pred @ A.T + K @ c.R @ K.T, y, S


def _step_mistake(hint: str, **kw) -> Mistake:
    """A mistake of the step, as the step it computes (see :func:`_step_variant`)."""
    return Mistake(hint, lambda c: _step_variant(c, **kw))


STEP_MISTAKES = [
    _step_mistake("the bearing innovation is not wrapped into (−π, π]: y[1] = wrap_angle(y[1])", wrap=False),
    _step_mistake(
        "the bearing innovation is wrapped with np.mod into [0, 2π): a small negative surprise becomes "
        "almost 2π; wrap into (−π, π] (ekf_ref.wrap_angle)",
        wrap="mod",
    ),
    _step_mistake(
        "the bearing innovation is wrapped below −π only: one above +π must lose 2π as well (angle-wrap bug)",
        wrap="lower",
    ),
    _step_mistake(
        "the bearing innovation is wrapped above +π only: one below −π must gain 2π as well (angle-wrap bug)",
        wrap="upper",
    ),
    _step_mistake(
        "h and H are evaluated at the state before the move: the update linearizes at the *predicted* state x⁻",
        lin_at_prior=True,
    ),
    _step_mistake(
        "H is evaluated at the state before the move (h at the prediction): both belong at the *predicted* "
        "state x⁻, H = H_jac(x⁻)",
        H_at_prior=True,
    ),
    _step_mistake(
        "h is evaluated at the state before the move (H at the prediction): both belong at the *predicted* "
        "state x⁻, y = z − h(x⁻)",
        h_at_prior=True,
    ),
    _step_mistake(
        "the predict is skipped: update the prediction f(x, u), F P Fᵀ + Q, not x and P", predict=False
    ),
    _step_mistake(
        "F is evaluated at the predicted state: F = F_jac(x, u) at the current estimate", F_at_pred=True
    ),
    _step_mistake("Q is missing from the predict: P⁻ = F P Fᵀ + Q", q=0.0),
    _step_mistake("Q is added twice", q=2.0),
    _step_mistake(
        "the innovation has the wrong sign: y = z − h(x⁻), measurement minus prediction", flip=-1.0
    ),
    _step_mistake(
        "the correction is added to the estimate before the move: x_new = x⁻ + K y, with x⁻ = f(x, u)",
        correct_prior=True,
    ),
]


def _predicted(c: StepCase) -> Linearized:
    """The update half of a step, as the update's catalogue sees it: the right prediction, then z."""
    pred = ekf_ref.ekf_predict(c.x, c.P, c.u, c.Q, ekf_ref.unicycle_f, ekf_ref.unicycle_F)
    return Linearized(pred.x, pred.P, c.z, c.R, build(h_of(c.landmark)), build(H_of(c.landmark)))


def _after_the_predict(mistake: Mistake) -> Mistake:
    """An update mistake made inside a step with the right predict (not applicable without a sighting)."""

    def applies(c: StepCase) -> bool:
        return c.z is not None and (mistake.applies is None or bool(mistake.applies(_predicted(c))))

    return Mistake(mistake.hint, lambda c: mistake.compute(_predicted(c)), applies, mistake.close)


#: The update's whole catalogue, made inside the step: for the mean, then for the covariance.
STEP_UPDATE_MEAN_MISTAKES = [_after_the_predict(m) for m in EKF_UPDATE_MEAN_MISTAKES]
STEP_UPDATE_COVARIANCE_MISTAKES = [_after_the_predict(m) for m in EKF_UPDATE_COVARIANCE_MISTAKES]


def _why(got, refs, cases, with_innovation) -> str | None:
    """The mistake that reproduces every answer: one of the step's own, comparing all it returns,
    else one of the update's, comparing x_new (or, with x_new right everywhere, P_new)."""
    matches = lambda g, want: _matches(g, want, with_innovation)  # noqa: E731
    why = diagnose(got, refs, cases, STEP_MISTAKES, close=matches, across=True)
    if why is None and not all(POSE_TOL.close(g[0], r[0]) for g, r in zip(got, refs, strict=True)):
        why = diagnose(
            [g[0] for g in got], [r[0] for r in refs], cases, STEP_UPDATE_MEAN_MISTAKES, close=POSE_TOL.close,
            across=True,
        )  # fmt: skip
    elif why is None:
        why = diagnose(
            [g[1] for g in got], [r[1] for r in refs], cases, STEP_UPDATE_COVARIANCE_MISTAKES, close=STEP_TOL.close,
            across=True,
        )  # fmt: skip
    return why


def _matches(got, want, with_innovation: bool, dtype=None, z_scale: float = 1.0) -> bool:
    """Whether a step's answer is the reference's (to single precision for a float32 answer: its
    innovation y = z − h(x⁻) then keeps single precision of z, ``z_scale``, not of y itself)."""
    parts = [1] + ([2, 3] if with_innovation and want[2] is not None else [])

    def close(i: int) -> bool:
        if i == 2 and dtype is not None and np.dtype(dtype).itemsize < 8:
            return Tol(SINGLE_RTOL * max(1.0, z_scale), SINGLE_RTOL).close(got[i], want[i])
        return STEP_TOL.close(got[i], want[i], dtype)

    return POSE_TOL.close(got[0], want[0], dtype) and all(close(i) for i in parts)


#: The made-up models of the last case: a step that calls the unicycle or the range-bearing sensor
#: itself instead of the functions it is given fails there.
GENERIC_LABEL = "a made-up model that is not the unicycle (the f, F_jac, h, H_jac it is given)"


def _generic_case(seed: int):
    """(args with callbacks, args with the judge's functions) of one step with made-up models."""
    rng = np.random.default_rng(seed + 7919)
    model = smooth_model(rng)
    f, F_jac = model.functions
    x, u = np.array([0.4, -0.3, 0.2]), np.array([0.5, 0.1])
    P, Q, R = random_spd(rng, 3, [0.2, 0.2, 0.1]), np.diag([0.01, 0.01, 0.005]), np.diag([0.02, 0.03])
    h, H_jac = Callback("generic_h"), Callback("generic_H")
    z = build(h)(f(x, u)) + rng.normal(size=2) * [0.1, 0.1]
    sent = (x, P, u, z, Q, R, model.f, h, model.F_jac, H_jac)
    return sent, (x, P, u, z, Q, R, f, build(h), F_jac, build(H_jac))


def _step_args(c: StepCase) -> tuple:
    return (
        c.x,
        c.P,
        c.u,
        c.z,
        c.Q,
        c.R,
        Callback("unicycle_f"),
        h_of(c.landmark),
        Callback("unicycle_F"),
        H_of(c.landmark),
    )


def _reference(args) -> tuple:
    ref = ekf_ref.ekf_step(*args, ekf_ref.range_bearing_residual)
    return ref.x, ref.P, ref.y, ref.S


def _gate(fn: Fn, out, args, label: str, with_innovation: bool):
    """A step's returned (x_new, P_new, y, S) at one case (y = S = None without a sighting)."""
    value = fn.returned(out, args)
    early = [k for k in ("z", "u", "Q", "R") if k in out.changed]  # x and P are reported below
    if early:
        raise CheckFailed(
            f"{fn.name} changed its argument {early[0]} in place (on {label}), e.g. `y = z` then "
            "`y -= ...` writes into the caller's z: in a loop that corrupts the measurements. "
            "Compute y = z − h(x⁻) as a new array (and S = H P Hᵀ + R without `+=` on R)"
        )
    names = ("x_new", "P_new", "y", "S") if with_innovation else ("x_new", "P_new")
    x_new, P_new, *rest = as_items(value, names, fn.name, where=f" (on {label})")
    x_new, P_new = as_state(x_new, P_new, 3, fn.name, names[:2], f" on {label}")
    y = S = None
    if with_innovation and args[3] is not None:
        y = as_result(rest[0], (2,), f"{fn.name} (y) on {label}", "vector")
        S = as_result(rest[1], (2, 2), f"{fn.name} (S) on {label}", "matrix")
    elif with_innovation and (rest[0] is not None or rest[1] is not None):
        raise CheckFailed(f"{fn.name} with z = None (no sighting) must return y = None and S = None")
    if out.changed:
        raise CheckFailed(
            f"{fn.name} changed its argument x or P in place (on {label}): build new arrays instead"
        )
    return x_new, P_new, y, S


@check("check_ekf_step", ("ekf_step",))
def check_ekf_step(learner, seed: int, names=("ekf_step",), with_innovation: bool = True) -> str:
    """A learner's ``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac)`` against :func:`ekf_ref.ekf_step`.

    It must return ``(x_new, P_new, y, S)`` (with ``with_innovation=False``, just the first two);
    ``z=None`` means no sighting this tick and returns the prediction (and ``y = S = None``)."""
    fn = Fn(learner, names[0], STEP_PARAMS, RULES["check_ekf_step"])
    cases = step_cases(seed)
    generic, judged = _generic_case(seed)
    outcomes = fn.each([_step_args(c) for c in cases] + [generic])
    got = [
        _gate(fn, out, _step_args(c), c.label, with_innovation)
        for c, out in zip(cases, outcomes, strict=False)
    ]
    refs = [
        _reference(tuple(build(a) if isinstance(a, Callback) else a for a in _step_args(c))) for c in cases
    ]
    dtype = _answered_dtype(outcomes[: len(cases)])
    _step_verdict(fn.name, cases, got, refs, seed, with_innovation, dtype)
    for (_, P_new, _, _), c in zip(got, cases, strict=True):
        if not is_symmetric(P_new, dtype=dtype):
            raise CheckFailed(
                f"{fn.name} on {c.label}: P_new is not symmetric — use the Joseph form or symmetrize"
            )
    _uses_its_models(fn, outcomes[-1], generic, judged, seed, dtype)
    return (
        f"✓ {fn.name} matches the reference step on {len(cases) + 1} cases, incl. bearings near ±180° after "
        f"the move, a tick without a sighting and a model that is not the unicycle (seed {seed})"
    )


def _step_verdict(name, cases, got, refs, seed, with_innovation, dtype=None) -> None:
    bad = [
        k
        for k, (g, r) in enumerate(zip(got, refs, strict=True))
        if not _matches(g, r, with_innovation, dtype, _z_scale(cases[k]))
    ]
    if not bad:
        return
    c, g, r = cases[bad[0]], got[bad[0]], refs[bad[0]]
    why = _why(got, refs, cases, with_innovation)
    if why is None and c.z is None:
        why = "with z = None there is nothing to update: return the prediction f(x, u), F P Fᵀ + Q"
    lines = [f"On {c.label} (seed {seed}):"]
    for i, label in enumerate(("x_new", "P_new", "y", "S")):
        if i >= 2 and (not with_innovation or r[i] is None):
            continue
        if not (POSE_TOL if i == 0 else STEP_TOL).close(g[i], r[i], dtype):
            if i in (0, 2):  # as many decimals as it takes to see the difference
                yours, expected = shown(g[i], r[i])
            else:
                yours, expected = fmt_matrix(g[i]), fmt_matrix(r[i])
            lines.append(f"  {label}: yours {yours}, expected {expected}")
    if why:
        cause = f"likely cause: {why}"
    elif not STEP_TOL.close(g[1], g[1].T):
        cause = "likely cause: P_new is not symmetric — use the Joseph form (I−KH) P (I−KH)ᵀ + K R Kᵀ"
    else:
        cause = (
            "none of the usual slips reproduces it: compare each line with y = z − h(x⁻) (bearing wrapped), "
            "S = H P⁻ Hᵀ + R, K = P⁻ Hᵀ S⁻¹, x = x⁻ + K y, P = (I−KH) P⁻ (I−KH)ᵀ + K R Kᵀ, with h, H at x⁻"
        )
    raise failure(f"{name} is wrong on {c.label} — {cause}", *lines)


def _z_scale(case) -> float:
    """The size of a case's reading (its range), 0 without one."""
    return float(np.max(np.abs(case.z))) if case.z is not None else 0.0


def _answered_dtype(outcomes) -> np.dtype:
    """The least precise float dtype the step answered in at any case (float64 unless it computed
    in single precision: the tolerance policy accepts a right float32 answer)."""
    dtypes = [
        lowest_dtype(o.value) for o in outcomes if o.raised is None and isinstance(o.value, (tuple, list))
    ]
    return min(dtypes, key=lambda d: d.itemsize, default=np.dtype(float))


def _uses_its_models(fn: Fn, out, sent, judged, seed, dtype=None) -> None:
    """The made-up models' step: a step that calls unicycle_f or range_bearing_h itself instead of
    the functions it is given fails here."""
    names = ("x_new", "P_new")
    x_new, P_new = as_items(fn.returned(out, sent), names, fn.name, more=True, where=f" (on {GENERIC_LABEL})")
    x_new, P_new = as_state(x_new, P_new, 3, fn.name, names, f" on {GENERIC_LABEL}")
    ref = ekf_ref.ekf_step(*judged, ekf_ref.range_bearing_residual)
    if STEP_TOL.close(x_new, ref.x, dtype) and STEP_TOL.close(P_new, ref.P, dtype):
        return
    x, P, u, z, Q, R, _, h, _, H_jac = judged
    uni = ekf_ref.ekf_predict(x, P, u, Q, ekf_ref.unicycle_f, ekf_ref.unicycle_F)
    ignores = ekf_ref.ekf_update(uni.x, uni.P, z, R, h, H_jac, ekf_ref.range_bearing_residual)
    if STEP_TOL.close(x_new, ignores.x) and STEP_TOL.close(P_new, ignores.P):
        cause = (
            "likely cause: the step calls the unicycle itself instead of the f and F_jac it is given "
            "(use f(x, u) and F_jac(x, u), the arguments)"
        )
    else:
        cause = (
            "likely cause: the step does not use the model functions it is given (f, F_jac, h, H_jac) "
            "as the arguments say, or hard-codes something of the unicycle or the range-bearing sensor"
        )
    raise failure(
        f"{fn.name} is wrong on {GENERIC_LABEL} — {cause}",
        f"On {GENERIC_LABEL} (seed {seed}):",
        f"  x_new: yours {fmt_array(x_new)}, expected {fmt_array(ref.x)}",
        f"  P_new: yours {fmt_matrix(P_new)}, expected {fmt_matrix(ref.P)}",
    )
