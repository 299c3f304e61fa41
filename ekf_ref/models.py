"""Motion and measurement models of the lesson, each with its Jacobian beside it.

Poses are ``x = [x, y, θ]`` (metres, metres, radians); controls are ``u = [v, ω]``: drive forward a
distance ``v`` along the current heading, then turn by ``ω``. Every model also accepts a stack of
poses with a leading run axis, ``(N, 3)``, which the batched filters use: one vectorized body
serves one pose and a stack alike.

Each model has one body, the formula the lesson writes; ``bench/bench_models.py`` times what a
learner waits for on the cells that call the one-pose models most.
"""

from __future__ import annotations

import numpy as np

from ._validate import as_array, as_vector
from .angles import wrap_angle

#: Ranges shorter than this (metres) make the bearing undefined.
MIN_RANGE = 1e-9


def _stack(name: str, value, n: int) -> np.ndarray:
    """A finite ``(n,)`` vector or ``(N, n)`` stack."""
    try:
        ndim = np.ndim(value) if value is not None else 0
    except ValueError:  # a ragged list: as_array below says so, naming the argument
        ndim = 0
    # 2-D means a stack of poses, except an (n, 1) column, which as_array rejects with a ravel hint.
    batch = ndim == 2 and np.shape(value) != (n, 1)
    return as_array(name, value, (n,), batch=batch)


# --- motion: the unicycle -------------------------------------------------------------------------


def unicycle_f(x, u):
    """Next pose after driving forward ``v`` and then turning ``ω``::

        x' = x + v cos θ,   y' = y + v sin θ,   θ' = wrap(θ + ω)

    x: (3,) or (N, 3) pose [x, y, θ]; u: (2,) or (N, 2) control [v, ω]. Returns the broadcast
    shape of the two, (3,) or (N, 3).
    """
    x = _stack("x", x, 3)
    u = _stack("u", u, 2)
    th, v = x[..., 2], u[..., 0]
    out = np.empty(np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (3,))
    out[..., 0] = x[..., 0] + v * np.cos(th)
    out[..., 1] = x[..., 1] + v * np.sin(th)
    out[..., 2] = wrap_angle(th + u[..., 1])
    return out


def unicycle_F(x, u):
    """Jacobian of :func:`unicycle_f` with respect to the pose::

        [[1, 0, -v sin θ],
         [0, 1,  v cos θ],
         [0, 0,  1      ]]

    x: (3,) or (N, 3); u: (2,) or (N, 2). Returns (3, 3) or (N, 3, 3).
    """
    x = _stack("x", x, 3)
    u = _stack("u", u, 2)
    th, v = x[..., 2], u[..., 0]
    F = np.zeros(np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (3, 3))
    F[..., 0, 0] = F[..., 1, 1] = F[..., 2, 2] = 1.0
    F[..., 0, 2] = -v * np.sin(th)
    F[..., 1, 2] = v * np.cos(th)
    return F


# --- measurement: range and bearing to a known landmark ----------------------------------------------


def _offsets(x, landmark):
    """The checked pose and ``dx = xL - x``, ``dy = yL - y``, ``r² = dx² + dy²``."""
    x = _stack("x", x, 3)
    lm = as_vector("landmark", landmark, 2)
    dx = lm[0] - x[..., 0]
    dy = lm[1] - x[..., 1]
    r2 = dx * dx + dy * dy
    if (r2 < MIN_RANGE**2).any():
        raise ValueError(
            f"landmark: lies on top of the robot (range 0 at landmark {tuple(lm.tolist())}), "
            "so the bearing is undefined"
        )
    return x, dx, dy, r2


def range_bearing_h(x, landmark):
    """Expected range and bearing from pose ``x`` to a landmark at ``(xL, yL)``::

        r = √(dx² + dy²),   φ = wrap(atan2(dy, dx) - θ),   with dx = xL - x, dy = yL - y

    x: (3,) or (N, 3); landmark: (2,). Returns (2,) or (N, 2) ``[r, φ]``.
    """
    x, dx, dy, r2 = _offsets(x, landmark)
    out = np.empty(x.shape[:-1] + (2,))
    out[..., 0] = np.sqrt(r2)
    out[..., 1] = wrap_angle(np.arctan2(dy, dx) - x[..., 2])
    return out


def range_bearing_H(x, landmark):
    """Jacobian of :func:`range_bearing_h` with respect to the pose::

        [[-dx/r,   -dy/r,    0],
         [ dy/r²,  -dx/r²,  -1]]

    x: (3,) or (N, 3); landmark: (2,). Returns (2, 3) or (N, 2, 3).
    """
    x, dx, dy, r2 = _offsets(x, landmark)
    r = np.sqrt(r2)
    H = np.zeros(x.shape[:-1] + (2, 3))
    H[..., 0, 0] = -dx / r
    H[..., 0, 1] = -dy / r
    H[..., 1, 0] = dy / r2
    H[..., 1, 1] = -dx / r2
    H[..., 1, 2] = -1.0
    return H


def _landmark_list(landmarks) -> np.ndarray:
    try:
        lms = np.asarray(landmarks, dtype=float) if landmarks is not None else None
    except (TypeError, ValueError):
        lms = landmarks  # not numbers: as_array below says so, naming the argument
    if isinstance(lms, np.ndarray) and lms.shape == (2,):
        lms = lms[None, :]
    return as_array("landmarks", lms, (None, 2))


def range_bearing_h_multi(x, landmarks):
    """Stacked range and bearing to several landmarks seen at once.

    x: (3,); landmarks: (k, 2). Returns (2k,) ``[r0, φ0, r1, φ1, ...]``.
    """
    lms = _landmark_list(landmarks)
    return np.concatenate([range_bearing_h(x, lm) for lm in lms], axis=-1)


def range_bearing_H_multi(x, landmarks):
    """Jacobian of :func:`range_bearing_h_multi`: (2k, 3), two rows per landmark."""
    lms = _landmark_list(landmarks)
    return np.concatenate([range_bearing_H(x, lm) for lm in lms], axis=-2)


def range_to(x, y, landmark=(0.0, 0.0)):
    """Straight-line distance from ``(x, y)`` to a landmark (chapter 0's range table)."""
    lm = as_vector("landmark", landmark, 2)
    return np.hypot(np.asarray(x, dtype=float) - lm[0], np.asarray(y, dtype=float) - lm[1])


# --- the linear constant-velocity model (chapter 1) ---------------------------------------------------


def cv_F(dt: float, dims: int = 1):
    """Transition matrix of a constant-velocity model, state ``[p_1..p_d, v_1..v_d]``: (2d, 2d)."""
    _check_dt(dt)
    return np.kron(np.array([[1.0, dt], [0.0, 1.0]]), np.eye(dims))


def cv_H(dims: int = 1):
    """Position-only measurement matrix of the constant-velocity model: (d, 2d)."""
    return np.kron(np.array([[1.0, 0.0]]), np.eye(dims))


def cv_Q(dt: float, q: float, dims: int = 1):
    """Process noise of a constant-velocity model driven by white acceleration of spectral density q."""
    _check_dt(dt)
    if not np.isfinite(q) or q < 0:
        raise ValueError(f"q: expected a finite spectral density >= 0, got {q!r}")
    block = q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    return np.kron(block, np.eye(dims))


def _check_dt(dt) -> None:
    if not np.isscalar(dt) or not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt: expected a finite time step > 0, got {dt!r}")
