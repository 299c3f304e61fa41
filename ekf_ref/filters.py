"""Kalman and extended Kalman filter steps as pure functions: state in, state out.

Shapes: state ``x`` (n,), covariance ``P`` (n, n), control ``u`` (k,), measurement ``z`` (m,),
process noise ``Q`` (n, n), measurement noise ``R`` (m, m). The ``*_batch`` variants take a leading
run axis on ``x``, ``P``, ``z`` (and optionally ``u``, ``Q``, ``R``) and need model functions that
accept stacks, as every model in :mod:`ekf_ref.models` does.
"""

from __future__ import annotations

from collections.abc import Callable

# Bound at import: a cell that reassigns math's attributes cannot move the references (SECURITY.md).
from math import isfinite
from typing import NamedTuple

import numpy as np

from ._small import step_3_2
from ._validate import (
    _check_small_covariance,
    as_array,
    as_covariance,
    as_matrix,
    as_vector,
    identity,
    is_clean,
    noise_floats,
    small_floats,
)
from .angles import wrap_angle, wrap_float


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
    """Plain residual ``z - z_pred`` for measurements with no angular component."""
    return np.subtract(z, z_pred)


def range_bearing_residual(z, z_pred):
    """Residual of stacked ``[r, φ, r, φ, ...]`` measurements with every bearing wrapped to (-π, π]."""
    zs, ps = small_floats(z, 2), small_floats(z_pred, 2)
    if zs is not None and ps is not None:  # one landmark: floats beat numpy's overhead on a (2,)
        return np.array([zs[0] - ps[0], wrap_float(zs[1] - ps[1])])
    y = np.subtract(z, z_pred)
    y[..., 1::2] = wrap_angle(y[..., 1::2])
    return y


# --- the shared algebra --------------------------------------------------------------------------
#
# Each formula comes twice, for one system and for a stack of runs, because on a 3×3 numpy's
# per-call overhead, not the arithmetic, is the cost. One system uses ``.dot`` on 2-D arrays, which
# skips the gufunc machinery that makes ``@`` several times slower there; a stack uses ``@``.


def _symmetrize(P):
    """``(P + Pᵀ) / 2`` of one (n, n) matrix; the sum of P and a copy of Pᵀ is exactly symmetric."""
    out = P.T.copy()  # a contiguous Pᵀ: ufuncs on a transposed view pay for the strided loop
    out += P
    out *= 0.5
    return out


def _gain(PHt, S):
    """``K = P Hᵀ S⁻¹`` for one small symmetric positive definite ``S``: (n, m).

    Closed forms for m <= 2, where they are exact and numpy's per-call overhead would make
    ``np.linalg.solve`` cost more than the rest of the update; larger ones are solved.
    """
    m = S.shape[0]
    if m == 1:
        return PHt / S
    if m == 2:
        (a, b), (c, d) = S.tolist()
        det = a * d - b * c
        if det == 0.0:  # singular: numpy's inf and nan, with its warning, not a ZeroDivisionError
            return PHt.dot(np.array([[d, -b], [-c, a]]) / np.float64(det))
        inv = 1.0 / det
        return PHt.dot(np.array([[d * inv, -b * inv], [-c * inv, a * inv]]))
    return np.linalg.solve(S, PHt.T).T


def _predict_cov(F, P, Q):
    """``F P Fᵀ + Q``, symmetrized, for one system."""
    FPFt = F.dot(P).dot(F.T)
    FPFt += Q
    return _symmetrize(FPFt)


def _update_core(x, P, y, H, R) -> Update:
    """Kalman update of one system given the innovation ``y`` and the (Jacobian) matrix ``H``; Joseph form."""
    PHt = P.dot(H.T)
    S = H.dot(PHt)
    S += R
    K = _gain(PHt, S)
    A = identity(P.shape[0]) - K.dot(H)
    joseph = A.dot(P).dot(A.T)
    joseph += K.dot(R).dot(K.T)
    return Update(x + K.dot(y), _symmetrize(joseph), y, S, K)


