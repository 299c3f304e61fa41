"""Probes of a learner's localizer for the classic mistakes, by replaying one tick from its own
estimates (:func:`replay`) under each of them. The replay without a mistake is also what the NIS of a
learner's estimates is recomputed from (:func:`.consistency.assess`), and what a learner's filter is
compared with tick for tick first (:func:`exact_ticks`).

A filter that is not consistent is named by the mistake whose replay reproduces its estimates
(:func:`likely_cause`), and where it first departs from one reference tick (:func:`first_departure`).
Two mistakes leave a filter consistent, so the verdict alone misses them: one sighting used per tick
and the others dropped (:func:`discarded_sightings`), and the prediction stored instead of the
posterior (:func:`stored_priors`). Two ways of writing the localizer differ from the reference and
are right (:data:`ALTERNATIVES`); a wrong NIS next to right estimates is named by
:func:`reported_nis_cause`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.filters import _gain

from ..kernel.callbacks import build
from .common import quiet
from .harness import H_of, h_of
from .mistakes import Mistake, diagnose

# --- one reference tick from each of a learner's estimates --------------------------------------------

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
    x = xs[:, :T].reshape(N * T, 3)
    P = Ps[:, :T].reshape(N * T, 3, 3)
    u = np.broadcast_to(batch.controls, (N, T, 2)).reshape(N * T, 2)
    z = batch.z.reshape(N * T, L, 2)
    visible = batch.visible.reshape(N * T, L)
    Q = q * (batch.Q if Q is None else Q)
    R = r * (batch.R if R is None else R)
    x_before, P_before = x, P
    first = np.ones(N * T, dtype=bool)
    F = ekf_ref.unicycle_F(ekf_ref.unicycle_f(x, u) if F_at_pred else x, u)
    x = ekf_ref.unicycle_f(x, u)
    P = F @ P @ np.swapaxes(F, -1, -2) + Q
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    none_seen = ~visible.any(-1)
    if blind == "keep":
        x = np.where(none_seen[:, None], x_before, x)
        P = np.where(none_seen[:, None, None], P_before, P)
    elif blind == "no_Q":
        P = np.where(none_seen[:, None, None], P - Q, P)
    nis = np.full((N * T, L), np.nan)
    y_all = np.full((N * T, L, 2), np.nan)
    y_raw_all = np.full((N * T, L, 2), np.nan)
    S_all = np.full((N * T, L, 2, 2), np.nan)
    x_post = np.full((N * T, L, 3), np.nan)
    applied = visible
    if only_sighting is not None:  # the one landmark per row whose update is kept
        order = np.arange(L) if only_sighting == "first" else np.arange(L)[::-1]
        pick = order[np.argmax(visible[:, order], axis=1)]
        applied = visible & (np.arange(L)[None, :] == pick[:, None])
    if update and joint:
        x, P = _joint(batch, x, P, z, visible, R, (nis, y_all, y_raw_all, S_all, x_post))
    elif update:
        for j in range(L - 1, -1, -1) if reverse else range(L):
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
                H = ekf_ref.range_bearing_H(s if h_only else lin_point(s), lm)
                return H if H_sign is None else H * H_sign

            if gain is None:
                up = ekf_ref.ekf_update_batch(
                    x, P, z[:, j], R, h, H_jac, residual=residual, mask=seen, validate=False
                )
            else:
                up = _wrong_gain_update(x, P, z[:, j], R, h, H_jac, residual, seen, gain)
            nis[seen, j] = ekf_ref.nis(up.y[seen], up.S[seen])
            y_all[seen, j], S_all[seen, j] = up.y[seen], up.S[seen]
            y_raw_all[seen, j] = (z[:, j] - h(x))[seen]
            x_post[seen, j] = up.x[seen]
            keep = applied[:, j]
            x = np.where(keep[:, None], up.x, x)
            P = np.where(keep[:, None, None], up.P, P)
            first = first & ~keep
    return Tick(
        x.reshape(N, T, 3),
        P.reshape(N, T, 3, 3),
        nis.reshape(N, T, L),
        y_all.reshape(N, T, L, 2),
        y_raw_all.reshape(N, T, L, 2),
        S_all.reshape(N, T, L, 2, 2),
        x_post.reshape(N, T, L, 3),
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


# --- the NIS a learner reports next to right estimates ---------------------------------------------------


class Sightings(NamedTuple):
    """Every sighting of a replayed tick, flattened: the innovation y (n, 2) wrapped and y_raw not,
    its S (n, 2, 2), R, the innovation after that sighting's own update, y_after (n, 2), and the
    index of each sighting's tick among the ticks (n,), for a tick's average."""

    y: np.ndarray
    y_raw: np.ndarray
    S: np.ndarray
    R: np.ndarray
    y_after: np.ndarray
    tick: np.ndarray

    def quadratic(self, y, S) -> np.ndarray:
        return np.einsum("ni,ni->n", y, np.linalg.solve(S, y[..., None])[..., 0])

    def nis(self) -> np.ndarray:
        return self.quadratic(self.y, self.S)


def sightings(batch, tick: Tick) -> Sightings:
    """The sightings of ``tick`` (replayed on ``batch``) in the order of ``batch.visible``'s True entries."""
    seen = batch.visible
    y_after = np.full(tick.y.shape, np.nan)
    for j, lm in enumerate(batch.landmarks):
        m = seen[..., j]
        if m.any():
            y_after[m, j] = ekf_ref.range_bearing_residual(
                batch.z[m, j], ekf_ref.range_bearing_h(tick.x_post[m, j], lm)
            )
    ticks = np.broadcast_to(np.arange(seen[..., 0].size).reshape(seen.shape[:-1])[..., None], seen.shape)
    return Sightings(tick.y[seen], tick.y_raw[seen], tick.S[seen], batch.R, y_after[seen], ticks[seen])


