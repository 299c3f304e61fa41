"""The "Filter by NIS" check: is a learner's localizer honest about its own uncertainty?

A filter can run without crashing and still lie: report a small ellipse around a wrong estimate. The
only way to grade that is statistics over many runs. The check simulates :data:`N_RUNS` loops of the
chapter-6 scenario (:func:`ekf_ref.simulate`, seeded), runs the learner's localizer on each one, and
looks at three things:

* **NEES** ``eᵀ P⁻¹ e`` of the learner's estimates (the simulator knows the truth). Averaged over the
  runs at each time step it should lie in the two-sided band :func:`ekf_ref.chi2_bounds` (3, N).
* **NIS** ``yᵀ S⁻¹ y`` of every sighting, *recomputed* here from the learner's own estimates: from
  the learner's posterior at step k the reference EKF does one tick (predict with the true Q, then
  update with each visible landmark), which gives the innovation each sighting should have had. The
  NIS the learner reports is not trusted; it is compared with these afterwards. Per step, the mean
  over a run's sightings, averaged over the runs, should lie in chi2_bounds(2, N) (a conservative
  band when a step has two sightings).
* **position error** against the reference EKF run on the very same noise.

Verdict, in this order: ``diverged`` (a NaN, or an RMS position error above :data:`DIVERGED_M`
and ten times the reference's); ``over-confident`` (more than :data:`MAX_OUTSIDE` of the steps
above the NEES or the NIS band); ``under-confident`` (more than that below); ``diverged`` again when
the statistics are fine but the error is more than :data:`ACCURACY_RATIO` times the reference's (a
filter whose covariance grows with its error, e.g. one that never updates, is "consistent" and
useless); otherwise ``consistent``. A consistent filter must then also report its NIS: NaN where
nothing was seen, and, if its estimates equal the reference tick for tick, the same values as the
recomputed ones (otherwise its own run average must pass the band).

Thresholds. The band is the :data:`CONFIDENCE` = 99.9 % interval, and up to a fifth of the steps may
fall outside it. Measured with the reference EKF over 1000 seeds of 30 runs: at most 5.8 % of the
steps were above the NEES band (2.5 % below; NIS: 1.7 % above, 0.8 % below), so a correct filter
has a wide margin; every bug in ``tests/autograder/test_consistency_checks.py`` (no angle wrap, a
wrong Jacobian sign, Q left out, R × 10, no update, the wrong landmark) puts far more than a fifth
of the steps outside, or the error past the limits. The test suite runs the check on a correct
solution for 200 seeds.

The learner's function gets each run with its truth and noise draws hidden (NaN), copied so that
nothing it writes reaches the check. When the verdict is not ``consistent``, the check looks for the
likely cause: it replays one tick of the filter from the learner's estimates under each classic
mistake and names the one that reproduces the learner's next estimate.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.consistency import CONSISTENT, OVER_CONFIDENT, UNDER_CONFIDENT

from .common import VISIBLE_SEED, CheckFailed, call, quiet
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .mistakes import Mistake, diagnose

DIVERGED = "diverged"

#: Monte Carlo runs per check: enough for a tight band, few enough for a learner's Python loop to
#: take about a second.
N_RUNS = 30
#: Two-sided confidence of the band that a run-averaged NEES or NIS must stay in.
CONFIDENCE = 0.999
#: Largest fraction of the time steps allowed above (or below) the band.
MAX_OUTSIDE = 0.2
#: RMS position error (metres, over all runs and steps) beyond which the filter has lost the robot.
#: The reference EKF's is about 0.1 m; the landmarks are about 10 m apart.
DIVERGED_M = 1.0
#: A statistically consistent filter must still be nearly as accurate as the reference EKF.
ACCURACY_RATIO = 3.0
#: A learner's estimate "matches" a replayed tick if it agrees to this (relative) tolerance.
MATCH_RTOL = 1e-6
#: Learner covariances must be symmetric to this, relative to their largest entry.
SYMMETRY_TOL = 1e-6

#: The exercise-C protocol: the four configurations of the falsify sequence are run with these.
FALSIFY_SEED = 0
FALSIFY_RUNS = 200
#: Steps at the start of a bad-init run over which its verdict is taken.
FALSIFY_WINDOW = 20
#: A run has converged once the median position error is below this and stays below it.
CONVERGED_M = 0.2
#: The single landmark of the unobservable case: the centre of the loop, always in range.
SINGLE_LANDMARK = ((0.0, 9.55),)
SINGLE_LANDMARK_RANGE = 30.0


# --- simulated runs --------------------------------------------------------------------------------


def simulate_runs(seed: int, n_runs: int = N_RUNS, **scenario_kw) -> ekf_ref.Scenario:
    """``n_runs`` noise draws of the chapter-6 loop (a batched :class:`ekf_ref.Scenario`)."""
    return ekf_ref.simulate(runs=n_runs, seed=seed, **scenario_kw)


def single_run(batch: ekf_ref.Scenario, i: int, *, hide_truth: bool = False) -> ekf_ref.Scenario:
    """Run ``i`` of a batched scenario as its own Scenario, in fresh copies (learner code may write
    to them). With ``hide_truth`` the truth and the noise draws are NaN: a filter must not need them."""

    def c(a):
        return np.array(a, copy=True)

    def secret(a):
        return np.full(a.shape, np.nan) if hide_truth else c(a)

    return batch._replace(
        truth=secret(batch.truth[i]),
        controls=c(batch.controls),
        z=c(batch.z[i]),
        visible=c(batch.visible[i]),
        landmarks=c(batch.landmarks),
        x0=c(batch.x0[i]),
        P0=c(batch.P0),
        Q=c(batch.Q),
        R=c(batch.R),
        process_noise=secret(batch.process_noise[i]),
        sensor_noise=secret(batch.sensor_noise[i]),
    )


def _gate_path(value, shape, what, name, run):
    """A learner's (T+1, ...) output: numbers of the right shape. Non-finite values are allowed here
    (they make the verdict "diverged")."""
    if value is None:
        raise CheckFailed(f"{name} returned None for its {what}: did you forget to return it?")
    try:
        with quiet():
            arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CheckFailed(
            f"{name}: its {what} is not an array of numbers of shape {shape} (run {run})"
        ) from None
    if arr.shape != shape:
        hint = ""
        if arr.shape[:1] == (shape[0] - 1,):
            hint = " — one row short: include the initial estimate x0 (and P0) as row 0"
        raise CheckFailed(f"{name}: its {what} has shape {arr.shape}, expected {shape} (run {run}){hint}")
    return arr


def _run_P0(batch: ekf_ref.Scenario, i: int) -> np.ndarray:
    return batch.P0[i] if np.ndim(batch.P0) == 3 else batch.P0


def run_learner_localizer(fn: Callable, batch: ekf_ref.Scenario, name: str = "run_localizer"):
    """Call ``fn(scenario)`` on every run; returns estimates (N, T+1, 3), covariances (N, T+1, 3, 3)
    and the reported NIS (N, T, L)."""
    N, T1 = batch.truth.shape[:2]
    L = batch.landmarks.shape[0]
    xs, Ps, nis = [], [], []
    for i in range(N):
        out = call(fn, single_run(batch, i, hide_truth=True), name=name)
        if isinstance(out, np.ndarray) or not isinstance(out, (tuple, list)) or len(out) < 3:
            raise CheckFailed(
                f"{name} must return three arrays (estimates, covariances, nis), got {type(out).__name__}"
            )
        xs.append(_gate_path(out[0], (T1, 3), "estimates", name, i))
        Ps.append(_gate_path(out[1], (T1, 3, 3), "covariances", name, i))
        nis.append(_gate_path(out[2], (T1 - 1, L), "nis", name, i))
    return np.array(xs), np.array(Ps), np.array(nis)


def _check_start(batch: ekf_ref.Scenario, xs, Ps, name: str) -> None:
    """Row 0 is the start the scenario gives, ``x0`` and ``P0``: a consistent filter can begin
    elsewhere and still pass the bands, but the exercise says what row 0 holds."""
    for i in range(xs.shape[0]):
        for what, row, start in (
            ("estimates", xs[i, 0], batch.x0[i]),
            ("covariances", Ps[i, 0], _run_P0(batch, i)),
        ):
            if not np.allclose(row, start, rtol=1e-9, atol=1e-12):
                given = "scenario.x0" if what == "estimates" else "scenario.P0"
                raise CheckFailed(
                    f"{name}: row 0 of {what} (run {i}) is {np.round(row, 4).tolist()}, but it must be the "
                    f"start, {given} = {np.round(start, 4).tolist()}: the estimate before any tick, as given"
                )


def _h(lm):
    return lambda s: ekf_ref.range_bearing_h(s, lm)


def _H(lm):
    return lambda s: ekf_ref.range_bearing_H(s, lm)


def run_learner_step(step: Callable, batch: ekf_ref.Scenario, name: str = "ekf_step"):
    """Build the localizer loop around a learner's ``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac)``.

    Each tick: one step with the odometry and the first visible landmark (``z=None`` if there is
    none); every further sighting of the tick is a step that does not move (``u = (0, 0)``,
    ``Q = 0``: the predict half is then the identity), so the result equals one predict followed by
    one update per visible landmark, in landmark order. Returns estimates and covariances.
    """
    N, T1 = batch.truth.shape[:2]
    T = T1 - 1
    f, F_jac = ekf_ref.unicycle_f, ekf_ref.unicycle_F
    hs = [_h(lm) for lm in batch.landmarks]
    Hs = [_H(lm) for lm in batch.landmarks]
    still, no_q = np.zeros(2), np.zeros((3, 3))
    xs = np.full((N, T1, 3), np.nan)
    Ps = np.full((N, T1, 3, 3), np.nan)

    def one_step(i, k, u, Q, z, j, x, P):
        h, H_jac = (hs[j], Hs[j]) if j is not None else (None, None)
        args = (x.copy(), P.copy(), np.array(u), None if z is None else z.copy(), np.array(Q), batch.R.copy())
        try:
            out = step(*args, f, h, F_jac, H_jac)
        except (NotImplementedError, CheckFailed):
            raise
        except Exception as exc:  # noqa: BLE001 - any learner error becomes feedback
            what = (
                "no landmark is in view, so it was called with z=None and should return the prediction alone"
                if z is None
                else f"with the sighting of landmark {j}"
            )
            raise CheckFailed(
                f"{name} raised {type(exc).__name__}: {exc}\n(at step {k + 1} of run {i}: {what})"
            ) from None
        if isinstance(out, np.ndarray) or not isinstance(out, (tuple, list)) or len(out) < 2:
            raise CheckFailed(f"{name} must return (x_new, P_new, ...), got {type(out).__name__}")
        return _gate_path(out[0], (3,), "x_new", name, i), _gate_path(out[1], (3, 3), "P_new", name, i)

    def one_run(i):
        x, P = np.array(batch.x0[i], dtype=float), np.array(batch.P0, dtype=float)
        xs[i, 0], Ps[i, 0] = x, P
        for k in range(T):
            seen = np.flatnonzero(batch.visible[i, k])
            calls = [(batch.controls[k], batch.Q, None, None)] if seen.size == 0 else []
            for n, j in enumerate(seen):
                u, Q = (batch.controls[k], batch.Q) if n == 0 else (still, no_q)
                calls.append((u, Q, batch.z[i, k, j], j))
            for u, Q, z, j in calls:
                x, P = one_step(i, k, u, Q, z, j, x, P)
                if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                    break
            xs[i, k + 1], Ps[i, k + 1] = x, P
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                return  # diverged: the rest of the run stays NaN

    for i in range(N):
        # One guarded call per run (quiet numpy, readable errors, the tampering check), not per step.
        call(one_run, i, name=name)
    return xs, Ps


# --- replaying one tick from the learner's estimates -----------------------------------------------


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


def _matches_next(x_next, P_next, tick: Tick) -> np.ndarray:
    """(N, T) bool: estimates x_next (N, T, 3), P_next (N, T, 3, 3) equal ``tick``'s."""
    diff = x_next - tick.x
    diff[..., 2] = ekf_ref.wrap_angle(diff[..., 2])  # a heading may or may not have been wrapped yet
    ok_x = np.all(np.abs(diff) <= MATCH_RTOL * (1 + np.abs(tick.x)), axis=-1)
    scale = 1e-9 + np.max(np.abs(tick.P), axis=(-1, -2))
    ok_P = np.max(np.abs(P_next - tick.P), axis=(-1, -2)) <= MATCH_RTOL * scale
    return ok_x & ok_P


