"""The classic mistakes of a measurement update and its gain, as catalogues over the update's inputs.

A case holds what an update is given (:class:`UpdateCase` for the linear one, :class:`Linearized`
for the EKF's, :class:`ScalarUpdate` for one bearing) and derives what the right update computes
from it (y, S, K); each catalogue is a list of :class:`.mistakes.Mistake` over one kind of case, so
every check of an update-like function can use all of them: :mod:`.update` does (chapters 1, 5
and 10), and :meth:`.mistakes.Mistake.then` carries a wrong gain on to the mean it gives.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .mistakes import Mistake

# --- the linear update (chapter 1) and its gain (chapter 10) ------------------------------------------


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

    @property
    def S(self) -> np.ndarray:
        return self.H @ self.P @ self.H.T + self.R

    @property
    def K(self) -> np.ndarray:
        return self.P @ self.H.T @ np.linalg.inv(self.S)

    @property
    def eye(self) -> np.ndarray:
        return np.eye(self.H.shape[1])


def _square(c: UpdateCase) -> bool:
    """As many measurements as states: only then can S⁻¹ stand on the wrong side of the gain."""
    return c.H.shape[0] == c.H.shape[1]


#: Ways to get the gain K = P Hᵀ S⁻¹ wrong, as chapter 1 names them.
KF_GAIN_MISTAKES = [
    Mistake("K = P Hᵀ S: S must be inverted, K = P Hᵀ S⁻¹", lambda c: c.P @ c.H.T @ c.S),
    Mistake("R is missing from S: S = H P Hᵀ + R", lambda c: c.P @ c.H.T @ np.linalg.inv(c.H @ c.P @ c.H.T)),
    Mistake("the gain has no P: K = P Hᵀ S⁻¹", lambda c: c.H.T @ np.linalg.inv(c.S)),
    Mistake(
        "this gain is S⁻¹ H P, which is Kᵀ: S⁻¹ goes on the right, K = P Hᵀ S⁻¹ "
        "(with np.linalg.solve(S, H @ P), don't forget the final .T)",
        lambda c: np.linalg.inv(c.S) @ c.H @ c.P,
        _square,
    ),
    Mistake(
        "this gain is S⁻¹ P Hᵀ: S⁻¹ goes on the right, K = P Hᵀ S⁻¹",
        lambda c: np.linalg.inv(c.S) @ c.P @ c.H.T,
        _square,
    ),
    Mistake(
        "P Hᵀ / S divides entry by entry; a matrix is inverted with np.linalg.solve or inv",
        lambda c: c.P @ c.H.T / c.S,
        _square,
    ),
]
#: Ways to get the posterior mean x̂ = x̂⁻ + K (z − H x̂⁻) wrong: every wrong gain, then the rest.
KF_UPDATE_MEAN_MISTAKES = [m.then(lambda c, K: c.x + K @ c.y) for m in KF_GAIN_MISTAKES] + [
    Mistake("the correction has the wrong sign: x̂ = x̂⁻ + K (z − H x̂⁻)", lambda c: c.x - c.K @ c.y),
    Mistake(
        "the innovation is z − H x̂⁻, measurement minus predicted measurement, not z alone",
        lambda c: c.x + c.K @ c.z,
    ),
    Mistake("x came back unchanged: the update moves the estimate by K y", lambda c: c.x),
]
#: Ways to get the posterior covariance P = (I − K H) P⁻ wrong.
KF_UPDATE_COVARIANCE_MISTAKES = [
    Mistake(
        "this is (I + K H) P: the update removes uncertainty, P = (I − K H) P⁻",
        lambda c: (c.eye + c.K @ c.H) @ c.P,
    ),
    Mistake("P came back unchanged: a measurement shrinks the uncertainty, P = (I − K H) P⁻", lambda c: c.P),
    Mistake("this is P (I − K H): the order matters, P = (I − K H) P⁻", lambda c: c.P @ (c.eye - c.K @ c.H)),
    Mistake(
        "this is (I − K H) P (I − K H)ᵀ without the + K R Kᵀ of the Joseph form",
        lambda c: (c.eye - c.K @ c.H) @ c.P @ (c.eye - c.K @ c.H).T,
    ),
    Mistake("this is P − K H: the covariance is (I − K H) P⁻, P − K H P⁻", lambda c: c.P - c.K @ c.H),
    Mistake(
        "this is twice the answer: symmetrizing is (P + Pᵀ) / 2, with the halving",
        lambda c: 2 * (c.eye - c.K @ c.H) @ c.P,
    ),
]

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


# --- the scalar update of one bearing (chapter 5) -----------------------------------------------------


def near(got: float, want: float) -> bool:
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


#: Ways to get x_new wrong (compared with near).
SCALAR_MEAN_MISTAKES = [
    Mistake(
        "np.mod wraps the innovation into [0, 2π): a small negative surprise becomes almost 2π; wrap into "
        "(−π, π] (ekf_ref.wrap_angle)",
        lambda c: c.x + c.K * np.mod(c.z - c.z_pred, 2 * np.pi),
        lambda c: not near(c.x + c.K * np.mod(c.z - c.z_pred, 2 * np.pi), c.x + c.K * (c.z - c.z_pred)),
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
    def y(self) -> np.ndarray:
        return ekf_ref.ekf_update(*self).y

    @property
    def S(self) -> np.ndarray:
        return ekf_ref.ekf_update(*self).S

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