def _tick_mean(c: Sightings) -> np.ndarray:
    nis = c.nis()
    total = np.bincount(c.tick, weights=nis)
    count = np.bincount(c.tick)
    return (total / np.maximum(count, 1))[c.tick]


#: What a NIS that is not yᵀ S⁻¹ y usually is, computed from each sighting's own y and S.
NIS_REPORT_MISTAKES = [
    Mistake(
        "yᵀ y, the squared length of the innovation without S⁻¹: NIS = y @ np.linalg.solve(S, y)",
        lambda c: np.einsum("ni,ni->n", c.y, c.y),
    ),
    Mistake(
        "yᵀ S y: S where S⁻¹ belongs — NIS = y @ np.linalg.solve(S, y)",
        lambda c: np.einsum("ni,nij,nj->n", c.y, c.S, c.y),
    ),
    Mistake(
        "half of yᵀ S⁻¹ y: divided by the two measurement dimensions? The NIS is the plain quadratic form",
        lambda c: 0.5 * c.nis(),
    ),
    Mistake(
        "the square root of yᵀ S⁻¹ y (a Mahalanobis distance): the NIS is its square",
        lambda c: np.sqrt(c.nis()),
    ),
    Mistake(
        "computed after the update: y must be the innovation of the update itself, z − h(x⁻), not z − h(x⁺)",
        lambda c: c.quadratic(c.y_after, c.S),
    ),
    Mistake(
        "computed with S without its R: S = H P⁻ Hᵀ + R, the S of the update",
        lambda c: c.quadratic(c.y, c.S - c.R),
    ),
    Mistake(
        "computed from the bearing innovation before it is wrapped (it shows only near ±180°): use the "
        "wrapped y of the update",
        lambda c: c.quadratic(c.y_raw, c.S),
    ),
    Mistake(
        "the average of the tick's sightings, stored in each of them: store each sighting's own NIS",
        _tick_mean,
    ),
]


def _nis_close(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-5, atol=1e-9))


def reported_nis_cause(got: np.ndarray, case: Sightings) -> str:
    """What a reported NIS ``got`` (n,) is, when it is not yᵀ S⁻¹ y: the mistake that reproduces it
    at every sighting, or what was measured and the candidates, most likely first."""
    want = case.nis()
    hint = diagnose(got, want, case, NIS_REPORT_MISTAKES, close=_nis_close)
    if hint:
        return f"it is {hint}"
    bad = ~np.isclose(got, want, rtol=1e-5, atol=1e-9)
    ratio = got[bad] / np.where(want[bad] > 0, want[bad], np.nan)
    small = float(np.mean(ratio < 1))
    measured = (
        f"{bad.mean():.0%} of the sightings differ; there, yours is smaller at {small:.0%} of them, "
        f"{np.nanmin(ratio):.3g} to {np.nanmax(ratio):.3g} times yᵀ S⁻¹ y (median {np.nanmedian(ratio):.3g})"
    )
    if bad.mean() < 0.2:
        candidates = [
            "a bearing innovation that is not wrapped (it shows only near ±180°)",
            "another sighting's NIS in this slot (the index j of the loop?)",
            "an average over the tick's sightings",
        ]
    elif np.nanmax(ratio) - np.nanmin(ratio) < 1e-6 * np.nanmax(np.abs(ratio)):
        candidates = [f"a constant factor {np.nanmedian(ratio):.3g} in the formula"]
    elif small >= 0.5:
        candidates = [
            "computed after the update (from z − h(x⁺))",
            "S⁻¹ left out or replaced by S (yᵀ y, yᵀ S y)",
            "the innovation of another sighting or tick",
        ]
    else:
        candidates = [
            "S without its R, or with P instead of P⁻",
            "a bearing innovation that is not wrapped",
            "the innovation of another sighting or tick",
        ]
    return f"no classic mistake reproduces it: {measured}. Candidates, most likely first: " + "; ".join(
        f"({n}) {c}" for n, c in enumerate(candidates, 1)
    )
