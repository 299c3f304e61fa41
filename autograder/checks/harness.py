"""Running filters for the statistical checks: simulated runs, a learner's function in the loop, and
the reference filter with parts swapped.

- the linear KF on simulated constant-velocity targets, with the learner's ``kf_predict`` and
  ``kf_update`` (chapter 1): :func:`simulate_tracks`, :func:`filter_nis`;
- the chapter-6 localizer over Monte Carlo runs of the loop scenario, with the learner's whole
  localizer or its ``ekf_step`` inside (:func:`run_learner_localizer`, :func:`run_learner_step`);
- the localizer with a learner's Jacobian or residual swapped in, on chapter 9's trap scenarios
  (:func:`run_filter`, :func:`per_pose`, :func:`per_row`, :func:`rerun`).

The verdicts on what these loops produce are in :mod:`.consistency`; one reference tick from each of
a learner's estimates, and the mistakes it is probed for, in :mod:`.probes`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref import Run, estimation_error, nees
from ekf_ref import nis as ref_nis
from ekf_ref.filters import range_bearing_residual
from ekf_ref.models import range_bearing_H, range_bearing_h, unicycle_F, unicycle_f
from ekf_ref.scenario import DEFAULT_SPEED, DEFAULT_STEPS

from ..kernel.programs import program
from ..wire import Callback
from .common import (
    CheckFailed,
    NisSummary,
    as_result,
    nis_summary,
    nis_text,
    quiet,
    rounded,
    type_name,
    unpack_state,
)
from .kit import Fn, Part, refused, returned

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


@program
def kf_filter(data: dict, predict, update):
    """Chapter 1's loop: ``predict`` then ``update`` at every step of every run of ``data`` (x0, P0,
    F, Q, H, R and the readings z (runs, T, m): no truth). Returns the predictions and estimates,
    xs (runs, T, 2, n) and Ps (runs, T, 2, n, n): ``[i, k, 0]`` the prediction of step k of run i,
    ``[i, k, 1]`` the estimate after its update. Stops (CheckFailed) at the first call that raises
    or returns something that is not a state; whether the states are finite is asked once per run."""
    F, Q, H, R, zs = (np.asarray(data[k], dtype=float) for k in ("F", "Q", "H", "R", "z"))
    x0, P0 = np.asarray(data["x0"], dtype=float), np.asarray(data["P0"], dtype=float)
    runs, steps, _ = zs.shape
    n = x0.shape[0]
    xs = np.zeros((runs, steps, 2, n))
    Ps = np.zeros((runs, steps, 2, n, n))
    for i in range(runs):
        x, P = x0.copy(), P0.copy()
        k = 0
        try:
            for k in range(steps):
                x, P = _state(returned(predict, predict(x, P, F, Q)), n, predict.name, i, k)
                xs[i, k, 0], Ps[i, k, 0] = x, P
                try:
                    out = returned(update, update(x, P, zs[i, k], H, R))
                except CheckFailed:
                    # the earlier cause, if it is one: a predict whose P makes S singular
                    _refuse_singular_S(P, H, R, f"{predict.name} (run {i}, step {k})")
                    raise
                x, P = _state(out, n, update.name, i, k)
                xs[i, k, 1], Ps[i, k, 1] = x, P
        except CheckFailed:
            # earlier still: a NaN stored before (this step's rows not yet written are zeros)
            _refuse_nonfinite(xs[i, : k + 1], Ps[i, : k + 1], (predict.name, update.name), i)
            raise
        _refuse_nonfinite(xs[i], Ps[i], (predict.name, update.name), i)
    return xs, Ps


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
    except ValueError:
        runs, steps = y.shape[:2]
        i, k = next((i, k) for i, k in np.ndindex(runs, steps) if _singular(S[i, k]))
        _refuse_singular_S(P_pred[i, k], H, R, f"{predict.name} (run {i}, step {k})")
        raise


def _state(out, n: int, name: str, run: int, step: int):
    """:func:`unpack_state` of what a learner's predict or update returned at ``step`` of ``run``.
    The common case, a pair of float arrays of the right shapes, is taken as it is, without building
    the messages that only a slip needs (4,000 times per check); whether it is finite is asked once
    per run, by :func:`_refuse_nonfinite`."""
    if type(out) in (tuple, list) and len(out) == 2:
        x, P = out
        if (
            type(x) is np.ndarray and type(P) is np.ndarray
            and x.dtype == np.float64 and P.dtype == np.float64
            and x.shape == (n,) and P.shape == (n, n)
        ):  # fmt: skip
            return x, P
    return unpack_state(out, n, f"{name} (run {run}, step {step})")


def _refuse_nonfinite(xs, Ps, names, run: int) -> None:
    """The first (in the order of the calls) of a run's stored states, ``xs`` (k, 2, n) and ``Ps``
    (k, 2, n, n), that is not finite: raise what :func:`unpack_state` says of it, naming the call."""
    finite = np.isfinite(xs).all(-1) & np.isfinite(Ps).all((-2, -1))  # (k, 2)
    if finite.all():
        return
    k, which = np.argwhere(~finite)[0]  # (row-major: step by step, the prediction before the update)
    unpack_state((xs[k, which], Ps[k, which]), xs.shape[-1], f"{names[which]} (run {run}, step {k})")


def _singular(S) -> bool:
    try:
        np.linalg.solve(S, np.ones(S.shape[0]))
    except np.linalg.LinAlgError:
        return True
    return False


def _refuse_singular_S(P, H, R, where: str) -> None:
    """The prediction ``P`` (of ``where``) makes S = H P Hᵀ + R singular: say so."""
    if _singular(H @ P @ H.T + R):
        raise CheckFailed(f"{where}: S = H P⁻ Hᵀ + R is singular, P⁻ = {rounded(P, 3)}")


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
    if isinstance(value, np.ndarray) and value.dtype == np.float64 and value.shape == shape:
        return value  # what np.asarray would return: the common case, without a quiet() block per step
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


def run_P0(batch: ekf_ref.Scenario, i: int) -> np.ndarray:
    return batch.P0[i] if np.ndim(batch.P0) == 3 else batch.P0


@program
def localizer_runs(scenarios, localizer):
    """Chapter 6's localizer on each scenario (one run each, its truth hidden): the estimates
    (n, T+1, 3), covariances (n, T+1, 3, 3) and reported NIS (n, T, L) of those runs, and the
    (run, field) of every scenario field it changed in place."""
    xs, Ps, nis, wrote = [], [], [], []
    for i, scenario in enumerate(scenarios):
        T1 = scenario.controls.shape[0] + 1
        L = scenario.landmarks.shape[0]
        out = localizer(scenario)
        value = returned(localizer, out, (scenario,))
        if isinstance(value, np.ndarray) or not isinstance(value, (tuple, list)) or len(value) < 3:
            raise CheckFailed(
                f"{localizer.name} must return three arrays (estimates, covariances, nis), got {type_name(value)}"
            )
        xs.append(_gate_path(value[0], (T1, 3), "estimates", localizer.name, i))
        Ps.append(_gate_path(value[1], (T1, 3, 3), "covariances", localizer.name, i))
        nis.append(_gate_path(value[2], (T1 - 1, L), "nis", localizer.name, i))
        wrote += [(i, f.split(".", 1)[1]) for f in out.changed if f.startswith("scenario.")]
    return np.array(xs), np.array(Ps), np.array(nis), wrote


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


@program
def step_loop(data: dict, step):
    """The localizer loop around a learner's ``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac)``, on
    the runs of ``data`` (the readings, which landmarks are visible, controls, x0, P0, Q, R, the
    landmarks and the model callbacks: no truth).

    Each tick: one step with the odometry and the first visible landmark (``z=None`` if there is
    none); every further sighting of the tick is a step that does not move (``u = (0, 0)``,
    ``Q = 0``: the predict half is then the identity), so the result equals one predict followed by
    one update per visible landmark, in landmark order. A run whose estimate stops being finite
    stays NaN from there. Returns estimates (runs, T+1, 3) and covariances (runs, T+1, 3, 3)."""
    z, visible, controls = data["z"], data["visible"], data["controls"]
    Q, R, x0, P0 = data["Q"], data["R"], data["x0"], data["P0"]
    f, F_jac, hs, Hs = data["f"], data["F_jac"], data["h"], data["H_jac"]
    N, T = visible.shape[:2]
    still, no_q = np.zeros(2), np.zeros((3, 3))
    xs = np.full((N, T + 1, 3), np.nan)
    Ps = np.full((N, T + 1, 3, 3), np.nan)
    for i in range(N):
        x, P = np.array(x0[i], dtype=float), np.array(P0, dtype=float)
        xs[i, 0], Ps[i, 0] = x, P
        for k in range(T):
            seen = np.flatnonzero(visible[i, k])
            calls = [(controls[k], Q, None, None)] if seen.size == 0 else []
            for n, j in enumerate(seen):
                calls.append(((controls[k], Q) if n == 0 else (still, no_q)) + (z[i, k, j], j))
            for u, Qk, zk, j in calls:
                h, H = (hs[j], Hs[j]) if j is not None else (None, None)
                args = (x, P, u, zk, Qk, R, f, h, F_jac, H)
                x, P = _step_state(step, step(*args), args, i, k, j)
                if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                    break
            xs[i, k + 1], Ps[i, k + 1] = x, P
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                break  # diverged: the rest of the run stays NaN
    return xs, Ps


def _step_state(step, out, args, i: int, k: int, j):
    """The (x_new, P_new) of one call of the step in the loop, or CheckFailed saying where."""
    if out.raised is not None and out.raised.kind == "error" and refused(step.name, out, step.rule) is None:
        what = (
            "no landmark is in view, so it was called with z=None and should return the prediction alone"
            if args[3] is None
            else f"with the sighting of landmark {j}"
        )
        raise CheckFailed(
            f"{step.name} raised {out.raised.type_name}: {out.raised.message}\n(at step {k + 1} of run {i}: {what})"
        )
    value = returned(step, out, args)
    if isinstance(value, np.ndarray) or not isinstance(value, (tuple, list)) or len(value) < 2:
        raise CheckFailed(f"{step.name} must return (x_new, P_new, ...), got {type_name(value)}")
    return _gate_path(value[0], (3,), "x_new", step.name, i), _gate_path(
        value[1], (3, 3), "P_new", step.name, i
    )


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


def run_filter(
    scenario: ekf_ref.Scenario,
    F_jac: Callable = unicycle_F,
    H_jac: Callable = range_bearing_H,
    residual: Callable = range_bearing_residual,
    x0=None,
    P0=None,
    Q=None,
    R=None,
) -> Run:
    """The chapter 6 localizer with every part replaceable, vectorized over the scenario's runs.

    ``F_jac(x, u)``, ``H_jac(x, landmark)`` and ``residual(z, z_pred)`` must accept stacks (N, ...)
    as the ekf_ref models do (wrap single-pose functions with :func:`per_pose`). x0 (N, 3) or (3,),
    P0, Q, R default to the scenario's. Returns an :class:`ekf_ref.Run`.
    """
    truth = scenario.truth if scenario.truth.ndim == 3 else scenario.truth[None]
    z = scenario.z if scenario.z.ndim == 4 else scenario.z[None]
    visible = scenario.visible if scenario.visible.ndim == 3 else scenario.visible[None]
    N, T, L = truth.shape[0], scenario.controls.shape[0], scenario.landmarks.shape[0]
    x = np.broadcast_to(np.asarray(scenario.x0 if x0 is None else x0, dtype=float), (N, 3)).copy()
    P = np.broadcast_to(np.asarray(scenario.P0 if P0 is None else P0, dtype=float), (N, 3, 3)).copy()
    Q = scenario.Q if Q is None else np.asarray(Q, dtype=float)
    R = scenario.R if R is None else np.asarray(R, dtype=float)
    xs, Ps = np.empty((N, T + 1, 3)), np.empty((N, T + 1, 3, 3))
    nis_all = np.full((N, T, L), np.nan)
    xs[:, 0], Ps[:, 0] = x, P
    with quiet():
        for k in range(T):
            x, P = ekf_ref.ekf_predict_batch(x, P, scenario.controls[k], Q, unicycle_f, F_jac, validate=False)
            for j in range(L):
                seen = visible[:, k, j]
                if not seen.any():
                    continue
                lm = scenario.landmarks[j]
                # Update only the runs that see the landmark (fewer calls of a learner's function).
                idx = np.flatnonzero(seen)
                up = ekf_ref.ekf_update_batch(
                    x[idx],
                    P[idx],
                    z[idx, k, j],
                    R,
                    lambda s, lm=lm: range_bearing_h(s, lm),
                    lambda s, lm=lm: H_jac(s, lm),
                    residual,
                    validate=False,
                )
                nis_all[idx, k, j] = _safe_nis(up.y, up.S)
                x, P = x.copy(), P.copy()
                x[idx], P[idx] = up.x, up.P
            xs[:, k + 1], Ps[:, k + 1] = x, P
        err = estimation_error(truth, xs)
        nees_all = _safe_nees(err, Ps)
    return Run(xs, Ps, nis_all, nees_all, err)


def _safe_nis(y, S):
    """NIS that survives a filter that has blown up (inf instead of an exception)."""
    try:
        return ref_nis(y, S)
    except ValueError:
        return np.full(y.shape[:-1], np.inf)


def _safe_nees(e, P):
    try:
        return nees(e, P)
    except ValueError:
        return np.full(e.shape[:-1], np.inf)


def per_pose(part, out_shape: tuple) -> Callable:
    """Lift a learner's single-pose ``fn(x, *rest)`` (a part of a program) to stacks of poses
    (N, 3), gating each output."""

    def one(x, rest):
        args = (x.copy(), *rest)
        return as_result(_rerun_value(part, args), out_shape, part.name)

    def lifted(x, *rest):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return one(x, rest)
        return np.stack([one(xi, rest) for xi in x])

    return lifted


def per_row(part) -> Callable:
    """Lift a learner's ``residual(z, z_pred)`` on (m,) vectors (a part of a program) to stacks (N, m)."""

    def one(a, b):
        return as_result(_rerun_value(part, (a.copy(), b.copy())), a.shape, part.name, "vector")

    def lifted(z, z_pred):
        z, z_pred = np.asarray(z, dtype=float), np.asarray(z_pred, dtype=float)
        if z.ndim == 1:
            return one(z, z_pred)
        return np.stack([one(a, b) for a, b in zip(z, z_pred, strict=True)])

    return lifted


def _rerun_value(part, args):
    out = part(*args)
    if out.raised is not None and out.raised.kind == "error" and refused(part.name, out, part.rule) is None:
        raise CheckFailed(
            f"{part.name} raised {out.raised.type_name}: {out.raised.message} (while the filter was rerun with it)"
        )
    return returned(part, out, args)


@program
def filter_with(scenario: ekf_ref.Scenario, H_jac=None, residual=None):
    """The reference localizer (:func:`run_filter`) with a learner's ``H_jac(x, landmark)`` or
    ``residual(z, z_pred)`` in it, over every run of ``scenario``."""
    parts = {}
    if H_jac is not None:
        parts["H_jac"] = per_pose(H_jac, (2, 3))
    if residual is not None:
        parts["residual"] = per_row(residual)
    return run_filter(scenario, **parts)


def hidden(scenario: ekf_ref.Scenario) -> ekf_ref.Scenario:
    """``scenario`` as a learner's kernel gets it: the truth and the noise draws NaN."""
    return scenario._replace(
        truth=np.full(scenario.truth.shape, np.nan),
        process_noise=np.full(scenario.process_noise.shape, np.nan),
        sensor_noise=np.full(scenario.sensor_noise.shape, np.nan),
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