def _T(A):
    """The transpose of each matrix of a stack, copied contiguous: ``@`` with a transposed view as
    its right operand takes several times longer on small matrices."""
    return A.swapaxes(-1, -2).copy()  # the method: np.swapaxes' dispatch costs more than the copy


def _symmetrize_batch(P):
    out = P + P.swapaxes(-1, -2)
    out *= 0.5
    return out


#: Signs that turn ``[[d, b], [c, a]]`` into the adjugate ``[[d, -b], [-c, a]]`` of ``[[a, b], [c, d]]``.
_ADJUGATE_SIGNS = np.array([[1.0, -1.0], [-1.0, 1.0]])


def _gain_batch(PHt, S):
    """:func:`_gain` for a stack of runs; the 2×2 inverse by its adjugate."""
    m = S.shape[-1]
    if m == 1:
        return PHt / S
    if m == 2:
        det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
        swapped = S[..., ::-1, ::-1].swapaxes(-1, -2)  # [[d, b], [c, a]]
        return PHt @ (swapped * (_ADJUGATE_SIGNS / det[..., None, None]))
    return np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, -1, -2)), -1, -2)


def _predict_cov_batch(F, P, Q):
    """:func:`_predict_cov` for a stack of runs."""
    return _symmetrize_batch(F @ P @ _T(F) + Q)


def _update_core_batch(x, P, y, H, R) -> Update:
    """:func:`_update_core` for a stack of runs."""
    PHt = P @ _T(H)
    S = H @ PHt + R
    K = _gain_batch(PHt, S)
    x_new = x + (K @ y[..., None])[..., 0]
    A = identity(P.shape[-1]) - K @ H
    P_new = _symmetrize_batch(A @ P @ _T(A) + K @ R @ _T(K))
    return Update(x_new, P_new, y, S, K)


def _check_gaussian(x, P, n_name="x", batch=False):
    x = as_vector(n_name, x, batch=batch)
    P = as_covariance("P", P, x.shape[-1], batch=batch)
    if batch and P.shape[0] != x.shape[0]:
        raise ValueError(f"P: expected {x.shape[0]} runs like x, got {P.shape[0]}")
    return x, P


def _check_model_output(name, value, shape):
    """Model functions are the caller's: say which one returned what."""
    if is_clean(value, shape):
        return value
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


# --- linear Kalman filter -----------------------------------------------------------------------


def kf_predict(x, P, F, Q, B=None, u=None) -> Prediction:
    """Linear predict: ``x⁻ = F x + B u``, ``P⁻ = F P Fᵀ + Q``.

    x: (n,); P, F, Q: (n, n); optional B: (n, k) with u: (k,).
    """
    x, P = _check_gaussian(x, P)
    n = x.shape[0]
    F = as_matrix("F", F, n, n)
    Q = as_covariance("Q", Q, n, remember=True)
    x_pred = F @ x
    if (B is None) != (u is None):
        raise ValueError("B and u: give both (control input) or neither")
    if B is not None:
        B = as_matrix("B", B, n, None)
        x_pred = x_pred + B @ as_vector("u", u, B.shape[1])
    return Prediction(x_pred, _predict_cov(F, P, Q))


def kf_update(x, P, z, H, R) -> Update:
    """Linear update: innovation ``y = z - H x``, gain ``K = P Hᵀ S⁻¹``, Joseph-form covariance.

    x: (n,); P: (n, n); z: (m,); H: (m, n); R: (m, m).
    """
    x, P = _check_gaussian(x, P)
    z = as_vector("z", z)
    m, n = z.shape[0], x.shape[0]
    H = as_matrix("H", H, m, n)
    R = as_covariance("R", R, m, remember=True)
    return _update_core(x, P, z - H @ x, H, R)


# --- extended Kalman filter ---------------------------------------------------------------------


