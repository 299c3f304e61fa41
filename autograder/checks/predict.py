"""Checks of the time update: chapter 1's linear ``kf_predict(x, P, F, Q) -> (x, P)`` and chapter 4's
``ekf_predict(x, P, u, Q, f, F_jac) -> (x_pred, P_pred)``.

A learner's function is compared with :func:`ekf_ref.kf_predict` / :func:`ekf_ref.ekf_predict` at the
lesson's worked example (the cart on a rail; the robot at (2, 1) facing 30°) and at random inputs:
constant-velocity models in one and two dimensions, integer inputs, headings next to ±π, a generic
smooth motion model and a 4-state linear model (so that a function that hard-codes the unicycle or a
3-state shape is caught). When the answer is wrong, the check recomputes it under each classic
mistake (``F P`` for ``F P Fᵀ``, a forgotten or doubled ``Q``, the Jacobian at the predicted state,
``F @ x`` for the mean, an unwrapped heading, ...) and names the one the learner's numbers match.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .common import (
    VISIBLE_SEED,
    CheckFailed,
    as_result,
    call_on_copies,
    call_unchanged,
    failure,
    fmt_matrix,
    fmt_vector,
    is_symmetric,
    poses_close,
    random_spd,
    rounded,
    shape_of,
    unpack_state,
)
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .mistakes import Mistake, diagnose
from .reference_use import RULES

#: The reference is deterministic and exact up to rounding; a correct answer differs from it by
#: ~1e-15, any real mistake by 1e-3 or more.
ATOL = 1e-8
RTOL = 1e-6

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


# --- kf_predict (chapter 1) ---------------------------------------------------------------------------

#: Entries pass if |yours - expected| <= KF_ATOL + KF_RTOL·|expected|. Right formulas agree to ~1e-15;
#: every slip diagnosed here is off by more than 1e-3 at the random inputs used.
KF_ATOL = 1e-8
KF_RTOL = 1e-7


def kf_close(a, b) -> bool:
    """The linear KF checks' comparison (kf_predict, kf_update)."""
    return bool(np.all(np.abs(a - b) <= KF_ATOL + KF_RTOL * np.abs(b)))


# The lesson's cart on a rail: position and velocity, one step of 1 s, measured position only.
CART_DT = 1.0
CART_Q_DENSITY = 0.1
CART_X = np.array([2.0, 1.0])
CART_P = np.diag([0.5**2, 0.3**2])


def random_predict_case(rng: np.random.Generator):
    """(x, P, F, Q) of a constant-velocity model in 1 or 2 dimensions with random dt and q."""
    dims = int(rng.integers(1, 3))
    dt, q = rng.uniform(0.1, 2.0), rng.uniform(0.05, 2.0)
    n = 2 * dims
    return (
        rng.normal(0, 3, n),
        random_spd(rng, n, ridge=0.05),
        ekf_ref.cv_F(dt, dims),
        ekf_ref.cv_Q(dt, q, dims),
    )


class PredictCase(NamedTuple):
    """The inputs of a linear predict: x (n,), P (n, n), F (n, n), Q (n, n)."""

    x: np.ndarray
    P: np.ndarray
    F: np.ndarray
    Q: np.ndarray


def _integer_inputs(c) -> bool:
    return any(np.asarray(v).dtype.kind in "iub" for v in c)


def _truncated(reference: Callable, part: str) -> Mistake:
    """The right ``part`` of the result, cut to whole numbers (what an integer array written into
    keeps), for cases given as integer arrays."""
    return Mistake(
        "the inputs were integer arrays here, and your result was cut to whole numbers: an array made "
        "with np.zeros_like(x) or x.copy() keeps x's integer dtype. Compute with F @ x and F @ P @ F.T + Q, "
        "or start from np.zeros(x.shape)",
        lambda c: np.trunc(getattr(reference(c), part)),
        _integer_inputs,
    )


def _kf_predicted(c: PredictCase):
    return ekf_ref.kf_predict(c.x, c.P, c.F, c.Q)