def _tick_matches(tick: Tick, xs, Ps) -> np.ndarray:
    """(N, T) bool: the learner's estimate at k+1 equals the replayed tick from its estimate at k."""
    return _matches_next(xs[:, 1:], Ps[:, 1:], tick)


def _next(xs, Ps) -> Tick:
    """The learner's estimates at steps 1..T, as a Tick to compare replays with."""
    return Tick(xs[:, 1:], Ps[:, 1:], None)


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
    learner = _next(xs, Ps)
    with quiet():
        reference = replay(batch, xs, Ps)
    off = ~_matches_next(learner.x, learner.P, reference)
    if not off.any():
        return None

    def reproduces(a: Tick, b: Tick) -> bool:
        m = _matches_next(a.x, a.P, b)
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
    learner = _next(xs, Ps)
    off = ~_matches_next(learner.x, learner.P, reference)

    def reproduces(a: Tick, b: Tick) -> bool:
        return np.mean((_matches_next(a.x, a.P, b) & off)[several]) >= DISCARD_SHARE

    return diagnose(learner, reference, Estimates(batch, xs, Ps), DISCARDS, close=reproduces)


STORED_PRIOR = (
    "the estimate stored for each tick is its prediction, not its posterior: `estimates.append(x)` (and "
    "P) sits between the predict and the updates; append them after the loop over the landmarks"
)


