"""Probes of a learner's localizer for the classic mistakes, by replaying one tick from its own
estimates (:func:`replay`) under each of them. The replay without a mistake is also what the NIS of a
learner's estimates is recomputed from (:func:`.consistency.assess`).

A filter that is not consistent is named by the mistake whose replay reproduces its estimates
(:func:`likely_cause`), and where it first departs from one reference tick (:func:`first_departure`).
Two mistakes leave a filter consistent, so the verdict alone misses them: one sighting used per tick
and the others dropped (:func:`discarded_sightings`), and the prediction stored instead of the
posterior (:func:`stored_priors`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .common import quiet
from .harness import H_of, h_of
from .mistakes import Mistake, diagnose

# --- one reference tick from each of a learner's estimates --------------------------------------------

#: A learner's estimate "matches" a replayed tick if it agrees to this (relative) tolerance.
MATCH_RTOL = 1e-6


class Tick(NamedTuple):
    """One reference tick from each learner posterior: (N, T, 3), (N, T, 3, 3), NIS (N, T, L)."""

    x: np.ndarray
    P: np.ndarray
    nis: np.ndarray


def replay(
    batch: ekf_ref.Scenario,
    xs: np.ndarray,
    Ps: np.ndarray,
    *,
    q: float = 1.0,
    r: float = 1.0,
    residual: Callable = ekf_ref.range_bearing_residual,
    update: bool = True,
    H_sign: np.ndarray | None = None,
    landmark_index: Callable[[int, int], int] | None = None,
    F_at_pred: bool = False,
    lin_at_prior: str | None = None,
    only_sighting: str | None = None,
) -> Tick:
    """From every learner posterior ``xs[:, k]``, do one reference tick (predict with ``u[k]``, then
    one update per visible landmark) under the given variation; all runs and steps at once.

    ``lin_at_prior``: evaluate h and H at the state *before the move* for the first update of each
    tick (``"first"``) or for all of them (``"all"``). ``only_sighting``: apply only the ``"first"``
    or the ``"last"`` sighting of each tick (the others still get their NIS computed).
    """
    N, T1 = xs.shape[:2]
    T, L = T1 - 1, batch.landmarks.shape[0]
    x = xs[:, :T].reshape(N * T, 3)
    P = Ps[:, :T].reshape(N * T, 3, 3)
    u = np.broadcast_to(batch.controls, (N, T, 2)).reshape(N * T, 2)
    z = batch.z.reshape(N * T, L, 2)
    visible = batch.visible.reshape(N * T, L)
    x_before = x
    first = np.ones(N * T, dtype=bool)
    F = ekf_ref.unicycle_F(ekf_ref.unicycle_f(x, u) if F_at_pred else x, u)
    x = ekf_ref.unicycle_f(x, u)
    P = F @ P @ np.swapaxes(F, -1, -2) + q * batch.Q
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    nis = np.full((N * T, L), np.nan)
    applied = visible
    if only_sighting is not None:  # the one landmark per row whose update is kept
        order = np.arange(L) if only_sighting == "first" else np.arange(L)[::-1]
        pick = order[np.argmax(visible[:, order], axis=1)]
        applied = visible & (np.arange(L)[None, :] == pick[:, None])
    if update:
        R = r * batch.R
        for j in range(L):
            seen = visible[:, j]
            if not seen.any():
                continue
            lm = batch.landmarks[j if landmark_index is None else landmark_index(j, L)]

            at_prior = first if lin_at_prior == "first" else np.full(N * T, lin_at_prior == "all")

            def lin_point(s, at_prior=at_prior):
                return np.where(at_prior[:, None], x_before, s)

            def h(s, lm=lm):
                return ekf_ref.range_bearing_h(lin_point(s), lm)

            def H_jac(s, lm=lm):
                H = ekf_ref.range_bearing_H(lin_point(s), lm)
                return H if H_sign is None else H * H_sign

            up = ekf_ref.ekf_update_batch(
                x, P, z[:, j], R, h, H_jac, residual=residual, mask=seen, validate=False
            )
            nis[seen, j] = ekf_ref.nis(up.y[seen], up.S[seen])
            keep = applied[:, j]
            x = np.where(keep[:, None], up.x, x)
            P = np.where(keep[:, None, None], up.P, P)
            first = first & ~keep
    return Tick(x.reshape(N, T, 3), P.reshape(N, T, 3, 3), nis.reshape(N, T, L))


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


# --- the classic mistakes, replayed ------------------------------------------------------------------

_FLIP_BEARING = np.array([[1.0, 1.0, 1.0], [-1.0, -1.0, 1.0]])
_FLIP_RANGE = np.array([[-1.0, -1.0, 1.0], [1.0, 1.0, 1.0]])
_FLIP_OFFSETS = np.array([[-1.0, -1.0, 1.0], [-1.0, -1.0, 1.0]])

DISCARD_LAST = (
    "only the last sighting of each tick updates the estimate: is `x, P = ...` after the loop over the "
    "landmarks instead of inside it? Every sighting must update x and P in turn"
)
DISCARD_FIRST = (
    "only the first sighting of each tick updates the estimate (a `break` in the loop over the "
    "landmarks?): every sighting must update x and P in turn"
)
#: Of the ticks with two or more sightings, the share on which the estimates must equal a filter that
#: drops sightings (and not the reference) for :func:`discarded_sightings` to say so.
DISCARD_SHARE = 0.9


class Estimates(NamedTuple):
    """A learner's estimates (N, T+1, 3) and covariances (N, T+1, 3, 3) on a batched scenario."""

    batch: ekf_ref.Scenario
    xs: np.ndarray
    Ps: np.ndarray


