"""The verdicts on whole filters: is a learner's filter honest about its own uncertainty?

Chapter 1's linear KF is judged by the average NIS of its innovations on simulated targets
(:func:`check_kf_consistency`); chapter 6's localizer, and its ``ekf_step`` in the loop, by NEES and
NIS over Monte Carlo runs (:func:`check_localizer_consistency`, :func:`check_ekf_step_consistency`).
The loops that call the learner's functions are programs of :mod:`.harness`: the learner's kernel
gets what a filter sees (controls, readings, noise settings; never the truth, which is NaN there)
and sends back what its functions returned. Everything here runs where the check runs (the judge,
in grading): NEES, NIS and the verdict come from those returned estimates. The replayed tick and the
mistakes it names: :mod:`.probes`. Why the checks catch what they catch, and how rarely a right filter
fails, measured: ``POWER.md`` next to this file.

Chapter 6's checks answer in two stages, and stop as soon as the answer is certain.

**1. Tick for tick** (:data:`EXACT_RUNS` runs; a right answer from :data:`QUICK_RUNS`), on the runs
where mistakes show (a bearing innovation across ±180°, ticks with no landmark in view; chosen from
the readings, :func:`first_runs`). From each learner estimate the reference EKF does one tick: if
that reproduces every next estimate, the filter *is* the reference EKF there (or one of the right
:data:`.probes.ALTERNATIVES`) and passes. If a classic mistake's tick reproduces them
(:data:`.probes.MISTAKES`: Q or R scaled or left out, R missing from S, S not inverted, an unwrapped
bearing, a sign in H, h at the old state, the wrong landmark, ...), the check names it, even when the
statistics pass: a step whose S leaves out R but whose Joseph form keeps it reports the true
covariance of its own, worse, gain, so NEES and NIS are consistent and its error within
:data:`ACCURACY_RATIO` of the reference's (it got the loop's point before issue 20).

**2. The statistics** (all :data:`N_RUNS` runs; a filter that is neither): the run-averaged NEES
``eᵀ P⁻¹ e`` (the judge knows the truth) in the :data:`CONFIDENCE` band of χ²(3N)/N, the NIS of every
sighting *recomputed* from the learner's estimates by one reference tick in that of χ²(2N)/N, at all
but :data:`MAX_OUTSIDE` of the steps, and the position error against the reference EKF on the same
noise. Verdict, in this order: ``diverged`` (a NaN, or an RMS error above :data:`DIVERGED_M` and ten
times the reference's), ``over-confident``, ``under-confident``, ``diverged`` again (consistent but
more than :data:`ACCURACY_RATIO` times the reference's error), else ``consistent``; a consistent
localizer must then also report its own NIS right. A failure names the mistake whose replayed tick
reproduces the estimates, or lists the candidates, most likely first. Measured with the reference EKF
over 1000 seeds of 30 runs: at most 5.8 % of the steps were above the NEES band (2.5 % below; NIS:
1.7 % above, 0.8 % below), far from the fifth allowed.

The NIS and NEES plots go to :meth:`.kit.Learner.show`: a test cell in the learner's own notebook
displays them; the judge draws none (a figure is no part of a grade).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.consistency import CONSISTENT, OVER_CONFIDENT, UNDER_CONFIDENT

from ..errors import CheckFailed
from .common import quiet
from .harness import (
    N_RUNS,
    STEP_PARAMS,
    filter_nis,
    refuse_reference_localizer,
    run_learner_localizer,
    run_learner_step,
    run_P0,
    simulate_runs,
    simulate_tracks,
    step_loop_runs,
    subset,
)
from .kit import check
from .probes import (
    STORED_PRIOR,
    Tick,
    discarded_sightings,
    exact_ticks,
    first_departure,
    likely_cause,
    replay,
    reported_nis_cause,
    sightings,
    stored_priors,
    tick_matches,
)
from .reference_use import RULES
from .transport import Fn, Learner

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


def _verdict(rms: float, ref_rms: float, over: bool, under: bool) -> str:
    if not np.isfinite(rms) or rms > max(DIVERGED_M, 10 * ref_rms):
        return DIVERGED
    if over:
        return OVER_CONFIDENT
    if under:
        return UNDER_CONFIDENT
    return DIVERGED if rms > ACCURACY_RATIO * ref_rms else CONSISTENT


def assess(
    batch, xs, Ps, *, confidence: float = CONFIDENCE, tick: Tick | None = None, reference=None
) -> Assessment:
    """The verdict on a learner's estimates (N, T+1, 3) and covariances (N, T+1, 3, 3). ``tick``:
    the replayed tick from them, if already computed; ``reference``: the reference EKF's estimates
    on ``batch``, if known (else it is run)."""
    N, T1 = xs.shape[:2]
    ref_x = ekf_ref.run_localizer(batch).x if reference is None else reference
    ref_pos = np.linalg.norm(ekf_ref.estimation_error(batch.truth, ref_x)[..., :2], axis=-1)
    ref_rms, ref_final = float(np.sqrt(np.mean(ref_pos**2))), float(np.median(ref_pos[:, -1]))
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps))):
        nan_T = np.full(T1 - 1, np.nan)
        return Assessment(
            DIVERGED, N, nan_T, nan_T, (np.nan,) * 2, (np.nan,) * 2, 0, 0, 0, 0, np.inf, ref_rms, np.inf,
            ref_final, np.full((N, T1), np.nan), np.full((N, T1 - 1), np.nan),
        )  # fmt: skip
    with quiet():
        err = ekf_ref.estimation_error(batch.truth, xs)
        pos = np.linalg.norm(err[..., :2], axis=-1)
        rms, final = float(np.sqrt(np.mean(pos**2))), float(np.median(pos[:, -1]))
        nees = ekf_ref.nees(err, Ps)
        tick = replay(batch, xs, Ps) if tick is None else tick
    nis_step = step_nis(tick.nis)
    nees_avg, nees_band, nees_above, nees_below = nees_fractions(nees[:, 1:], confidence)
    nis_avg = run_average(nis_step)
    nis_band = ekf_ref.chi2_bounds(2, N, confidence)
    nis_above, nis_below = _fraction(nis_avg, *nis_band)
    over = max(nees_above, nis_above) > MAX_OUTSIDE
    under = max(nees_below, nis_below) > MAX_OUTSIDE
    return Assessment(
        _verdict(rms, ref_rms, over, under), N, nees_avg, nis_avg, nees_band, nis_band, nees_above,
        nees_below, nis_above, nis_below, rms, ref_rms, final, ref_final, nees, nis_step,
    )  # fmt: skip


def nees_verdict(nees: np.ndarray, confidence: float = CONFIDENCE) -> str:
    """The chapter's verdict on NEES values (N, K) at K steps: ``over-confident`` if more than
    :data:`MAX_OUTSIDE` of the run-averaged values are above the band, ``under-confident`` if more
    are below, otherwise ``consistent``."""
    _, _, above, below = nees_fractions(nees, confidence)
    return _side(above, below)


def _gate_covariances(Ps, name, explain=None):
    """Every learner covariance must be symmetric and positive definite, or NEES means nothing.
    ``explain()``: the classic mistake that reproduces the estimates, if any (it replaces the
    Joseph-form hint: S without R, or S inverted entry by entry, makes P singular or indefinite)."""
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
        cause = explain() if explain is not None else None
        hint = "use the Joseph form (I−KH) P (I−KH)ᵀ + K R Kᵀ"
        if cause:
            hint = f"likely cause: {cause} (one reference tick with that mistake, from each of your estimates, reproduces your next estimate)"
        raise CheckFailed(
            f"{name}: the covariance at step {k} of run {i} is not positive definite (smallest eigenvalue "
            f"{eig[i, k, 0]:.3g}) — {hint}"
        )


# --- figure and message -------------------------------------------------------------------------------


def nis_nees_figure(a: Assessment, title: str):
    """NIS and NEES over time with their bands (matplotlib and ekf_display.plotting load only here)."""
    import matplotlib.pyplot as plt

    from ekf_display.plotting import plot_nis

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
    return fig


def show_figure(learner: Learner, a: Assessment, title: str) -> None:
    """The NIS and NEES plots, for the learner to see (:meth:`.kit.Learner.show`: a test cell of the
    learner's own notebook displays them; the judge draws nothing)."""
    if np.all(np.isfinite(a.nees)):
        learner.show(lambda: nis_nees_figure(a, title))


class Judging(NamedTuple):
    """What the verdicts of one chapter-6 check share: where the figures go (``learner``, ``show``),
    the function's name, the seed as the messages quote it, and the figure's title (``{}``: the
    number of loops)."""

    learner: Learner
    name: str
    seed: int | str
    show: bool
    title: str

    def figure(self, a: Assessment) -> None:
        if self.show:
            show_figure(self.learner, a, self.title.format(a.n_runs))


#: What each verdict means, for the first line of the message.
_MEANING = {
    OVER_CONFIDENT: "its covariances claim less doubt than its errors show",
    UNDER_CONFIDENT: "its covariances claim more doubt than its errors show",
    DIVERGED: "its estimate runs away from the truth",
}
#: Sightings whose recomputed NIS is beyond this are jumps no Gaussian explains: a 2π bearing.
NIS_SPIKE = 1000.0
#: Candidates for a filter whose gain or innovation is computed wrong (named for certain when the
#: replayed tick with that mistake reproduces the estimates; listed when none does).
_GAIN_SLIPS = [
    "R missing from S (S = H P⁻ Hᵀ + R)",
    "S not inverted (K = P⁻ Hᵀ S, or 1 / S entry by entry, instead of P⁻ Hᵀ S⁻¹)",
    "h at the old x (y = z − h(x) with the estimate before the move, instead of z − h(x⁻))",
]


def _said(side: str) -> str:
    """A statistic's own verdict, in the words of a message whose overall verdict may differ."""
    return "within its band" if side == CONSISTENT else side


def _side(above: float, below: float) -> str:
    """A statistic's own verdict from its fractions of steps above and below its band."""
    if above > MAX_OUTSIDE:
        return OVER_CONFIDENT
    if below > MAX_OUTSIDE:
        return UNDER_CONFIDENT
    return CONSISTENT


def _candidates(a: Assessment, own: tuple | None, spikes: float) -> list[str]:
    """The likely causes of an inconsistent verdict when no classic mistake reproduces the
    estimates, most likely first, from what was measured."""
    nees_side, nis_side = _side(a.nees_above, a.nees_below), _side(a.nis_above, a.nis_below)
    if a.verdict == OVER_CONFIDENT:
        out = []
        if spikes > NIS_SPIKE:
            out.append(f"an unwrapped bearing innovation (a recomputed NIS reaches {spikes:.3g})")
        if nees_side == OVER_CONFIDENT and nis_side == CONSISTENT:
            out.append(
                "Q too small in the predict (the NIS recomputed with the true Q cannot see it; NEES can"
                + (", and so can the NIS you report" if own and own[0] == OVER_CONFIDENT else "")
                + ")"
            )
        out += ["R too small in the update", "Q too small or missing in the predict", _GAIN_SLIPS[0]]
        out += ["a wrong sign in a Jacobian", "the wrong landmark for a sighting", *_GAIN_SLIPS[1:]]
    elif a.verdict == UNDER_CONFIDENT:
        out = ["R too large (R × 10?)", "Q too large", "P inflated somewhere (P0, or an update that grows P)"]
    else:
        out = [
            "a sighting skipped, or used with another landmark",
            "a wrong sign in H (dx, dy are landmark minus robot)",
            "a bearing innovation that is not wrapped",
            *_GAIN_SLIPS[1:],
            "an update that does not move the estimate (K y added to the wrong state)",
        ]
    return list(dict.fromkeys(out))  # (each once, in order)


def _first_nonfinite(xs, Ps) -> str | None:
    bad = ~(np.all(np.isfinite(xs), axis=-1) & np.all(np.isfinite(Ps), axis=(-1, -2)))
    if not bad.any():
        return None
    i, k = np.argwhere(bad)[0]
    return f", first at step {k} of run {i} (in {int(bad.any(axis=1).sum())} of {bad.shape[0]} runs)"


def _own_nis(batch, nis) -> tuple | None:
    """The NIS a localizer reports (its own y and S), averaged over all its sightings: its verdict
    against the 99.9 % band of that average, the average, the count and the band; None when it
    reports none that can be read (missing, negative). The innovations of a consistent filter are
    independent, so the average of n of them has the band of chi²(2n)/n."""
    if nis is None:
        return None
    values = nis[batch.visible]
    if values.size == 0 or not np.all(np.isfinite(values)) or np.any(values < 0):
        return None
    band = ekf_ref.chi2_bounds(2, values.size, CONFIDENCE)
    avg = float(values.mean())
    side = OVER_CONFIDENT if avg > band[1] else UNDER_CONFIDENT if avg < band[0] else CONSISTENT
    return side, avg, values.size, band


def _head(a: Assessment, name, seed, cause, where_nan, own, spikes) -> str:
    """The diagnosis: what is wrong, and the cause or the ranked candidates."""
    state = "has diverged" if a.verdict == DIVERGED else f"is {a.verdict}"
    head = f"{name} {state} over {a.n_runs} simulated loops (seed {seed}): {_MEANING.get(a.verdict, '')}."
    if where_nan:
        head += f" Its estimates or covariances contain NaN or inf{where_nan}."
    if cause:
        return head + (
            f" Likely cause: {cause} (one reference tick with that mistake, from each of your estimates, "
            "reproduces your next estimate)."
        )
    ranked = _candidates(a, own, spikes)
    return head + (
        " No classic mistake reproduces your estimates; candidates, most likely first: "
        + "; ".join(f"({n}) {c}" for n, c in enumerate(ranked, 1))
        + "."
    )


def _numbers(a: Assessment, own: tuple | None) -> list[str]:
    """The statistics a failed verdict rests on, one line each."""
    lo, hi = a.nees_band
    nees_side, nis_side = _side(a.nees_above, a.nees_below), _side(a.nis_above, a.nis_below)
    lines = [
        f"  NEES (needs the truth): {_said(nees_side)} — median over time {np.nanmedian(a.nees_avg):.3g} "
        f"(expected 3); the run average is above the 99.9 % band [{lo:.2f}, {hi:.2f}] at "
        f"{a.nees_above:.0%} of the steps, below it at {a.nees_below:.0%}"
    ]
    if own is not None:
        side, avg, n, (lo, hi) = own
        if side == nees_side != CONSISTENT:
            said = f"{side}, as NEES says"
        elif side == CONSISTENT and nees_side != CONSISTENT:
            said = f"within its band: {n} sightings are too few for it to see what NEES sees"
        else:
            said = _said(side)
        lines.append(
            f"  NIS you report (your own y and S, what a robot can test): {said} — its average over all "
            f"{n} sightings is {avg:.3g} (expected 2, 99.9 % band [{lo:.2f}, {hi:.2f}])"
        )
    lo, hi = a.nis_band
    blind = ""
    if nis_side == CONSISTENT and nees_side != CONSISTENT:
        blind = (
            "; it cannot see a Q or R that is wrong inside your own predict or update: each replayed "
            "tick uses the true ones"
        )
    lines.append(
        f"  NIS recomputed from your estimates with the true Q and R: {_said(nis_side)} — median over "
        f"time {np.nanmedian(a.nis_avg):.3g} (expected 2); above the band [{lo:.2f}, {hi:.2f}] at "
        f"{a.nis_above:.0%} of the steps, below at {a.nis_below:.0%}{blind}"
    )
    lines.append(
        f"  position error: RMS {a.rms:.3g} m, final (median) {a.final:.3g} m; the reference EKF on the "
        f"same runs: {a.ref_rms:.3g} m and {a.ref_final:.3g} m"
    )
    return lines


def _message(a: Assessment, name, seed, cause, where, where_nan=None, own=None, spikes=0.0) -> str:
    """Diagnosis first (what is wrong, and the cause or the ranked candidates), then the numbers."""
    lines = [_head(a, name, seed, cause, where_nan, own, spikes), ""]
    if np.isfinite(a.rms):
        lines += _numbers(a, own)
    else:
        lines.append(f"  your estimates or covariances contain NaN or inf{where_nan or ''}")
        lines.append("  (the scenario given to your function has its truth and noise draws hidden as NaN)")
    allowed = f"(allowed: at most {MAX_OUTSIDE:.0%} of the steps outside each band, an RMS error below "
    allowed += f"{ACCURACY_RATIO:g}× the reference's and {DIVERGED_M:g} m)"
    lines.append("  " + allowed)
    if where:
        lines.append(f"first difference: {where}")
    return "\n".join(lines)


def _spikes(batch, xs, Ps) -> float:
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps))):
        return 0.0
    with quiet():
        return float(np.nanmax(replay(batch, xs, Ps).nis, initial=0.0))


