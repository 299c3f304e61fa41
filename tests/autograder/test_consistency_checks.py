"""The "Filter by NIS" checks: a correct localizer always passes, each classic bug is caught and named."""

import numpy as np
import pytest

import ekf_ref
from autograder.checks import consistency as C
from autograder.checks import harness, observations
from autograder.checks.common import VISIBLE_SEED, CheckFailed
from autograder.checks.consistency import check_ekf_step_consistency, check_localizer_consistency
from autograder.checks.observations import check_falsify_observations

# --- learner-style localizers: plain numpy, one run at a time --------------------------------------


def _h(s, lm):
    dx, dy = lm[0] - s[0], lm[1] - s[1]
    return np.array([np.hypot(dx, dy), ekf_ref.wrap_angle(np.arctan2(dy, dx) - s[2])])


def _H(s, lm):
    dx, dy = lm[0] - s[0], lm[1] - s[1]
    r2 = dx * dx + dy * dy
    r = np.sqrt(r2)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / r2, -dx / r2, -1.0]])


def make_localizer(bug=None):
    """``run_localizer(scenario)`` written the way a learner would, with one optional bug."""

    def run_localizer(scn):
        T, L = len(scn.controls), len(scn.landmarks)
        x, P = np.array(scn.x0, dtype=float), np.array(scn.P0, dtype=float)
        Q = 0 * scn.Q if bug == "no_Q" else scn.Q
        R = 10 * scn.R if bug == "R10" else scn.R
        xs, Ps, nis = [x], [P], np.full((T, L), np.nan)
        for k in range(T):
            u = scn.controls[k]
            F = np.array([[1, 0, -u[0] * np.sin(x[2])], [0, 1, u[0] * np.cos(x[2])], [0, 0, 1.0]])
            x = np.array(
                [x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), ekf_ref.wrap_angle(x[2] + u[1])]
            )
            P = F @ P @ F.T + Q
            if bug == "stores_prior":  # the append sits between the predict and the updates
                xs.append(x)
                Ps.append(P)
            order = np.flatnonzero(scn.visible[k])
            if bug == "reversed_order":
                order = order[::-1]
            if bug == "joint_update" and len(order):
                # every sighting of the tick in one stacked update: as valid as one after another
                lms = scn.landmarks[order]
                y = np.concatenate([scn.z[k, j] - _h(x, lm) for j, lm in zip(order, lms)])
                y[1::2] = ekf_ref.wrap_angle(y[1::2])
                H = np.vstack([_H(x, lm) for lm in lms])
                Rs = np.kron(np.eye(len(order)), R)
                S = H @ P @ H.T + Rs
                K = np.linalg.solve(S, H @ P).T
                x = x + K @ y
                A = np.eye(3) - K @ H
                P = A @ P @ A.T + K @ Rs @ K.T
                for i, j in enumerate(order):  # each sighting's own NIS, from the prior
                    Sj = S[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]
                    nis[k, j] = y[2 * i : 2 * i + 2] @ np.linalg.solve(Sj, y[2 * i : 2 * i + 2])
                order = []
            prior = (x, P)
            for j in [] if bug == "no_update" else order:
                if bug == "last_only":  # the x, P line sits after the loop: each update starts from the prior
                    x, P = prior
                lm = scn.landmarks[(j + 1) % L if bug == "wrong_landmark" else j]
                y = scn.z[k, j] - _h(x, lm)
                if bug != "no_wrap":
                    y[1] = ekf_ref.wrap_angle(y[1])
                H = _H(x, lm)
                if bug == "H_sign":
                    H[1, :2] *= -1
                S = H @ P @ H.T + R
                K = np.linalg.solve(S, H @ P).T
                x = x + K @ y
                A = np.eye(3) - K @ H
                P = A @ P @ A.T + K @ R @ K.T
                P = 0.5 * (P + P.T)
                if bug == "nis_after_update":
                    y = scn.z[k, j] - _h(x, lm)
                    y[1] = ekf_ref.wrap_angle(y[1])
                nis[k, j] = y @ y if bug == "nis_without_S" else y @ np.linalg.solve(S, y)
                if bug == "first_only":
                    break
            if bug != "stores_prior":
                xs.append(x)
                Ps.append(P)
        if bug == "no_nis":
            nis[:] = np.nan
        if bug == "nis_zeros":
            nis = np.nan_to_num(nis)
        return np.array(xs), np.array(Ps), nis

    return run_localizer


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
        a = C.assess(batch, run.x, run.P)
        assert a.verdict == "consistent", (seed, a.nees_above, a.nees_below, a.nis_above, a.nis_below)
        worst = max(worst, a.nees_above, a.nees_below, a.nis_above, a.nis_below)
    # The margin is wide: no seed comes near the allowed fraction of steps outside the band.
    assert worst < C.MAX_OUTSIDE / 2


