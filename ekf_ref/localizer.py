"""The landmark localizer of chapter 6: ekf_step over a simulated scenario, with its statistics."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .angles import wrap_angle
from .consistency import nees, nis
from .filters import ekf_predict_batch, ekf_update_batch, range_bearing_residual
from .models import range_bearing_H, range_bearing_h, unicycle_F, unicycle_f
from .scenario import Scenario


class Run(NamedTuple):
    """Localizer output for N runs (leading axis; N = 1 for a single scenario).

    x: (N, T+1, 3) estimates; P: (N, T+1, 3, 3); nis: (N, T, L) NIS of each sighting (NaN where the
    landmark was not seen); nees: (N, T+1); error: (N, T+1, 3) truth minus estimate, heading wrapped.
    """

    x: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    nees: np.ndarray
    error: np.ndarray


def estimation_error(truth, x):
    """``truth - x`` with the heading component wrapped: (..., 3)."""
    e = np.asarray(truth, dtype=float) - np.asarray(x, dtype=float)
    e[..., 2] = wrap_angle(e[..., 2])
    return e


def run_localizer(
    scenario: Scenario,
    Q=None,
    R=None,
    P0=None,
    *,
    x0=None,
    F_jac=unicycle_F,
    H_jac=range_bearing_H,
    residual=range_bearing_residual,
) -> Run:
    """Run the EKF localizer over every run of ``scenario``, vectorized across runs.

    Each tick predicts with the odometry, then updates once per visible landmark, in landmark order
    (only the runs that see it). Q, R, P0 and x0 ((N, 3) or (3,)) default to the scenario's; pass
    others to mis-tune the filter. The parts can be replaced too, to see what a wrong one does:
    ``F_jac(x, u)``, ``H_jac(x, landmark)`` and ``residual(z, z_pred)``, each taking stacks (N, ...)
    as the ``ekf_ref`` models do. A step whose S or P is no longer a covariance (a filter that blew
    up) gets an infinite NIS or NEES instead of an error.
    """
    truth = scenario.truth if scenario.truth.ndim == 3 else scenario.truth[None]
    z = scenario.z if scenario.z.ndim == 4 else scenario.z[None]
    visible = scenario.visible if scenario.visible.ndim == 3 else scenario.visible[None]
    N, T, L = truth.shape[0], scenario.controls.shape[0], scenario.landmarks.shape[0]
    x = np.broadcast_to(np.asarray(scenario.x0 if x0 is None else x0, dtype=float), (N, 3)).copy()
    P = np.broadcast_to(np.asarray(scenario.P0 if P0 is None else P0, dtype=float), (N, 3, 3)).copy()
    Q = scenario.Q if Q is None else np.asarray(Q, dtype=float)
    R = scenario.R if R is None else np.asarray(R, dtype=float)

    xs = np.empty((N, T + 1, 3))
    Ps = np.empty((N, T + 1, 3, 3))
    nis_all = np.full((N, T, L), np.nan)
    xs[:, 0], Ps[:, 0] = x, P
    for k in range(T):
        x, P = ekf_predict_batch(x, P, scenario.controls[k], Q, unicycle_f, F_jac, validate=False)
        for j in range(L):
            seen = np.flatnonzero(visible[:, k, j])
            if seen.size == 0:
                continue
            lm = scenario.landmarks[j]
            up = ekf_update_batch(
                x[seen],
                P[seen],
                z[seen, k, j],
                R,
                lambda s, lm=lm: range_bearing_h(s, lm),
                lambda s, lm=lm: H_jac(s, lm),
                residual,
                validate=False,
            )
            nis_all[seen, k, j] = _or_inf(nis, up.y, up.S)
            x, P = x.copy(), P.copy()
            x[seen], P[seen] = up.x, up.P
        xs[:, k + 1], Ps[:, k + 1] = x, P
    err = estimation_error(truth, xs)
    return Run(xs, Ps, nis_all, _or_inf(nees, err, Ps), err)


def _or_inf(statistic, v, C):
    """``statistic(v, C)``, or inf everywhere when C is no longer a covariance (the filter blew up)."""
    try:
        return statistic(v, C)
    except ValueError:
        return np.full(np.shape(v)[:-1], np.inf)