def _failed(j: Judging, a: Assessment, batch, xs, Ps, nis=None, cause=None) -> CheckFailed:
    """The failure of an inconsistent verdict ``a``, with its figure, the cause (or the candidates)
    and where the estimates first depart from one reference tick."""
    j.figure(a)
    finite = np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps))
    if finite and cause is None:
        cause = likely_cause(batch, xs, Ps)
    where = first_departure(batch, xs, Ps) if finite else None
    where_nan = None if finite else _first_nonfinite(xs, Ps)
    own = _own_nis(batch, nis) if finite else None
    return CheckFailed(_message(a, j.name, j.seed, cause, where, where_nan, own, _spikes(batch, xs, Ps)))


# --- the localizer and its ekf_step in the loop (chapter 6) -------------------------------------------

#: Runs the learner's function gets in stage 1 (tick for tick); the other runs only if it needs stage 2.
EXACT_RUNS = 3
#: Runs a right answer can be passed on: the first run alone, when the answer is the reference EKF
#: tick for tick there and that run has shown what :func:`_covered` asks for (else one more run at a
#: time, up to :data:`EXACT_RUNS`). Any other answer goes on to :data:`EXACT_RUNS` runs and the rest
#: of stage 1 as if these first looks had not been taken, so what a wrong answer is told does not
#: change (POWER.md measures what the first looks pass).
QUICK_RUNS = 1
#: Runs stage 1 may add, one at a time, until its runs have shown a bearing across ±180° (and, for
#: the step, a tick without a sighting) in the learner's own ticks (a mistake there shows only there);
#: if they have not by then, it takes all the other runs at once, so that a mistake that shows in any
#: run is seen (an unwrapped bearing in the step loop: 97.5 % of 200 seeds with the cap, POWER.md).
MORE_RUNS = 3
#: Times the step check draws its runs again (seed + 1) when an exact step has crossed ±180° in none.
MAX_REDRAWS = 2
#: A sighting whose bearing reading is this close to ±180° (radians, about 3 σ of the sensor) is
#: likely to have its innovation across ±180°: where an unwrapped bearing shows.
NEAR_PI = 0.1


