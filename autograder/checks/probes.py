"""Probes of a learner's localizer for the classic mistakes, each a variation of the replayed tick
(:func:`.replay.replay`) from the learner's own estimates.

A filter that is not consistent is named by the mistake whose replay reproduces its estimates
(:func:`likely_cause`), and where it first departs from one reference tick (:func:`first_departure`).
Two mistakes leave a filter consistent, so the verdict alone misses them: one sighting used per tick
and the others dropped (:func:`discarded_sightings`), and the prediction stored instead of the
posterior (:func:`stored_priors`). Two ways of writing the localizer differ from the reference and
are right (:data:`ALTERNATIVES`); :func:`exact_ticks` accepts them as it accepts the reference.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import ekf_ref

from ..kernel.callbacks import build
from ..kernel.calls import quiet
from .harness import H_of, h_of
from .mistakes import Mistake, diagnose
from .replay import Tick, matches_next, next_estimates, replay, tick_matches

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
        "R is missing from S: S = H P⁻ Hᵀ + R (without the sensor's R the gain trusts each reading as if "
        "it were exact)",
        gain="no_R",
    ),
    _replayed("R is left out of the update: S = H P⁻ Hᵀ + R, and the Joseph form's + K R Kᵀ", r=0.0),
    _replayed("S is not inverted: K = P⁻ Hᵀ S⁻¹, np.linalg.solve(S, H @ P⁻).T, not P⁻ Hᵀ S", gain="S"),
    _replayed(
        "S is inverted entry by entry (1 / S): S⁻¹ is the matrix inverse, K = np.linalg.solve(S, H @ P⁻).T",
        gain="1/S",
    ),
    _replayed(
        "the bearing innovation is not wrapped: near ±180° a tiny surprise becomes a jump of 2π "
        "(ekf_ref.ekf_update and ekf_step wrap it only when given ekf_ref.range_bearing_residual)",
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
    _replayed(
        "h is evaluated at the state before the move (H at the prediction): y = z − h(x⁻), with h at the "
        "*predicted* state x⁻",
        lin_at_prior="first",
        h_only=True,
    ),
    # Q or R off by a factor: the filter is the reference with the wrong noise, which statistics
    # see only when the factor is large, a replay always.
    _replayed("Q is 10 times too small: use the Q given (scenario.Q) in the predict", q=0.1),
    _replayed("Q is half the Q given: use scenario.Q itself in the predict", q=0.5),
    _replayed("Q is twice the Q given (added twice?): P⁻ = F P Fᵀ + Q, once", q=2.0),
    _replayed("Q is 10 times too large: use the Q given (scenario.Q) in the predict", q=10.0),
    _replayed("R is half the R given: use scenario.R itself in the update", r=0.5),
    _replayed("R is twice the R given (added twice?): S = H P⁻ Hᵀ + R, once", r=2.0),
    _replayed(
        "R is the lesson's default, not the R the step is given: use the argument R",
        R=np.diag(np.asarray(ekf_ref.scenario.DEFAULT_R_STD) ** 2),
    ),
    _replayed(
        "Q is the lesson's default, not the Q the step is given: use the argument Q",
        Q=np.diag(np.asarray(ekf_ref.scenario.DEFAULT_Q_STD) ** 2),
    ),
    # A tick without a sighting (z=None for a step): the prediction alone.
    _replayed(
        "with no landmark in view (z=None) the estimate before the move is returned: return the "
        "prediction f(x, u), F P Fᵀ + Q",
        blind="keep",
    ),
    _replayed(
        "with no landmark in view (z=None) the prediction leaves out Q: P⁻ = F P Fᵀ + Q on every tick",
        blind="no_Q",
    ),
]

#: Localizers written differently from the reference and right: a replay that reproduces one of
#: them tick for tick is as good as the reference's (these differ from it by linearization terms of
#: second order, up to a tenth of a standard deviation at ticks with two sightings).
ALTERNATIVES = [
    _replayed("the sightings of each tick in reverse landmark order", reverse=True),
    _replayed("all sightings of a tick in one stacked update", joint=True),
]


def exact_ticks(batch, xs, Ps) -> tuple[str, Tick] | None:
    """Whether every estimate of the learner is one reference tick from its previous one (within
    :data:`MATCH_RTOL`): then its filter *is* the reference EKF on these runs. Returns ``("",
    tick)`` for the reference, ``(what, tick)`` for one of the :data:`ALTERNATIVES`, or None."""
    learner = next_estimates(xs, Ps)
    with quiet():
        reference = replay(batch, xs, Ps)
        if matches_next(learner.x, learner.P, reference).all():
            return "", reference
        for alternative in ALTERNATIVES:
            tick = alternative.answer(Estimates(batch, xs, Ps))
            if isinstance(tick, Tick) and matches_next(learner.x, learner.P, tick).all():
                return alternative.text(None), tick
    return None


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
                    x, P, z[:, j], batch.R, build(h_of(batch.landmarks[j])), build(H_of(batch.landmarks[j])),
                    ekf_ref.range_bearing_residual, mask=vis[:, j], validate=False,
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
    sights = (
        f"{len(seen)} sighting{'s' if len(seen) != 1 else ''}, landmarks {seen.tolist()}"
        if len(seen)
        else "no landmark in view: a step gets z=None"
    )
    return (
        f"run {i}, step {k + 1} ({sights}): from your estimate at step {k}, one predict and update give "
        f"x = {fmt(tick.x[i, k], precision=4, separator=', ')}, yours is "
        f"{fmt(xs[i, k + 1], precision=4, separator=', ')}"
        + (
            f"; the covariance differs: standard deviations {fmt(np.sqrt(np.diag(tick.P[i, k])), precision=4, separator=', ')}, "
            f"yours {fmt(np.sqrt(np.abs(np.diag(Ps[i, k + 1]))), precision=4, separator=', ')}"
            if np.allclose(xs[i, k + 1], tick.x[i, k], rtol=1e-4, atol=1e-6)
            else ""
        )
    )