@pytest.mark.slow
@pytest.mark.parametrize("seed", list(range(200)))
def test_a_correct_localizer_passes_the_full_check(seed):
    check_localizer_consistency(make_localizer(), seed=seed, show=False)


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2, 3, 4])
def test_a_correct_localizer_passes(seed, capsys):
    assert check_localizer_consistency(make_localizer(), seed=seed, show=False) is None
    assert "✓ run_localizer is consistent over 30 loops" in capsys.readouterr().out


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 11])
def test_the_chapter_solution_passes(seed):
    check_localizer_consistency(notebook_solution, seed=seed, show=False)


def test_a_different_but_valid_update_order_passes():
    """Consistency is what is graded, not step-for-step equality with the reference."""
    check_localizer_consistency(make_localizer("reversed_order"), seed=5, show=False)


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2])
def test_one_stacked_update_of_all_sightings_passes(seed):
    check_localizer_consistency(make_localizer("joint_update"), seed=seed, show=False)


@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2])
def test_a_filter_that_stores_its_predictions_fails_though_consistent(seed):
    batch = harness.simulate_runs(seed)
    xs, Ps, _ = harness.run_learner_localizer(make_localizer("stores_prior"), batch)
    assert C.assess(batch, xs, Ps).verdict == "consistent"  # what let this bug through before
    with pytest.raises(CheckFailed) as err:
        check_localizer_consistency(make_localizer("stores_prior"), seed=seed, show=False)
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
    xs, Ps, _ = harness.run_learner_localizer(make_localizer(bug), batch)
    assert C.assess(batch, xs, Ps).verdict == "consistent"  # what let this bug through before
    with pytest.raises(CheckFailed) as err:
        check_localizer_consistency(make_localizer(bug), seed=seed, show=False)
    msg = str(err.value)
    assert fragment in msg and "wastes sightings" in msg and "first difference: run" in msg, msg


# --- each bug is caught, with the right verdict and cause -------------------------------------------

BUGS = [
    ("no_wrap", ["bearing innovation is not wrapped"]),
    ("H_sign", ["has diverged", "bearing row of H has the wrong sign"]),
    ("no_Q", ["is over-confident", "Q is left out"]),
    ("R10", ["is under-confident", "R is 10 times too large"]),
    ("no_update", ["has diverged", "the update was skipped"]),
    ("wrong_landmark", ["has diverged", "next landmark"]),
]


@pytest.mark.parametrize("bug, fragments", BUGS)
@pytest.mark.parametrize("seed", [VISIBLE_SEED, 0, 1, 2])
def test_each_bug_fails_with_its_diagnosis(bug, fragments, seed):
    with pytest.raises(CheckFailed) as err:
        check_localizer_consistency(make_localizer(bug), seed=seed, show=False)
    msg = str(err.value)
    for fragment in fragments:
        assert fragment in msg, msg
    # The message gives the numbers the verdict rests on.
    assert "NEES" in msg and "NIS" in msg and "position error" in msg
    assert f"seed {seed}" in msg


def test_an_unwrapped_bearing_is_over_confident_or_diverged():
    with pytest.raises(CheckFailed, match="(is over-confident|has diverged)"):
        check_localizer_consistency(make_localizer("no_wrap"), seed=3, show=False)


def test_the_failure_points_at_the_first_step_that_departs():
    with pytest.raises(CheckFailed) as err:
        check_localizer_consistency(make_localizer("no_Q"), show=False)
    assert "first difference: run 0, step 1" in str(err.value)


# --- what the learner reports ------------------------------------------------------------------------


def test_missing_nis_is_reported():
    with pytest.raises(CheckFailed, match="is missing \\(NaN\\), like 100% of all sightings"):
        check_localizer_consistency(make_localizer("no_nis"), show=False)


def test_nis_after_the_update_is_reported():
    with pytest.raises(CheckFailed, match="computed after the update"):
        check_localizer_consistency(make_localizer("nis_after_update"), show=False)


def test_nis_where_nothing_was_seen_must_stay_nan():
    with pytest.raises(CheckFailed, match="leave NaN where there is no sighting"):
        check_localizer_consistency(make_localizer("nis_zeros"), show=False)


def test_wrong_return_values_are_explained():
    good = make_localizer()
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
    good = make_localizer()

    def blows_up(s):
        x, P, nis = good(s)
        x[60:] = np.nan
        return x, P, nis

    with pytest.raises(
        CheckFailed, match="has diverged.*\n.*NaN or inf, first at step 60 of run 0 \\(in 30 of 30"
    ):
        check_localizer_consistency(blows_up, show=False)


def test_a_non_symmetric_covariance_is_rejected():
    good = make_localizer()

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
        return make_localizer()(s)

    with pytest.raises(CheckFailed):
        check_localizer_consistency(vandal, show=False)
    check_localizer_consistency(make_localizer(), show=False)  # the next run is unaffected


def test_the_learner_cannot_peek_at_the_truth():
    def cheater(s):
        return s.truth, np.broadcast_to(np.eye(3) * 0.01, (len(s.truth), 3, 3)), np.full(s.visible.shape, 2.0)

    with pytest.raises(CheckFailed, match="truth and noise draws hidden"):
        check_localizer_consistency(cheater, show=False)