def first_runs(batch: ekf_ref.Scenario) -> list[int]:
    """Every run of ``batch``, those where mistakes show most first: the most bearing readings near
    ±180°, then the most ticks without a sighting, then in order. From the scenario alone: nothing
    the learner's code runs decides it."""
    near = np.sum(batch.visible & (np.abs(batch.z[..., 1]) > np.pi - NEAR_PI), axis=(1, 2))
    blind = np.sum(~batch.visible.any(-1), axis=1)
    order = sorted(range(near.size), key=lambda i: (-near[i], -blind[i], i))
    if blind.max() > 0 and blind[order[:EXACT_RUNS]].max() == 0:  # a blind tick among the first runs
        most = int(np.argmax(blind))
        order.remove(most)
        order.insert(1, most)
    return order


def localizer_runs(seed: int, n_runs: int = N_RUNS, **scenario_kw) -> ekf_ref.Scenario:
    """The simulated runs :func:`check_localizer_consistency` uses at ``seed``, in the order of
    :func:`first_runs` (the statistics of all of them do not depend on the order)."""
    batch = simulate_runs(seed, n_runs, **scenario_kw)
    return subset(batch, first_runs(batch))


def step_runs(seed: int, n_runs: int = N_RUNS, **scenario_kw) -> ekf_ref.Scenario:
    """The simulated runs :func:`check_ekf_step_consistency` uses at ``seed``, ordered likewise."""
    batch = step_loop_runs(seed, n_runs, **scenario_kw)
    return subset(batch, first_runs(batch))