def stored_priors(batch, xs, Ps, ref) -> bool:
    """Whether ``xs[k + 1]`` is the prediction (with ``u[k]``) from ``xs[k]`` updated with the
    sightings of tick k − 1: a loop that stores its estimate between the predict and the updates.
    Those priors are consistent with the covariances stored beside them, so the verdict passes them.
    ``ref``: where the estimates match the reference tick, ``_tick_matches(replay(batch, xs, Ps), xs, Ps)``."""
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
                    x, P, z[:, j], batch.R, _h(batch.landmarks[j]), _H(batch.landmarks[j]),
                    mask=vis[:, j], validate=False,
                )  # fmt: skip
                x, P = up.x, up.P
        u = np.broadcast_to(batch.controls, (N, T, 2)).reshape(N * T, 2)
        pred = ekf_ref.ekf_predict_batch(
            x, P, u, batch.Q, ekf_ref.unicycle_f, ekf_ref.unicycle_F, validate=False
        )
        m = _tick_matches(Tick(pred.x.reshape(N, T, 3), pred.P.reshape(N, T, 3, 3), None), xs, Ps)
    telling = vis_prev.any(-1)  # ticks after a tick with a sighting: there the two orders differ
    return bool(np.mean((m & ~ref)[telling]) >= DISCARD_SHARE)


