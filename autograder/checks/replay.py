"""One reference tick from each of a learner's estimates: from every posterior ``xs[:, k]`` the
reference EKF predicts with ``u[k]`` and updates with the sightings of tick k, all runs and steps at
once (:func:`replay`), optionally under a variation (Q or R scaled, a wrong gain, an unwrapped
bearing, the wrong landmark, ...). A learner's filter whose next estimates the plain replay
reproduces *is* the reference EKF on those runs; one whose next estimates a variation reproduces
makes that mistake (:mod:`.probes` names them). The replay is also where the NIS of a learner's
estimates is recomputed from (:func:`.assessment.assess`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.filters import _gain

#: A learner's estimate "matches" a replayed tick if it agrees to this (relative) tolerance.
MATCH_RTOL = 1e-6


class Tick(NamedTuple):
    """One reference tick from each learner posterior: (N, T, 3), (N, T, 3, 3), NIS (N, T, L); and,
    per sighting, the innovation y (wrapped) and y_raw (not), its S (N, T, L, 2, 2) and the
    estimate right after that sighting's update, x_post (N, T, L, 3) (NaN where not seen)."""

    x: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    y: np.ndarray | None = None
    y_raw: np.ndarray | None = None
    S: np.ndarray | None = None
    x_post: np.ndarray | None = None


def replay(
    batch: ekf_ref.Scenario,
    xs: np.ndarray,
    Ps: np.ndarray,
    *,
    q: float = 1.0,
    r: float = 1.0,
    Q: np.ndarray | None = None,
    R: np.ndarray | None = None,
    residual: Callable = ekf_ref.range_bearing_residual,
    update: bool = True,
    H_sign: np.ndarray | None = None,
    landmark_index: Callable[[int, int], int] | None = None,
    F_at_pred: bool = False,
    lin_at_prior: str | None = None,
    only_sighting: str | None = None,
    blind: str | None = None,
    reverse: bool = False,
    joint: bool = False,
    h_only: bool = False,
    gain: str | None = None,
) -> Tick:
    """From every learner posterior ``xs[:, k]``, do one reference tick (predict with ``u[k]``, then
    one update per visible landmark) under the given variation; all runs and steps at once.

    ``q``, ``r`` scale the scenario's Q and R; ``Q``, ``R`` replace them. ``lin_at_prior``: evaluate
    h and H at the state *before the move* for the first update of each tick (``"first"``) or for
    all of them (``"all"``). ``only_sighting``: apply only the ``"first"`` or the ``"last"``
    sighting of each tick (the others still get their NIS computed). ``blind``: on a tick without
    a sighting, ``"keep"`` the estimate before the move, or predict with ``"no_Q"``. ``reverse``:
    the sightings in reverse landmark order. ``joint``: all sightings of a tick in one stacked
    update (each sighting's NIS from its own block of the stacked S). ``h_only``: ``lin_at_prior``
    applies to h alone (H at the current state). ``gain``: the gain computed wrong, one of
    :data:`WRONG_GAINS` (the Joseph form keeps the true R).
    """
    N, T1 = xs.shape[:2]
    T, L = T1 - 1, batch.landmarks.shape[0]
    x_before = xs[:, :T].reshape(N * T, 3)
    P_before = Ps[:, :T].reshape(N * T, 3, 3)
    z = batch.z.reshape(N * T, L, 2)
    visible = batch.visible.reshape(N * T, L)
    Q = q * (batch.Q if Q is None else Q)
    R = r * (batch.R if R is None else R)
    u = np.broadcast_to(batch.controls, (N, T, 2)).reshape(N * T, 2)
    x, P = _predict(x_before, P_before, u, Q, ~visible.any(-1), F_at_pred, blind)
    record = _Record(N * T, L)
    if update and joint:
        x, P = _joint(batch, x, P, z, visible, R, record.arrays())
    elif update:
        applied = visible
        if only_sighting is not None:  # the one landmark per row whose update is kept
            order = np.arange(L) if only_sighting == "first" else np.arange(L)[::-1]
            pick = order[np.argmax(visible[:, order], axis=1)]
            applied = visible & (np.arange(L)[None, :] == pick[:, None])
        landmarks = range(L - 1, -1, -1) if reverse else range(L)
        first = np.ones(N * T, dtype=bool)
        for j in (j for j in landmarks if visible[:, j].any()):
            lm = batch.landmarks[j if landmark_index is None else landmark_index(j, L)]
            at_prior = first if lin_at_prior == "first" else np.full(N * T, lin_at_prior == "all")
            h, H_jac = _linearized(lm, at_prior, x_before, h_only, H_sign)
            up = _update(x, P, z[:, j], R, h, H_jac, residual, visible[:, j], gain)
            record.sighting(j, visible[:, j], up, z[:, j] - h(x))
            keep = applied[:, j]
            x = np.where(keep[:, None], up.x, x)
            P = np.where(keep[:, None, None], up.P, P)
            first = first & ~keep
    return record.tick(N, T, x, P)


