"""Checks of the EKF's time step: the predict alone (chapter 4) and predict-then-update (chapter 6).

A learner's function is compared with :func:`ekf_ref.ekf_predict` / :func:`ekf_ref.ekf_step` at the
lesson's worked example and at random inputs, several with headings next to ±π, one with a generic
smooth motion model and one with a 4-state linear model (so that a function that hard-codes the
unicycle or a 3-state shape is caught). When the answer is wrong, the check recomputes it under
each classic mistake (the Jacobian at the predicted state, ``Fᵀ P F``, Q left out or added twice,
``F @ x`` for the mean, an unwrapped heading or bearing, ...) and names the one the learner's numbers
match.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .common import VISIBLE_SEED, CheckFailed, as_result, call, call_on_copies, poses_close, shape_of
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .jacobian import random_measurement_points
from .mistakes import Mistake, diagnose

#: The reference is deterministic and exact up to rounding; a correct answer differs from it by
#: ~1e-15, any real mistake by 1e-3 or more.
ATOL = 1e-8
RTOL = 1e-6
#: Largest |P - Pᵀ| accepted, relative to the largest entry of P.
SYMMETRY_TOL = 1e-9
#: Random unicycle cases per check (plus the lesson's case and the two generic models).
N_RANDOM = 10

#: The lesson's worked example: at (2, 1) facing 30°, drive 1 m without turning.
LESSON_X = np.array([2.0, 1.0, np.deg2rad(30.0)])
LESSON_U = np.array([1.0, 0.0])
LESSON_P = np.diag([0.1**2, 0.1**2, np.deg2rad(5.0) ** 2])
LESSON_Q = np.diag([0.03**2, 0.03**2, 0.01**2])


def _close(a, b) -> bool:
    return bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= ATOL + RTOL * np.abs(np.asarray(b))))


def _pose_close(a, b) -> bool:
    return poses_close(a, b, ATOL, RTOL)


def _vec(v) -> str:
    return np.array2string(np.asarray(v, dtype=float), precision=4, separator=", ", suppress_small=True)


def _mat(M) -> str:
    rows = np.asarray(M, dtype=float)
    return "[" + "; ".join(" ".join(f"{v:+.4f}" for v in r) for r in rows) + "]"


# --- inputs ----------------------------------------------------------------------------------------


class Model(NamedTuple):
    """A motion model handed to the learner: f, its Jacobian, and f without heading wrap (or None)."""

    label: str
    f: Callable
    F_jac: Callable
    f_unwrapped: Callable | None


def _unicycle_unwrapped(x, u):
    return np.array([x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), x[2] + u[1]])


UNICYCLE = Model("the unicycle", ekf_ref.unicycle_f, ekf_ref.unicycle_F, _unicycle_unwrapped)


def _smooth_model(rng: np.random.Generator) -> Model:
    """A made-up nonlinear 3-state motion model with random coefficients, and its Jacobian."""
    a, b = rng.uniform(0.3, 0.9, 2)

    def f(x, u):
        return np.array(
            [x[0] + a * np.sin(x[1]) * u[0], x[1] + b * x[0] * x[2] * u[0], x[2] + u[1] * np.cos(x[0])]
        )

    def F_jac(x, u):
        return np.array(
            [
                [1.0, a * np.cos(x[1]) * u[0], 0.0],
                [b * x[2] * u[0], 1.0, b * x[0] * u[0]],
                [-u[1] * np.sin(x[0]), 0.0, 1.0],
            ]
        )

    return Model("a generic nonlinear 3-state model", f, F_jac, None)


def _linear_model() -> Model:
    """A 4-state constant-velocity model (x⁻ = F x): the EKF predict must reduce to the KF's."""
    F = ekf_ref.cv_F(0.5, 2)
    return Model("a linear 4-state constant-velocity model", lambda x, u: F @ x, lambda x, u: F, None)


def _random_cov(rng: np.random.Generator, scales) -> np.ndarray:
    scales = np.asarray(scales, dtype=float)
    A = rng.normal(size=(len(scales), len(scales))) * scales
    return A @ A.T + np.diag(scales**2) * 0.1


