"""The statistics of a localizer's estimates over Monte Carlo runs, the verdict they give, the NIS
and NEES plots, and the message of a failed verdict.

The run-averaged NEES ``eᵀ P⁻¹ e`` (the judge knows the truth) must stay in the :data:`CONFIDENCE`
band of χ²(3N)/N, and the NIS of every sighting *recomputed* from the learner's estimates by one
reference tick (:func:`.replay.replay`) in that of χ²(2N)/N, at all but :data:`MAX_OUTSIDE` of the
steps; the position error is compared with the reference EKF's on the same noise. The verdict, in
this order: ``diverged`` (a NaN, or an RMS error above :data:`DIVERGED_M` and ten times the
reference's), ``over-confident``, ``under-confident``, ``diverged`` again (consistent but more than
:data:`ACCURACY_RATIO` times the reference's error), else ``consistent``. Measured with the
reference EKF over 1000 seeds of 30 runs: at most 5.8 % of the steps were above the NEES band
(2.5 % below; NIS: 1.7 % above, 0.8 % below), far from the fifth allowed.

A failed verdict's message names the mistake whose replayed tick reproduces the estimates
(:func:`.probes.likely_cause`) or lists the candidates, most likely first, then the numbers. The
plots go to :meth:`.transport.Learner.show`: a test cell in the learner's own notebook displays
them; the judge draws none (a figure is no part of a grade).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.consistency import CONSISTENT, OVER_CONFIDENT, UNDER_CONFIDENT

from ..errors import CheckFailed
from ..kernel.calls import quiet
from .common import first_not_spd
from .probes import first_departure, likely_cause
from .replay import Tick, replay
from .transport import Learner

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


def fractions_outside(values, low, high):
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
    return avg, band, *fractions_outside(avg, *band)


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
    nis_above, nis_below = fractions_outside(nis_avg, *nis_band)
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


def gate_covariances(Ps, name, explain=None):
    """Every learner covariance must be symmetric and positive definite, or NEES means nothing.
    ``explain()``: the classic mistake that reproduces the estimates, if any (it replaces the
    Joseph-form hint: S without R, or S inverted entry by entry, makes P singular or indefinite)."""
    fault = first_not_spd(Ps, SYMMETRY_TOL)
    if fault is None:
        return
    (i, k), what, smallest = fault
    if what == "symmetric":
        raise CheckFailed(
            f"{name}: the covariance at step {k} of run {i} is not symmetric — use the Joseph form"
        )
    cause = explain() if explain is not None else None
    hint = "use the Joseph form (I−KH) P (I−KH)ᵀ + K R Kᵀ"
    if cause:
        hint = (
            f"likely cause: {cause} (one reference tick with that mistake, from each of your estimates, "
            "reproduces your next estimate)"
        )
    raise CheckFailed(
        f"{name}: the covariance at step {k} of run {i} is not positive definite (smallest eigenvalue "
        f"{smallest:.3g}) — {hint}"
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
    """The NIS and NEES plots, for the learner to see (:meth:`.transport.Learner.show`: a test cell of the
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


def verdict_message(a: Assessment, name, seed, cause, where, where_nan=None, own=None, spikes=0.0) -> str:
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


def failed_verdict(j: Judging, a: Assessment, batch, xs, Ps, nis=None, cause=None) -> CheckFailed:
    """The failure of an inconsistent verdict ``a``, with its figure, the cause (or the candidates)
    and where the estimates first depart from one reference tick."""
    j.figure(a)
    finite = np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps))
    if finite and cause is None:
        cause = likely_cause(batch, xs, Ps)
    where = first_departure(batch, xs, Ps) if finite else None
    where_nan = None if finite else _first_nonfinite(xs, Ps)
    own = _own_nis(batch, nis) if finite else None
    return CheckFailed(
        verdict_message(a, j.name, j.seed, cause, where, where_nan, own, _spikes(batch, xs, Ps))
    )
