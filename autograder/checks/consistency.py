"""The verdicts on whole filters: is a learner's filter honest about its own uncertainty?

Chapter 1's linear KF is judged by the average NIS of its innovations on simulated targets
(:func:`check_kf_consistency`); chapter 6's localizer, and its ``ekf_step`` in the loop, by NEES and
NIS over Monte Carlo runs (:func:`check_localizer_consistency`, :func:`check_ekf_step_consistency`),
as follows. The loops that produce the estimates are in :mod:`.harness`, the replayed tick and the
mistakes it names in :mod:`.probes`.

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
mistake and names the one that reproduces the learner's next estimate (:mod:`.probes`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.consistency import CONSISTENT, OVER_CONFIDENT, UNDER_CONFIDENT

from .common import VISIBLE_SEED, CheckFailed, quiet
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .harness import (
    N_RUNS,
    filter_nis,
    run_learner_localizer,
    run_learner_step,
    run_P0,
    simulate_runs,
    simulate_tracks,
)
from .probes import (
    STORED_PRIOR,
    discarded_sightings,
    first_departure,
    likely_cause,
    replay,
    stored_priors,
    tick_matches,
)

DIVERGED = "diverged"

#: Two-sided confidence of the band that a run-averaged NEES or NIS must stay in.
CONFIDENCE = 0.999
#: Largest fraction of the time steps allowed above (or below) the band.
MAX_OUTSIDE = 0.2
#: RMS position error (metres, over all runs and steps) beyond which the filter has lost the robot.
#: The reference EKF's is about 0.1 m; the landmarks are about 10 m apart.
DIVERGED_M = 1.0
#: A statistically consistent filter must still be nearly as accurate as the reference EKF.
ACCURACY_RATIO = 3.0

#: Learner covariances must be symmetric to this, relative to their largest entry.
SYMMETRY_TOL = 1e-6


# --- the assessment -----------------------------------------------------------------------------------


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


# --- figure and message -------------------------------------------------------------------------------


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


# --- the localizer and its ekf_step in the loop (chapter 6) -------------------------------------------


def _check_start(batch: ekf_ref.Scenario, xs, Ps, name: str) -> None:
    """Row 0 is the start the scenario gives, ``x0`` and ``P0``: a consistent filter can begin
    elsewhere and still pass the bands, but the exercise says what row 0 holds."""
    for i in range(xs.shape[0]):
        for what, row, start in (
            ("estimates", xs[i, 0], batch.x0[i]),
            ("covariances", Ps[i, 0], run_P0(batch, i)),
        ):
            if not np.allclose(row, start, rtol=1e-9, atol=1e-12):
                given = "scenario.x0" if what == "estimates" else "scenario.P0"
                raise CheckFailed(
                    f"{name}: row 0 of {what} (run {i}) is {np.round(row, 4).tolist()}, but it must be the "
                    f"start, {given} = {np.round(start, 4).tolist()}: the estimate before any tick, as given"
                )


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
    if stored_priors(batch, xs, Ps, tick_matches(reference, xs, Ps)):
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
        exact = tick_matches(tick, xs, Ps)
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


# --- the linear KF on simulated targets (chapter 1) ---------------------------------------------------

#: Two-sided confidence of the NIS acceptance band used for grading. The band of
#: ekf_ref.CONFIDENCE (95 %) would fail one correct filter in twenty; at 1 - 1e-6 a correct filter
#: fails once in a million gradings, while the band, [1.79, 2.23] around the expected 2 for
#: 40 × 50 innovations, stays far narrower than the slips it must catch: a forgotten Q averages ~65,
#: R/10 in the update ~4.2, 10 R ~0.95, an update that does not shrink P ~0.07 (see the tests,
#: which also run the reference filter at 200 seeds).
GRADING_CONFIDENCE = 1.0 - 1e-6
#: Steps at the start and end whose averages the feedback quotes, to show a trend.
TREND_STEPS = 10


def nis_verdict(values, m: int):
    """``(average, low, high, verdict)`` of NIS values (runs, T) of m-dimensional innovations, with
    the band of all ``runs × T`` values at :data:`GRADING_CONFIDENCE`."""
    values = np.asarray(values, dtype=float)
    avg = float(values.mean())
    low, high = ekf_ref.chi2_bounds(m, values.size, GRADING_CONFIDENCE)
    return avg, low, high, ekf_ref.verdict(avg, m, values.size, GRADING_CONFIDENCE)


def check_kf_consistency(
    predict: Callable, update: Callable, *, seed: int | None = None, name: str = "your filter"
) -> None:
    """Track simulated targets with the learner's ``kf_predict`` and ``kf_update`` and test the
    average NIS against its chi² band at :data:`GRADING_CONFIDENCE`."""
    seed = VISIBLE_SEED if seed is None else seed
    tracks = simulate_tracks(seed)
    values = filter_nis(predict, update, tracks)
    runs, steps = values.shape
    m = tracks.H.shape[0]
    avg, low, high, verdict = nis_verdict(values, m)
    summary = (
        f"averaged over {runs} runs × {steps} steps, the NIS of {name} is {avg:.2f}; an honest filter "
        f"averages {m} (it lands between {low:.2f} and {high:.2f} in {GRADING_CONFIDENCE:.4%} of gradings)"
    )
    if verdict == "consistent":
        print(f"✓ {name} is consistent: {summary} (seed {seed})")
        return
    trend = (
        f" The average over the first {TREND_STEPS} steps is {values[:, :TREND_STEPS].mean():.2f}, "
        f"over the last {TREND_STEPS} {values[:, -TREND_STEPS:].mean():.2f}."
    )
    if verdict == "over-confident":
        why = (
            "The innovations are larger than the filter's S says: its covariance is too small "
            "(over-confident). "
            "Usual causes: Q left out of the predict (the NIS then grows step after step), R shrunk, P "
            "reduced too "
            "much in the update, or a mean that moves the wrong way."
        )
    else:
        why = (
            "The innovations are smaller than the filter's S says: its covariance is too large "
            "(under-confident). "
            "Usual causes: an update that does not shrink P (or grows it, as (I + K H) P does), or Q or R "
            "counted twice."
        )
    raise CheckFailed(f"{name} is {verdict}: {summary}.{trend} {why} (seed {seed})")