class Case(NamedTuple):
    label: str
    x: np.ndarray
    P: np.ndarray
    u: np.ndarray
    Q: np.ndarray
    model: Model


def predict_cases(seed: int, n_random: int = N_RANDOM) -> list[Case]:
    """The lesson's case, random unicycle cases (a third turning across ±π), and two generic models."""
    rng = np.random.default_rng(seed)
    cases = [
        Case("the lesson's pose (2, 1, 30°) with v = 1", LESSON_X, LESSON_P, LESSON_U, LESSON_Q, UNICYCLE)
    ]
    for k in range(n_random):
        if k % 3 == 0:
            # Heading just below +π and turning left: θ + ω passes +π and must come back as ≈ -π.
            th = np.pi - rng.uniform(0.01, 0.1)
            u = np.array([rng.uniform(0.2, 2.0), rng.uniform(0.15, 0.5)])
            label = f"random case {k} (heading {np.degrees(th):.1f}°, turning across ±180°)"
        else:
            th = rng.uniform(-np.pi, np.pi)
            u = np.array([rng.uniform(0.2, 2.0), rng.uniform(-0.5, 0.5)])
            label = f"random case {k}"
        x = np.array([*rng.uniform(-10, 10, 2), th])
        cases.append(
            Case(
                label, x, _random_cov(rng, [0.3, 0.3, 0.2]), u, _random_cov(rng, [0.05, 0.05, 0.02]), UNICYCLE
            )
        )
    smooth = _smooth_model(rng)
    cases.append(
        Case(
            f"{smooth.label}",
            rng.uniform(-1, 1, 3),
            _random_cov(rng, [0.3, 0.3, 0.3]),
            np.array([rng.uniform(0.5, 1.5), rng.uniform(-0.5, 0.5)]),
            _random_cov(rng, [0.05, 0.05, 0.05]),
            smooth,
        )
    )
    lin = _linear_model()
    cases.append(
        Case(
            lin.label,
            rng.normal(size=4),
            _random_cov(rng, [0.5, 0.5, 0.3, 0.3]),
            np.zeros(2),
            ekf_ref.cv_Q(0.5, 0.2, 2),
            lin,
        )
    )
    return cases


# --- the predict, right and wrong ------------------------------------------------------------------


def _unicycle_by_hand(c: Case, wrap: bool):
    """The unicycle motion re-computed from x and u, ignoring the f the learner was given."""
    if c.x.shape[0] != 3:
        return None
    x = _unicycle_unwrapped(c.x, c.u)
    if wrap:
        x[2] = ekf_ref.wrap_angle(x[2])
    return x


#: Ways to get the predicted mean wrong: each gives x⁻ from the case (None where it does not apply).
MEAN_MISTAKES = [
    Mistake(
        "the mean is moved by the Jacobian, F @ x, instead of the true model f(x, u)",
        lambda c: c.model.F_jac(c.x, c.u) @ c.x,
    ),
    Mistake("the mean was not moved at all: x⁻ = f(x, u)", lambda c: c.x),
    Mistake(
        "the heading is not wrapped into (−π, π] (a turn across +180° must come back near −180°), and the "
        "motion is re-computed by hand instead of calling the f you were given: x⁻ = f(x, u)",
        lambda c: _unicycle_by_hand(c, False),
    ),
    Mistake(
        "the mean ignores the f you were given and re-computes the unicycle: call f(x, u), so that the "
        "function works for any motion model",
        lambda c: _unicycle_by_hand(c, True),
    ),
]


def _F(c: Case, at=None):
    return np.asarray(c.model.F_jac(c.x if at is None else at, c.u), dtype=float)


def _sandwich(F, c: Case):
    return F @ c.P @ F.T + c.Q


