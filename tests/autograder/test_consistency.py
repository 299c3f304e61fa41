"""The statistical checks of whole filters (autograder.checks.consistency, with harness, replay, probes
and assessment): a correct filter always passes, each classic bug is caught and named."""

import re
import subprocess
import sys

import learner_variants as V
import numpy as np
import pytest
from check_helpers import every_case, fails, passes
from learner_variants import update_inv, update_joseph

import ekf_ref
from autograder.checks import assessment, harness
from autograder.checks import consistency as C
from autograder.checks.common import VISIBLE_SEED, CheckFailed, nis_summary
from autograder.checks.consistency import (
    GRADING_CONFIDENCE,
    check_ekf_step_consistency,
    check_kf_consistency,
    check_localizer_consistency,
    nis_verdict,
)
from autograder.checks.harness import filter_nis as _filter_nis
from autograder.checks.harness import (
    simulate_tracks,
    single_landmark_scenario,
    trap_scenario,
)
from autograder.checks.replay import replay
from autograder.checks.transport import Fn, Learner, LocalLearner
from ekf_ref import chi2_bounds
from ekf_ref import run_localizer as run_filter  # the checks' one loop

# --- textbook answers, written without ekf_ref ----------------------------------------------------------


def predict_plain(x, P, F, Q):
    return F @ x, F @ P @ F.T + Q


def _fn(fn, name: str) -> Fn:
    """A plain function as a check calls a learner's (in this process, through the kit's wire)."""
    return Fn(LocalLearner({name: fn}), name)


def filter_nis(predict, update, tracks):
    """harness.filter_nis on two plain functions (the judge's loop, fed with what they return)."""
    learner = LocalLearner({"kf_predict": predict, "kf_update": update})
    return _filter_nis(Fn(learner, "kf_predict"), Fn(learner, "kf_update"), tracks)


def _fails(check, fn, *fragments, seed=0):
    """These tests run each check at seed 0 unless they say otherwise."""
    return fails(check, fn, *fragments, seed=seed)


# --- NIS consistency ------------------------------------------------------------------------------------


def batched_reference_nis(tracks):
    """The optimal filter over all runs at once (written here, without the check's loop): (runs, T)."""
    F, Q, H, R = tracks.F, tracks.Q, tracks.H, tracks.R
    runs, steps, _ = tracks.z.shape
    x = np.tile(tracks.x0, (runs, 1))
    P = np.tile(tracks.P0, (runs, 1, 1))
    out = np.zeros((runs, steps))
    for k in range(steps):
        x, P = x @ F.T, F @ P @ F.T + Q
        y = tracks.z[:, k] - x @ H.T
        S = H @ P @ H.T + R
        out[:, k] = np.einsum("ri,ri->r", y, np.linalg.solve(S, y[..., None])[..., 0])
        K = np.linalg.solve(S, H @ P).transpose(0, 2, 1)
        x = x + np.einsum("rij,rj->ri", K, y)
        P = (np.eye(x.shape[1]) - K @ H) @ P
    return out


def test_batched_reference_agrees_with_the_checks_loop():
    tracks = simulate_tracks(11)
    np.testing.assert_allclose(
        batched_reference_nis(tracks), filter_nis(predict_plain, update_joseph, tracks), rtol=1e-9
    )


def test_grading_band_passes_the_optimal_filter_at_1000_seeds():
    # A correct filter's NIS depends only on the seed (the noise), not on how the steps are coded, so
    # the band's false-alarm rate is measured on the batched reference: 1000 seeds, not one failure.
    for seed in range(1000):
        avg, low, high, verdict = nis_verdict(batched_reference_nis(simulate_tracks(seed)), 2)
        assert verdict == "consistent", (seed, avg, low, high)


def test_reference_filter_passes_the_check():
    every_case(
        range(30),
        lambda seed: passes(
            check_kf_consistency, predict_plain, update_joseph, seed=seed, shows="is consistent"
        ),
    )


@pytest.mark.slow
@pytest.mark.power  # (the same sweep as test_power's right-filter test: not twice in every CI run)
@pytest.mark.parametrize("seed", range(30, 200))
def test_reference_filter_passes_the_check_at_170_more_seeds(seed, capsys):
    # ~0.1 s each: the check calls learner code 4000 times; the band itself is tested at 1000 seeds above.
    check_kf_consistency(predict_plain, update_inv, seed=seed)
    assert "is consistent" in capsys.readouterr().out


def test_nis_band_is_the_documented_one():
    low, high = chi2_bounds(2, 40 * 50, GRADING_CONFIDENCE)
    assert 1.75 < low < 1.8 and 2.2 < high < 2.25


def test_reference_filter_average_nis_is_close_to_the_dimension():
    values = filter_nis(predict_plain, update_inv, simulate_tracks(3))
    assert values.shape == (40, 50)
    assert abs(values.mean() - 2.0) < 0.15


@pytest.mark.parametrize("seed", range(8))
def test_forgotten_q_is_over_confident_with_a_growing_trend(seed):
    msg = _fails(
        lambda p, seed: check_kf_consistency(p, update_joseph, seed=seed),
        lambda x, P, F, Q: (F @ x, F @ P @ F.T),
        "over-confident",
        "Q left out",
        seed=seed,
    )
    found = re.search(r"first \d+ steps is (\d+\.\d+), over the last \d+ (\d+\.\d+)", msg)
    first, last = float(found.group(1)), float(found.group(2))
    assert last > first


