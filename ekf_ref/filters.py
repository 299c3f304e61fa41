"""Kalman and extended Kalman filter steps as pure functions: state in, state out.

Shapes: state ``x`` (n,), covariance ``P`` (n, n), control ``u`` (k,), measurement ``z`` (m,),
process noise ``Q`` (n, n), measurement noise ``R`` (m, m). The ``*_batch`` variants take a leading
run axis on ``x``, ``P``, ``z`` (and optionally ``u``, ``Q``, ``R``) and need model functions that
accept stacks, as every model in :mod:`ekf_ref.models` does.

The equations are written once, in :func:`_predict_cov` and :func:`_update`: ``@``,
``np.linalg.solve`` and ``swapaxes(-1, -2)`` (the transpose) act on the last two axes and broadcast
over any leading run axis, so one system and a stack of runs take the same lines. The public
functions check their inputs first (``validate=False`` skips that, for callers that checked them
already) and then call those two.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ._validate import as_covariance, as_matrix, as_vector
from .angles import wrap_angle


class Prediction(NamedTuple):
    """Result of a predict step: the prior mean and covariance."""

    x: np.ndarray
    P: np.ndarray


class Update(NamedTuple):
    """Result of an update step.

    x, P: posterior mean and covariance; y: innovation (measurement minus prediction, angles
    wrapped); S: innovation covariance ``H P Hᵀ + R``; K: Kalman gain. NIS is ``yᵀ S⁻¹ y``.
    """

    x: np.ndarray
    P: np.ndarray
    y: np.ndarray | None
    S: np.ndarray | None
    K: np.ndarray | None


def subtract_residual(z, z_pred):
    """Plain residual ``y = z - ẑ`` for measurements with no angular component."""
    return np.subtract(z, z_pred)


def range_bearing_residual(z, z_pred):
    """Residual of stacked ``[r, φ, r, φ, ...]`` measurements: ``y = z - ẑ``, every bearing wrapped
    to (-π, π]. z, z_pred: (..., 2k)."""
    y = np.subtract(z, z_pred)
    y[..., 1::2] = wrap_angle(y[..., 1::2])
    return y


# --- the equations, for one system or a stack ----------------------------------------------------


def _T(A):
    """Aᵀ, of one matrix or of each matrix of a stack."""
    return A.swapaxes(-1, -2)


def _symmetrize(P):
    """``(P + Pᵀ) / 2``: rounding in the products leaves a covariance a hair off symmetric."""
    return 0.5 * (P + _T(P))


def _predict_cov(F, P, Q):
    """Covariance predict ``P⁻ = F P Fᵀ + Q``, symmetrized. F, P, Q: (..., n, n)."""
    return _symmetrize(F @ P @ _T(F) + Q)


def _gain(S, HP):
    """Kalman gain ``K = P Hᵀ S⁻¹``, as the solution of ``S Kᵀ = H P`` (S and P symmetric).

    S: (..., m, m); HP: (..., m, n). Returns (..., n, m). A singular S (a filter certain of both
    its prior and its sensor) gives that run a NaN gain rather than an exception that would stop
    every other run of a Monte Carlo check.
    """
    try:
        return _T(np.linalg.solve(S, HP))
    except np.linalg.LinAlgError:
        pass
    Kt = np.full(HP.shape, np.nan)
    for i in np.ndindex(S.shape[:-2]):
        try:
            Kt[i] = np.linalg.solve(S[i], HP[i])
        except np.linalg.LinAlgError:
            pass  # this run's S is singular: NaN
    return _T(Kt)


def _update(x, P, y, H, R) -> Update:
    """Kalman update given the innovation ``y`` and the measurement matrix (or Jacobian) ``H``.

    ``S = H P Hᵀ + R``, ``K = P Hᵀ S⁻¹``, ``x⁺ = x + K y`` and the Joseph form
    ``P⁺ = (I - K H) P (I - K H)ᵀ + K R Kᵀ``, symmetrized.
    x: (..., n); P: (..., n, n); y: (..., m); H: (..., m, n); R: (..., m, m).
    """
    HP = H @ P
    S = HP @ _T(H) + R
    K = _gain(S, HP)
    A = np.eye(P.shape[-1]) - K @ H
    P_new = _symmetrize(A @ P @ _T(A) + K @ R @ _T(K))
    return Update(x + (K @ y[..., None])[..., 0], P_new, y, S, K)


# --- checks at the door ----------------------------------------------------------------------------


def _prior(x, P, batch=False):
    """The checked prior: x (n,) and P (n, n), or with ``batch`` (N, n) and (N, n, n)."""
    x = as_vector("x", x, batch=batch)
    P = as_covariance("P", P, x.shape[-1], batch=batch)
    if batch and P.shape[0] != x.shape[0]:
        raise ValueError(f"P: expected {x.shape[0]} runs like x, got {P.shape[0]}")
    return x, P


def _noise(name, C, n, runs=None):
    """A checked noise covariance: (n, n) for every run, or, given ``runs``, (runs, n, n) for each."""
    try:
        per_run = runs is not None and np.ndim(C) != 2
    except ValueError:  # a ragged list: as_covariance says so
        per_run = False
    if not per_run:
        return as_covariance(name, C, n)
    C = as_covariance(name, C, n, batch=True)
    if C.shape[0] != runs:
        raise ValueError(f"{name}: expected {runs} runs, got {C.shape[0]}")
    return C


def _returned(name, value, shape, *, validate=True):
    """What a model function returned, as a float array of ``shape``; the message names the function."""
    if not validate:
        return np.asarray(value, dtype=float)
    if value is None:  # the classic: a model function that forgot its return
        raise ValueError(f"{name}: returned None, expected an array of shape {shape}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name}: returned {type(value).__name__}, expected an array of shape {shape}"
        ) from None
    if arr.shape != shape:
        raise ValueError(f"{name}: returned shape {arr.shape}, expected {shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: returned a non-finite value")
    return arr


def _trusted(*arrays):
    """Unchecked inputs as float arrays (the algebra calls their methods: lists must do too)."""
    return [np.asarray(a, dtype=float) for a in arrays]


# --- linear Kalman filter -----------------------------------------------------------------------


def kf_predict(x, P, F, Q, B=None, u=None) -> Prediction:
    """Linear predict: ``x⁻ = F x + B u``, ``P⁻ = F P Fᵀ + Q``.

    x: (n,); P, F, Q: (n, n); optional B: (n, k) with u: (k,).
    """
    x, P = _prior(x, P)
    n = x.shape[0]
    F = as_matrix("F", F, n, n)
    Q = _noise("Q", Q, n)
    if (B is None) != (u is None):
        raise ValueError("B and u: give both (control input) or neither")
    x_pred = F @ x
    if B is not None:
        B = as_matrix("B", B, n, None)
        x_pred = x_pred + B @ as_vector("u", u, B.shape[1])
    return Prediction(x_pred, _predict_cov(F, P, Q))


def kf_update(x, P, z, H, R) -> Update:
    """Linear update: innovation ``y = z - H x``, then :func:`_update` (gain by a solve, Joseph form).

    x: (n,); P: (n, n); z: (m,); H: (m, n); R: (m, m).
    """
    x, P = _prior(x, P)
    z = as_vector("z", z)
    H = as_matrix("H", H, z.shape[0], x.shape[0])
    R = _noise("R", R, z.shape[0])
    return _update(x, P, z - H @ x, H, R)


# --- extended Kalman filter ---------------------------------------------------------------------


def _ekf_predict(x, P, u, Q, f, F_jac, *, validate: bool, batch: bool) -> Prediction:
    """:func:`ekf_predict` of one system, or with ``batch`` of a stack of runs."""
    if validate:
        x, P = _prior(x, P, batch)
        Q = _noise("Q", Q, x.shape[-1], x.shape[0] if batch else None)
    else:
        x, P, Q = _trusted(x, P, Q)
    runs, n = x.shape[:-1], x.shape[-1]
    F = _returned("F_jac", F_jac(x, u), runs + (n, n), validate=validate)
    x_pred = _returned("f", f(x, u), runs + (n,), validate=validate)
    return Prediction(x_pred, _predict_cov(F, P, Q))


def _ekf_update(x, P, z, R, h, H_jac, residual, *, validate: bool, batch: bool) -> Update:
    """:func:`ekf_update` of one system, or with ``batch`` of a stack of runs."""
    if validate:
        x, P = _prior(x, P, batch)
        z = as_vector("z", z, batch=batch)
        if batch and z.shape[0] != x.shape[0]:
            raise ValueError(f"z: expected {x.shape[0]} runs like x, got {z.shape[0]}")
        R = _noise("R", R, z.shape[-1], x.shape[0] if batch else None)
    else:
        x, P, z, R = _trusted(x, P, z, R)
    runs, m, n = x.shape[:-1], z.shape[-1], x.shape[-1]
    z_pred = _returned("h", h(x), runs + (m,), validate=validate)
    H = _returned("H_jac", H_jac(x), runs + (m, n), validate=validate)
    y = _returned("residual", residual(z, z_pred), runs + (m,), validate=validate)
    return _update(x, P, y, H, R)


def ekf_predict(x, P, u, Q, f: Callable, F_jac: Callable, *, validate: bool = True) -> Prediction:
    """EKF predict: the mean through the true model, the covariance through its Jacobian.

    ``x⁻ = f(x, u)``, ``P⁻ = F P Fᵀ + Q`` with ``F = F_jac(x, u)`` evaluated at the current estimate.
    x: (n,); P, Q: (n, n); u: whatever ``f`` takes.
    """
    return _ekf_predict(x, P, u, Q, f, F_jac, validate=validate, batch=False)


def ekf_update(
    x,
    P,
    z,
    R,
    h: Callable,
    H_jac: Callable,
    residual: Callable = subtract_residual,
    *,
    validate: bool = True,
) -> Update:
    """EKF update: predict the measurement with the true ``h``, weigh it with the Jacobian ``H``.

    ``y = residual(z, h(x))``, ``S = H P Hᵀ + R``, ``K = P Hᵀ S⁻¹``, ``x⁺ = x + K y``, and the
    Joseph form ``P⁺ = (I - K H) P (I - K H)ᵀ + K R Kᵀ``, which stays symmetric and positive
    semi-definite even when K is slightly off. x: (n,); P: (n, n); z: (m,); R: (m, m).
    The default residual is plain subtraction ``z - h(x)``; for range-bearing sightings
    ``[r, φ, ...]`` pass :func:`range_bearing_residual`, which wraps each bearing into (-π, π].
    """
    return _ekf_update(x, P, z, R, h, H_jac, residual, validate=validate, batch=False)


def ekf_step(
    x,
    P,
    u,
    z,
    Q,
    R,
    f: Callable,
    h: Callable,
    F_jac: Callable,
    H_jac: Callable,
    residual: Callable = subtract_residual,
    *,
    validate: bool = True,
) -> Update:
    """One predict-then-update cycle in the lesson's argument order.

    ``f(x, u)`` and ``F_jac(x, u)`` move the estimate; ``h(x)`` and ``H_jac(x)`` (bind the landmark
    with a lambda or functools.partial) are evaluated at the *predicted* state. ``z=None`` means no
    measurement this step: the prediction is returned with ``y``, ``S`` and ``K`` set to None.
    """
    x_pred, P_pred = ekf_predict(x, P, u, Q, f, F_jac, validate=validate)
    if z is None:
        return Update(x_pred, P_pred, None, None, None)
    return ekf_update(x_pred, P_pred, z, R, h, H_jac, residual, validate=validate)


# --- batched (leading axis = Monte Carlo run) ------------------------------------------------------


def ekf_predict_batch(x, P, u, Q, f: Callable, F_jac: Callable, *, validate: bool = True) -> Prediction:
    """:func:`ekf_predict` for N runs at once. x: (N, n); P: (N, n, n); u: (k,) or (N, k); Q: (n, n) or (N, n, n)."""
    return _ekf_predict(x, P, u, Q, f, F_jac, validate=validate, batch=True)


def ekf_update_batch(
    x,
    P,
    z,
    R,
    h: Callable,
    H_jac: Callable,
    residual: Callable = subtract_residual,
    mask=None,
    *,
    validate: bool = True,
) -> Update:
    """:func:`ekf_update` for N runs at once. x: (N, n); P: (N, n, n); z: (N, m); R: (m, m) or (N, m, m).

    ``mask`` (N,) bool: runs where it is False have no measurement and keep their prior (their
    ``y`` and ``K`` are zero). Those runs' ``z`` may hold anything finite.
    """
    post = _ekf_update(x, P, z, R, h, H_jac, residual, validate=validate, batch=True)
    if mask is None:
        return post
    N = post.x.shape[0]
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (N,):
        raise ValueError(f"mask: expected shape ({N},), got {mask.shape}")
    seen = mask[:, None]
    return Update(
        np.where(seen, post.x, np.asarray(x, dtype=float)),
        np.where(seen[..., None], post.P, np.asarray(P, dtype=float)),
        np.where(seen, post.y, 0.0),
        post.S,
        np.where(seen[..., None], post.K, 0.0),
    )


def ekf_step_batch(
    x,
    P,
    u,
    z,
    Q,
    R,
    f: Callable,
    h: Callable,
    F_jac: Callable,
    H_jac: Callable,
    residual: Callable = subtract_residual,
    mask=None,
    *,
    validate: bool = True,
) -> Update:
    """:func:`ekf_step` for N runs at once; ``mask`` as in :func:`ekf_update_batch`."""
    x_pred, P_pred = ekf_predict_batch(x, P, u, Q, f, F_jac, validate=validate)
    if z is None:
        return Update(x_pred, P_pred, None, None, None)
    return ekf_update_batch(x_pred, P_pred, z, R, h, H_jac, residual, mask, validate=validate)


__all__ = [
    "Prediction",
    "Update",
    "subtract_residual",
    "range_bearing_residual",
    "kf_predict",
    "kf_update",
    "ekf_predict",
    "ekf_update",
    "ekf_step",
    "ekf_predict_batch",
    "ekf_update_batch",
    "ekf_step_batch",
]