def first_departure(batch, xs, Ps) -> str | None:
    """Where the learner's estimate first differs from one reference tick from its own previous one."""
    with quiet():
        tick = replay(batch, xs, Ps)
        ok = _tick_matches(tick, xs, Ps)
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


# --- the assessment ---------------------------------------------------------------------------------


class Assessment(NamedTuple):
    """Everything the verdict is based on, for the message and the figure."""

    verdict: str
    n_runs: int
    nees_avg: np.ndarray  # (T,) run-averaged NEES at steps 1..T
    nis_avg: np.ndarray  # (T,) run-averaged NIS at steps 1..T (mean over each run's sightings)
    nees_band: tuple
    nis_band: tuple
    nees_above: float
    nees_below: float
    nis_above: float
    nis_below: float
    rms: float
    ref_rms: float
    final: float
    ref_final: float
    nees: np.ndarray  # (N, T+1)
    nis_step: np.ndarray  # (N, T)


def _fraction(values, low, high):
    v = values[np.isfinite(values)]
    if v.size == 0:
        return 0.0, 0.0
    return float(np.mean(v > high)), float(np.mean(v < low))


def step_nis(nis: np.ndarray) -> np.ndarray:
    """(N, T, L) per-sighting NIS -> (N, T) mean over each step's sightings (NaN: none)."""
    seen = np.isfinite(nis)
    count = seen.sum(axis=-1)
    total = np.where(seen, nis, 0.0).sum(axis=-1)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def run_average(values: np.ndarray) -> np.ndarray:
    """(N, T) -> (T,) mean over the runs, ignoring NaN (a step nobody measured stays NaN)."""
    seen = np.isfinite(values)
    count = seen.sum(axis=0)
    return np.where(count > 0, np.where(seen, values, 0.0).sum(axis=0) / np.maximum(count, 1), np.nan)


def nees_fractions(nees: np.ndarray, confidence: float = CONFIDENCE):
    """Run-averaged NEES (T,) at steps given by the columns of ``nees`` (N, T), its band, and the
    fractions of steps above and below the band."""
    N = nees.shape[0]
    avg = np.mean(nees, axis=0)
    band = ekf_ref.chi2_bounds(3, N, confidence)
    return avg, band, *_fraction(avg, *band)


def assess(batch, xs, Ps, *, confidence: float = CONFIDENCE) -> Assessment:
    """The verdict on a learner's estimates (N, T+1, 3) and covariances (N, T+1, 3, 3)."""
    N, T1 = xs.shape[:2]
    truth = batch.truth
    ref = ekf_ref.run_localizer(batch)
    ref_pos = np.linalg.norm(ref.error[..., :2], axis=-1)
    ref_rms = float(np.sqrt(np.mean(ref_pos**2)))
    ref_final = float(np.median(ref_pos[:, -1]))
    nan_T = np.full(T1 - 1, np.nan)
    finite = np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps))
    if not finite:
        return Assessment(
            DIVERGED, N, nan_T, nan_T, (np.nan,) * 2, (np.nan,) * 2, 0, 0, 0, 0, np.inf, ref_rms, np.inf,
            ref_final, np.full((N, T1), np.nan), np.full((N, T1 - 1), np.nan),
        )  # fmt: skip
    with quiet():
        err = ekf_ref.estimation_error(truth, xs)
        pos = np.linalg.norm(err[..., :2], axis=-1)
        rms = float(np.sqrt(np.mean(pos**2)))
        final = float(np.median(pos[:, -1]))
        nees = ekf_ref.nees(err, Ps)
        tick = replay(batch, xs, Ps)
    nis_step = step_nis(tick.nis)
    nees_avg, nees_band, nees_above, nees_below = nees_fractions(nees[:, 1:], confidence)
    nis_avg = run_average(nis_step)
    nis_band = ekf_ref.chi2_bounds(2, N, confidence)
    nis_above, nis_below = _fraction(nis_avg, *nis_band)
    over = max(nees_above, nis_above) > MAX_OUTSIDE
    under = max(nees_below, nis_below) > MAX_OUTSIDE
    if not np.isfinite(rms) or rms > max(DIVERGED_M, 10 * ref_rms):
        verdict = DIVERGED
    elif over:
        verdict = OVER_CONFIDENT
    elif under:
        verdict = UNDER_CONFIDENT
    elif rms > ACCURACY_RATIO * ref_rms:
        verdict = DIVERGED
    else:
        verdict = CONSISTENT
    return Assessment(
        verdict, N, nees_avg, nis_avg, nees_band, nis_band, nees_above, nees_below, nis_above, nis_below,
        rms, ref_rms, final, ref_final, nees, nis_step,
    )  # fmt: skip