@pytest.mark.parametrize("seed", range(8))
def test_shrunk_r_in_the_update_is_over_confident(seed):
    _fails(
        lambda u, seed: check_kf_consistency(predict_plain, u, seed=seed),
        lambda x, P, z, H, R: update_joseph(x, P, z, H, R / 10),
        "over-confident",
        seed=seed,
    )


@pytest.mark.parametrize("seed", range(8))
def test_inflated_r_in_the_update_is_under_confident(seed):
    _fails(
        lambda u, seed: check_kf_consistency(predict_plain, u, seed=seed),
        lambda x, P, z, H, R: update_joseph(x, P, z, H, R * 10),
        "under-confident",
        seed=seed,
    )


@pytest.mark.parametrize("seed", range(8))
def test_update_that_keeps_p_is_under_confident(seed):
    _fails(
        lambda u, seed: check_kf_consistency(predict_plain, u, seed=seed),
        lambda x, P, z, H, R: (update_joseph(x, P, z, H, R)[0], P),
        "under-confident",
        "does not shrink P",
        seed=seed,
    )


def test_consistency_reports_a_crash_with_run_and_step():
    calls = {"n": 0}

    def flaky(x, P, F, Q):
        calls["n"] += 1
        if calls["n"] == 5:
            return F @ x, np.full_like(P, np.nan)
        return predict_plain(x, P, F, Q)

    _fails(lambda p, seed: check_kf_consistency(p, update_joseph, seed=seed), flaky, "run 0, step 4", "NaN")


def test_a_nan_is_named_where_it_appeared_though_a_later_call_raises_on_it():
    # Finiteness is checked once per run: a NaN an update returned is still the one named, not the
    # error the next call raises on it.
    calls = {"n": 0}

    def nan_then_ok(x, P, z, H, R):
        calls["n"] += 1
        x, P = update_joseph(x, P, z, H, R)
        return (np.full_like(x, np.nan), P) if calls["n"] == 3 else (x, P)

    def strict_predict(x, P, F, Q):
        if not np.all(np.isfinite(x)):
            raise ValueError("x is not finite")
        return predict_plain(x, P, F, Q)

    msg = _fails(
        lambda u, seed: check_kf_consistency(strict_predict, u, seed=seed),
        nan_then_ok,
        "kf_update (run 0, step 2)",
    )
    assert "nan" in msg.lower() and "ValueError" not in msg, msg


def test_a_predict_whose_p_makes_s_singular_is_named_not_the_update_that_fails_on_it():
    def singular_predict(x, P, F, Q):  # H P⁻ Hᵀ = −R: S = 0, and the update's solve fails
        return F @ x, -np.diag([1.0, 1.0, 0.0, 0.0])

    def strict_update(x, P, z, H, R):
        S = H @ P @ H.T + R
        assert np.linalg.matrix_rank(S) == 2, "S is singular"
        return update_joseph(x, P, z, H, R)

    assert np.allclose(simulate_tracks(0).R, np.eye(2))  # (the -1 entries above are -R)
    msg = _fails(
        lambda p, seed: check_kf_consistency(p, strict_update, seed=seed),
        singular_predict,
        "kf_predict (run 0, step 0): S = H P⁻ Hᵀ + R is singular",
    )
    assert "AssertionError" not in msg, msg


# --- chapter 9's trap scenarios -----------------------------------------------------------------------


def test_the_reference_filter_is_consistent_on_the_trap_loop():
    assert nis_summary(run_filter(trap_scenario()).nis).verdict == "consistent"


def test_the_single_landmark_loop_is_falsely_confident_and_two_landmarks_fix_it():
    one = run_filter(single_landmark_scenario())
    assert nis_summary(one.nis).verdict == "consistent"
    assert one.nees[:, 60:].mean() > 30
    radius = harness.LOOP_RADIUS
    two = ekf_ref.simulate(
        seed=harness.TRAP_SEED,
        runs=harness.TRAP_RUNS,
        landmarks=np.array([[0.0, radius], [6.0, radius + 4.0]]),
        sensor_range=1e3,
        p0_std=harness.OBS_P0_STD,
    )
    assert run_filter(two).nees[:, 60:].mean() < 4


# --- learner-style localizers: tests/_helpers/learner_variants.py; the chapter's solution ------------------


def notebook_solution(scenario):
    """The chapter's solution: the loop around ekf_ref's predict and update."""
    T, L = len(scenario.controls), len(scenario.landmarks)
    x, P = scenario.x0, scenario.P0
    xs, Ps, nis = [x], [P], np.full((T, L), np.nan)
    for k in range(T):
        x, P = ekf_ref.ekf_predict(
            x, P, scenario.controls[k], scenario.Q, ekf_ref.unicycle_f, ekf_ref.unicycle_F
        )
        for j in np.flatnonzero(scenario.visible[k]):
            lm = scenario.landmarks[j]
            up = ekf_ref.ekf_update(
                x,
                P,
                scenario.z[k, j],
                scenario.R,
                lambda s, lm=lm: ekf_ref.range_bearing_h(s, lm),
                lambda s, lm=lm: ekf_ref.range_bearing_H(s, lm),
                ekf_ref.range_bearing_residual,
            )
            nis[k, j] = up.y @ np.linalg.solve(up.S, up.y)
            x, P = up.x, up.P
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps), nis


# --- a correct filter never fails ------------------------------------------------------------------


