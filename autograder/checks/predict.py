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

from ..kernel.callbacks import build
from ..kernel.gate import unpack_state
from ..wire import Callback
from .common import filter_shape_hint, is_symmetric, lowest_dtype, random_spd
from .kit import Answer, Case, Compare, Condition, FunctionCheck, Tol, check
from .mistakes import Mistake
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


# --- kf_predict (chapter 1) ---------------------------------------------------------------------------

#: Entries pass if |yours - expected| <= KF_ATOL + KF_RTOL·|expected|. Right formulas agree to ~1e-15;
#: every slip diagnosed here is off by more than 1e-3 at the random inputs used.
KF_ATOL = 1e-8
KF_RTOL = 1e-7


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


KF_TOL = Tol(KF_ATOL, KF_RTOL)


def _symmetric_P(index: int, what: str = "P") -> Condition:
    """A right answer's covariance (part ``index``) is symmetric: the next step relies on it."""
    return Condition(
        lambda a, c: is_symmetric(a.parts[index], dtype=a.dtype),
        lambda name, label: f"{name} on {label}: {what} is not symmetric",
    )


def state_answer(value, case: Case, name: str) -> Answer:
    """The gate of a linear filter step: the pair (x, P) of the case's size."""
    n = np.asarray(case.args[0]).shape[0]
    x, P = unpack_state(value, n, name)
    return Answer((x, P), lowest_dtype(value))


def kf_predict_cases(seed: int) -> list[Case]:
    """The lesson's cart, 12 random constant-velocity models, and integer inputs."""
    rng = np.random.default_rng(seed)
    F0, Q0 = ekf_ref.cv_F(CART_DT), ekf_ref.cv_Q(CART_DT, CART_Q_DENSITY)
    cases = [("the lesson's cart", (CART_X, CART_P, F0, Q0))]
    cases += [(f"random case {k} (seed {seed})", random_predict_case(rng)) for k in range(1, 13)]
    # x, P and F typed as whole numbers, as a learner might: the result must not be truncated
    ints = (np.array([0, 1]), np.array([[2, 1], [1, 1]]), np.array([[1, 1], [0, 1]]), Q0)
    cases.append(("integer inputs (x, P and F given as int arrays)", ints))
    return [Case(label, args, PredictCase(*args)) for label, args in cases]


KF_PREDICT = FunctionCheck(
    function="kf_predict",
    params=("x", "P", "F", "Q"),
    cases=kf_predict_cases,
    reference=lambda c: tuple(ekf_ref.kf_predict(c.x, c.P, c.F, c.Q)),
    output=state_answer,
    compare=(
        Compare(0, "x", KF_TOL, KF_PREDICT_MEAN_MISTAKES, KF_PREDICT_TEXTS[0]),
        Compare(
            1,
            "P",
            KF_TOL,
            KF_PREDICT_COVARIANCE_MISTAKES,
            lambda got, _: KF_PREDICT_TEXTS[2 - (not is_symmetric(got))],
        ),
    ),
    conditions=(_symmetric_P(1),),
    rule=RULES["check_kf_predict"],
    on_error=filter_shape_hint,
    success="{name} matches x⁻ = F x, P⁻ = F P Fᵀ + Q on the lesson's cart, 12 random models and integer inputs (seed {seed})",
)
check_kf_predict = check("check_kf_predict")(KF_PREDICT)


# --- ekf_predict (chapter 4) --------------------------------------------------------------------------


class Model(NamedTuple):
    """A motion model handed to the learner: its ``label``, ``f`` and its Jacobian ``F_jac`` as
    :class:`~autograder.wire.Callback` descriptions (what is sent), and f without the heading's wrap
    (or None)."""

    label: str
    f: Callback
    F_jac: Callback
    f_unwrapped: Callable | None

    @property
    def functions(self) -> tuple[Callable, Callable]:
        """f and F_jac as the judge computes with them."""
        return build(self.f), build(self.F_jac)


def _unicycle_unwrapped(x, u):
    return np.array([x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), x[2] + u[1]])


UNICYCLE = Model("the unicycle", Callback("unicycle_f"), Callback("unicycle_F"), _unicycle_unwrapped)


def smooth_model(rng: np.random.Generator) -> Model:
    """A made-up nonlinear 3-state motion model with random coefficients, and its Jacobian."""
    a, b = (float(v) for v in rng.uniform(0.3, 0.9, 2))
    return Model(
        "a generic nonlinear 3-state model",
        Callback("smooth_f", a=a, b=b),
        Callback("smooth_F", a=a, b=b),
        None,
    )


def _linear_model() -> Model:
    """A 4-state constant-velocity model (x⁻ = F x): the EKF predict must reduce to the KF's."""
    F = ekf_ref.cv_F(0.5, 2)
    return Model(
        "a linear 4-state constant-velocity model", Callback("linear_f", F=F), Callback("linear_F", F=F), None
    )


class Step(NamedTuple):
    """One predict a check tries: the state, the control, the noise and the model (with its
    functions built, for the reference and the mistakes)."""

    label: str
    x: np.ndarray
    P: np.ndarray
    u: np.ndarray
    Q: np.ndarray
    model: Model
    f: Callable
    F_jac: Callable