def ekf_predict(x, P, u, Q, f: Callable, F_jac: Callable, *, validate: bool = True) -> Prediction:
    """EKF predict: the mean through the true model, the covariance through its Jacobian.

    ``x⁻ = f(x, u)``, ``P⁻ = F P Fᵀ + Q`` with ``F = F_jac(x, u)`` evaluated at the current estimate.
    x: (n,); P, Q: (n, n); u: whatever ``f`` takes.
    """
    if validate:
        x, P = _check_gaussian(x, P)
        Q = as_covariance("Q", Q, x.shape[0], remember=True)
    n = x.shape[-1]
    F = F_jac(x, u)
    x_pred = f(x, u)
    if validate:
        F = _check_model_output("F_jac", F, (n, n))
        x_pred = _check_model_output("f", x_pred, (n,))
    else:  # trusted, but the algebra calls their methods: a nested list from F_jac must still do
        F, P = np.asarray(F), np.asarray(P)
    return Prediction(x_pred, _predict_cov(F, P, Q))


def ekf_update(
    x,
    P,
    z,
    R,
    h: Callable,
    H_jac: Callable,
    residual: Callable = range_bearing_residual,
    *,
    validate: bool = True,
) -> Update:
    """EKF update: predict the measurement with the true ``h``, weigh it with the Jacobian ``H``.

    ``y = residual(z, h(x))``, ``S = H P Hᵀ + R``, ``K = P Hᵀ S⁻¹``, ``x⁺ = x + K y``, and the
    Joseph form ``P⁺ = (I - K H) P (I - K H)ᵀ + K R Kᵀ``, which stays symmetric and positive
    semi-definite even when K is slightly off. x: (n,); P: (n, n); z: (m,); R: (m, m).
    The default residual wraps every odd component (the bearings of ``[r, φ, ...]``); pass
    :func:`subtract_residual` for measurements without angles.
    """
    if validate:
        x, P = _check_gaussian(x, P)
    return _ekf_update(x, P, z, R, h, H_jac, residual, validate)


def _ekf_update(x, P, z, R, h, H_jac, residual, validate) -> Update:
    """:func:`ekf_update` for a prior already checked (or trusted); checks z, R and the models."""
    if validate:
        z = as_vector("z", z)
        R = as_covariance("R", R, z.shape[0], remember=True)
    m, n = z.shape[-1], x.shape[-1]
    z_pred = h(x)
    H = H_jac(x)
    if validate:
        z_pred = _check_model_output("h", z_pred, (m,))
        H = _check_model_output("H_jac", H, (m, n))
    else:  # as in ekf_predict
        H, P = np.asarray(H), np.asarray(P)
    return _update_core(x, P, residual(z, z_pred), H, R)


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
    residual: Callable = range_bearing_residual,
    *,
    validate: bool = True,
) -> Update:
    """One predict-then-update cycle in the lesson's argument order.

    ``f(x, u)`` and ``F_jac(x, u)`` move the estimate; ``h(x)`` and ``H_jac(x)`` (bind the landmark
    with a lambda or functools.partial) are evaluated at the *predicted* state. ``z=None`` means no
    measurement this step: the prediction is returned with ``y``, ``S`` and ``K`` set to None.
    """
    if z is not None and _is_lesson_case(x, P, z, Q, R):
        return _ekf_step_3_2(x, P, u, z, Q, R, f, h, F_jac, H_jac, residual, validate)
    pred = ekf_predict(x, P, u, Q, f, F_jac, validate=validate)
    if z is None:
        return Update(pred.x, pred.P, None, None, None)
    # the prior is ekf_predict's own output, from checked inputs: no need to check it again
    return _ekf_update(pred.x, pred.P, z, R, h, H_jac, residual, validate)


_ND, _F64 = np.ndarray, np.dtype(float)