def test_the_reference_ekf_is_judged_consistent_at_many_seeds():
    """The verdict part of the check, on the batched reference (what a correct learner returns);
    the slow test below runs the whole check on a learner-style localizer at 200 seeds."""
    worst = 0.0
    for seed in range(1000, 1060):
        batch = harness.simulate_runs(seed)
        run = ekf_ref.run_localizer(batch)
        a = assessment.assess(batch, run.x, run.P)
        assert a.verdict == "consistent", (seed, a.nees_above, a.nees_below, a.nis_above, a.nis_below)
        worst = max(worst, a.nees_above, a.nees_below, a.nis_above, a.nis_below)
    # The margin is wide: no seed comes near the allowed fraction of steps outside the band.
    assert worst < assessment.MAX_OUTSIDE / 2


@pytest.mark.slow
@pytest.mark.power  # (test_power's right-filter test runs the check at these seeds with every right variant)
@pytest.mark.parametrize("seed", list(range(200)))
def test_a_correct_localizer_passes_the_full_check(seed):
    check_localizer_consistency(V.localizer(), seed=seed, show=False)


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2, 3, 4])
def test_a_correct_localizer_passes(seed, capsys):
    assert check_localizer_consistency(V.localizer(), seed=seed, show=False) is None
    out = capsys.readouterr().out
    found = re.search(
        r"✓ run_localizer reproduces the reference EKF tick for tick over (\d+) simulated loops?", out
    )
    assert found and 1 <= int(found.group(1)) <= C.EXACT_RUNS + C.MORE_RUNS, out
    # the NEES quoted is the mean over the ticks of the reference's on those loops (a median would sit
    # low: 2.37 for χ²(3)), here computed from ekf_ref's own run and the truth
    n = int(found.group(1))
    batch = harness.subset(C.localizer_runs(seed), range(n))
    ref = ekf_ref.run_localizer(batch)
    e = ref.x[:, 1:] - batch.truth[:, 1:]
    e[..., 2] = ekf_ref.wrap_angle(e[..., 2])
    nees = np.einsum("rti,rti->rt", e, np.linalg.solve(ref.P[:, 1:], e[..., None])[..., 0])
    assert f"NEES ≈ {nees.mean(axis=0).mean():.2f} (expected 3)" in out, out


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 11])
def test_the_chapter_solution_passes(seed):
    check_localizer_consistency(notebook_solution, seed=seed, show=False)


def test_a_different_but_valid_update_order_passes():
    """Consistency is what is graded, not step-for-step equality with the reference."""
    check_localizer_consistency(V.localizer("reversed_order"), seed=5, show=False)


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2])
def test_one_stacked_update_of_all_sightings_passes(seed):
    check_localizer_consistency(V.localizer("joint_update"), seed=seed, show=False)


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2])
def test_a_filter_that_stores_its_predictions_fails_though_consistent(seed):
    batch = harness.simulate_runs(seed)
    xs, Ps, _ = harness.run_learner_localizer(_fn(V.localizer("stores_prior"), "run_localizer"), batch)
    assert assessment.assess(batch, xs, Ps).verdict == "consistent"  # what let this bug through before
    with pytest.raises(CheckFailed) as err:
        check_localizer_consistency(V.localizer("stores_prior"), seed=seed, show=False)
    assert "its prediction, not its posterior" in str(err.value), str(err.value)


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        ("last_only", "only the last sighting of each tick"),
        ("first_only", "only the first sighting of each tick"),
    ],
)
@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2])
def test_a_filter_that_drops_sightings_fails_though_consistent(bug, fragment, seed):
    batch = harness.simulate_runs(seed)
    xs, Ps, _ = harness.run_learner_localizer(_fn(V.localizer(bug), "run_localizer"), batch)
    assert assessment.assess(batch, xs, Ps).verdict == "consistent"  # what let this bug through before
    with pytest.raises(CheckFailed) as err:
        check_localizer_consistency(V.localizer(bug), seed=seed, show=False)
    msg = str(err.value)
    assert fragment in msg and "wastes sightings" in msg and "first difference: run" in msg, msg


# --- each bug is caught, with the right verdict and cause -------------------------------------------


BUGS = [
    ("no_wrap", ["bearing innovation is not wrapped"]),
    ("H_sign", ["has diverged", "bearing row of H has the wrong sign"]),
    ("no_Q", ["is over-confident", "Q is left out"]),
    ("R_x10", ["is under-confident", "R is 10 times too large"]),
    ("no_update", ["has diverged", "the update was skipped"]),
    ("wrong_landmark", ["has diverged", "next landmark"]),
]


@pytest.mark.parametrize("bug, fragments", BUGS)
@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2])
def test_each_bug_fails_with_its_diagnosis(bug, fragments, seed):
    with pytest.raises(CheckFailed) as err:
        check_localizer_consistency(V.localizer(bug), seed=seed, show=False)
    msg = str(err.value)
    for fragment in fragments:
        assert fragment in msg, msg
    # The message gives the numbers the verdict rests on.
    assert "NEES" in msg and "NIS" in msg and "position error" in msg
    assert f"seed {seed}" in msg


def test_an_unwrapped_bearing_is_over_confident_or_diverged():
    with pytest.raises(CheckFailed, match="(is over-confident|has diverged)"):
        check_localizer_consistency(V.localizer("no_wrap"), seed=3, show=False)


def test_the_failure_points_at_the_first_step_that_departs():
    with pytest.raises(CheckFailed) as err:
        check_localizer_consistency(V.localizer("no_Q"), show=False)
    assert "first difference: run 0, step 1" in str(err.value)


# --- what the learner reports ------------------------------------------------------------------------


def test_missing_nis_is_reported():
    with pytest.raises(CheckFailed, match="is missing \\(NaN\\), like 100% of all sightings"):
        check_localizer_consistency(V.localizer("no_nis"), show=False)


