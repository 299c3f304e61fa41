"""The verdicts on whole filters: is a learner's filter honest about its own uncertainty?

Chapter 1's linear KF is judged by the average NIS of its innovations on simulated targets
(:func:`check_kf_consistency`); chapter 6's localizer, and its ``ekf_step`` in the loop, by NEES and
NIS over Monte Carlo runs (:func:`check_localizer_consistency`, :func:`check_ekf_step_consistency`).
The learner's kernel runs the loops (:mod:`.harness`) on what a filter sees, never the truth; NEES,
NIS and the verdict are computed here from the estimates it returned. Why the checks catch what they
catch, and how rarely a right filter fails, measured: ``POWER.md`` next to this file.

Chapter 6's checks answer in two stages, and stop as soon as the answer is certain.

**1. Tick for tick** (:data:`EXACT_RUNS` runs; a right answer from :data:`QUICK_RUNS`), on the runs
where mistakes show (a bearing innovation across ±180°, ticks with no landmark in view; chosen from
the readings, :func:`first_runs`). From each learner estimate the reference EKF does one tick
(:mod:`.replay`): if that reproduces every next estimate, the filter *is* the reference EKF there (or
one of the right :data:`.probes.ALTERNATIVES`) and passes. If a classic mistake's tick reproduces
them (:data:`.probes.MISTAKES`: Q or R scaled or left out, R missing from S, S not inverted, an
unwrapped bearing, a sign in H, h at the old state, the wrong landmark, ...), the check names it, even
when the statistics pass: a step whose S leaves out R but whose Joseph form keeps it reports the true
covariance of its own, worse, gain, so its NEES and NIS are consistent and its error is within
:data:`.assessment.ACCURACY_RATIO` of the reference's.

**2. The statistics** (all :data:`N_RUNS` runs; a filter that is neither): the verdict of
:func:`.assessment.assess`; a consistent filter must then also store its posteriors, use every
sighting and start at the scenario's start, and a consistent localizer must report its own NIS right
(:func:`.reported_nis.judge_reported_nis`). A failure names the mistake whose replayed tick
reproduces the estimates, or lists the candidates, most likely first.
"""

from __future__ import annotations

import numpy as np

import ekf_ref
from ekf_ref.consistency import CONSISTENT

from ..errors import CheckFailed
from ..kernel.calls import quiet
from .assessment import Assessment, Judging, assess, failed_verdict, gate_covariances, verdict_message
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
    discarded_sightings,
    exact_ticks,
    first_departure,
    likely_cause,
    stored_priors,
)
from .reference_use import RULES
from .replay import Tick, replay, tick_matches
from .reported_nis import judge_reported_nis
from .transport import Fn, Learner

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
    raise failed_verdict(j, a, batch, xs, Ps, nis, cause)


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
    gate_covariances(Ps, name, lambda: _cause_if_replayable(batch, xs, Ps))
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
        + verdict_message(a, j.name, j.seed, cause, first_departure(batch, xs, Ps)).split("\n\n", 1)[1]
    )


def _judge(j: Judging, batch, xs, Ps, nis=None) -> Assessment:
    """Stage 2: the statistics over every run, then what a consistent filter can still get wrong
    (its stored estimates, the sightings it uses)."""
    if np.all(np.isfinite(xs)) and np.all(np.isfinite(Ps)):
        gate_covariances(Ps, j.name)
    a = assess(batch, xs, Ps)
    if a.verdict != CONSISTENT:
        raise failed_verdict(j, a, batch, xs, Ps, nis)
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
        judge_reported_nis(some, *outs, fn.name, tick)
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
    judge_reported_nis(batch, xs, Ps, nis, fn.name)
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