#: Ways to get the predicted covariance wrong: each gives P⁻ from the case.
COV_MISTAKES = [
    Mistake(
        "F is evaluated at the predicted state f(x, u) instead of the current estimate x: "
        "compute F = F_jac(x, u) before moving the mean",
        lambda c: _sandwich(_F(c, c.model.f(c.x, c.u)), c),
    ),
    Mistake("Q is missing: P⁻ = F P Fᵀ + Q", lambda c: _F(c) @ c.P @ _F(c).T),
    Mistake("Q is added twice", lambda c: _F(c) @ c.P @ _F(c).T + 2 * c.Q),
    Mistake(
        "Q is inside the sandwich: it is added after F P Fᵀ, not to P before it",
        lambda c: _F(c) @ (c.P + c.Q) @ _F(c).T,
    ),
    Mistake("the sandwich is the wrong way round: F P Fᵀ, not Fᵀ P F", lambda c: _F(c).T @ c.P @ _F(c) + c.Q),
    Mistake("the product is in the wrong order: F P Fᵀ, not P Fᵀ F", lambda c: c.P @ _F(c).T @ _F(c) + c.Q),
    Mistake("the transpose is missing: F P Fᵀ, not F P F", lambda c: _F(c) @ c.P @ _F(c) + c.Q),
    Mistake(
        "F is missing: the covariance must go through the Jacobian, F P Fᵀ + Q, not P + Q",
        lambda c: c.P + c.Q,
    ),
    Mistake(
        "the covariance ignores the F_jac you were given and uses the unicycle's Jacobian: call F_jac(x, u), "
        "so that the function works for any motion model",
        lambda c: _sandwich(ekf_ref.unicycle_F(c.x, c.u), c),
        lambda c: c.x.shape[0] == 3,
    ),
]


def reference_predict(c: Case):
    """The expected (x⁻, P⁻) of a case."""
    pred = ekf_ref.ekf_predict(c.x, c.P, c.u, c.Q, c.model.f, c.model.F_jac)
    return pred.x, pred.P


def _unpack_pair(out, name: str, what: str):
    if isinstance(out, np.ndarray) or not isinstance(out, (tuple, list)) or len(out) < 2:
        raise CheckFailed(f"{name} must return a pair {what}, got {type(out).__name__} {out!r:.80}")
    return out[0], out[1]


def _check_unchanged(name, c: Case, changed):
    """Report x or P changed in place (``changed`` from :func:`call_on_copies`)."""
    if "x" in changed:
        raise CheckFailed(
            f"{name} changed its input x in place (on {c.label}): work on a copy, or build a new array"
        )
    if "P" in changed:
        raise CheckFailed(
            f"{name} changed its input P in place (on {c.label}), e.g. with `P += Q`: "
            "write `P_pred = F @ P @ F.T + Q` so that the caller's P is left alone"
        )