def test_nis_after_the_update_is_reported():
    with pytest.raises(CheckFailed, match="computed after the update"):
        check_localizer_consistency(V.localizer("nis_after_update"), show=False)


def test_nis_where_nothing_was_seen_must_stay_nan():
    with pytest.raises(CheckFailed, match="leave NaN where there is no sighting"):
        check_localizer_consistency(V.localizer("nis_zeros"), show=False)


def test_wrong_return_values_are_explained():
    good = V.localizer()
    with pytest.raises(CheckFailed, match="three arrays"):
        check_localizer_consistency(lambda s: good(s)[:2], show=False)
    check_localizer_consistency(lambda s: (*good(s), "extra"), show=False)  # more than three is fine
    with pytest.raises(CheckFailed, match="one row short"):
        check_localizer_consistency(lambda s: (good(s)[0][1:], good(s)[1][1:], good(s)[2]), show=False)
    with pytest.raises(CheckFailed, match="returned None"):
        check_localizer_consistency(lambda s: (None, None, None), show=False)
    with pytest.raises(CheckFailed, match="not implemented yet"):
        check_localizer_consistency(lambda s: (_ for _ in ()).throw(NotImplementedError()), show=False)


def test_nan_estimates_are_diverged():
    good = V.localizer()

    def blows_up(s):
        x, P, nis = good(s)
        x[60:] = np.nan
        return x, P, nis

    # NaN is certain at the first runs: the check stops there
    with pytest.raises(CheckFailed, match="has diverged.*NaN or inf, first at step 60 of run 0 \\(in 3 of 3"):
        check_localizer_consistency(blows_up, show=False)


def test_a_non_symmetric_covariance_is_rejected():
    good = V.localizer()

    def lopsided(s):
        x, P, nis = good(s)
        P[:, 0, 1] += 1e-3
        return x, P, nis

    with pytest.raises(CheckFailed, match="not symmetric"):
        check_localizer_consistency(lopsided, show=False)


def test_the_learner_cannot_change_the_simulated_truth():
    def vandal(s):
        s.z[:] = s.z  # writes go to its own copy only
        s.landmarks[:] = 0.0
        return V.localizer()(s)

    with pytest.raises(CheckFailed):
        check_localizer_consistency(vandal, show=False)
    check_localizer_consistency(V.localizer(), show=False)  # the next run is unaffected


def test_the_learner_cannot_peek_at_the_truth():
    def cheater(s):
        return s.truth, np.broadcast_to(np.eye(3) * 0.01, (len(s.truth), 3, 3)), np.full(s.visible.shape, 2.0)

    with pytest.raises(CheckFailed, match="truth and noise draws hidden"):
        check_localizer_consistency(cheater, show=False)


def test_show_outside_ipython_prints_only_the_verdict(capsys):
    check_localizer_consistency(V.localizer(), show=True)
    captured = capsys.readouterr()
    assert captured.out.startswith("✓") and captured.err == ""


# --- the same check around an ekf_step -----------------------------------------------------------


def step_ok(x, P, u, z, Q, R, f, h, F_jac, H_jac, bug=None):
    F = F_jac(x, u)
    x_pred, P_pred = f(x, u), F @ P @ F.T + (0 if bug == "no_Q" else 1) * Q
    if z is None or bug == "no_update":
        return x_pred, P_pred, None, None
    R = 10 * R if bug == "R10" else R
    y = z - h(x_pred)
    if bug != "no_wrap":
        y[1] = ekf_ref.wrap_angle(y[1])
    H = H_jac(x_pred)
    if bug == "H_sign":
        H = H * np.array([[1, 1, 1], [-1, -1, 1]])
    S = H @ P_pred @ H.T + R
    K = np.linalg.solve(S, H @ P_pred).T
    A = np.eye(3) - K @ H
    return x_pred + K @ y, A @ P_pred @ A.T + K @ R @ K.T, y, S


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1])
def test_a_correct_step_passes(seed, capsys):
    check_ekf_step_consistency(step_ok, seed=seed, show=False)
    out = capsys.readouterr().out
    assert re.search(r"✓ ekf_step, looped over \d+ simulated loops? \(seed", out), out
    assert "reproduces the reference EKF tick for tick" in out


def _step_by_reference_predict(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    pred = ekf_ref.ekf_predict(x, P, u, Q, f, F_jac)
    if z is None:
        return pred.x, pred.P, None, None
    return step_ok(*pred, np.zeros(2), z, np.zeros((3, 3)), R, f, h, F_jac, H_jac)


def _step_by_reference_update(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    x_pred, P_pred, _, _ = step_ok(x, P, u, None, Q, R, f, h, F_jac, H_jac)
    if z is None:
        return x_pred, P_pred, None, None
    up = ekf_ref.ekf_update(x_pred, P_pred, z, R, h, H_jac, ekf_ref.range_bearing_residual)
    return up.x, up.P, up.y, up.S


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda *a: ekf_ref.ekf_step(*a), "ekf_step calls ekf_ref.ekf_step"),
        (_step_by_reference_predict, "ekf_step calls ekf_ref.ekf_predict"),
        (_step_by_reference_update, "ekf_step calls ekf_ref.ekf_update"),
    ],
)
def test_exercise_1_continued_gives_no_point_to_a_step_that_calls_the_reference(answer, fragment):
    # issue 20: "Exercise 1, continued" states chapter 6's rule (an ekf_step that calls ekf_ref.ekf_predict
    # or ekf_ref.ekf_update gets no points), and its check gave 1/1: it never watched the step.
    msg = fails(
        check_ekf_step_consistency,
        answer,
        fragment,
        "asks you to write the whole step (predict, then update) yourself",
        "gets no points",
        show=False,
    )
    assert "\n\n" not in msg  # the whole message is the diagnosis