def _covered(batch: ekf_ref.Scenario, some: ekf_ref.Scenario, tick: Tick) -> bool:
    """Whether the runs ``some`` of ``batch`` showed what stage 1 needs to have seen: an innovation
    across ±180° in the replayed tick (when ``batch`` has a reading near ±180° at all), and a tick
    without a sighting (when ``batch`` has one)."""
    crossed = bool(np.any(np.abs(tick.y_raw[..., 1]) > np.pi))  # (NaN where not seen: False)
    near = bool(np.any(batch.visible & (np.abs(batch.z[..., 1]) > np.pi - NEAR_PI)))
    blind_needed = bool(np.any(~batch.visible.any(-1)))
    blind_seen = bool(np.any(~some.visible.any(-1)))
    return (crossed or not near) and (blind_seen or not blind_needed)


def _next_runs(n: int, N: int, one_more: bool) -> list[int]:
    """The runs stage 1 asks for after the first ``n``."""
    if n == 0:
        return list(range(min(N, QUICK_RUNS)))
    if one_more and n < EXACT_RUNS:
        return [n]
    if n < EXACT_RUNS + MORE_RUNS:
        return list(range(n, min(N, max(EXACT_RUNS, n + 1))))
    return list(range(n, N))


def _stage_one_runs(j: Judging, batch, learn, *, alternatives: bool, localizer: bool):
    """Run ``learn(runs, wrote)`` on the first runs of ``batch`` (ordered by :func:`first_runs`) and
    answer if that is certain: returns ``(found, n, outputs, wrote)`` for the first ``n`` runs, with
    ``found`` as :func:`_stage_one` returns it (None, or a cause: stage 2 decides the verdict)."""
    N = batch.x0.shape[0]
    wrote: list = []
    outs, n, one_more = None, 0, False  # one_more: an exact answer whose runs have not shown all yet
    while True:
        new = _next_runs(n, N, one_more)
        more = learn(new, wrote)
        outs = more if outs is None else _joined(outs, more)
        n += len(new)
        some = subset(batch, range(n))
        if n < min(N, EXACT_RUNS):  # the first look: pass a right answer now, or take the other runs
            exact = _exact(some, outs[0], outs[1], j.name, alternatives, wrote, range(n))
            if exact is not None and _covered(batch, some, exact[2]):
                return exact, n, outs, wrote
            one_more = exact is not None
            continue
        nis = outs[2] if localizer else None
        found = _stage_one(j, some, outs[0], outs[1], alternatives, wrote, range(n), nis)
        if found is None or found[0] or _covered(batch, some, found[2]) or n >= N:
            # (an exact filter on every run is the reference EKF there, crossing or not: passing it
            # keeps a right filter away from any statistical test)
            return found, n, outs, wrote