def test_show_outside_ipython_prints_only_the_verdict(capsys):
    check_localizer_consistency(make_localizer(), show=True)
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
    assert "✓ ekf_step, looped over 30" in capsys.readouterr().out


def test_ekf_ref_step_passes():
    check_ekf_step_consistency(lambda *a: ekf_ref.ekf_step(*a), seed=2, show=False)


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


# --- exercise C: the falsify sequence ------------------------------------------------------------


def test_the_falsify_facts_reproduce_the_measured_numbers():
    """Independent numbers: the lead's measurement (200 runs, seed 0) of the bad-init transient."""
    bad = ekf_ref.simulate(runs=200, seed=0, bad_init=True)
    pos = {}
    for label, q in (("true Q", 1), ("10 Q", 10)):
        run = ekf_ref.run_localizer(bad, Q=q * bad.Q)
        pos[label] = np.median(np.linalg.norm(run.error[..., :2], axis=-1), axis=0)
        pos[label + " nees20"] = np.median(run.nees[:, :20])
    assert pos["true Q"][[3, 10, 30]] == pytest.approx([1.45, 0.48, 0.07], abs=0.015)
    assert pos["10 Q"][[3, 6]] == pytest.approx([0.34, 0.09], abs=0.01)
    assert pos["true Q nees20"] == pytest.approx(77, abs=1)
    assert pos["10 Q nees20"] == pytest.approx(2.0, abs=0.05)
    facts = observations.falsify_facts()
    assert facts == {
        "honest_noise_consistent": True,
        "bad_init_verdict": "over-confident",
        "q10_rescues": True,
        "steps_to_converge_bad_init": 25,
        "steps_to_converge_q10": 4,
        "single_landmark_recovers": False,
    }


def _right_answers():
    return dict(observations.falsify_facts())


def test_correct_observations_pass(capsys):
    check_falsify_observations(_right_answers())
    assert "✓ all 6 observations match" in capsys.readouterr().out


def test_observations_accept_numpy_types_and_loose_spelling():
    obs = _right_answers()
    obs["q10_rescues"] = np.bool_(True)
    obs["bad_init_verdict"] = " Over-Confident "
    obs["steps_to_converge_bad_init"] = np.int64(24)
    check_falsify_observations(obs)


@pytest.mark.parametrize("spelling", ["overconfident", "Over confident", "over_confident", "OVER-CONFIDENT"])
def test_the_verdict_may_be_spelled_without_its_hyphen(spelling):
    check_falsify_observations({**_right_answers(), "bad_init_verdict": spelling})


@pytest.mark.parametrize(
    "key, value",
    [
        ("honest_noise_consistent", False),
        ("bad_init_verdict", "diverged"),
        ("q10_rescues", False),
        ("steps_to_converge_bad_init", 10),
        ("steps_to_converge_q10", 25),
        ("single_landmark_recovers", True),
        ("q10_rescues", "yes"),
    ],
)
def test_each_wrong_observation_is_named(key, value):
    obs = _right_answers()
    obs[key] = value
    with pytest.raises(CheckFailed) as err:
        check_falsify_observations(obs)
    assert f"{key} = {value!r}" in str(err.value)
    assert "1 of 6 observations" in str(err.value)


def test_observations_must_be_a_complete_dict():
    with pytest.raises(CheckFailed, match="must be a dict"):
        check_falsify_observations([1, 2])
    obs = _right_answers()
    del obs["q10_rescues"]
    with pytest.raises(CheckFailed, match="missing \\['q10_rescues'\\]"):
        check_falsify_observations(obs)
    with pytest.raises(CheckFailed, match="not implemented yet"):
        check_falsify_observations(dict.fromkeys(_right_answers()))


def test_nees_verdict_and_convergence_helpers():
    rng = np.random.default_rng(1)
    honest = rng.chisquare(3, size=(200, 100))
    assert C.nees_verdict(honest) == "consistent"
    assert C.nees_verdict(honest * 3) == "over-confident"
    assert C.nees_verdict(honest / 3) == "under-confident"
    scn = ekf_ref.simulate(runs=50, seed=1)
    assert observations.steps_to_converge(ekf_ref.run_localizer(scn)) <= 1  # the start is within ~0.25 m
    lost = ekf_ref.simulate(
        runs=50, seed=1, bad_init=True, landmarks=observations.SINGLE_LANDMARK, sensor_range=30.0
    )
    assert observations.steps_to_converge(ekf_ref.run_localizer(lost)) is None


def test_a_localizer_that_starts_elsewhere_is_named():
    good = make_localizer()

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


def test_nis_without_its_S_inverse_is_named_as_a_possibility():
    with pytest.raises(CheckFailed, match=r"without S⁻¹ \(yᵀ y\)"):
        check_localizer_consistency(make_localizer("nis_without_S"), show=False)