def _gate_covariances(Ps, name):
    """Every learner covariance must be symmetric and positive definite, or NEES means nothing."""
    N, T1 = Ps.shape[:2]
    finite = np.all(np.isfinite(Ps), axis=(-1, -2))
    scale = np.max(np.abs(np.where(finite[..., None, None], Ps, 0.0)), axis=(-1, -2)) + 1e-300
    asym = np.max(np.abs(Ps - np.swapaxes(Ps, -1, -2)), axis=(-1, -2)) > SYMMETRY_TOL * scale
    bad = finite & asym
    if bad.any():
        i, k = np.argwhere(bad)[0]
        raise CheckFailed(
            f"{name}: the covariance at step {k} of run {i} is not symmetric — use the Joseph form"
        )
    with quiet():
        eig = np.linalg.eigvalsh(np.where(finite[..., None, None], Ps, np.eye(3)))
    bad = finite & (eig[..., 0] <= 0)
    if bad.any():
        i, k = np.argwhere(bad)[0]
        raise CheckFailed(
            f"{name}: the covariance at step {k} of run {i} is not positive definite (smallest eigenvalue "
            f"{eig[i, k, 0]:.3g}) — use the Joseph form (I−KH) P (I−KH)ᵀ + K R Kᵀ"
        )


# --- figure and message -----------------------------------------------------------------------------


def show_figure(a: Assessment, title: str) -> None:
    """NIS and NEES over time with their bands, displayed in the cell output (nothing to stderr)."""
    try:
        from IPython import get_ipython
        from IPython.display import display
    except ImportError:  # pragma: no cover - IPython is a dependency of the course
        return
    if get_ipython() is None or not np.all(np.isfinite(a.nees)):
        return
    import matplotlib.pyplot as plt

    from ekf_ref.plotting import plot_nis

    with quiet():
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
        for ax, values, dof, label in (
            (axes[0], a.nis_step, 2, "NIS (no truth needed)"),
            (axes[1], a.nees[:, 1:], 3, "NEES (needs the truth)"),
        ):
            lines = plot_nis(ax, np.clip(values, 0, 1e12), dof, a.n_runs, confidence=CONFIDENCE)
            what = label.split(" ")[0]
            lines["nis"].set_label(f"{what}, mean of {a.n_runs} runs")
            lines["low"].set_label(f"{CONFIDENCE:.1%} band")
            ax.set_ylabel(what)
            ax.set_title(label, fontsize=10)
            if np.nanmax(values) > 20 * dof:
                ax.set_yscale("log")
            ax.legend(fontsize=8, loc="best")
        fig.suptitle(title, fontsize=11)
        fig.tight_layout()
        display(fig)
        plt.close(fig)


_CAUSES = {
    OVER_CONFIDENT: (
        "the covariance is too small for the actual errors: Q missing or too small, R too small, an "
        "unwrapped bearing (NIS spikes in the thousands), a wrong Jacobian sign or the wrong landmark"
    ),
    UNDER_CONFIDENT: "the covariance is larger than the errors: Q or R too large (R × 10?), or P0 inflated",
    DIVERGED: (
        "the estimate runs away from the truth: check that every sighting is used, with its own landmark, "
        "the sign of H and the bearing wrap"
    ),
}


def _first_nonfinite(xs, Ps) -> str | None:
    bad = ~(np.all(np.isfinite(xs), axis=-1) & np.all(np.isfinite(Ps), axis=(-1, -2)))
    if not bad.any():
        return None
    i, k = np.argwhere(bad)[0]
    return f", first at step {k} of run {i} (in {int(bad.any(axis=1).sum())} of {bad.shape[0]} runs)"