def _check_start(batch: ekf_ref.Scenario, xs, Ps, name: str, wrote=()) -> None:
    """Row 0 is the start the scenario gives, ``x0`` and ``P0``: a consistent filter can begin
    elsewhere and still pass the bands, but the exercise says what row 0 holds."""
    for i in range(xs.shape[0]):
        for what, row, start in (
            ("estimates", xs[i, 0], batch.x0[i]),
            ("covariances", Ps[i, 0], run_P0(batch, i)),
        ):
            if not np.allclose(row, start, rtol=1e-9, atol=1e-12):
                given = "scenario.x0" if what == "estimates" else "scenario.P0"
                also = ""
                if any(f == given.split(".")[1] for _, f in wrote):
                    also = (
                        f" — your function also wrote into {given}: row 0 is that array itself, changed in place "
                        f"later (copy it first: {given}.copy())"
                    )
                raise CheckFailed(
                    f"{name}: row 0 of {what} (run {i}) is {np.round(row, 4).tolist()}, but it must be the "
                    f"start, {given} = {np.round(start, 4).tolist()}: the estimate before any tick, as given{also}"
                )


def _check_aliasing(batch, xs, Ps, name, wrote, runs) -> None:
    """Estimates (or covariances) that are one array updated in place: every row the same, and the
    learner's function changed its scenario's x0 (P0). Certain, so said before any statistic."""
    for what, field, values in (("estimates", "x0", xs), ("covariances", "P0", Ps)):
        written = sorted({r for r, f in wrote if f == field and r in runs})
        if not written:
            continue
        row = list(runs).index(written[0])
        if np.all(values[row] == values[row][-1]):
            raise CheckFailed(
                f"{name}: every row of its {what} (run {written[0]}) is the same, the last {field[0]}: the "
                f"{field[0]} it updates is scenario.{field} itself, changed in place (`{field[0]} += ...` or "
                f"`{field[0]}[...] = ...`), so each row it appended is that one array. Start from a copy, "
                f"{field[0]} = scenario.{field}.copy(), or build new arrays (x = x + K @ y)."
            )