def check_ekf_predict(candidate: Callable, *, seed: int | None = None, name: str = "ekf_predict") -> None:
    """A learner's ``ekf_predict(x, P, u, Q, f, F_jac) -> (x_pred, P_pred)``."""
    seed = VISIBLE_SEED if seed is None else seed
    cases = predict_cases(seed)
    got, deferred = [], None
    for c in cases:
        n = c.x.shape[0]
        args = {"x": c.x, "P": c.P, "u": c.u, "Q": c.Q, "f": c.model.f, "F_jac": c.model.F_jac}
        try:
            out, changed = call_on_copies(candidate, args, name=name)
            x_out, P_out = _unpack_pair(out, name, "(x_pred, P_pred)")
            if shape_of(x_out) == (n, n) and shape_of(P_out) == (n,):
                raise CheckFailed(
                    f"{name} returned (P_pred, x_pred): return them in the order (x_pred, P_pred)"
                )
            where = f"on {c.label}" + (
                " (it must work for any f and any state size)" if c.model is not UNICYCLE else ""
            )
            x_out = as_result(x_out, (n,), f"{name} (x_pred) {where}", "vector")
            P_out = as_result(P_out, (n, n), f"{name} (P_pred) {where}", "matrix")
        except CheckFailed as exc:
            if c.model is UNICYCLE:
                raise
            # A function that only works for the unicycle: first say what is wrong on the
            # unicycle cases, if anything, since that diagnosis is more useful.
            deferred = exc
            break
        _check_unchanged(name, c, changed)
        got.append((x_out, P_out))
    cases = cases[: len(got)]

    problems = []
    refs = [reference_predict(c) for c in cases]
    bad_x = [k for k, ((gx, _), (rx, _)) in enumerate(zip(got, refs, strict=True)) if not _close(gx, rx)]
    if bad_x:
        k = bad_x[0]
        why = diagnose(
            [g[0] for g in got], [r[0] for r in refs], cases, MEAN_MISTAKES, close=_close, across=True
        )
        problems.append(
            f"x_pred on {cases[k].label}: yours {_vec(got[k][0])}, expected f(x, u) = {_vec(refs[k][0])}"
            + (f" — {why}" if why else "")
        )
    bad_P = [k for k, ((_, gP), (_, rP)) in enumerate(zip(got, refs, strict=True)) if not _close(gP, rP)]
    if bad_P:
        k = bad_P[0]
        why = diagnose(
            [g[1] for g in got], [r[1] for r in refs], cases, COV_MISTAKES, close=_close, across=True
        )
        gP = got[k][1]
        if why is None and np.max(np.abs(gP - gP.T)) > SYMMETRY_TOL * max(1.0, np.max(np.abs(gP))):
            why = "your P_pred is not symmetric: a covariance must equal its transpose (F P Fᵀ + Q is)"
        problems.append(
            f"P_pred on {cases[k].label}: yours {_mat(gP)}, expected F P Fᵀ + Q = {_mat(refs[k][1])}"
            + (f" — {why}" if why else "")
        )
    if problems:
        raise CheckFailed(
            f"{name} is wrong ({len(cases)} cases checked, seed {seed}):\n"
            + "\n".join(f"  {p}" for p in problems)
        )
    if deferred is not None:
        raise deferred
    # A correct covariance is symmetric to rounding; insist on it, as the next step relies on it.
    for (_, gP), c in zip(got, cases, strict=True):
        if np.max(np.abs(gP - gP.T)) > SYMMETRY_TOL * max(1.0, np.max(np.abs(gP))):
            raise CheckFailed(f"{name} on {c.label}: P_pred is not symmetric")
    print(
        f"✓ {name} matches the reference predict on {len(cases)} cases: the lesson's (2.866, 1.5), "
        f"turns across ±180°, a generic nonlinear model and a 4-state linear one (seed {seed})"
    )


# --- predict then update ---------------------------------------------------------------------------


class StepCase(NamedTuple):
    label: str
    x: np.ndarray
    P: np.ndarray
    u: np.ndarray
    z: np.ndarray | None
    Q: np.ndarray
    R: np.ndarray
    landmark: np.ndarray


def _h(lm):
    return lambda s: ekf_ref.range_bearing_h(s, lm)


def _H(lm):
    return lambda s: ekf_ref.range_bearing_H(s, lm)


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
        P = _random_cov(rng, [0.3, 0.3, 0.1])
        Q = _random_cov(rng, [0.05, 0.05, 0.02])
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
                _random_cov(rng, [0.3, 0.3, 0.1]),
                u,
                z,
                _random_cov(rng, [0.05, 0.05, 0.02]),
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