def _is_lesson_case(x, P, z, Q, R) -> bool:
    """Float64 arrays of the lesson's shapes: 3 states, one range-bearing pair.

    (:func:`._validate._is_float_array` five times, written out: this runs on every step.)
    """
    return (
        type(x) is _ND
        and type(P) is _ND
        and type(z) is _ND
        and type(Q) is _ND
        and type(R) is _ND
        and x.dtype == _F64
        and P.dtype == _F64
        and z.dtype == _F64
        and Q.dtype == _F64
        and R.dtype == _F64
        and x.shape == (3,)
        and P.shape == (3, 3)
        and z.shape == (2,)
        and Q.shape == (3, 3)
        and R.shape == (2, 2)
    )


def _ekf_step_3_2(x, P, u, z, Q, R, f, h, F_jac, H_jac, residual, validate) -> Update:
    """:func:`ekf_step` for :func:`_is_lesson_case` inputs, the products on floats (:mod:`._small`).

    It checks what the numpy path checks, in the same order and with the same messages, and calls
    the model functions in the same order, once each. Anything the kernel does not take (model
    outputs of other types, a residual that returns a list, a singular S) goes to the numpy algebra.
    """
    p = P.ravel().tolist()
    if validate:
        if not isfinite(sum(x.tolist()) + sum(p)):  # inf or nan somewhere (or a huge sum)
            _check_gaussian(x, P)  # raises, naming the argument and the value
        _check_small_covariance("P", P, p)
        qs = noise_floats("Q", Q, 3)
    else:
        qs = Q.ravel().tolist()
    F = F_jac(x, u)
    x_pred = f(x, u)
    zs = z.tolist()
    if validate:
        F, Fs = _model_floats("F_jac", F, (3, 3))
        x_pred, xs = _model_floats("f", x_pred, (3,))
        if not isfinite(sum(zs)):
            as_vector("z", z)  # raises: z holds inf or nan
        rs = noise_floats("R", R, 2)
    else:
        Fs, xs = _trusted_floats(F, (3, 3)), _trusted_floats(x_pred, (3,))
        rs = R.ravel().tolist()
    z_pred = h(x_pred)
    H = H_jac(x_pred)
    if validate:
        z_pred, ps = _model_floats("h", z_pred, (2,))
        H, Hs = _model_floats("H_jac", H, (2, 3))
    else:
        ps, Hs = _trusted_floats(z_pred, (2,)), _trusted_floats(H, (2, 3))
    if ps is not None and residual is range_bearing_residual:  # the default, on floats
        y, ys = None, [zs[0] - ps[0], wrap_float(zs[1] - ps[1])]
    else:
        y = residual(z, z_pred)
        ys = small_floats(y, 2)
    if ys is not None and Fs is not None and xs is not None and Hs is not None:
        try:
            out = step_3_2(p, qs, Fs, Hs, rs, xs, ys)
        except ZeroDivisionError:
            pass  # singular S: numpy's inf and nan below, with its warning
        else:
            out += ys
            buf = np.array(out)  # one array; the results are views of disjoint parts of it
            P_new, S, K = buf[3:12].reshape(3, 3), buf[12:16].reshape(2, 2), buf[16:22].reshape(3, 2)
            return Update(buf[0:3], P_new, buf[22:] if y is None else y, S, K)
    if y is None:
        y = np.array(ys)
    F, H = np.asarray(F), np.asarray(H)
    return _update_core(x_pred, _predict_cov(F, P, Q), y, H, R)


def _model_floats(name, value, shape):
    """:func:`_check_model_output`, also returning the entries as floats, row by row."""
    if type(value) is _ND and value.dtype == _F64 and value.shape == shape:
        floats = value.ravel().tolist()
        if isfinite(sum(floats)):  # inf or nan in any entry makes the sum non-finite
            return value, floats
    value = _check_model_output(name, value, shape)  # raises, or converts (a list, say)
    return value, value.ravel().tolist()


def _trusted_floats(value, shape):
    """The entries of an unchecked float64 array of ``shape`` as floats; None for anything else."""
    if type(value) is _ND and value.dtype == _F64 and value.shape == shape:
        return value.ravel().tolist()
    return None