def _stage_one(j: Judging, batch, xs, Ps, with_alternatives, wrote=(), runs=(), nis=None):
    """What the first runs make certain: ``("", what, tick)`` if the estimates are the reference's
    tick for tick (``what``: "" or the alternative), ``(cause, "", None)`` if a classic mistake's
    tick reproduces them but these few runs' statistics cannot give its verdict, or None (stage 2
    decides). Raises for an aliased estimate, NaN, and a named mistake whose statistics show."""
    exact = _exact(batch, xs, Ps, j.name, with_alternatives, wrote, runs)
    if exact is not None:
        return exact
    finite = np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps))
    cause = likely_cause(batch, xs, Ps) if finite else None
    if finite and cause is None:
        return None
    a = assess(batch, xs, Ps)
    if a.verdict == CONSISTENT:  # a named mistake that a few runs' statistics do not show: all runs will
        return cause, "", None
    raise _failed(j, a, batch, xs, Ps, nis, cause)


def _cause_if_replayable(batch, xs, Ps) -> str | None:
    """:func:`.probes.likely_cause`, or None where a covariance that is not positive definite makes
    the reference tick from it fail (a singular S)."""
    try:
        return likely_cause(batch, xs, Ps)
    except (ValueError, np.linalg.LinAlgError):
        return None


def _exact(batch, xs, Ps, name, with_alternatives, wrote=(), runs=()):
    """``("", what, tick)`` if the estimates are the reference EKF's tick for tick (``what``: "" or
    the right alternative, which only ``with_alternatives`` accepts), else None. Raises first for
    what is certain on any runs: estimates that are one array updated in place, covariances that
    are not symmetric positive definite."""
    _check_aliasing(batch, xs, Ps, name, wrote, runs)
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps))):
        return None
    _gate_covariances(Ps, name, lambda: _cause_if_replayable(batch, xs, Ps))
    exact = exact_ticks(batch, xs, Ps)
    if exact is not None and (with_alternatives or not exact[0]):
        return ("", *exact)
    return None


def _named_but_consistent(j: Judging, a: Assessment, batch, xs, Ps, cause) -> CheckFailed:
    """A mistake that one replayed tick names for certain, in a filter whose statistics pass."""
    return CheckFailed(
        f"{j.name} is wrong, though its NEES and NIS over {a.n_runs} simulated loops (seed {j.seed}) are "
        f"consistent: {cause} — one reference tick with that mistake, from each of your estimates, "
        "reproduces your next estimate.\n\n"
        + _message(a, j.name, j.seed, cause, first_departure(batch, xs, Ps)).split("\n\n", 1)[1]
    )


def _judge(j: Judging, batch, xs, Ps, nis=None) -> Assessment:
    """Stage 2: the statistics over every run, then what a consistent filter can still get wrong
    (its stored estimates, the sightings it uses)."""
    if np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps)):
        _gate_covariances(Ps, j.name)
    a = assess(batch, xs, Ps)
    if a.verdict != CONSISTENT:
        raise _failed(j, a, batch, xs, Ps, nis)
    j.figure(a)
    with quiet():  # one reference replay for both tests below
        reference = replay(batch, xs, Ps)
    if stored_priors(batch, xs, Ps, tick_matches(reference, xs, Ps)):
        raise CheckFailed(
            f"{j.name} is consistent but returns the wrong estimates over {a.n_runs} simulated loops (seed "
            f"{j.seed}): {STORED_PRIOR}.\n\n  position error: RMS {a.rms:.3g} m; the reference EKF's "
            f"posteriors: {a.ref_rms:.3g} m."
        )
    dropped = discarded_sightings(batch, xs, Ps, reference)
    if dropped:
        raise CheckFailed(
            f"{j.name} is consistent but wastes sightings over {a.n_runs} simulated loops (seed {j.seed}): "
            f"{dropped}.\n\n  position error: RMS {a.rms:.3g} m; the reference EKF, using every sighting, "
            f"{a.ref_rms:.3g} m.\nfirst difference: {first_departure(batch, xs, Ps)}"
        )
    return a


def _check_reported_nis(batch, xs, Ps, nis, name, tick: Tick | None = None):
    """The NIS the learner reports: NaN where nothing was seen, yᵀ S⁻¹ y of each sighting elsewhere
    (``tick``: the replayed tick its estimates equal, when they do)."""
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
    if tick is None:
        with quiet():
            reference = replay(batch, xs, Ps)
            if tick_matches(reference, xs, Ps).all():
                tick = reference
    if tick is not None:
        _reported_nis_is_the_ticks(batch, nis, name, tick)
    else:
        _reported_nis_in_its_band(batch, xs, nis, name)


def _reported_nis_is_the_ticks(batch, nis, name, tick: Tick) -> None:
    """A filter that is the reference step for step: each NIS it reports is compared one to one."""
    visible = batch.visible
    good = np.abs(nis - tick.nis) <= 1e-5 * (1 + np.abs(tick.nis))
    bad = visible & ~good
    if bad.any():
        i, k, j = np.argwhere(bad)[0]
        with quiet():
            why = reported_nis_cause(nis[visible], sightings(batch, tick))
        raise CheckFailed(
            f"{name}: your estimates are right, but the NIS you report is not yᵀ S⁻¹ y (with y = z − h(x⁻) "
            f"and S = H P⁻ Hᵀ + R of each update): {why}.\n\n"
            f"  the first that differs: landmark {j} at step {k} (run {i}), yours {nis[i, k, j]:.4g}, "
            f"expected {tick.nis[i, k, j]:.4g}"
        )


