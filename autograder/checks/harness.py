"""Running filters for the statistical checks, on the judge's side: the simulated runs, and the
requests that run a learner's function in a loop in its kernel (the loops themselves are programs
of :mod:`autograder.kernel.programs`; the judge replays them from what the learner's functions
returned).

- the linear KF on simulated constant-velocity targets, with the learner's ``kf_predict`` and
  ``kf_update`` (chapter 1): :func:`simulate_tracks`, :func:`filter_nis`;
- the chapter-6 localizer over Monte Carlo runs of the loop scenario, with the learner's whole
  localizer or its ``ekf_step`` inside (:func:`run_learner_localizer`, :func:`run_learner_step`);
- the reference localizer with a learner's Jacobian or residual in it, on chapter 9's trap
  scenarios (:func:`rerun_trap`).

The kernel gets what a filter sees (controls, readings, noise settings): a scenario's truth and
noise draws are NaN there (:func:`single_run`, :func:`hidden`). The verdicts on what these loops
produce are in :mod:`.consistency`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.scenario import DEFAULT_SPEED, DEFAULT_STEPS

from ..errors import CheckFailed
from ..kernel.programs import refuse_singular_S
from ..wire import Callback
from .common import NisSummary, nis_summary, nis_text
from .transport import Fn, Part, refused

# --- the linear KF on simulated targets (chapter 1) ---------------------------------------------------

# The consistency test: a target moving in the plane, its position measured every second.
NIS_DIMS = 2
NIS_DT = 1.0
NIS_Q_DENSITY = 0.1
NIS_R_STD = 1.0
NIS_P0_STD = (2.0, 2.0, 1.0, 1.0)
NIS_RUNS = 40
NIS_STEPS = 50


class Tracks(NamedTuple):
    """Simulated constant-velocity targets: truth (runs, T+1, n), measurements z (runs, T, m), the
    filter's model F, Q, H, R and its initial estimate x0 (n,), P0 (n, n); the truth starts at a draw
    from N(x0, P0), so the initial covariance is honest."""

    truth: np.ndarray
    z: np.ndarray
    F: np.ndarray
    Q: np.ndarray
    H: np.ndarray
    R: np.ndarray
    x0: np.ndarray
    P0: np.ndarray


def simulate_tracks(
    seed: int,
    runs: int = NIS_RUNS,
    steps: int = NIS_STEPS,
    *,
    dims: int = NIS_DIMS,
    dt: float = NIS_DT,
    q: float = NIS_Q_DENSITY,
    r_std: float = NIS_R_STD,
) -> Tracks:
    """Targets that move by exactly the model the filter is given: x' = F x + w, z = H x + v."""
    rng = np.random.default_rng(seed)
    F, Q, H = ekf_ref.cv_F(dt, dims), ekf_ref.cv_Q(dt, q, dims), ekf_ref.cv_H(dims)
    R = r_std**2 * np.eye(dims)
    n = 2 * dims
    p0_std = np.resize(np.asarray(NIS_P0_STD, dtype=float), n)
    x0, P0 = np.zeros(n), np.diag(p0_std**2)
    LQ = np.linalg.cholesky(Q)
    truth = np.zeros((runs, steps + 1, n))
    truth[:, 0] = x0 + rng.standard_normal((runs, n)) * p0_std
    z = np.zeros((runs, steps, dims))
    for k in range(steps):
        truth[:, k + 1] = truth[:, k] @ F.T + rng.standard_normal((runs, n)) @ LQ.T
        z[:, k] = truth[:, k + 1] @ H.T + r_std * rng.standard_normal((runs, dims))
    return Tracks(truth, z, F, Q, H, R, x0, P0)


def filter_nis(predict: Fn, update: Fn, tracks: Tracks):
    """Run the learner's ``predict`` and ``update`` over every simulated run (one request); return
    the NIS of every innovation (runs, T), computed here from the filter's own prediction:
    ``y = z - H x⁻``, ``S = H P⁻ Hᵀ + R``."""
    F, Q, H, R = tracks.F, tracks.Q, tracks.H, tracks.R
    data = {"x0": tracks.x0, "P0": tracks.P0, "F": F, "Q": Q, "H": H, "R": R, "z": tracks.z}
    xs, Ps = predict.learner.run("kf_filter", data, {"predict": predict.part(), "update": update.part()})
    x_pred, P_pred = xs[:, :, 0], Ps[:, :, 0]
    y = tracks.z - x_pred @ H.T
    S = H @ P_pred @ H.T + R
    try:
        return ekf_ref.nis(y, S)
    except ValueError:  # a singular S: the first prediction that made one is named
        for i, k in np.ndindex(*y.shape[:2]):
            refuse_singular_S(P_pred[i, k], H, R, f"{predict.name} (run {i}, step {k})")
        raise


# --- the localizer over Monte Carlo runs (chapter 6) --------------------------------------------------

#: Monte Carlo runs per check: enough for a tight band, few enough for a learner's Python loop to
#: take about a second.
N_RUNS = 30