def _message(
    a: Assessment, name: str, seed: int, cause: str | None, where: str | None, where_nan: str | None = None
) -> str:
    state = "has diverged" if a.verdict == DIVERGED else f"is {a.verdict}"
    lines = [f"{name} {state} over {a.n_runs} simulated loops (seed {seed}):"]
    if np.isfinite(a.rms):
        lo, hi = a.nees_band
        lines.append(
            f"  NEES (needs the truth): median over time {np.nanmedian(a.nees_avg):.3g} (expected 3); the "
            f"run average is above the 99.9 % band [{lo:.2f}, {hi:.2f}] at {a.nees_above:.0%} of the steps, "
            f"below it at {a.nees_below:.0%}"
        )
        lo, hi = a.nis_band
        lines.append(
            f"  NIS (recomputed from your estimates): median over time {np.nanmedian(a.nis_avg):.3g} "
            f"(expected 2); above the band [{lo:.2f}, {hi:.2f}] at {a.nis_above:.0%} of the steps, below "
            f"at {a.nis_below:.0%}"
        )
        lines.append(
            f"  position error: RMS {a.rms:.3g} m, final (median) {a.final:.3g} m; the reference EKF on the "
            f"same runs: {a.ref_rms:.3g} m and {a.ref_final:.3g} m"
        )
    else:
        lines.append(f"  your estimates or covariances contain NaN or inf{where_nan or ''}")
        lines.append("  (the scenario given to your function has its truth and noise draws hidden as NaN)")
    allowed = f"(allowed: at most {MAX_OUTSIDE:.0%} of the steps outside each band, an RMS error below "
    allowed += f"{ACCURACY_RATIO:g}× the reference's and {DIVERGED_M:g} m)"
    lines.append("  " + allowed)
    if cause:
        lines.append(f"likely cause: {cause}")
    else:
        lines.append(f"likely cause: {_CAUSES.get(a.verdict, '')}")
    if where:
        lines.append(f"first difference: {where}")
    return "\n".join(lines)


def _judge(batch, xs, Ps, name, seed, show, title):
    finite = np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps))
    if finite:
        _gate_covariances(Ps, name)
    a = assess(batch, xs, Ps)
    if show:
        show_figure(a, title)
    if a.verdict != CONSISTENT:
        cause = where = None
        if finite:
            cause = likely_cause(batch, xs, Ps)
            where = first_departure(batch, xs, Ps)
        raise CheckFailed(_message(a, name, seed, cause, where, None if finite else _first_nonfinite(xs, Ps)))
    with quiet():  # one reference replay for both tests below
        reference = replay(batch, xs, Ps)
    if stored_priors(batch, xs, Ps, _tick_matches(reference, xs, Ps)):
        raise CheckFailed(
            f"{name} is consistent but returns the wrong estimates over {a.n_runs} simulated loops (seed "
            f"{seed}): {STORED_PRIOR}.\n  position error: RMS {a.rms:.3g} m; the reference EKF's "
            f"posteriors: {a.ref_rms:.3g} m."
        )
    dropped = discarded_sightings(batch, xs, Ps, reference)
    if dropped:
        raise CheckFailed(
            f"{name} is consistent but wastes sightings over {a.n_runs} simulated loops (seed {seed}): "
            f"{dropped}.\n  position error: RMS {a.rms:.3g} m; the reference EKF, using every sighting, "
            f"{a.ref_rms:.3g} m.\nfirst difference: {first_departure(batch, xs, Ps)}"
        )
    return a


def _check_reported_nis(batch, xs, Ps, nis, name):
    """The NIS the learner reports: NaN where nothing was seen, yᵀ S⁻¹ y of each sighting elsewhere."""
    visible = batch.visible
    missing = visible & ~np.isfinite(nis)
    if missing.any():
        i, k, j = np.argwhere(missing)[0]
        frac = missing.sum() / visible.sum()
        raise CheckFailed(
            f"{name}: the NIS of the sighting of landmark {j} at step {k} (run {i}) is missing (NaN), like "
            f"{frac:.0%} of all sightings: store y @ np.linalg.solve(S, y) for every update"
        )
    extra = ~visible & np.isfinite(nis)
    if extra.any():
        i, k, j = np.argwhere(extra)[0]
        raise CheckFailed(
            f"{name}: nis[{k}, {j}] (run {i}) is {nis[i, k, j]:.3g} but landmark {j} was not seen at step "
            f"{k}: leave NaN where there is no sighting (start from np.full((T, L), np.nan))"
        )
    if np.any(nis[visible] < 0):
        raise CheckFailed(f"{name}: a NIS is negative; NIS = yᵀ S⁻¹ y is a squared length")
    with quiet():
        tick = replay(batch, xs, Ps)
        exact = _tick_matches(tick, xs, Ps)
    if exact.all():
        # Your filter is the reference one step for step, so each NIS can be compared one to one.
        good = np.abs(nis - tick.nis) <= 1e-5 * (1 + np.abs(tick.nis))
        bad = visible & ~good
        if bad.any():
            i, k, j = np.argwhere(bad)[0]
            y_est = nis[i, k, j]
            if y_est < tick.nis[i, k, j]:
                hint = (
                    " — too small: computed after the update, or without S⁻¹ (yᵀ y)? Use the innovation and "
                    "S of the update itself, and np.linalg.solve(S, y)"
                )
            else:
                hint = " — too large: S used where S⁻¹ belongs (yᵀ S y), or S without its R?"
            raise CheckFailed(
                f"{name}: your estimates are right, but the NIS of landmark {j} at step {k} (run {i}) is "
                f"{y_est:.4g}, expected {tick.nis[i, k, j]:.4g} = yᵀ S⁻¹ y with y = z − h(x⁻), "
                "S = H P⁻ Hᵀ + R" + hint
            )
        return
    # A different but consistent filter: its own NIS must then pass the same band.
    avg = run_average(np.where(visible.any(-1), step_nis(nis), np.nan))
    band = ekf_ref.chi2_bounds(2, xs.shape[0], CONFIDENCE)
    above, below = _fraction(avg, *band)
    if max(above, below) > MAX_OUTSIDE:
        side = (
            "above it: the innovations are larger than your S says"
            if above >= below
            else "below it: your S is larger than the innovations — R or Q inflated (3·R?), which the "
            "estimates tolerate but the NIS shows"
        )
        raise CheckFailed(
            f"{name}: your estimates are consistent, but the NIS you report is not: its run average is "
            f"outside the band [{band[0]:.2f}, {band[1]:.2f}] at {max(above, below):.0%} of the steps, "
            f"{side}. NIS = yᵀ S⁻¹ y with the innovation y and S = H P⁻ Hᵀ + R of each update"
        )


