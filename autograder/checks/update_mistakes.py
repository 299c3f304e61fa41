"""The classic mistakes of a measurement update and its gain, as catalogues over the update's inputs.

A case holds what an update is given (:class:`UpdateCase` for the linear one, :class:`Linearized`
for the EKF's, :class:`ScalarUpdate` for one bearing) and derives what the right update computes
from it (y, S, K). The three share the names ``x, P, z, H, R, y, S, K, eye`` (a scalar update's are
1 × 1 arrays), so the catalogue of the gain, of the mean and of the covariance serves every check
of an update-like function: chapter 1's ``kf_update``, chapter 5's scalar and EKF updates, chapter
6's ``ekf_step`` (:mod:`.step`, on the predicted state) and chapter 10's ``kalman_gain`` all get all
of it (the same mistake gets the same diagnosis wherever it can be made), and
:meth:`.mistakes.Mistake.then` carries a wrong gain on to the mean it gives. Where a chapter's
wording is its own (chapter 10's "S is multiplied, not inverted"), its list comes first and the
others' mistakes follow it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .mistakes import Mistake

# --- the linear update (chapter 1) and its gain (chapter 10) ------------------------------------------


def _innovation_covariance(case) -> np.ndarray:
    """S = H P Hᵀ + R of an update case (a linear one or the scalar one)."""
    return case.H @ case.P @ case.H.T + case.R


def _gain(case) -> np.ndarray:
    """K = P Hᵀ S⁻¹ of an update case."""
    return case.P @ case.H.T @ np.linalg.inv(case.S)


class UpdateCase(NamedTuple):
    """The inputs of a linear update, x (n,), P (n, n), z (m,), H (m, n), R (m, m), and what the
    right update derives from them: the innovation y, its covariance S and the gain K. (A gain alone
    has no x or z: they are None there.)"""

    x: np.ndarray | None
    P: np.ndarray
    z: np.ndarray | None
    H: np.ndarray
    R: np.ndarray

    @property
    def y(self) -> np.ndarray:
        return self.z - self.H @ self.x

    S = property(_innovation_covariance)
    K = property(_gain)

    @property
    def eye(self) -> np.ndarray:
        return np.eye(self.H.shape[1])


def _square(c: UpdateCase) -> bool:
    """As many measurements as states: only then can S⁻¹ stand on the wrong side of the gain."""
    return c.H.shape[0] == c.H.shape[1]


#: Three wrong gains chapter 10's list shares with chapter 1's (chapter 10 words the others itself).
GAIN_WITHOUT_P = Mistake("the gain has no P: K = P Hᵀ S⁻¹", lambda c: c.H.T @ np.linalg.inv(c.S))
GAIN_S_INV_P_HT = Mistake(
    "this gain is S⁻¹ P Hᵀ: S⁻¹ goes on the right, K = P Hᵀ S⁻¹",
    lambda c: np.linalg.inv(c.S) @ c.P @ c.H.T,
    _square,
)
GAIN_DIVIDED_BY_S = Mistake(
    "P Hᵀ / S divides entry by entry; a matrix is inverted with np.linalg.solve or inv",
    lambda c: c.P @ c.H.T / c.S,
    _square,
)
GAIN_ENTRYWISE_INVERSE = Mistake(
    "S was inverted entry by entry (1/S) instead of as a matrix", lambda c: c.P @ c.H.T / np.diag(c.S)
)


def _gain_with_R(scale: float):
    return lambda c: c.P @ c.H.T @ np.linalg.inv(c.H @ c.P @ c.H.T + scale * c.R)


#: R scaled in S (R/10, 10 R, ...), named by the factor.
R_SCALED = [
    Mistake(f"S has {text} where it needs R: S = H P Hᵀ + R, with R as the sensor gives it", _gain_with_R(k))
    for k, text in (
        (0.1, "R/10"),
        (10.0, "10 R"),
        (0.01, "R/100"),
        (100.0, "100 R"),
        (0.5, "R/2"),
        (2.0, "2 R"),
    )
]


def _alike_or_blown_up(got, alt) -> bool:
    """``got`` is ``alt`` (relatively) where ``alt`` is a sensible number, and huge where ``alt`` is
    huge: 1/S of an entry of S that is zero but for rounding (a range-bearing S with P = σ² I) is
    rounding noise, ±1e17 in any order of computation."""
    got, alt = np.asarray(got, dtype=float), np.asarray(alt, dtype=float)
    if got.shape != alt.shape:
        return False
    huge = ~np.isfinite(alt) | (np.abs(alt) > 1e8)
    return bool(np.all(np.abs(got[huge]) > 1e8) and np.allclose(got[~huge], alt[~huge], rtol=1e-6, atol=1e-9))


#: Only the first entry of S used, as if S were 1 × 1 (``P @ H.T / S[0, 0]``; right when it is).
GAIN_S_00 = Mistake(
    "only S[0, 0] is used, as if S were 1 × 1: with m measurements S is m × m, and K = P Hᵀ S⁻¹ needs "
    "all of it (np.linalg.inv(S) or np.linalg.solve)",
    lambda c: c.P @ c.H.T / c.S[0, 0],
)
#: ``P @ H.T @ (1/S)``: every entry of S inverted on its own, then multiplied as a matrix (right for
#: a 1 × 1 S).
GAIN_RECIPROCAL_S = Mistake(
    "1/S inverts S entry by entry (P Hᵀ @ (1/S)): 1/S is not the matrix inverse S⁻¹ unless S is 1 × 1; "
    "use np.linalg.inv(S) or np.linalg.solve",
    lambda c: c.P @ c.H.T @ (1 / c.S),
    close=_alike_or_blown_up,
)
#: R inverted where S belongs (``P @ H.T @ inv(R)``, ``P * H / R``): the gain weighs the prediction's
#: doubt against the sensor's, S = H P Hᵀ + R holds both.
GAIN_R_FOR_S = Mistake(
    "R is used where S belongs: the gain divides by the innovation covariance S = H P Hᵀ + R, the "
    "prediction's doubt and the sensor's together, not by R alone: K = P Hᵀ S⁻¹",
    lambda c: c.P @ c.H.T @ np.linalg.inv(c.R),
)
#: ``solve(S, H @ P).reshape(n, m)`` for its transpose: the same entries, read in another order
#: (the same matrix only when there is one measurement).
GAIN_RESHAPED = Mistake(
    "`.reshape(n, m)` is not a transpose: it keeps the entries of solve(S, H P) in their order and "
    "cuts them into rows again; K = np.linalg.solve(S, H @ P).T",
    lambda c: np.linalg.solve(c.S, c.H @ c.P).reshape(c.P.shape[0], c.S.shape[0]),
    lambda c: c.S.shape[0] > 1,
)
#: Ways to get the gain K = P Hᵀ S⁻¹ wrong, as chapter 1 names them.
KF_GAIN_MISTAKES = [
    Mistake("K = P Hᵀ S: S must be inverted, K = P Hᵀ S⁻¹", lambda c: c.P @ c.H.T @ c.S),
    Mistake("R is missing from S: S = H P Hᵀ + R", lambda c: c.P @ c.H.T @ np.linalg.inv(c.H @ c.P @ c.H.T)),
    GAIN_R_FOR_S,
    *R_SCALED,
    GAIN_WITHOUT_P,
    Mistake(
        "this gain is S⁻¹ H P, which is Kᵀ: S⁻¹ goes on the right, K = P Hᵀ S⁻¹ "
        "(with np.linalg.solve(S, H @ P), don't forget the final .T)",
        lambda c: np.linalg.inv(c.S) @ c.H @ c.P,
        _square,
    ),
    GAIN_S_INV_P_HT,
    GAIN_DIVIDED_BY_S,
    GAIN_ENTRYWISE_INVERSE,
    GAIN_S_00,
    GAIN_RECIPROCAL_S,
    GAIN_RESHAPED,
]


def innovation_mistakes(innovation: str) -> list[Mistake]:
    """The mean's mistakes once the gain is right, for an innovation written ``innovation``
    (``"z − H x̂⁻"`` in the linear update, ``"z − h(x̂⁻)"`` in the EKF's)."""
    return [
        Mistake(f"the correction has the wrong sign: x̂ = x̂⁻ + K ({innovation})", lambda c: c.x - c.K @ c.y),
        Mistake(
            f"the innovation is {innovation}, measurement minus predicted measurement, not z alone",
            lambda c: c.x + c.K @ c.z,
        ),
        Mistake("x came back unchanged: the update moves the estimate by K y", lambda c: c.x),
    ]


#: Ways to get the posterior mean x̂ = x̂⁻ + K (z − H x̂⁻) wrong: every wrong gain, then the rest.
KF_UPDATE_MEAN_MISTAKES = [
    m.then(lambda c, K: c.x + K @ c.y) for m in KF_GAIN_MISTAKES
] + innovation_mistakes("z − H x̂⁻")
#: Two covariance slips chapter 5's list shares with chapter 1's (chapter 5 words the others itself).
COVARIANCE_ORDER = Mistake(
    "this is P (I − K H): the order matters, P = (I − K H) P⁻", lambda c: c.P @ (c.eye - c.K @ c.H)
)
COVARIANCE_TWICE = Mistake(
    "this is twice the answer: symmetrizing is (P + Pᵀ) / 2, with the halving",
    lambda c: 2 * (c.eye - c.K @ c.H) @ c.P,
)
#: Ways to get the posterior covariance P = (I − K H) P⁻ wrong.
KF_UPDATE_COVARIANCE_MISTAKES = [
    Mistake(
        "this is (I + K H) P: the update removes uncertainty, P = (I − K H) P⁻",
        lambda c: (c.eye + c.K @ c.H) @ c.P,
    ),
    Mistake("P came back unchanged: a measurement shrinks the uncertainty, P = (I − K H) P⁻", lambda c: c.P),
    COVARIANCE_ORDER,
    Mistake(
        "this is (I − K H) P (I − K H)ᵀ without the + K R Kᵀ of the Joseph form",
        lambda c: (c.eye - c.K @ c.H) @ c.P @ (c.eye - c.K @ c.H).T,
    ),
    Mistake("this is P − K H: the covariance is (I − K H) P⁻, P − K H P⁻", lambda c: c.P - c.K @ c.H),
    COVARIANCE_TWICE,
]

#: Ways to get the gain K = P Hᵀ S⁻¹ wrong, over an UpdateCase (P, H, R): chapter 10's words for the
#: four it names first, then the rest of chapter 1's (a gain without P, S⁻¹ P Hᵀ, P Hᵀ / S, R scaled,
#: S[0, 0] alone, 1/S).
GAIN_MISTAKES = [
    Mistake("R is missing from S = H P Hᵀ + R", lambda c: c.P @ c.H.T @ np.linalg.inv(c.H @ c.P @ c.H.T)),
    GAIN_R_FOR_S,
    Mistake("S is multiplied, not inverted: K = P Hᵀ S⁻¹", lambda c: c.P @ c.H.T @ c.S),
    GAIN_ENTRYWISE_INVERSE,
    Mistake(
        "S⁻¹ is on the wrong side: K = P Hᵀ S⁻¹",
        lambda c: np.linalg.inv(c.S) @ c.H @ c.P,
        _square,
    ),
    GAIN_WITHOUT_P,
    GAIN_S_INV_P_HT,
    GAIN_DIVIDED_BY_S,
    *R_SCALED,
    GAIN_S_00,
    GAIN_RECIPROCAL_S,
    GAIN_RESHAPED,
]


# --- the scalar update of one bearing (chapter 5) -----------------------------------------------------


class ScalarUpdate(NamedTuple):
    """A scalar update's inputs as 1 × 1 arrays (``of`` builds one from the six numbers), so the
    linear update's catalogue applies to it; the innovation y is the *wrapped* bearing difference."""

    x: np.ndarray
    P: np.ndarray
    z: np.ndarray
    z_pred: np.ndarray
    H: np.ndarray
    R: np.ndarray

    @classmethod
    def of(cls, x, P, z, z_pred, H, R) -> ScalarUpdate:
        v, m = (lambda a: np.array([float(a)])), (lambda a: np.array([[float(a)]]))
        return cls(v(x), m(P), v(z), v(z_pred), m(H), m(R))

    @property
    def y_raw(self) -> np.ndarray:
        return self.z - self.z_pred

    @property
    def y(self) -> np.ndarray:
        return np.atleast_1d(ekf_ref.wrap_angle(self.y_raw))

    S = property(_innovation_covariance)
    K = property(_gain)

    @property
    def eye(self) -> np.ndarray:
        return np.eye(1)


def _crosses(c) -> bool:
    """Whether a case's angle innovation leaves (−π, π] before it is wrapped."""
    return bool(np.any(np.abs(c.y_raw[_angles(c)]) > np.pi))


def _angles(c) -> slice:
    """The angular entries of an innovation: the scalar update's one, the bearings of [r, φ, ...]."""
    return slice(None) if isinstance(c, ScalarUpdate) else slice(1, None, 2)


def _wrapped_as(c, rule) -> np.ndarray:
    """The innovation with its angles wrapped by ``rule`` (the others as they are)."""
    y = np.array(c.y_raw, dtype=float)
    y[_angles(c)] = rule(y[_angles(c)])
    return y


def lower_only(a):
    """Angles wrapped below −π only (what a wrap written for one side of ±π gives)."""
    return np.where(a < -np.pi, a + 2 * np.pi, a)


def upper_only(a):
    """Angles wrapped above +π only."""
    return np.where(a > np.pi, a - 2 * np.pi, a)


def wrap_mistakes(unwrapped: str, mod: str, one_side: str) -> list[Mistake]:
    """The wraps of an angle innovation gone wrong, as the mean they give (``x + K y`` with that y):
    none at all, into [0, 2π) with np.mod, and on one side of ±π only (each side; the hint names
    it ``one_side``). Over any case with ``x, K, y_raw`` (UpdateCase has no angle: none applies)."""
    return [
        Mistake(unwrapped, lambda c: c.x + c.K @ c.y_raw, _crosses),
        Mistake(mod, lambda c: c.x + c.K @ _wrapped_as(c, lambda a: np.mod(a, 2 * np.pi))),
        Mistake(one_side, lambda c: c.x + c.K @ _wrapped_as(c, lower_only), _crosses),
        Mistake(one_side, lambda c: c.x + c.K @ _wrapped_as(c, upper_only), _crosses),
    ]


#: Ways to get x_new wrong (compared to 1e-6): the wraps, then every wrong gain, then the rest.
SCALAR_MEAN_MISTAKES = [
    *wrap_mistakes(
        "the innovation z − z_pred lies outside (−π, π] at a bearing across ±π and must be wrapped: "
        "subtract 2π above π, add 2π below −π (angle-wrap bug)",
        "np.mod wraps the innovation into [0, 2π): a small negative surprise becomes almost 2π; wrap into "
        "(−π, π] (ekf_ref.wrap_angle)",
        "the innovation z − z_pred must be wrapped at both ends: subtract 2π above π, add 2π below −π "
        "(angle-wrap bug; yours handles one side only?)",
    ),
    Mistake(
        "the innovation has the wrong sign: y = z − z_pred, measurement minus prediction",
        lambda c: c.x - c.K @ c.y,
    ),
    *(m.then(lambda c, K: c.x + K @ c.y) for m in KF_GAIN_MISTAKES),
    *innovation_mistakes("z − z_pred")[1:],
]
#: Ways to get K wrong (compared to 1e-9): the scalar's own words first, then every wrong gain.
SCALAR_GAIN_MISTAKES = [
    Mistake("K = P·H / S: the Jacobian entry H belongs in the numerator", lambda c: c.P / c.S),
    *KF_GAIN_MISTAKES,
]

# --- the EKF update of a range-bearing sighting (chapter 5) -------------------------------------------


class Linearized(NamedTuple):
    """An EKF update's inputs: x (n,), P (n, n), z (m,), R (m, m), h and H_jac; and what the right
    update derives from them: H = H_jac(x), the innovation y (bearing wrapped), S and the gain K. These
    are :class:`UpdateCase`'s names, so a catalogue over those applies to an EKF update unchanged."""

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
    def y_raw(self) -> np.ndarray:
        """The innovation before any wrap, z − h(x)."""
        return self.z - self.h(self.x)

    @property
    def y(self) -> np.ndarray:
        return ekf_ref.ekf_update(*self, ekf_ref.range_bearing_residual).y

    @property
    def S(self) -> np.ndarray:
        return ekf_ref.ekf_update(*self, ekf_ref.range_bearing_residual).S

    @property
    def K(self) -> np.ndarray:
        return ekf_ref.ekf_update(*self, ekf_ref.range_bearing_residual).K

    @property
    def eye(self) -> np.ndarray:
        return np.eye(self.P.shape[0])


def _mod_text(c) -> str:
    """np.mod's hint, quoting the innovation it made at the first case where it moved one (``c``: one
    case, or the sequence of them an ``across`` diagnosis passes)."""
    cases = list(c) if isinstance(c, (list, tuple)) and not hasattr(c, "_fields") else [c]
    moved = [k for k in cases if not np.allclose(np.mod(k.y_raw[1::2], 2 * np.pi), k.y[1::2])] or cases
    first = moved[0]
    return (
        f"the bearing innovation came out as {float(np.mod(first.y_raw[1], 2 * np.pi)):+.3f} rad: "
        "np.mod wraps into [0, 2π), so a small negative surprise becomes almost 2π; wrap into (−π, π] "
        "(ekf_ref.wrap_angle)"
    )


#: Ways to get the EKF update's mean wrong (compared to 1e-6): the wraps, every wrong gain, the rest.
EKF_UPDATE_MEAN_MISTAKES = [
    *wrap_mistakes(
        "the bearing innovation must be wrapped into (−π, π] (angle-wrap bug)",
        _mod_text,
        "the bearing innovation must be wrapped at both ends of ±π: yours handles one side only "
        "(angle-wrap bug): subtract 2π above π, add 2π below −π",
    ),
    *(m.then(lambda c, K: c.x + K @ c.y) for m in KF_GAIN_MISTAKES),
    *innovation_mistakes("z − h(x̂⁻)"),
]


#: Ways to get the covariance update wrong once the mean (so S and K) is right: chapter 5's words,
#: then the rest of chapter 1's.
def _H_at_updated(joseph: bool) -> Callable:
    """P⁺ with H taken again at the updated mean (K, the mean and the rest right), in the simple
    form (I − K H) P or the Joseph form."""

    def compute(c) -> np.ndarray:
        A = c.eye - c.K @ np.asarray(c.H_jac(c.x + c.K @ c.y), dtype=float)
        return A @ c.P @ A.T + c.K @ c.R @ c.K.T if joseph else A @ c.P

    return compute


H_AT_UPDATED = (
    "H is taken again at the updated x for P_new: the whole update uses the one H = H_jac(x̂⁻) at the "
    "predicted state, the one the gain was computed with"
)


EKF_UPDATE_COVARIANCE_MISTAKES = [
    Mistake("the sign in (I − K H) is flipped: P⁺ = (I − K H) P", lambda c: (c.eye + c.K @ c.H) @ c.P),
    *(Mistake(H_AT_UPDATED, _H_at_updated(j), lambda c: hasattr(c, "H_jac")) for j in (False, True)),
    Mistake(
        "the Joseph form is missing its + K R Kᵀ term",
        lambda c: (c.eye - c.K @ c.H) @ c.P @ (c.eye - c.K @ c.H).T,
    ),
    Mistake(
        "P⁺ = (I − K H) P multiplies P; P − K H subtracts a gain from a covariance", lambda c: c.P - c.K @ c.H
    ),
    Mistake("P_new is the prior P: the update must shrink it", lambda c: c.P),
    COVARIANCE_ORDER,
    COVARIANCE_TWICE,
]
#: Ways to get the scalar update's P_new wrong (compared to 1e-9): its own words for the flipped sign
#: (the first of chapter 5's list), then the rest of that list.
SCALAR_COVARIANCE_MISTAKES = [
    Mistake("P_new = (1 − K·H)·P: check the sign", lambda c: (c.eye + c.K @ c.H) @ c.P),
    *EKF_UPDATE_COVARIANCE_MISTAKES[1:],
]