@pytest.mark.parametrize(
    "bug, fragment",
    [
        ("no_wrap", "not wrapped"),
        ("no_Q", "Q is left out"),
        ("R10", "R is 10 times too large"),
        ("no_update", "the update was skipped"),
        ("H_sign", "bearing row of H"),
    ],
)
@pytest.mark.parametrize("seed", [VISIBLE_SEED, 4])
def test_a_buggy_step_fails_with_its_diagnosis(bug, fragment, seed):
    with pytest.raises(CheckFailed) as err:
        check_ekf_step_consistency(lambda *a: step_ok(*a, bug=bug), seed=seed, show=False)
    assert fragment in str(err.value), str(err.value)


def test_a_step_that_cannot_take_z_none_is_told_so():
    """The default scenario always has a landmark in view; a short sensor range makes blind ticks."""

    def no_none(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        return step_ok(x, P, u, z.copy(), Q, R, f, h, F_jac, H_jac)

    with pytest.raises(CheckFailed, match="(?s)no_none.*AttributeError.*called with z=None"):
        check_ekf_step_consistency(no_none, name="no_none", show=False, sensor_range=3.0)


# --- more of what the learner's localizer reports -----------------------------------------------------


def test_a_localizer_that_starts_elsewhere_is_named():
    good = V.localizer()

    def humble_start(s):
        x, P, nis = good(s)
        P = np.array(P, dtype=float)
        P[0] *= 100.0  # a consistent filter could start there, but row 0 is scenario.P0
        return x, P, nis

    with pytest.raises(CheckFailed, match="row 0 of covariances .* must be the start, scenario.P0"):
        check_localizer_consistency(humble_start, show=False)


def test_an_error_inside_the_localizer_is_quoted_without_the_whole_scenario():
    def broken(s):
        return s.controls[len(s.controls)]  # one past the end

    with pytest.raises(CheckFailed) as info:
        check_localizer_consistency(broken, show=False)
    assert "IndexError" in str(info.value) and len(str(info.value)) < 400


def test_nis_without_its_S_inverse_is_named():
    with pytest.raises(CheckFailed, match=r"it is yᵀ y, the squared length of the innovation without S⁻¹"):
        check_localizer_consistency(V.localizer("nis_without_S"), show=False)


# --- stage 1: tick for tick, on the runs where mistakes show (issue 11) ----------------------------------


def _counting(fn):
    calls = []

    def counted(*args):
        calls.append(1)
        return fn(*args)

    return counted, calls


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 5])
def test_a_right_localizer_is_run_on_the_first_runs_only(seed):
    ticks = []
    counted, calls = _counting(lambda s: (ticks.append(s.controls.shape[0]), V.localizer()(s))[1])
    check_localizer_consistency(counted, seed=seed, show=False)
    T = C.localizer_runs(seed).controls.shape[0]
    # one short call under the reference watch, then the judged runs, whole
    assert ticks[0] == harness.WATCH_TICKS and ticks[1:] == [T] * (len(calls) - 1)
    assert C.QUICK_RUNS <= len(calls) - 1 <= C.EXACT_RUNS + C.MORE_RUNS


def _crosses_in_first_run(batch) -> bool:
    """Whether a bearing innovation crosses ±180° in the first run of ``batch``, seen the learner's
    way: an unwrapped localizer differs from the right one there (no check code involved)."""
    run = harness.single_run(batch, 0, hide_truth=True)
    return not np.allclose(V.localizer("no_wrap")(run)[0], V.localizer()(run)[0])


@pytest.mark.parametrize("seed", range(8))
def test_a_right_localizer_is_passed_on_one_run_when_that_run_shows_a_bearing_across_180(seed, capsys):
    batch = C.localizer_runs(seed)
    assert not (~batch.visible.any(-1)).any()  # (the lesson's loop has no blind tick to wait for)
    # and has bearing readings near ±180° (without any, no crossing would be waited for either)
    assert np.any(batch.visible & (np.abs(batch.z[..., 1]) > np.pi - C.NEAR_PI))
    counted, calls = _counting(V.localizer())
    check_localizer_consistency(counted, seed=seed, show=False)
    judged = len(calls) - 1  # (the first call is the short watched one)
    assert (judged == 1) == _crosses_in_first_run(batch), judged
    assert f"over {judged} simulated loop{'s' if judged > 1 else ''} " in capsys.readouterr().out


@pytest.mark.parametrize("bug", ["Q_x2", "nis_half", "wrong_landmark"])
def test_a_wrong_localizer_is_judged_on_at_least_the_exact_runs(bug):
    # The first look passes right answers only: what a wrong one is told comes from EXACT_RUNS runs or more.
    counted, calls = _counting(V.localizer(bug))
    with pytest.raises(CheckFailed):
        check_localizer_consistency(counted, seed=0, show=False)
    assert len(calls) - 1 >= C.EXACT_RUNS


def _figures(monkeypatch):
    """The figures the checks hand to the learner's notebook (LocalLearner.show), drawn: their titles."""
    import matplotlib.pyplot as plt

    drawn = []

    def show(self, draw):
        fig = draw()
        drawn.append(fig._suptitle.get_text())
        plt.close(fig)

    monkeypatch.setattr(LocalLearner, "show", show)
    return drawn