def check_localizer_consistency(
    candidate: Callable,
    *,
    seed: int | None = None,
    n_runs: int = N_RUNS,
    name: str = "run_localizer",
    show: bool = True,
    **scenario_kw,
) -> None:
    """A learner's ``run_localizer(scenario) -> (estimates (T+1, 3), covariances (T+1, 3, 3), nis (T, L))``
    is consistent over ``n_runs`` seeded loops; displays the NIS and NEES plots."""
    seed = VISIBLE_SEED if seed is None else seed
    batch = simulate_runs(seed, n_runs, **scenario_kw)
    xs, Ps, nis = run_learner_localizer(candidate, batch, name)
    a = _judge(batch, xs, Ps, name, seed, show, f"your {name}: {n_runs} loops, seed {seed}")
    _check_start(batch, xs, Ps, name)
    _check_reported_nis(batch, xs, Ps, nis, name)
    print(
        f"✓ {name} is consistent over {n_runs} loops (seed {seed}): NEES ≈ {np.median(a.nees_avg):.2f} "
        f"(expected 3), NIS ≈ {np.median(a.nis_avg):.2f} (expected 2), RMS error {a.rms:.3f} m "
        f"(reference {a.ref_rms:.3f} m)"
    )


def check_ekf_step_consistency(
    candidate: Callable,
    *,
    seed: int | None = None,
    n_runs: int = N_RUNS,
    name: str = "ekf_step",
    show: bool = True,
    **scenario_kw,
) -> None:
    """A learner's ``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac) -> (x_new, P_new, ...)``, run in the
    localizer loop (see :func:`run_learner_step`), is consistent over ``n_runs`` seeded loops."""
    seed = VISIBLE_SEED if seed is None else seed
    batch = simulate_runs(seed, n_runs, **scenario_kw)
    xs, Ps = run_learner_step(candidate, batch, name)
    a = _judge(
        batch, xs, Ps, name, seed, show, f"your {name} in the localizer loop: {n_runs} loops, seed {seed}"
    )
    print(
        f"✓ {name}, looped over {n_runs} simulated loops (seed {seed}), is consistent: NEES ≈ "
        f"{np.median(a.nees_avg):.2f} (expected 3), NIS ≈ {np.median(a.nis_avg):.2f} (expected 2), "
        f"RMS error {a.rms:.3f} m"
    )


# --- exercise C: the falsify sequence -----------------------------------------------------------------


def nees_verdict(nees: np.ndarray, confidence: float = CONFIDENCE) -> str:
    """The chapter's verdict on NEES values (N, K) at K steps: ``over-confident`` if more than
    :data:`MAX_OUTSIDE` of the run-averaged values are above the band, ``under-confident`` if more
    are below, otherwise ``consistent``."""
    _, _, above, below = nees_fractions(nees, confidence)
    if above > MAX_OUTSIDE:
        return OVER_CONFIDENT
    if below > MAX_OUTSIDE:
        return UNDER_CONFIDENT
    return CONSISTENT


def steps_to_converge(run: ekf_ref.Run, tol: float = CONVERGED_M) -> int | None:
    """First step from which the median (over runs) position error stays below ``tol``; None if never."""
    med = np.median(np.linalg.norm(run.error[..., :2], axis=-1), axis=0)
    below = med < tol
    for k in range(below.shape[0]):
        if below[k:].all():
            return int(k)
    return None


def falsify_facts(seed: int = FALSIFY_SEED, runs: int = FALSIFY_RUNS) -> dict:
    """What the four configurations of the falsify sequence (and the single-landmark case) show."""
    return dict(_falsify_facts(int(seed), int(runs)))