def _replayed(hint: str, **kw) -> Mistake:
    """A classic mistake of the localizer, as the tick it replays from the learner's estimates."""
    return Mistake(hint, lambda e: replay(e.batch, e.xs, e.Ps, **kw))


#: Filters that apply one sighting per tick and drop the others (consistent, so only a replay sees them).
DISCARDS = [_replayed(DISCARD_LAST, only_sighting="last"), _replayed(DISCARD_FIRST, only_sighting="first")]
#: Classic mistakes, as variations of the replayed tick, with what to tell the learner.
MISTAKES = [
    _replayed("the update was skipped: the estimate only dead-reckons (no sighting is used)", update=False),
    _replayed(
        "Q is left out of the predict (P⁻ = F P Fᵀ + Q): the filter thinks its odometry is perfect", q=0.0
    ),
    _replayed("R is 10 times too large: the filter distrusts a good sensor", r=10.0),
    _replayed("R is 10 times too small: the filter over-trusts the sensor", r=0.1),
    _replayed(
        "the bearing innovation is not wrapped: near ±180° a tiny surprise becomes a jump of 2π",
        residual=ekf_ref.subtract_residual,
    ),
    _replayed("the bearing row of H has the wrong sign in its x and y entries", H_sign=_FLIP_BEARING),
    _replayed("the range row of H has the wrong sign", H_sign=_FLIP_RANGE),
    _replayed("dx, dy in H have the wrong sign (they are landmark minus robot)", H_sign=_FLIP_OFFSETS),
    _replayed(
        "each sighting is matched with the next landmark (index off by one)",
        landmark_index=lambda j, L: (j + 1) % L,
    ),
    _replayed(
        "each sighting is matched with the previous landmark (index off by one)",
        landmark_index=lambda j, L: (j - 1) % L,
    ),
    _replayed("every sighting is matched with the first landmark", landmark_index=lambda j, L: 0),
    _replayed(
        "every sighting is matched with the last landmark (a late-binding lambda?)",
        landmark_index=lambda j, L: L - 1,
    ),
    *DISCARDS,
    _replayed("F is evaluated at the predicted state instead of the current estimate", F_at_pred=True),
    _replayed(
        "h and H are evaluated at the state before the move: the update linearizes at the predicted state",
        lin_at_prior="first",
    ),
    _replayed(
        "h and H are evaluated at the state before the move for every sighting: each update linearizes "
        "at the current (predicted, then updated) state",
        lin_at_prior="all",
    ),
]


def likely_cause(batch, xs, Ps) -> str | None:
    """Name the classic mistake whose replayed tick reproduces the learner's estimates, if any: at
    95 % of the ticks where they differ from the reference tick, and at 90 % of all ticks."""
    learner = next_estimates(xs, Ps)
    with quiet():
        reference = replay(batch, xs, Ps)
    off = ~matches_next(learner.x, learner.P, reference)
    if not off.any():
        return None

    def reproduces(a: Tick, b: Tick) -> bool:
        m = matches_next(a.x, a.P, b)
        return m[off].mean() >= 0.95 and m.mean() >= 0.9

    return diagnose(learner, reference, Estimates(batch, xs, Ps), MISTAKES, close=reproduces)