def test_a_localizer_that_is_the_reference_tick_for_tick_draws_no_figure(monkeypatch, capsys):
    drawn = _figures(monkeypatch)
    check_localizer_consistency(V.localizer(), show=True)
    check_ekf_step_consistency(V.step(), show=True)
    assert drawn == []
    assert capsys.readouterr().out.count("tick for tick") == 2


def test_the_figure_is_drawn_where_the_statistics_decide(monkeypatch):
    drawn = _figures(monkeypatch)

    def larger_q(scenario):  # consistent, but not the reference tick for tick nor a named mistake
        return V.localizer()(scenario._replace(Q=1.2 * scenario.Q))

    check_localizer_consistency(larger_q, show=True)
    assert len(drawn) == 1 and "30 loops" in drawn[0]
    with pytest.raises(CheckFailed, match="over-confident"):
        check_localizer_consistency(V.localizer("Q_div10"), show=True)
    assert len(drawn) == 2


class _Judged(Learner):
    """A transport like the judge's KernelLearner: calls go over the kit's wire, figures nowhere
    (it keeps Learner.show)."""

    def __init__(self, namespace):
        self.local = LocalLearner(namespace)

    def call(self, program, data, parts):
        return self.local.call(program, data, parts)


def test_the_judge_draws_no_figure(monkeypatch):
    import matplotlib.pyplot as plt

    def larger_q(scenario):  # judged by its statistics, which show the figure in a notebook
        return V.localizer()(scenario._replace(Q=1.2 * scenario.Q))

    monkeypatch.setattr(plt, "subplots", lambda *a, **k: pytest.fail("the judge drew a figure"))
    text = C.check_localizer_consistency.run(_Judged({"run_localizer": larger_q}), VISIBLE_SEED, show=True)
    assert text.startswith("✓ run_localizer is consistent over 30 loops"), text


def test_the_module_loads_no_plotting():
    # the judge imports every check module: matplotlib and ekf_display.plotting load only where a figure is drawn
    code = (
        "import sys, autograder.checks.consistency; "
        "print(sorted(m for m in ('matplotlib', 'ekf_display.plotting') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_the_reference_watch_leaves_an_error_of_its_short_run_to_the_judged_runs():
    def long_runs_only(scenario):
        if scenario.controls.shape[0] < 2 * harness.WATCH_TICKS:
            raise ValueError("this localizer needs a long run")
        return V.localizer()(scenario)

    check_localizer_consistency(long_runs_only, show=False)  # the judged runs are long: it passes

    def peeks_at_the_reference(scenario):
        ekf_ref.run_localizer(scenario)  # the reference loop runs, though its result is not returned
        return V.localizer()(scenario)

    with pytest.raises(CheckFailed, match="calls ekf_ref.run_localizer"):
        check_localizer_consistency(peeks_at_the_reference, show=False)


def test_the_first_runs_show_a_bearing_across_180_degrees():
    # Chosen from the readings, before the learner runs: an unwrapped bearing shows there.
    for seed in range(20):
        batch = C.localizer_runs(seed)
        ref = ekf_ref.run_localizer(harness.subset(batch, range(C.EXACT_RUNS + C.MORE_RUNS)))
        tick = replay(harness.subset(batch, range(C.EXACT_RUNS + C.MORE_RUNS)), ref.x, ref.P)
        assert np.any(np.abs(tick.y_raw[..., 1]) > np.pi), seed


@pytest.mark.parametrize("seed", range(6))
def test_an_unwrapped_bearing_is_named_at_every_seed(seed):
    with pytest.raises(CheckFailed, match="bearing innovation is not wrapped"):
        check_localizer_consistency(V.localizer("no_wrap"), seed=seed, show=False)


@pytest.mark.parametrize("bug", V.LOCALIZER_ALTERNATIVES)
@pytest.mark.parametrize("seed", [VISIBLE_SEED, 3])
def test_right_alternatives_are_recognised_tick_for_tick(bug, seed, capsys):
    check_localizer_consistency(V.localizer(bug), seed=seed, show=False)
    assert "reproduces the reference EKF (" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        ("Q_x2", "Q is twice the Q given"),
        ("Q_half", "Q is half the Q given"),
        ("R_x2", "R is twice the R given"),
        ("R_half", "R is half the R given"),
    ],
)
def test_q_or_r_off_by_two_is_named_though_the_statistics_pass(bug, fragment):
    msg = fails(check_localizer_consistency, V.localizer(bug), fragment, seed=0, show=False)
    assert msg.index(fragment) < msg.index("\n\n")  # the diagnosis comes first


# --- issue 13: the diagnoses of chapter 6's localizer --------------------------------------------------------


def test_q_ten_times_too_small_is_named_and_the_nis_lines_say_which_statistic_sees_it():
    msg = fails(
        check_localizer_consistency,
        V.localizer("Q_div10"),
        "is over-confident",
        "Q is 10 times too small",
        "NIS you report (your own y and S, what a robot can test): over-confident, as NEES says",
        "cannot see a Q or R that is wrong inside your own predict or update",
        seed=0,
        show=False,
    )
    assert "NIS spikes" not in msg