# --- batched (leading axis = Monte Carlo run) ------------------------------------------------------


def _broadcast_cov(name, C, runs, n, validate):
    C = np.asarray(C, dtype=float)
    if C.ndim == 2:
        if validate:
            C = as_covariance(name, C, n, remember=True)
        return C
    if validate:
        C = as_covariance(name, C, n, batch=True)
        if C.shape[0] != runs:
            raise ValueError(f"{name}: expected {runs} runs, got {C.shape[0]}")
    return C


def ekf_predict_batch(x, P, u, Q, f: Callable, F_jac: Callable, *, validate: bool = True) -> Prediction:
    """:func:`ekf_predict` for N runs at once. x: (N, n); P: (N, n, n); u: (k,) or (N, k); Q: (n, n) or (N, n, n)."""
    if validate:
        x, P = _check_gaussian(x, P, batch=True)
    N, n = x.shape
    Q = _broadcast_cov("Q", Q, N, n, validate)
    F = np.asarray(F_jac(x, u), dtype=float)
    x_pred = np.asarray(f(x, u), dtype=float)
    if validate:
        F = _check_model_output("F_jac", F, (N, n, n))
        x_pred = _check_model_output("f", x_pred, (N, n))
    return Prediction(x_pred, _predict_cov_batch(F, P, Q))


def ekf_update_batch(
    x,
    P,
    z,
    R,
    h: Callable,
    H_jac: Callable,
    residual: Callable = range_bearing_residual,
    mask=None,
    *,
    validate: bool = True,
) -> Update:
    """:func:`ekf_update` for N runs at once. x: (N, n); P: (N, n, n); z: (N, m); R: (m, m) or (N, m, m).

    ``mask`` (N,) bool: runs where it is False have no measurement and keep their prior (their
    ``y`` is zero). Those runs' ``z`` may hold anything finite.
    """
    if validate:
        x, P = _check_gaussian(x, P, batch=True)
    return _ekf_update_batch(x, P, z, R, h, H_jac, residual, mask, validate)


def _ekf_update_batch(x, P, z, R, h, H_jac, residual, mask, validate) -> Update:
    """:func:`ekf_update_batch` for a prior already checked (or trusted); checks z, R and the models."""
    if validate:
        z = as_array("z", z, (None,), batch=True)
        if z.shape[0] != x.shape[0]:
            raise ValueError(f"z: expected {x.shape[0]} runs like x, got {z.shape[0]}")
    N, n = x.shape
    m = z.shape[-1]
    R = _broadcast_cov("R", R, N, m, validate)
    z_pred = np.asarray(h(x), dtype=float)
    H = np.asarray(H_jac(x), dtype=float)
    if validate:
        z_pred = _check_model_output("h", z_pred, (N, m))
        H = _check_model_output("H_jac", H, (N, m, n))
    y = residual(z, z_pred)
    if mask is None:
        return _update_core_batch(x, P, y, H, R)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (N,):
        raise ValueError(f"mask: expected shape ({N},), got {mask.shape}")
    y = np.where(mask[:, None], y, 0.0)
    post = _update_core_batch(x, P, y, H, R)
    keep = ~mask
    return Update(
        np.where(keep[:, None], x, post.x),
        np.where(keep[:, None, None], P, post.P),
        y,
        post.S,
        np.where(keep[:, None, None], 0.0, post.K),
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
    residual: Callable = range_bearing_residual,
    mask=None,
    *,
    validate: bool = True,
) -> Update:
    """:func:`ekf_step` for N runs at once; ``mask`` as in :func:`ekf_update_batch`."""
    pred = ekf_predict_batch(x, P, u, Q, f, F_jac, validate=validate)
    if z is None:
        return Update(pred.x, pred.P, None, None, None)
    return _ekf_update_batch(pred.x, pred.P, z, R, h, H_jac, residual, mask, validate)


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