@functools.lru_cache(maxsize=4)
def _falsify_facts(seed: int, runs: int) -> dict:
    q3 = np.asarray(ekf_ref.scenario.DEFAULT_Q_STD) * 3
    r3 = np.asarray(ekf_ref.scenario.DEFAULT_R_STD) * 3
    honest = ekf_ref.simulate(runs=runs, seed=seed, q_std=q3, r_std=r3)
    bad = ekf_ref.simulate(runs=runs, seed=seed, bad_init=True)
    run_honest = ekf_ref.run_localizer(honest)
    run_bad = ekf_ref.run_localizer(bad)
    run_q10 = ekf_ref.run_localizer(bad, Q=10 * bad.Q)
    single = ekf_ref.simulate(
        runs=runs, seed=seed, bad_init=True, landmarks=SINGLE_LANDMARK, sensor_range=SINGLE_LANDMARK_RANGE
    )
    single_recovers = any(
        steps_to_converge(ekf_ref.run_localizer(single, Q=qf * single.Q)) is not None for qf in (1, 10)
    )
    conv_bad, conv_q10 = steps_to_converge(run_bad), steps_to_converge(run_q10)
    return {
        "honest_noise_consistent": nees_verdict(run_honest.nees[:, 1:]) == CONSISTENT,
        "bad_init_verdict": nees_verdict(run_bad.nees[:, 1 : FALSIFY_WINDOW + 1]),
        "q10_rescues": conv_q10 is not None and (conv_bad is None or conv_q10 < conv_bad),
        "steps_to_converge_bad_init": conv_bad,
        "steps_to_converge_q10": conv_q10,
        "single_landmark_recovers": single_recovers,
    }


#: Allowed disagreement, in steps, on when a run has converged (a < vs ≤, or a first crossing).
STEPS_TOL = 2

_EXPLAIN = {
    "honest_noise_consistent": "config (2): is the verdict on the NEES of every step 'consistent'?",
    "bad_init_verdict": f"config (3): the verdict on the NEES of steps 1–{FALSIFY_WINDOW}",
    "q10_rescues": "config (4) converges in fewer steps than config (3)?",
    "steps_to_converge_bad_init": f"config (3): first step from which the median position error stays below "
    f"{CONVERGED_M} m",
    "steps_to_converge_q10": f"config (4): first step from which the median position error stays below "
    f"{CONVERGED_M} m",
    "single_landmark_recovers": "one landmark at the centre, bad init: does it converge, with Q or 10 Q?",
}


def _verdict_key(text: str) -> str:
    """A verdict word without case, spaces, hyphens or underscores: "Over confident" is "over-confident"."""
    return "".join(ch for ch in text.lower() if ch.isalnum())


def check_falsify_observations(observations, *, name: str = "observations") -> None:
    """The learner's dict of what the falsify sequence showed, against :func:`falsify_facts`."""
    if not isinstance(observations, dict):
        raise CheckFailed(
            f"{name} must be a dict with the keys {sorted(_EXPLAIN)}, got {type(observations).__name__}"
        )
    missing = [k for k in _EXPLAIN if k not in observations]
    if missing:
        raise CheckFailed(f"{name} is missing {missing}")
    empty = [k for k in _EXPLAIN if observations[k] is None]
    if len(empty) == len(_EXPLAIN):
        raise CheckFailed(
            f"{name} is not implemented yet: fill in the values of the dict (they are all None)"
        )
    facts = falsify_facts()
    wrong = []
    for key, want in facts.items():
        got = observations[key]
        if isinstance(want, bool):
            ok = isinstance(got, (bool, np.bool_)) and bool(got) == want
        elif isinstance(want, str):
            ok = isinstance(got, str) and _verdict_key(got) == _verdict_key(want)
        elif want is None:
            ok = got is None
        else:
            try:
                ok = abs(float(got) - want) <= STEPS_TOL
            except (TypeError, ValueError):
                ok = False
        if not ok:
            wrong.append(f"  {key} = {got!r} does not match what the runs show ({_EXPLAIN[key]})")
    if observations.get("single_landmark_recovers") is True and not facts["single_landmark_recovers"]:
        wrong[-1] += (
            "\n    hint: with one landmark, turning the whole picture about it changes no measurement"
        )
    if wrong:
        raise CheckFailed(
            f"{name}: {len(wrong)} of {len(facts)} observations disagree with the runs "
            f"(seed {FALSIFY_SEED}, {FALSIFY_RUNS} runs):\n" + "\n".join(wrong)
        )
    print(
        f"✓ all {len(facts)} observations match the runs: the bad init takes "
        f"{facts['steps_to_converge_bad_init']} steps to settle with the true Q and "
        f"{facts['steps_to_converge_q10']} with 10 Q; one landmark never recovers"
    )