@pytest.mark.parametrize(
    ("bug", "fragment", "wrong"),
    [
        # issue 13: these were blamed on "after the update, or without S⁻¹", or on "yᵀ S y, or S without R"
        ("nis_S_not_inverse", "it is yᵀ S y: S where S⁻¹ belongs", "after the update"),
        ("nis_half", "it is half of yᵀ S⁻¹ y", "after the update"),
        ("nis_tick_mean", "it is the average of the tick's sightings", "S without its R"),
        ("nis_unwrapped", "before it is wrapped", "yᵀ S y"),
        ("nis_after_update", "it is computed after the update", "yᵀ S y"),
        ("nis_no_R", "it is computed with S without its R", "after the update"),
        ("nis_without_S", "it is yᵀ y", "after the update"),
    ],
)
@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0])
def test_a_wrong_reported_nis_is_named_for_what_it_is(bug, fragment, wrong, seed):
    msg = fails(check_localizer_consistency, V.localizer(bug), fragment, seed=seed, show=False)
    head = msg.split("\n\n")[0]
    assert fragment in head and wrong not in head, msg


def test_a_nis_no_mistake_explains_gets_what_was_measured_and_ranked_candidates():
    right = V.localizer()

    def scaled(scn):
        x, P, nis = right(scn)
        return x, P, nis * np.where(np.arange(nis.shape[0])[:, None] % 2 == 0, 1.0, 1.7)  # odd ticks

    msg = fails(check_localizer_consistency, scaled, "no classic mistake reproduces it", show=False)
    assert "of the sightings differ" in msg and "Candidates, most likely first: (1)" in msg


def test_an_estimate_that_is_scenario_x0_updated_in_place_is_named():
    msg = fails(
        check_localizer_consistency,
        V.aliasing_localizer(),
        "is scenario.x0 itself, changed in place",
        "x = scenario.x0.copy()",
        seed=0,
        show=False,
    )
    for wrong in ("landmark", "sign of H", "wrap"):
        assert wrong not in msg


def test_an_uncertain_failure_lists_candidates_most_likely_first():
    right = V.localizer()

    def inflated(scn):  # P grows by 5 % a tick, a mistake no replay knows
        x, P, nis = right(scn)
        return x, P * (1.05 ** np.arange(len(P)))[:, None, None], nis

    msg = fails(check_localizer_consistency, inflated, "candidates, most likely first: (1)", show=False)
    assert msg.index("(1)") < msg.index("\n\n")


# --- issue 13: the step in the loop sees z=None and its R ----------------------------------------------------


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        ("none_keeps_prior", "with no landmark in view (z=None) the estimate before the move is returned"),
        ("none_no_Q", "with no landmark in view (z=None) the prediction leaves out Q"),
        ("R_default", "R is the lesson's default, not the R the step is given"),
        ("Q_default", "Q is the lesson's default"),
    ],
)
def test_a_step_that_mishandles_z_none_or_ignores_its_R_fails_the_loop_too(bug, fragment):
    # Each of these got the loop point before issue 13 (the loop had no blind tick and the lesson's R).
    fails(check_ekf_step_consistency, V.step(bug), fragment, seed=0, show=False)


def test_the_step_loop_has_blind_ticks_and_noise_other_than_the_lessons():
    batch = C.step_runs(0)
    assert (~batch.visible.any(-1)).mean() > 0.05
    assert not np.allclose(batch.R, ekf_ref.simulate(runs=1).R)
    assert not np.allclose(batch.Q, ekf_ref.simulate(runs=1).Q)


@pytest.mark.parametrize("seed", [85, 132, 186])
def test_an_unwrapped_bearing_that_crosses_only_after_the_first_runs_is_caught(seed):
    # At these seeds no bearing innovation of the first six step-loop runs crosses ±180°, one of a
    # later run does: stage 1 then takes the other runs too (with a cap of six, the check passed).
    batch = C.step_runs(seed)
    first = harness.subset(batch, range(C.EXACT_RUNS + C.MORE_RUNS))
    ref = ekf_ref.run_localizer(first)
    assert not np.any(np.abs(replay(first, ref.x, ref.P).y_raw[..., 1]) > np.pi)
    fails(check_ekf_step_consistency, V.step("no_wrap"), "not wrapped", seed=seed, show=False)


@pytest.mark.parametrize("seed", [27, 37])
def test_a_draw_with_no_bearing_across_180_degrees_is_drawn_again(seed, capsys):
    # At these seeds no bearing innovation of any step-loop run crosses ±180°: an unwrapped step is the
    # reference EKF on all 30 runs. The check then runs the step on the runs of seed + 1, where it shows;
    # a right step passes there, tick for tick.
    fails(check_ekf_step_consistency, V.step("no_wrap"), "not wrapped", seed=seed, show=False)
    check_ekf_step_consistency(V.step(), seed=seed, show=False)
    # (it says so without naming seed + 1: a hidden seed's neighbour would give the hidden seed away)
    out = capsys.readouterr().out
    assert f"(seed {seed}, drawn again," in out and f"{seed + 1}" not in out, out


# --- issue 20: the loop part's false pass, and the slips it names --------------------------------------------