#: Ways to get the predicted mean x⁻ = F x wrong.
KF_PREDICT_MEAN_MISTAKES = [
    _truncated(_kf_predicted, "x"),
    Mistake("x @ F multiplies by Fᵀ: the mean is x⁻ = F x, `F @ x`", lambda c: c.F.T @ c.x),
    Mistake("x came back unchanged: the mean moves too, x⁻ = F x", lambda c: c.x),
]
#: Ways to get the predicted covariance P⁻ = F P Fᵀ + Q wrong.
KF_PREDICT_COVARIANCE_MISTAKES = [
    _truncated(_kf_predicted, "P"),
    Mistake("Q is missing: P⁻ = F P Fᵀ + Q (the prediction adds doubt)", lambda c: c.F @ c.P @ c.F.T),
    Mistake("this is F P (+ Q): the covariance is sandwiched, P⁻ = F P Fᵀ + Q", lambda c: c.F @ c.P + c.Q),
    Mistake("this is F P without Fᵀ and without Q: P⁻ = F P Fᵀ + Q", lambda c: c.F @ c.P),
    Mistake("this is Fᵀ P F + Q: the transpose goes on the right, F P Fᵀ", lambda c: c.F.T @ c.P @ c.F + c.Q),
    Mistake("this is F P F + Q: the second F must be transposed, F P Fᵀ", lambda c: c.F @ c.P @ c.F + c.Q),
    Mistake(
        "this is P + Q: P must also be carried through the dynamics, F P Fᵀ + Q (and if you wrote "
        "F * P * F.T: `*` multiplies entry by entry, which leaves a diagonal P as it is; use `@`)",
        lambda c: c.P + c.Q,
    ),
    Mistake(
        "`*` multiplies entry by entry: the matrix product is `@`, P⁻ = F @ P @ F.T + Q",
        lambda c: c.F * c.P * c.F.T + c.Q,
    ),
    Mistake(
        "Q is inside the sandwich, F (P + Q) Fᵀ: it is added after, P⁻ = F P Fᵀ + Q",
        lambda c: c.F @ (c.P + c.Q) @ c.F.T,
    ),
    Mistake("Q is added twice", lambda c: c.F @ c.P @ c.F.T + 2 * c.Q),
]
#: What to say of a wrong predict that no mistake explains: x, an asymmetric P, P.
KF_PREDICT_TEXTS = (
    "the predicted mean is x⁻ = F x",
    "P⁻ is not symmetric, and a covariance always is: F P Fᵀ + Q is symmetric when P and Q are",
    "P⁻ = F P Fᵀ + Q",
)


def kf_verdict(name: str, label: str, case, got, ref, mean_mistakes, covariance_mistakes, texts) -> None:
    """Raise if a linear filter step's ``got`` = (x, P) is not the reference's ``ref``: the wrong part
    (x first), yours and the expected, and the mistake that explains it; ``texts``: what to say
    without one, (for x, for an asymmetric P, for P)."""
    x_new, P_new = got
    if kf_close(x_new, ref.x) and kf_close(P_new, ref.P):
        return
    if not kf_close(x_new, ref.x):
        wrong, got, want = "x", x_new, ref.x
        hint = diagnose(got, want, case, mean_mistakes, close=kf_close) or texts[0]
    else:
        wrong, got, want = "P", P_new, ref.P
        hint = diagnose(got, want, case, covariance_mistakes, close=kf_close)
        hint = hint or (texts[1] if not is_symmetric(got) else texts[2])
    raise failure(
        f"{name} is wrong on {label}: {hint}", f"{wrong} = {rounded(got)}, expected {rounded(want)}"
    )


