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


def run_localizer(scn: Scenario, Q=None, R=None, P0=None) -> Run:
    """Run the EKF localizer over every run of ``scn``, vectorized across runs.

    Q, R, P0 default to the scenario's true values; pass others to mis-tune the filter. Each tick
    predicts with the odometry, then updates once per visible landmark, in landmark order.
    """
    truth = scn.truth if scn.truth.ndim == 3 else scn.truth[None]
    z = scn.z if scn.z.ndim == 4 else scn.z[None]
    visible = scn.visible if scn.visible.ndim == 3 else scn.visible[None]
    x = np.array(scn.x0, dtype=float).reshape(-1, 3)
    N, T = truth.shape[0], scn.controls.shape[0]
    L = scn.landmarks.shape[0]
    Q = scn.Q if Q is None else np.asarray(Q, dtype=float)
    R = scn.R if R is None else np.asarray(R, dtype=float)
    P = np.broadcast_to(scn.P0 if P0 is None else np.asarray(P0, dtype=float), (N, 3, 3)).copy()

    xs = np.empty((N, T + 1, 3))
    Ps = np.empty((N, T + 1, 3, 3))
    nis_all = np.full((N, T, L), np.nan)
    xs[:, 0], Ps[:, 0] = x, P
    for k in range(T):
        x, P = ekf_predict_batch(x, P, scn.controls[k], Q, unicycle_f, unicycle_F, validate=False)
        for j in range(L):
            seen = visible[:, k, j]
            if not seen.any():
                continue
            lm = scn.landmarks[j]
            up = ekf_update_batch(
                x,
                P,
                z[:, k, j],
                R,
                lambda s, lm=lm: range_bearing_h(s, lm),
                lambda s, lm=lm: range_bearing_H(s, lm),
                range_bearing_residual,
                mask=seen,
                validate=False,
            )
            nis_all[seen, k, j] = nis(up.y[seen], up.S[seen])
            x, P = up.x, up.P
        xs[:, k + 1], Ps[:, k + 1] = x, P
    err = estimation_error(truth, xs)
    return Run(xs, Ps, nis_all, nees(err, Ps), err)