def _reported_nis_in_its_band(batch, xs, nis, name) -> None:
    """A different but consistent filter: its own NIS must then pass the same band."""
    avg = run_average(np.where(batch.visible.any(-1), step_nis(nis), np.nan))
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
            f"{side}. NIS = yᵀ S⁻¹ y with the innovation y and S = H P⁻ Hᵀ + R of each update.\n\n"
            f"  outside the band [{band[0]:.2f}, {band[1]:.2f}] at {max(above, below):.0%} of the steps"
        )


def _joined(one, two):
    """Stage-1 results and stage-2 results, run after run."""
    return [np.concatenate([a, b]) for a, b in zip(one, two, strict=True)]


def _rest(learn, batch, n: int, outs, wrote):
    """``outs`` of the first ``n`` runs, joined with the learner's on the others (if any are left)."""
    N = batch.x0.shape[0]
    return outs if n >= N else _joined(outs, learn(range(n, N), wrote))


def _exact_pass(some, xs, Ps, tick) -> Assessment:
    """The statistics of estimates that are the reference EKF's, for the line that says so (quoted,
    not judged). No figure: the plots are drawn where the statistics decide (:func:`_judge`) or a
    mistake is shown (:func:`_stage_one`); of a filter that *is* the reference EKF they would show
    the reference's noise on a few loops, and drawing them is most of the test cell's wait."""
    return assess(some, xs, Ps, tick=tick, reference=xs)


def _loops(n: int) -> str:
    return f"{n} simulated loop{'s' if n != 1 else ''}"


def _exact_numbers(a: Assessment) -> str:
    """The statistics an exact answer is quoted (not judged) with. Means over the ticks: on one or
    a few loops the median of a tick's NEES sits well below its expected 3 (χ²(3)'s median is 2.37),
    and a learner would read that as a flaw."""
    return (
        f"NEES ≈ {np.nanmean(a.nees_avg):.2f} (expected 3), NIS ≈ {np.nanmean(a.nis_avg):.2f} "
        f"(expected 2), RMS error {a.rms:.3f} m"
    )


@check("check_localizer_consistency", ("run_localizer",))
def check_localizer_consistency(
    learner: Learner,
    seed: int,
    names=("run_localizer",),
    n_runs: int = N_RUNS,
    show: bool = True,
    **scenario_kw,
) -> str:
    """A learner's ``run_localizer(scenario) -> (estimates (T+1, 3), covariances (T+1, 3, 3), nis (T, L))``
    is consistent over ``n_runs`` seeded loops: tick for tick on the first, or by NEES and NIS over
    all (the module's docstring); the plots are shown when the statistics decide."""
    fn = Fn(learner, names[0], ("scenario",), RULES["check_localizer_consistency"])
    batch = localizer_runs(seed, n_runs, **scenario_kw)
    j = Judging(learner, fn.name, seed, show, f"your {fn.name}: {{}} loops, seed {seed}")
    refuse_reference_localizer(fn, batch)

    def learn(runs, wrote):
        return run_learner_localizer(fn, batch, runs=runs, wrote=wrote)

    found, n, outs, wrote = _stage_one_runs(j, batch, learn, alternatives=True, localizer=True)
    if found is not None and not found[0]:
        _, what, tick = found
        some = subset(batch, range(n))
        _check_start(some, outs[0], outs[1], fn.name, wrote)
        _check_reported_nis(some, *outs, fn.name, tick)
        a = _exact_pass(some, outs[0], outs[1], tick)
        how = f" ({what})" if what else ""
        return (
            f"✓ {fn.name} reproduces the reference EKF{how} tick for tick over {_loops(n)} "
            f"(seed {seed}), so it is as consistent: {_exact_numbers(a)}"
        )
    xs, Ps, nis = _rest(learn, batch, n, outs, wrote)
    a = _judge(j, batch, xs, Ps, nis)
    if found is not None:
        raise _named_but_consistent(j, a, batch, xs, Ps, found[0])
    _check_start(batch, xs, Ps, fn.name, wrote)
    _check_reported_nis(batch, xs, Ps, nis, fn.name)
    return (
        f"✓ {fn.name} is consistent over {n_runs} loops (seed {seed}): NEES ≈ {np.nanmedian(a.nees_avg):.2f} "
        f"(expected 3), NIS ≈ {np.nanmedian(a.nis_avg):.2f} (expected 2), RMS error {a.rms:.3f} m "
        f"(reference {a.ref_rms:.3f} m)"
    )