def _predict(x, P, u, Q, none_seen, F_at_pred: bool, blind: str | None):
    """The reference prediction of every row; ``F_at_pred`` evaluates F after the move; ``blind``
    changes the rows ``none_seen`` (``"keep"`` the estimate before the move, or ``"no_Q"``)."""

    def F_jac(s, u):
        return ekf_ref.unicycle_F(ekf_ref.unicycle_f(s, u) if F_at_pred else s, u)

    x_pred, P_pred = ekf_ref.ekf_predict_batch(x, P, u, Q, ekf_ref.unicycle_f, F_jac, validate=False)
    if blind == "keep":
        return np.where(none_seen[:, None], x, x_pred), np.where(none_seen[:, None, None], P, P_pred)
    if blind == "no_Q":
        return x_pred, np.where(none_seen[:, None, None], P_pred - Q, P_pred)
    return x_pred, P_pred


def _linearized(lm, at_prior, x_before, h_only: bool, H_sign):
    """h and H of landmark ``lm``, evaluated at ``x_before`` (the state before the move) in the rows
    ``at_prior`` and at the state given elsewhere; ``h_only``: H always at the state given;
    ``H_sign`` multiplies H entry by entry."""

    def at(s):
        return np.where(at_prior[:, None], x_before, s)

    def h(s):
        return ekf_ref.range_bearing_h(at(s), lm)

    def H_jac(s):
        H = ekf_ref.range_bearing_H(s if h_only else at(s), lm)
        return H if H_sign is None else H * H_sign

    return h, H_jac


def _update(x, P, z, R, h, H_jac, residual, seen, gain: str | None):
    """The reference update of the rows ``seen``, or one with the gain computed wrong (``gain``)."""
    if gain is None:
        return ekf_ref.ekf_update_batch(x, P, z, R, h, H_jac, residual=residual, mask=seen, validate=False)
    return _wrong_gain_update(x, P, z, R, h, H_jac, residual, seen, gain)


class _Record:
    """What each sighting of a tick leaves, row by row (NaN where not seen): its NIS, innovation
    (wrapped and raw), S and the estimate right after its update."""

    def __init__(self, rows: int, L: int):
        self.nis = np.full((rows, L), np.nan)
        self.y = np.full((rows, L, 2), np.nan)
        self.y_raw = np.full((rows, L, 2), np.nan)
        self.S = np.full((rows, L, 2, 2), np.nan)
        self.x_post = np.full((rows, L, 3), np.nan)

    def arrays(self) -> tuple:
        return self.nis, self.y, self.y_raw, self.S, self.x_post

    def sighting(self, j: int, seen, up, y_raw) -> None:
        self.nis[seen, j] = ekf_ref.nis(up.y[seen], up.S[seen])
        self.y[seen, j], self.S[seen, j] = up.y[seen], up.S[seen]
        self.y_raw[seen, j] = y_raw[seen]
        self.x_post[seen, j] = up.x[seen]

    def tick(self, N: int, T: int, x, P) -> Tick:
        L = self.nis.shape[1]
        return Tick(
            x.reshape(N, T, 3),
            P.reshape(N, T, 3, 3),
            self.nis.reshape(N, T, L),
            self.y.reshape(N, T, L, 2),
            self.y_raw.reshape(N, T, L, 2),
            self.S.reshape(N, T, L, 2, 2),
            self.x_post.reshape(N, T, L, 3),
        )