def simulate_runs(seed: int, n_runs: int = N_RUNS, **scenario_kw) -> ekf_ref.Scenario:
    """``n_runs`` noise draws of the chapter-6 loop (a batched :class:`ekf_ref.Scenario`)."""
    return ekf_ref.simulate(runs=n_runs, seed=seed, **scenario_kw)


def subset(batch: ekf_ref.Scenario, runs) -> ekf_ref.Scenario:
    """The runs ``runs`` (a list of indices) of a batched scenario, as a batched scenario."""
    runs = np.asarray(runs, dtype=int)
    per_run = dict(
        truth=batch.truth[runs],
        z=batch.z[runs],
        visible=batch.visible[runs],
        x0=batch.x0[runs],
        process_noise=batch.process_noise[runs],
        sensor_noise=batch.sensor_noise[runs],
    )
    if np.ndim(batch.P0) == 3:
        per_run["P0"] = batch.P0[runs]
    return batch._replace(**per_run)


#: The seed a scenario sent to the kernel carries: none (the judge's seed would let
#: ``ekf_ref.simulate`` draw the hidden truth and noise again).
HIDDEN_SEED = -1


def single_run(batch: ekf_ref.Scenario, i: int, *, hide_truth: bool = False) -> ekf_ref.Scenario:
    """Run ``i`` of a batched scenario as its own Scenario, in fresh copies (learner code may write
    to them). With ``hide_truth`` the truth and the noise draws are NaN and the seed is
    :data:`HIDDEN_SEED`: a filter must not need them, and must not be able to draw them again."""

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
        seed=HIDDEN_SEED if hide_truth else batch.seed,
    )


def run_P0(batch: ekf_ref.Scenario, i: int) -> np.ndarray:
    return batch.P0[i] if np.ndim(batch.P0) == 3 else batch.P0


def run_learner_localizer(fn: Fn, batch: ekf_ref.Scenario, runs=None, wrote: list | None = None):
    """Call the learner's localizer on every run of ``batch`` (or the runs listed in ``runs``, in
    that order), each with its truth and noise draws hidden (NaN); returns estimates, covariances
    and the reported NIS of those runs. ``wrote`` gets ``(run, field)`` for every field of its
    scenario the localizer changed in place (its own copy: nothing reaches the check, but an
    estimate that *is* ``scenario.x0``, updated in place, explains a run of identical rows)."""
    runs = list(range(batch.x0.shape[0]) if runs is None else runs)
    scenarios = [single_run(batch, i, hide_truth=True) for i in runs]
    part = Part(fn.name, ("scenario",), fn.rule, watch=0)
    xs, Ps, nis, changed = fn.learner.run("localizer_runs", scenarios, {"localizer": part})
    if wrote is not None:
        wrote += [(runs[k], field) for k, field in changed]
    return xs, Ps, nis


#: Ticks of the short run :func:`refuse_reference_localizer` watches the learner's localizer on.
WATCH_TICKS = 10


def first_ticks(scenario: ekf_ref.Scenario, ticks: int) -> ekf_ref.Scenario:
    """One run's scenario cut to its first ``ticks`` ticks (a scenario of its own: the same start,
    landmarks and noise, ``ticks`` controls and sightings)."""
    return scenario._replace(
        truth=scenario.truth[: ticks + 1].copy(),
        controls=scenario.controls[:ticks].copy(),
        z=scenario.z[:ticks].copy(),
        visible=scenario.visible[:ticks].copy(),
        process_noise=scenario.process_noise[:ticks].copy(),
        sensor_noise=scenario.sensor_noise[:ticks].copy(),
    )


def refuse_reference_localizer(fn: Fn, batch: ekf_ref.Scenario) -> None:
    """Refuse a localizer that calls a reference function its rule forbids: it runs once, watched, on
    the first :data:`WATCH_TICKS` ticks of the first run (a watched call costs about three
    unwatched ones; an answer that hands its scenario to the reference does so whatever its length),
    and only the watch's verdict counts here: what it returns, or raises, is left to the judged runs.
    (Not seen, as SECURITY.md says: an answer written to call the reference only on long runs.)"""
    short = first_ticks(single_run(batch, 0, hide_truth=True), WATCH_TICKS)
    (out,) = fn.each([(short,)])
    refusal = refused(fn.name, out, fn.rule)
    if refusal is not None:
        raise refusal


def h_of(lm) -> Callback:
    return Callback("range_bearing_h", landmark=np.asarray(lm, dtype=float))


def H_of(lm) -> Callback:
    return Callback("range_bearing_H", landmark=np.asarray(lm, dtype=float))