def _step_variant(
    c: StepCase,
    *,
    F_at_pred=False,
    q=1.0,
    lin_at_prior=False,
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
    at = c.x if lin_at_prior else x_pred
    y = flip * (c.z - ekf_ref.range_bearing_h(at, c.landmark))
    if wrap:
        y[1] = ekf_ref.wrap_angle(y[1])
    H = ekf_ref.range_bearing_H(at, c.landmark)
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
        "h and H are evaluated at the state before the move: the update linearizes at the *predicted* state x⁻",
        lin_at_prior=True,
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


def _matches(got, want, with_innovation: bool) -> bool:
    parts = [1] + ([2, 3] if with_innovation and want[2] is not None else [])
    return _pose_close(got[0], want[0]) and all(_close(got[i], want[i]) for i in parts)


def check_ekf_step(
    candidate: Callable, *, seed: int | None = None, name: str = "ekf_step", with_innovation: bool = True
) -> None:
    """A learner's ``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac)`` against :func:`ekf_ref.ekf_step`.

    It must return ``(x_new, P_new, y, S)`` (with ``with_innovation=False``, just the first two);
    ``z=None`` means no sighting this tick and returns the prediction (and ``y = S = None``).
    """
    seed = VISIBLE_SEED if seed is None else seed
    cases = step_cases(seed)
    f, F_jac = ekf_ref.unicycle_f, ekf_ref.unicycle_F
    got = []
    for c in cases:
        h, H_jac = _h(c.landmark), _H(c.landmark)
        args = {"x": c.x, "P": c.P, "u": c.u, "z": c.z, "Q": c.Q, "R": c.R}
        out, changed = call_on_copies(candidate, {**args, "f": f, "h": h, "F_jac": F_jac, "H_jac": H_jac}, name=name)  # fmt: skip
        early = [k for k in ("z", "u", "Q", "R") if k in changed]  # x and P are reported below
        if early:
            raise CheckFailed(
                f"{name} changed its argument {early[0]} in place (on {c.label}), e.g. `y = z` then "
                "`y -= ...` writes into the caller's z: in a loop that corrupts the measurements. "
                "Compute y = z − h(x⁻) as a new array (and S = H P Hᵀ + R without `+=` on R)"
            )
        need = 4 if with_innovation else 2
        if isinstance(out, np.ndarray) or not isinstance(out, (tuple, list)) or len(out) < need:
            what = "(x_new, P_new, y, S)" if with_innovation else "(x_new, P_new)"
            raise CheckFailed(
                f"{name} must return {what}, got {type(out).__name__} {out!r:.80} (on {c.label})"
            )
        x_new = as_result(out[0], (3,), f"{name} (x_new) on {c.label}", "vector")
        P_new = as_result(out[1], (3, 3), f"{name} (P_new) on {c.label}", "matrix")
        y = S = None
        if with_innovation and c.z is not None:
            y = as_result(out[2], (2,), f"{name} (y) on {c.label}", "vector")
            S = as_result(out[3], (2, 2), f"{name} (S) on {c.label}", "matrix")
        elif with_innovation and (out[2] is not None or out[3] is not None):
            raise CheckFailed(f"{name} with z = None (no sighting) must return y = None and S = None")
        if "x" in changed or "P" in changed:
            raise CheckFailed(
                f"{name} changed its input x or P in place (on {c.label}): build new arrays instead"
            )
        got.append((x_new, P_new, y, S))

    refs = []
    for c in cases:
        ref = ekf_ref.ekf_step(c.x, c.P, c.u, c.z, c.Q, c.R, f, _h(c.landmark), F_jac, _H(c.landmark))
        refs.append((ref.x, ref.P, ref.y, ref.S))
    bad = [k for k, (g, r) in enumerate(zip(got, refs, strict=True)) if not _matches(g, r, with_innovation)]
    if bad:
        k = bad[0]
        c, g, r = cases[k], got[k], refs[k]
        matches = lambda g, want: _matches(g, want, with_innovation)  # noqa: E731
        why = diagnose(got, refs, cases, STEP_MISTAKES, close=matches, across=True)
        if why is None and c.z is None:
            why = "with z = None there is nothing to update: return the prediction f(x, u), F P Fᵀ + Q"
        lines = [f"{name} is wrong on {c.label} (seed {seed}):"]
        for i, label in enumerate(("x_new", "P_new", "y", "S")):
            if i >= 2 and (not with_innovation or r[i] is None):
                continue
            if not (_pose_close if i == 0 else _close)(g[i], r[i]):
                show = _vec if i in (0, 2) else _mat
                lines.append(f"  {label}: yours {show(g[i])}, expected {show(r[i])}")
        if why:
            lines.append(f"  likely cause: {why}")
        elif not _close(g[1], g[1].T):
            lines.append(
                "  likely cause: P_new is not symmetric — use the Joseph form (I−KH) P (I−KH)ᵀ + K R Kᵀ"
            )
        else:
            lines.append(
                "  compare each line with y = z − h(x⁻) (bearing wrapped), S = H P⁻ Hᵀ + R, K = P⁻ Hᵀ S⁻¹, "
                "x = x⁻ + K y, P = (I−KH) P⁻ (I−KH)ᵀ + K R Kᵀ, with h, H at x⁻"
            )
        raise CheckFailed("\n".join(lines))
    for (_, P_new, _, _), c in zip(got, cases, strict=True):
        if np.max(np.abs(P_new - P_new.T)) > SYMMETRY_TOL * max(1.0, np.max(np.abs(P_new))):
            raise CheckFailed(
                f"{name} on {c.label}: P_new is not symmetric — use the Joseph form or symmetrize"
            )
    _check_step_uses_its_models(candidate, name, seed)
    print(
        f"✓ {name} matches the reference step on {len(cases) + 1} cases, incl. bearings near ±180° after "
        f"the move, a tick without a sighting and a model that is not the unicycle (seed {seed})"
    )


def _generic_measurement():
    """A made-up smooth measurement of a 3-state (no angle in it), and its Jacobian."""

    def h(s):
        return np.array([s[0] ** 2 + s[1], np.sin(s[2]) + s[0] * s[1]])

    def H_jac(s):
        return np.array([[2 * s[0], 1.0, 0.0], [s[1], s[0], np.cos(s[2])]])

    return h, H_jac


def _check_step_uses_its_models(candidate, name, seed) -> None:
    """One step with a motion and a measurement model that are not the lesson's: a step that calls
    unicycle_f or range_bearing_h itself instead of the functions it is given fails here."""
    rng = np.random.default_rng(seed + 7919)
    model = _smooth_model(rng)
    h, H_jac = _generic_measurement()
    x, u = np.array([0.4, -0.3, 0.2]), np.array([0.5, 0.1])
    P, Q, R = _random_cov(rng, [0.2, 0.2, 0.1]), np.diag([0.01, 0.01, 0.005]), np.diag([0.02, 0.03])
    z = h(model.f(x, u)) + rng.normal(size=2) * [0.1, 0.1]
    label = "a made-up model that is not the unicycle (the f, F_jac, h, H_jac it is given)"
    out = call(candidate, x.copy(), P.copy(), u.copy(), z.copy(), Q.copy(), R.copy(), model.f, h, model.F_jac, H_jac, name=name)  # fmt: skip
    if isinstance(out, np.ndarray) or not isinstance(out, (tuple, list)) or len(out) < 2:
        raise CheckFailed(f"{name} must return (x_new, P_new, ...), got {type(out).__name__} (on {label})")
    g = (as_result(out[0], (3,), f"{name} (x_new) on {label}", "vector"), as_result(out[1], (3, 3), f"{name} (P_new) on {label}", "matrix"))  # fmt: skip
    ref = ekf_ref.ekf_step(x, P, u, z, Q, R, model.f, h, model.F_jac, H_jac)
    if _close(g[0], ref.x) and _close(g[1], ref.P):
        return
    lines = [f"{name} is wrong on {label} (seed {seed}):"]
    lines.append(f"  x_new: yours {_vec(g[0])}, expected {_vec(ref.x)}")
    lines.append(f"  P_new: yours {_mat(g[1])}, expected {_mat(ref.P)}")
    uni = ekf_ref.ekf_predict(x, P, u, Q, ekf_ref.unicycle_f, ekf_ref.unicycle_F)
    ignores = ekf_ref.ekf_update(uni.x, uni.P, z, R, h, H_jac)
    if _close(g[0], ignores.x) and _close(g[1], ignores.P):
        lines.append(
            "  likely cause: the step calls the unicycle itself instead of the f and F_jac it is given "
            "(use f(x, u) and F_jac(x, u), the arguments)"
        )
    else:
        lines.append(
            "  likely cause: the step does not use the model functions it is given (f, F_jac, h, H_jac) "
            "as the arguments say, or hard-codes something of the unicycle or the range-bearing sensor"
        )
    raise CheckFailed("\n".join(lines))