#: Gains computed the wrong way, ``K(S, HP, R)`` (the right one: ``(S⁻¹ H P)ᵀ = P Hᵀ S⁻¹``).
WRONG_GAINS = {
    "no_R": lambda S, HP, R: _gain(S - R, HP),  # S = H P Hᵀ: R missing
    "S": lambda S, HP, R: _T(HP) @ S,  # S where S⁻¹ belongs
    "1/S": lambda S, HP, R: _T(HP) @ (1.0 / S),  # S inverted entry by entry
}


def _T(A):
    return np.swapaxes(A, -1, -2)


def _wrong_gain_update(x, P, z, R, h, H_jac, residual, mask, gain: str):
    """:func:`ekf_ref.ekf_update_batch` with the gain computed as :data:`WRONG_GAINS` ``[gain]``; the
    innovation, S and the Joseph form (with the true R) as the reference computes them."""
    with np.errstate(all="ignore"):
        H = H_jac(x)
        y = residual(z, h(x))
        HP = H @ P
        S = HP @ _T(H) + R
        K = WRONG_GAINS[gain](S, HP, R)
        A = np.eye(P.shape[-1]) - K @ H
        P_new = A @ P @ _T(A) + K @ R @ _T(K)
        x_new = x + (K @ y[..., None])[..., 0]
    seen = np.asarray(mask, dtype=bool)[:, None]
    return ekf_ref.Update(
        np.where(seen, x_new, x),
        np.where(seen[..., None], 0.5 * (P_new + _T(P_new)), P),
        np.where(seen, y, 0.0),
        S,
        np.where(seen[..., None], K, 0.0),
    )


def _joint(batch, x, P, z, visible, R, out):
    """All sightings of each row in one stacked update, rows grouped by what they see."""
    nis, y_all, y_raw_all, S_all, x_post = out
    x, P = x.copy(), P.copy()
    patterns, which = np.unique(visible, axis=0, return_inverse=True)
    for p, pattern in enumerate(patterns):
        seen = np.flatnonzero(pattern)
        rows = np.flatnonzero(which.ravel() == p)
        if seen.size == 0:
            continue
        lms = batch.landmarks[seen]
        up = ekf_ref.ekf_update_batch(
            x[rows],
            P[rows],
            z[rows][:, seen].reshape(rows.size, -1),
            np.kron(np.eye(seen.size), R),
            lambda s, lms=lms: ekf_ref.range_bearing_h_multi(s, lms),
            lambda s, lms=lms: ekf_ref.range_bearing_H_multi(s, lms),
            ekf_ref.range_bearing_residual,
            validate=False,
        )
        z_pred = ekf_ref.range_bearing_h_multi(x[rows], lms)
        for n, j in enumerate(seen):
            block = slice(2 * n, 2 * n + 2)
            y_all[rows, j], S_all[rows, j] = up.y[:, block], up.S[:, block, block]
            y_raw_all[rows, j] = z[rows, j] - z_pred[:, block]
            nis[rows, j] = ekf_ref.nis(up.y[:, block], up.S[:, block, block])
            x_post[rows, j] = up.x
        x[rows], P[rows] = up.x, up.P
    return x, P


def matches_next(x_next, P_next, tick: Tick) -> np.ndarray:
    """(N, T) bool: estimates x_next (N, T, 3), P_next (N, T, 3, 3) equal ``tick``'s."""
    diff = x_next - tick.x
    diff[..., 2] = ekf_ref.wrap_angle(diff[..., 2])  # a heading may or may not have been wrapped yet
    ok_x = np.all(np.abs(diff) <= MATCH_RTOL * (1 + np.abs(tick.x)), axis=-1)
    scale = 1e-9 + np.max(np.abs(tick.P), axis=(-1, -2))
    ok_P = np.max(np.abs(P_next - tick.P), axis=(-1, -2)) <= MATCH_RTOL * scale
    return ok_x & ok_P


def tick_matches(tick: Tick, xs, Ps) -> np.ndarray:
    """(N, T) bool: the learner's estimate at k+1 equals the replayed tick from its estimate at k."""
    return matches_next(xs[:, 1:], Ps[:, 1:], tick)


def next_estimates(xs, Ps) -> Tick:
    """The learner's estimates at steps 1..T, as a Tick to compare replays with."""
    return Tick(xs[:, 1:], Ps[:, 1:], None)