def check_kf_predict(candidate: Callable, *, seed: int | None = None, name: str = "kf_predict") -> None:
    """A learner's ``kf_predict(x, P, F, Q) -> (x, P)``: the lesson's cart, then random CV models."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    F0, Q0 = ekf_ref.cv_F(CART_DT), ekf_ref.cv_Q(CART_DT, CART_Q_DENSITY)
    cases = [("the lesson's cart", (CART_X, CART_P, F0, Q0))]
    cases += [(f"random case {k} (seed {seed})", random_predict_case(rng)) for k in range(1, 13)]
    # x, P and F typed as whole numbers, as a learner might: the result must not be truncated
    ints = (np.array([0, 1]), np.array([[2, 1], [1, 1]]), np.array([[1, 1], [0, 1]]), Q0)
    cases.append(("integer inputs (x, P and F given as int arrays)", ints))
    for label, (x, P, F, Q) in cases:
        out = call_unchanged(candidate, name, (x, P, F, Q), ("x", "P", "F", "Q"), RULES["check_kf_predict"])
        x_new, P_new = unpack_state(out, x.shape[0], name)
        ref = ekf_ref.kf_predict(x, P, F, Q)
        kf_verdict(
            name, label, PredictCase(x, P, F, Q), (x_new, P_new), ref, KF_PREDICT_MEAN_MISTAKES,
            KF_PREDICT_COVARIANCE_MISTAKES, KF_PREDICT_TEXTS,
        )  # fmt: skip
        if not is_symmetric(P_new):
            raise CheckFailed(f"{name} on {label}: P is not symmetric")
    print(
        f"✓ {name} matches x⁻ = F x, P⁻ = F P Fᵀ + Q on the lesson's cart, 12 random models and integer inputs (seed {seed})"
    )


# --- ekf_predict (chapter 4) --------------------------------------------------------------------------


class Model(NamedTuple):
    """A motion model handed to the learner: f, its Jacobian, and f without heading wrap (or None)."""

    label: str
    f: Callable
    F_jac: Callable
    f_unwrapped: Callable | None


def _unicycle_unwrapped(x, u):
    return np.array([x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), x[2] + u[1]])


UNICYCLE = Model("the unicycle", ekf_ref.unicycle_f, ekf_ref.unicycle_F, _unicycle_unwrapped)


def smooth_model(rng: np.random.Generator) -> Model:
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
                label,
                x,
                random_spd(rng, 3, [0.3, 0.3, 0.2]),
                u,
                random_spd(rng, 3, [0.05, 0.05, 0.02]),
                UNICYCLE,
            )
        )
    smooth = smooth_model(rng)
    cases.append(
        Case(
            f"{smooth.label}",
            rng.uniform(-1, 1, 3),
            random_spd(rng, 3, [0.3, 0.3, 0.3]),
            np.array([rng.uniform(0.5, 1.5), rng.uniform(-0.5, 0.5)]),
            random_spd(rng, 3, [0.05, 0.05, 0.05]),
            smooth,
        )
    )
    lin = _linear_model()
    cases.append(
        Case(
            lin.label,
            rng.normal(size=4),
            random_spd(rng, 4, [0.5, 0.5, 0.3, 0.3]),
            np.zeros(2),
            ekf_ref.cv_Q(0.5, 0.2, 2),
            lin,
        )
    )
    return cases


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
    if len(out) != 2:  # the exercise asks for the pair
        raise CheckFailed(
            f"{name} must return a pair {what}, got a {type(out).__name__} of {len(out)} items: return exactly "
            "the two (the code that uses it unpacks two)"
        )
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
            out, changed = call_on_copies(candidate, args, name=name, forbid=RULES["check_ekf_predict"])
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
            (
                f"x_pred is wrong on {cases[k].label}" + (f": {why}" if why else ": x_pred = f(x, u)"),
                f"x_pred on {cases[k].label}: yours {fmt_vector(got[k][0])}, expected f(x, u) = "
                f"{fmt_vector(refs[k][0])}",
            )
        )
    bad_P = [k for k, ((_, gP), (_, rP)) in enumerate(zip(got, refs, strict=True)) if not _close(gP, rP)]
    if bad_P:
        k = bad_P[0]
        why = diagnose(
            [g[1] for g in got], [r[1] for r in refs], cases, COV_MISTAKES, close=_close, across=True
        )
        gP = got[k][1]
        if why is None and not is_symmetric(gP):
            why = "your P_pred is not symmetric: a covariance must equal its transpose (F P Fᵀ + Q is)"
        problems.append(
            (
                f"P_pred is wrong on {cases[k].label}" + (f": {why}" if why else ": P_pred = F P Fᵀ + Q"),
                f"P_pred on {cases[k].label}: yours {fmt_matrix(gP)}, expected F P Fᵀ + Q = "
                f"{fmt_matrix(refs[k][1])}",
            )
        )
    if problems:
        raise failure(
            f"{name}: " + "; ".join(p[0] for p in problems),
            f"{len(cases)} cases checked (seed {seed}):",
            *(f"  {p[1]}" for p in problems),
        )
    if deferred is not None:
        raise deferred
    # A correct covariance is symmetric to rounding; insist on it, as the next step relies on it.
    for (_, gP), c in zip(got, cases, strict=True):
        if not is_symmetric(gP):
            raise CheckFailed(f"{name} on {c.label}: P_pred is not symmetric")
    print(
        f"✓ {name} matches the reference predict on {len(cases)} cases: the lesson's (2.866, 1.5), "
        f"turns across ±180°, a generic nonlinear model and a 4-state linear one (seed {seed})"
    )