@check("check_ekf_step_consistency", ("ekf_step",))
def check_ekf_step_consistency(
    learner: Learner, seed: int, names=("ekf_step",), n_runs: int = N_RUNS, show: bool = True, **scenario_kw
) -> str:
    """A learner's ``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac)``, in the localizer loop
    (:func:`.harness.run_learner_step`) on :func:`step_runs`, is consistent, as the localizer; under
    ``ekf_step``'s reference-use rule. A step exact on a draw where no bearing innovation crossed
    ±180° (1 seed in 100) runs on seed + 1's ("drawn again", at most :data:`MAX_REDRAWS` times)."""
    fn = Fn(learner, names[0], STEP_PARAMS, RULES["check_ekf_step"])
    for redraw in range(MAX_REDRAWS + 1):
        said = seed if not redraw else f"{seed}, drawn again" + (f" {redraw} times" if redraw > 1 else "")
        batch = step_runs(seed + redraw, n_runs, **scenario_kw)
        title = f"your {fn.name} in the localizer loop: {{}} loops, seed {said}"
        j = Judging(learner, fn.name, said, show, title)

        def learn(runs, wrote, batch=batch):
            return run_learner_step(fn, batch, runs=runs)

        found, n, outs, _ = _stage_one_runs(j, batch, learn, alternatives=False, localizer=False)
        if found is None or found[0]:
            break
        some = subset(batch, range(n))
        if n < batch.x0.shape[0] or _covered(batch, some, found[2]) or redraw == MAX_REDRAWS:
            a = _exact_pass(some, *outs, found[2])
            blind = int(np.sum(~some.visible.any(-1)))
            return (
                f"✓ {fn.name}, looped over {_loops(n)} (seed {said}, {blind} ticks without a landmark in "
                f"view), reproduces the reference EKF tick for tick, so it is as consistent: {_exact_numbers(a)}"
            )
    xs, Ps = _rest(learn, batch, n, outs, None)
    a = _judge(j, batch, xs, Ps)
    if found is not None:
        raise _named_but_consistent(j, a, batch, xs, Ps, found[0])
    return (
        f"✓ {fn.name}, looped over {n_runs} simulated loops (seed {said}), is consistent: NEES ≈ "
        f"{np.median(a.nees_avg):.2f} (expected 3), NIS ≈ {np.nanmedian(a.nis_avg):.2f} (expected 2), "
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
#: What chapter 1's messages call the learner's kf_predict and kf_update together.
KF_NAME = "your filter"


def nis_verdict(values, m: int):
    """``(average, low, high, verdict)`` of NIS values (runs, T) of m-dimensional innovations, with
    the band of all ``runs × T`` values at :data:`GRADING_CONFIDENCE`."""
    values = np.asarray(values, dtype=float)
    avg = float(values.mean())
    low, high = ekf_ref.chi2_bounds(m, values.size, GRADING_CONFIDENCE)
    return avg, low, high, ekf_ref.verdict(avg, m, values.size, GRADING_CONFIDENCE)


def _kf_causes(verdict: str, first: float, last: float) -> tuple[str, list[str]]:
    """What an inconsistent chapter-1 filter's NIS means, and its usual causes, most likely first."""
    if verdict == "over-confident":
        causes = ["R shrunk", "P reduced too much in the update", "a mean that moves the wrong way"]
        q = "Q left out of the predict (the NIS then grows step after step)"
        causes.insert(0 if last > 2 * first else 1, q)  # a growing NIS: Q first
        return "the innovations are larger than the filter's S says: its covariance is too small", causes
    return "the innovations are smaller than the filter's S says: its covariance is too large", [
        "an update that does not shrink P (or grows it, as (I + K H) P does)",
        "Q or R counted twice",
    ]


@check("check_kf_consistency", ("kf_predict", "kf_update"))
def check_kf_consistency(learner: Learner, seed: int, names=("kf_predict", "kf_update")) -> str:
    """Track simulated targets with the learner's ``kf_predict`` and ``kf_update`` (in its kernel,
    given the readings only) and test the average NIS of the innovations, computed here from the
    predictions they returned, against its chi² band at :data:`GRADING_CONFIDENCE`."""
    predict = Fn(learner, names[0], ("x", "P", "F", "Q"))
    update = Fn(learner, names[1], ("x", "P", "z", "H", "R"))
    tracks = simulate_tracks(seed)
    values = filter_nis(predict, update, tracks)
    runs, steps = values.shape
    m = tracks.H.shape[0]
    avg, low, high, verdict = nis_verdict(values, m)
    summary = (
        f"averaged over {runs} runs × {steps} steps, the NIS of {KF_NAME} is {avg:.2f}; an honest filter "
        f"averages {m} (it lands between {low:.2f} and {high:.2f} in {GRADING_CONFIDENCE:.4%} of gradings)"
    )
    if verdict == "consistent":
        return f"✓ {KF_NAME} is consistent: {summary} (seed {seed})"
    first, last = values[:, :TREND_STEPS].mean(), values[:, -TREND_STEPS:].mean()
    trend = f"The average over the first {TREND_STEPS} steps is {first:.2f}, over the last {TREND_STEPS} {last:.2f}."
    what, causes = _kf_causes(verdict, first, last)
    raise CheckFailed(
        f"{KF_NAME} is {verdict}: {what}. Usual causes, most likely first: {'; '.join(causes)}.\n\n"
        f"  {summary}. {trend} (seed {seed})"
    )
