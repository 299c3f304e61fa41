"""A seeded scenario generator for the landmark localizer.

The robot drives one closed loop (a circle) in ``n_steps`` ticks. Each tick the filter is told the
commanded control ``u = [v, ω]`` (the odometry), while the true pose moves by ``f(x, u)`` plus
Gaussian process noise ``w ~ N(0, Q)``: the odometry is exactly as wrong as the filter's Q says.
After each move the robot measures range and bearing, with noise ``N(0, R)``, to every landmark
within ``sensor_range``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .angles import wrap_angle
from .models import range_bearing_h, unicycle_f

DEFAULT_SEED = 7
DEFAULT_STEPS = 120
#: Forward distance per tick (metres); with one loop in DEFAULT_STEPS the circle has radius ≈ 9.5 m.
DEFAULT_SPEED = 0.5
#: Standard deviations of the process noise per tick: x, y (metres), θ (radians).
DEFAULT_Q_STD = (0.03, 0.03, 0.01)
#: Standard deviations of the sensor: range (metres), bearing (radians, ≈ 1.7°).
DEFAULT_R_STD = (0.15, 0.03)
#: Standard deviations of the initial estimate's error.
DEFAULT_P0_STD = (0.2, 0.2, 0.05)
#: The bad initial estimate is off by this much: 2.5 m east, 2 m south and 70° of heading ...
BAD_INIT_OFFSET = (2.5, -2.0, np.deg2rad(70.0))
#: ... while claiming to know its pose within 5 cm and 0.6°: confidently wrong.
BAD_INIT_P0_STD = (0.05, 0.05, 0.01)
DEFAULT_SENSOR_RANGE = 7.0


def default_landmarks(radius: float) -> np.ndarray:
    """Six landmarks around a circle of the given radius centred on (0, radius): (6, 2)."""
    angles = np.deg2rad([0, 60, 120, 180, 240, 300]) + 0.3
    ring = np.where(np.arange(6) % 2 == 0, 1.25, 0.7) * radius
    return np.column_stack([ring * np.cos(angles), radius + ring * np.sin(angles)])


class Scenario(NamedTuple):
    """One simulated run (or N runs, with a leading run axis on the per-run arrays).

    truth: (T+1, 3) true poses; controls: (T, 2) odometry ``[v, ω]`` moving step k to k+1;
    z: (T, L, 2) range-bearing measurements taken at pose k+1, one slot per landmark;
    visible: (T, L) which slots hold a real sighting (landmark within range);
    landmarks: (L, 2); x0: (3,) initial estimate; P0: (3, 3) its claimed covariance;
    Q, R: the true noise covariances; process_noise: (T, 3); sensor_noise: (T, L, 2); seed.
    """

    truth: np.ndarray
    controls: np.ndarray
    z: np.ndarray
    visible: np.ndarray
    landmarks: np.ndarray
    x0: np.ndarray
    P0: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    process_noise: np.ndarray
    sensor_noise: np.ndarray
    seed: int


def simulate(
    n_steps: int = DEFAULT_STEPS,
    *,
    seed: int = DEFAULT_SEED,
    runs: int | None = None,
    speed: float = DEFAULT_SPEED,
    landmarks=None,
    sensor_range: float = DEFAULT_SENSOR_RANGE,
    q_std=DEFAULT_Q_STD,
    r_std=DEFAULT_R_STD,
    p0_std=DEFAULT_P0_STD,
    bad_init: bool = False,
) -> Scenario:
    """Simulate the localizer scenario; ``runs=N`` gives N independent noise draws of the same loop.

    With ``bad_init=True`` the initial estimate is offset by :data:`BAD_INIT_OFFSET` and claims the
    small covariance ``diag(BAD_INIT_P0_STD)²``; its random error is still drawn from ``p0_std``.
    """
    if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 1):
        raise ValueError(f"n_steps: expected an integer >= 1, got {n_steps!r}")
    if runs is not None and not (isinstance(runs, (int, np.integer)) and runs >= 1):
        raise ValueError(f"runs: expected None or an integer >= 1, got {runs!r}")
    q_std, r_std, p0_std = (np.asarray(s, dtype=float) for s in (q_std, r_std, p0_std))
    for name, s, n in (("q_std", q_std, 3), ("r_std", r_std, 2), ("p0_std", p0_std, 3)):
        if s.shape != (n,) or not np.all(np.isfinite(s)) or np.any(s < 0):
            raise ValueError(f"{name}: expected {n} finite standard deviations >= 0, got {s.tolist()}")
    rng = np.random.default_rng(seed)
    omega = 2.0 * np.pi / n_steps
    radius = speed / omega
    lms = default_landmarks(radius) if landmarks is None else np.asarray(landmarks, dtype=float)
    if lms.ndim != 2 or lms.shape[1] != 2:
        raise ValueError(f"landmarks: expected shape (L, 2), got {lms.shape}")

    N = 1 if runs is None else runs
    L = lms.shape[0]
    controls = np.tile([speed, omega], (n_steps, 1))
    w = rng.standard_normal((N, n_steps, 3)) * q_std
    v = rng.standard_normal((N, n_steps, L, 2)) * r_std
    init_err = rng.standard_normal((N, 3)) * p0_std

    truth = np.zeros((N, n_steps + 1, 3))
    for k in range(n_steps):
        nxt = unicycle_f(truth[:, k], controls[k]) + w[:, k]
        nxt[:, 2] = wrap_angle(nxt[:, 2])
        truth[:, k + 1] = nxt
    # what the sensor reads along the path: each landmark seen from every pose after a move at once
    poses = truth[:, 1:].reshape(-1, 3)
    z = np.zeros((N, n_steps, L, 2))
    for j in range(L):
        z[:, :, j] = range_bearing_h(poses, lms[j]).reshape(N, n_steps, 2) + v[:, :, j]
    z[..., 1] = wrap_angle(z[..., 1])
    dist = np.linalg.norm(truth[:, 1:, None, :2] - lms[None, None], axis=-1)
    visible = dist <= sensor_range

    x0 = truth[:, 0] + init_err
    if bad_init:
        x0 = x0 + np.asarray(BAD_INIT_OFFSET)
    x0[:, 2] = wrap_angle(x0[:, 2])
    P0 = np.diag(np.asarray(BAD_INIT_P0_STD) ** 2) if bad_init else np.diag(p0_std**2)

    def one(a):
        return a[0] if runs is None else a

    return Scenario(
        truth=one(truth),
        controls=controls,
        z=one(z),
        visible=one(visible),
        landmarks=lms,
        x0=one(x0),
        P0=P0,
        Q=np.diag(q_std**2),
        R=np.diag(r_std**2),
        process_noise=one(w),
        sensor_noise=one(v),
        seed=int(seed),
    )