def _step(label, x, P, u, Q, model: Model) -> Step:
    return Step(label, x, P, u, Q, model, *model.functions)


def predict_cases(seed: int, n_random: int = N_RANDOM) -> list[Step]:
    """The lesson's case, random unicycle cases (a third turning across ±π), and two generic models."""
    rng = np.random.default_rng(seed)
    cases = [
        _step("the lesson's pose (2, 1, 30°) with v = 1", LESSON_X, LESSON_P, LESSON_U, LESSON_Q, UNICYCLE)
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
        P, Q = random_spd(rng, 3, [0.3, 0.3, 0.2]), random_spd(rng, 3, [0.05, 0.05, 0.02])
        cases.append(_step(label, x, P, u, Q, UNICYCLE))
    smooth = smooth_model(rng)
    x, P = rng.uniform(-1, 1, 3), random_spd(rng, 3, [0.3, 0.3, 0.3])
    u = np.array([rng.uniform(0.5, 1.5), rng.uniform(-0.5, 0.5)])
    cases.append(_step(smooth.label, x, P, u, random_spd(rng, 3, [0.05, 0.05, 0.05]), smooth))
    lin = _linear_model()
    x, P = rng.normal(size=4), random_spd(rng, 4, [0.5, 0.5, 0.3, 0.3])
    cases.append(_step(lin.label, x, P, np.zeros(2), ekf_ref.cv_Q(0.5, 0.2, 2), lin))
    return cases


def _unicycle_by_hand(c: Step, wrap: bool):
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
        lambda c: c.F_jac(c.x, c.u) @ c.x,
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


def _F(c: Step, at=None):
    return np.asarray(c.F_jac(c.x if at is None else at, c.u), dtype=float)


def _sandwich(F, c: Step):
    return F @ c.P @ F.T + c.Q


#: Ways to get the predicted covariance wrong: each gives P⁻ from the case.
COV_MISTAKES = [
    Mistake(
        "F is evaluated at the predicted state f(x, u) instead of the current estimate x: "
        "compute F = F_jac(x, u) before moving the mean",
        lambda c: _sandwich(_F(c, c.f(c.x, c.u)), c),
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
        "`*` multiplies entry by entry: the matrix product is `@`, P_pred = F @ P @ F.T + Q",
        lambda c: _F(c) * c.P * _F(c).T + c.Q,
    ),
    Mistake(
        "only Q's diagonal is added (`Q * np.eye(n)` keeps the diagonal entry by entry): add Q whole, "
        "F P Fᵀ + Q",
        lambda c: _sandwich(_F(c), c) - c.Q + c.Q * np.eye(c.Q.shape[0]),
        lambda c: bool(np.any(c.Q - np.diag(np.diag(c.Q)))),
    ),
    Mistake(
        "the covariance ignores the F_jac you were given and uses the unicycle's Jacobian: call F_jac(x, u), "
        "so that the function works for any motion model",
        lambda c: _sandwich(ekf_ref.unicycle_F(c.x, c.u), c),
        lambda c: c.x.shape[0] == 3,
    ),
]


def reference_predict(c: Step) -> tuple:
    """The expected (x⁻, P⁻) of a case."""
    pred = ekf_ref.ekf_predict(c.x, c.P, c.u, c.Q, c.f, c.F_jac)
    return pred.x, pred.P


def _predicted(value, case: Case, name: str) -> Answer:
    c, n = case.data, case.data.x.shape[0]
    where = f" on {c.label}" + (
        " (it must work for any f and any state size)" if c.model is not UNICYCLE else ""
    )
    x, P = unpack_state(value, n, name, ("x_pred", "P_pred"), where)
    return Answer((x, P), lowest_dtype(value))


PREDICT_TOL = Tol(ATOL, RTOL)

EKF_PREDICT = FunctionCheck(
    function="ekf_predict",
    params=("x", "P", "u", "Q", "f", "F_jac"),
    cases=lambda seed: [
        Case(c.label, (c.x, c.P, c.u, c.Q, c.model.f, c.model.F_jac), c) for c in predict_cases(seed)
    ],
    reference=reference_predict,
    output=_predicted,
    compare=(
        Compare(0, "x_pred", PREDICT_TOL, MEAN_MISTAKES, "x_pred = f(x, u)"),
        Compare(
            1,
            "P_pred",
            PREDICT_TOL,
            COV_MISTAKES,
            lambda got, _: (
                "your P_pred is not symmetric: a covariance must equal its transpose (F P Fᵀ + Q is)"
                if not is_symmetric(got)
                else "P_pred = F P Fᵀ + Q"
            ),
        ),
    ),
    conditions=(_symmetric_P(1, "P_pred"),),
    rule=RULES["check_ekf_predict"],
    in_place={
        "P": "e.g. with `P += Q`: write `P_pred = F @ P @ F.T + Q` so that the caller's P is left alone"
    },
    success="{name} matches the reference predict on {n} cases: the lesson's (2.866, 1.5), turns across "
    "±180°, a generic nonlinear model and a 4-state linear one (seed {seed})",
)
check_ekf_predict = check("check_ekf_predict")(EKF_PREDICT)