def discarded_sightings(batch, xs, Ps, reference: Tick) -> str | None:
    """Whether the estimates are those of a filter that applies one sighting per tick and drops
    the others. Such a filter can still be consistent (it only knows less), so the verdict alone
    does not catch it; one replayed tick from the learner's own estimates does. ``reference``: the
    reference tick from the learner's estimates, ``replay(batch, xs, Ps)``."""
    several = batch.visible.sum(-1) >= 2  # (N, T): the ticks where dropping sightings shows
    if not several.any():
        return None
    learner = next_estimates(xs, Ps)
    off = ~matches_next(learner.x, learner.P, reference)

    def reproduces(a: Tick, b: Tick) -> bool:
        return np.mean((matches_next(a.x, a.P, b) & off)[several]) >= DISCARD_SHARE

    return diagnose(learner, reference, Estimates(batch, xs, Ps), DISCARDS, close=reproduces)


STORED_PRIOR = (
    "the estimate stored for each tick is its prediction, not its posterior: `estimates.append(x)` (and "
    "P) sits between the predict and the updates; append them after the loop over the landmarks"
)


def stored_priors(batch, xs, Ps, ref) -> bool:
    """Whether ``xs[k + 1]`` is the prediction (with ``u[k]``) from ``xs[k]`` updated with the
    sightings of tick k − 1: a loop that stores its estimate between the predict and the updates.
    Those priors are consistent with the covariances stored beside them, so the verdict passes them.
    ``ref``: where the estimates match the reference tick, ``tick_matches(replay(batch, xs, Ps), xs, Ps)``."""
    N, T1 = xs.shape[:2]
    T, L = T1 - 1, batch.landmarks.shape[0]
    shifted = np.zeros_like(batch.visible[:, :1])
    vis_prev = np.concatenate([shifted, batch.visible[:, : T - 1]], axis=1)  # (N, T, L)
    if not vis_prev.any():
        return False
    z_prev = np.concatenate([np.zeros_like(batch.z[:, :1]), batch.z[:, : T - 1]], axis=1)
    with quiet():
        x = xs[:, :T].reshape(N * T, 3)
        P = Ps[:, :T].reshape(N * T, 3, 3)
        z, vis = z_prev.reshape(N * T, L, 2), vis_prev.reshape(N * T, L)
        for j in range(L):
            if vis[:, j].any():
                up = ekf_ref.ekf_update_batch(
                    x, P, z[:, j], batch.R, h_of(batch.landmarks[j]), H_of(batch.landmarks[j]),
                    mask=vis[:, j], validate=False,
                )  # fmt: skip
                x, P = up.x, up.P
        u = np.broadcast_to(batch.controls, (N, T, 2)).reshape(N * T, 2)
        pred = ekf_ref.ekf_predict_batch(
            x, P, u, batch.Q, ekf_ref.unicycle_f, ekf_ref.unicycle_F, validate=False
        )
        m = tick_matches(Tick(pred.x.reshape(N, T, 3), pred.P.reshape(N, T, 3, 3), None), xs, Ps)
    telling = vis_prev.any(-1)  # ticks after a tick with a sighting: there the two orders differ
    return bool(np.mean((m & ~ref)[telling]) >= DISCARD_SHARE)


def first_departure(batch, xs, Ps) -> str | None:
    """Where the learner's estimate first differs from one reference tick from its own previous one."""
    with quiet():
        tick = replay(batch, xs, Ps)
        ok = tick_matches(tick, xs, Ps)
    if ok.all():
        return None
    i, k = np.argwhere(~ok)[0]
    seen = np.flatnonzero(batch.visible[i, k])
    fmt = np.array2string
    return (
        f"run {i}, step {k + 1} ({len(seen)} sighting{'s' if len(seen) != 1 else ''}, landmarks "
        f"{seen.tolist()}): from your estimate at step {k}, one predict and update give "
        f"x = {fmt(tick.x[i, k], precision=4, separator=', ')}, yours is "
        f"{fmt(xs[i, k + 1], precision=4, separator=', ')}"
    )