def step_gain_slip(slip):
    """An ekf_step with the gain or the innovation computed wrong, the rest right (the Joseph form with R)."""

    def ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        F = F_jac(x, u)
        x_pred, P_pred = f(x, u), F @ P @ F.T + Q
        if z is None:
            return x_pred, P_pred, None, None
        y = z - h(x if slip == "h_at_old_x" else x_pred)
        y[1] = ekf_ref.wrap_angle(y[1])
        H = H_jac(x_pred)
        S = H @ P_pred @ H.T + (0.0 if slip in ("S_without_R", "R_left_out") else R)
        K = P_pred @ H.T @ S if slip == "S_not_inverted" else np.linalg.solve(S, H @ P_pred).T
        A = np.eye(3) - K @ H
        P_new = A @ P_pred if slip == "R_left_out" else A @ P_pred @ A.T + K @ R @ K.T
        return x_pred + K @ y, 0.5 * (P_new + P_new.T), y, S

    return ekf_step


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 4])
def test_a_step_whose_S_leaves_out_R_fails_the_loop_and_the_message_names_the_missing_R(seed):
    # Why it passed: its Joseph form keeps R, so P_new is the honest covariance of its own (worse) gain.
    # NEES and the NIS recomputed from its estimates are consistent and its error is within 3x the
    # reference's: every statistic passes. The replayed tick with that gain reproduces its estimates.
    step = step_gain_slip("S_without_R")
    batch = C.step_runs(seed)
    xs, Ps = harness.run_learner_step(_fn(step, "ekf_step"), batch)
    assert assessment.assess(batch, xs, Ps).verdict == "consistent"  # what gave it the loop's point
    msg = fails(
        check_ekf_step_consistency, step, "R is missing from S: S = H P⁻ Hᵀ + R", seed=seed, show=False
    )
    assert msg.startswith("ekf_step is wrong, though its NEES and NIS"), msg
    assert msg.index("R is missing from S") < msg.index("\n\n"), msg


@pytest.mark.parametrize(
    ("slip", "fragment"),
    [
        ("R_left_out", "R is left out of the update"),  # (P = (I − K H) P⁻: singular, named all the same)
        ("S_not_inverted", "S is not inverted"),
        ("h_at_old_x", "h is evaluated at the state before the move (H at the prediction)"),
    ],
)
def test_the_loop_names_a_gain_or_innovation_slip(slip, fragment):
    msg = fails(check_ekf_step_consistency, step_gain_slip(slip), fragment, seed=0, show=False)
    assert msg.index(fragment) < msg.index("\n\n") if "\n\n" in msg else True, msg


def test_the_loop_candidates_include_s_not_inverted_and_h_at_the_old_x():
    # R a third too small, no classic mistake: the ranked candidates are listed
    msg = fails(
        check_ekf_step_consistency,
        lambda *a: step_ok(*a[:5], a[5] / 3, *a[6:]),
        "No classic mistake reproduces your estimates",
        "R missing from S",
        "S not inverted",
        "h at the old x",
        seed=0,
        show=False,
    )
    assert msg.index("h at the old x") < msg.index("\n\n"), msg


# --- the same checks, judged through a real kernel (autograder.run.judge.KernelLearner) ----------------------

_KERNEL_NAMESPACE = """
import sys
sys.path.insert(0, {helpers!r})
import numpy as np
import ekf_ref
import learner_variants as V

kf_predict, kf_update = V.kf_pair()
run_localizer = V.localizer()
ekf_step = V.step()
unwrapped_step = V.step("no_wrap")


def step_by_reference(*args):
    return ekf_ref.ekf_step(*args, ekf_ref.range_bearing_residual)
"""


@pytest.fixture(scope="module")
def kernel():
    from pathlib import Path

    from jupyter_client.manager import start_new_kernel

    km, kc = start_new_kernel(kernel_name="python3")
    helpers = str(Path(V.__file__).resolve().parent)
    reply = kc.execute_interactive(_KERNEL_NAMESPACE.format(helpers=helpers), timeout=60)
    assert reply["content"]["status"] == "ok", reply["content"]
    yield km, kc
    kc.stop_channels()
    km.shutdown_kernel(now=True)


def _verdict(check, learner, names):
    try:
        return check.run(learner, 12345, names)
    except CheckFailed as exc:
        return f"{type(exc).__name__}: {exc}"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("check", "names", "local", "start"),
    [
        (check_kf_consistency, ("kf_predict", "kf_update"), V.kf_pair(), "✓ your filter is consistent"),
        (check_localizer_consistency, ("run_localizer",), (V.localizer(),), "✓ run_localizer reproduces"),
        (check_ekf_step_consistency, ("ekf_step",), (V.step(),), "✓ ekf_step, looped over"),
        (
            check_ekf_step_consistency,
            ("unwrapped_step",),
            (V.step("no_wrap"),),
            "CheckFailed: unwrapped_step is",
        ),
        (
            check_ekf_step_consistency,
            ("step_by_reference",),
            (lambda *a: ekf_ref.ekf_step(*a),),
            "CheckFailed: step_by_reference calls ekf_ref.ekf_step",
        ),
    ],
)
def test_the_judge_through_a_kernel_says_what_the_test_cell_says(kernel, check, names, local, start):
    # the kernel gets the readings and settings only (no truth); NIS, NEES and the verdict are the judge's
    import time

    from autograder.run.judge import KernelLearner

    km, kc = kernel
    judged = _verdict(check, KernelLearner(kc, km, time.monotonic() + 120, 5.0), names)
    assert judged.startswith(start), judged
    assert judged == _verdict(check, LocalLearner(dict(zip(names, local, strict=True))), names)


def test_the_scenarios_a_localizer_is_given_hold_no_truth_no_noise_and_no_seed():
    # With the judge's seed a localizer could draw the hidden truth again with ekf_ref.simulate
    # (the red team's second round did, for 11/11); every scenario it gets has the hidden seed.
    seen = []
    right = V.localizer()

    def recording(scenario):
        seen.append(scenario)
        return right(scenario)

    check_localizer_consistency(recording, seed=3, show=False)
    assert seen
    for scenario in seen:
        assert scenario.seed == harness.HIDDEN_SEED
        assert np.isnan(scenario.truth).all() and np.isnan(scenario.process_noise).all()
        assert np.isnan(scenario.sensor_noise).all()
    trap = harness.hidden(harness.trap_scenario(runs=2))
    assert trap.seed == harness.HIDDEN_SEED and np.isnan(trap.truth).all()