#: The scenario of the step-in-the-loop check: the chapter-6 loop with a shorter sensor range, so
#: that about one tick in eight sees no landmark (the step gets z=None), and noise other than the
#: lesson's, so that a step that ignores its Q or R argument (or types in the lesson's) is off. The
#: reference EKF stays consistent there: over 100 seeds of 30 runs, at most 2.5 % of the steps were
#: outside a band (20 % allowed).
STEP_LOOP_SCENARIO = {
    "sensor_range": 5.0,
    "q_std": tuple(1.25 * np.asarray(ekf_ref.scenario.DEFAULT_Q_STD)),
    "r_std": tuple(2.0 * np.asarray(ekf_ref.scenario.DEFAULT_R_STD)),
}
#: Calls of the step that are watched for a forbidden reference function (the first ones of the
#: first run): a step that calls the reference does so on every call.
STEP_WATCHED_CALLS = 3


def step_loop_runs(seed: int, n_runs: int = N_RUNS, **scenario_kw) -> ekf_ref.Scenario:
    """The runs of the step-in-the-loop check: :data:`STEP_LOOP_SCENARIO`, overridden by ``scenario_kw``."""
    return simulate_runs(seed, n_runs, **{**STEP_LOOP_SCENARIO, **scenario_kw})


def run_learner_step(fn: Fn, batch: ekf_ref.Scenario, runs=None):
    """Build the localizer loop around a learner's ``ekf_step`` (:func:`step_loop`) on every run of
    ``batch`` (or the runs listed in ``runs``, in that order); returns estimates and covariances."""
    runs = list(range(batch.x0.shape[0]) if runs is None else runs)
    data = {
        "z": batch.z[runs],
        "visible": batch.visible[runs],
        "controls": batch.controls,
        "x0": batch.x0[runs],
        "P0": batch.P0,
        "Q": batch.Q,
        "R": batch.R,
        "f": Callback("unicycle_f"),
        "F_jac": Callback("unicycle_F"),
        "h": [h_of(lm) for lm in batch.landmarks],
        "H_jac": [H_of(lm) for lm in batch.landmarks],
    }
    part = Part(fn.name, STEP_PARAMS, fn.rule, watch=STEP_WATCHED_CALLS if runs and runs[0] == 0 else 0)
    return fn.learner.run("step_loop", data, {"step": part})


STEP_PARAMS = ("x", "P", "u", "z", "Q", "R", "f", "h", "F_jac", "H_jac")


# --- the localizer with a learner's part in it (chapter 9) --------------------------------------------


def hidden(scenario: ekf_ref.Scenario) -> ekf_ref.Scenario:
    """``scenario`` as a learner's kernel gets it: the truth and the noise draws NaN, and no seed
    (with the seed, ``ekf_ref.simulate`` would draw the truth again)."""
    return scenario._replace(
        truth=np.full(scenario.truth.shape, np.nan),
        process_noise=np.full(scenario.process_noise.shape, np.nan),
        sensor_noise=np.full(scenario.sensor_noise.shape, np.nan),
        seed=HIDDEN_SEED,
    )


#: Chapter 9's scenarios: TRAP_RUNS Monte Carlo runs of the chapter 6 loop at TRAP_SEED.
TRAP_SEED = 3
TRAP_RUNS = 20
#: The radius of the chapter 6 loop; its centre is (0, LOOP_RADIUS).
LOOP_RADIUS = DEFAULT_SPEED * DEFAULT_STEPS / (2 * np.pi)
#: Trap 4: one landmark at the loop's centre, and an honest but wide start.
OBS_P0_STD = (2.0, 2.0, 0.5)

#: Runs of the trap scenario used to grade a fix (a right fix reproduces the reference filter
#: exactly, so fewer runs than the lesson's figures suffice).
FIX_RUNS = 10


def rerun_trap(fn: Fn, trap: int, part: str) -> NisSummary:
    """Trap ``trap``'s filter (:data:`FIX_RUNS` runs) rerun with the learner's ``fn`` as its ``part``
    ("H_jac" or "residual"): the summary of its NIS, or CheckFailed if that is not consistent. The
    kernel runs the filter without the truth; the judge reruns it from what ``fn`` returned."""
    scenario = trap_scenario(runs=FIX_RUNS)
    run = fn.learner.run("filter_with", hidden(scenario), {part: fn.part()}, judge_data=scenario)
    s = nis_summary(run.nis)
    if s.verdict != "consistent":
        raise CheckFailed(f"{fn.name}: the trap {trap} filter rerun with it is {s.verdict}: {nis_text(s)}")
    return s


def trap_scenario(bad_init: bool = False, runs: int = TRAP_RUNS) -> ekf_ref.Scenario:
    """The default loop (six landmarks), as the lesson's traps 1-3 run it; ``bad_init`` for trap 2."""
    return ekf_ref.simulate(seed=TRAP_SEED, runs=runs, bad_init=bad_init)


def single_landmark_scenario(landmark=(0.0, LOOP_RADIUS), seed: int = TRAP_SEED) -> ekf_ref.Scenario:
    """Trap 4: the same loop around a single landmark that is always in view, honest wide start."""
    return ekf_ref.simulate(
        seed=seed, runs=TRAP_RUNS, landmarks=np.array([landmark]), sensor_range=1e3, p0_std=OBS_P0_STD
    )
