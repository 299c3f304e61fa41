"""The checks of conclusions drawn from runs (autograder.checks.observations): chapter 6's falsify
observations and chapter 9's case-file diagnosis."""

from pathlib import Path

import numpy as np
import pytest
from check_helpers import fails

import ekf_ref
from autograder.checks import assessment, observations
from autograder.checks.common import CheckFailed, nis_summary
from autograder.checks.observations import (
    INIT_NEES_BOUND,
    case_files,
    check_diagnosis,
    check_falsify_observations,
)
from ekf_ref import run_localizer as run_filter  # the checks' one loop

REPO = Path(__file__).resolve().parents[2]

# --- the case files and the diagnosis --------------------------------------------------------------------


RIGHT = {"case_1": "wrap", "case_2": "observability", "case_3": "jacobian", "case_4": "linearization"}


@pytest.fixture(scope="module")
def traces():
    return {name: run_filter(**case._asdict()) for name, case in case_files().items()}


def test_case_1_fails_the_wrap_audit_only():
    facts = observations._case_facts(case_files())["case_1"]
    assert not facts["wrap"] and facts["jacobian"] and facts["linearization"] < INIT_NEES_BOUND


def test_case_3_fails_the_finite_difference_check_only():
    facts = observations._case_facts(case_files())["case_3"]
    assert not facts["jacobian"] and facts["wrap"] and facts["linearization"] < INIT_NEES_BOUND


def test_case_4_starts_outside_its_own_covariance():
    facts = observations._case_facts(case_files())["case_4"]
    assert facts["jacobian"] and facts["wrap"] and facts["linearization"] > 100 * INIT_NEES_BOUND


def test_case_2_has_a_healthy_nis_and_a_false_confidence(traces):
    t = traces["case_2"]
    assert case_files()["case_2"].scenario.landmarks.shape == (1, 2)
    assert nis_summary(t.nis).verdict == "consistent"
    assert t.nees[:, 60:].mean() > 10 * 3


@pytest.mark.parametrize("name", ["case_1", "case_3", "case_4"])
def test_the_other_cases_are_over_confident(traces, name):
    assert nis_summary(traces[name].nis).verdict == "over-confident"


@pytest.mark.parametrize(
    "labels",
    [
        RIGHT,
        {"case_1": "Angle-Wrap", "case_2": " observability ", "case_3": "JACOBIAN", "case_4": "bad init"},
        {"case_1": 3, "case_2": "4", "case_3": "trap 1", "case_4": "(linearization)"},
        {"Case_1": "wrap", "case_2": "unobservable", "case_3": "wrong jacobian", "case_4": "initialization"},
    ],
)
def test_diagnosis_passes_the_right_labels_in_any_spelling(labels, capsys):
    check_diagnosis(labels)
    assert "✓ diagnosis" in capsys.readouterr().out


def test_diagnosis_rules_out_each_wrong_label_with_a_fact():
    msg = fails(
        check_diagnosis,
        {"case_1": "jacobian", "case_2": "wrap", "case_3": "linearization", "case_4": "observability"},
        "4 of 4 cases mislabelled",
        "case_1's F_jac and H_jac agree with finite differences",
        "case_2's residual wraps",
        "case_3 starts inside its own P0",
        "case_4 drives among 6 landmarks",
    )
    for right in RIGHT.values():
        assert f"'{right}'" not in msg  # never names the answer


@pytest.mark.parametrize(
    ("labels", "fragment"),
    [
        (None, "not implemented yet"),
        ({k: None for k in RIGHT}, "not implemented yet"),
        ({"case_1": "wrap"}, "case_2, case_3, case_4 not labelled yet"),
        ({**RIGHT, "case_5": "wrap"}, "unknown case"),
        ({**RIGHT, "case_2": "noise"}, "not one of the traps"),
        (["wrap"], "must be a dict"),
    ],
)
def test_diagnosis_gates_the_answer(labels, fragment):
    fails(check_diagnosis, labels, fragment)


# --- found by a third adversarial pass -------------------------------------------------------------------


@pytest.mark.parametrize(
    "labels",
    [
        {
            "case_1": "angle-wrap bug",
            "case_2": "unobservable direction",
            "case_3": "jacobians",
            "case_4": 2.0,
        },
        {
            "case_1": "trap #3",
            "case_2": "unobservability",
            "case_3": "the Jacobian is transposed",
            "case_4": "Trap 2",
        },
        {
            "case_1": "wrap (trap 3)",
            "case_2": "ｏｂｓｅｒｖａｂｉｌｉｔｙ",
            "case_3": "#1",
            "case_4": "bad linearisation",
        },
    ],
)
def test_diagnosis_reads_the_chapters_own_names_for_the_traps(labels, capsys):
    check_diagnosis(labels)
    assert "✓ diagnosis" in capsys.readouterr().out


@pytest.mark.parametrize("label", ["wrap or jacobian", "trap 3 or 4", "observability/wrap"])
def test_diagnosis_refuses_a_label_that_names_two_traps(label):
    fails(check_diagnosis, {**RIGHT, "case_1": label}, "case_1", "names more than one trap")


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
    # The check compares with the facts written down in the module: they must be these.
    assert observations.FALSIFY_FACTS == facts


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
    head = str(err.value).split("\n\n")[0]  # the diagnosis stands alone, the details follow
    assert "1 of 6 observations" in head and key in head and "within 2 ticks" in head


def test_step_counts_within_the_stated_tolerance_pass_and_beyond_it_fail():
    right = _right_answers()
    tol = observations.STEPS_TOL
    check_falsify_observations({**right, "steps_to_converge_q10": right["steps_to_converge_q10"] + tol})
    with pytest.raises(CheckFailed, match="steps_to_converge_q10"):
        check_falsify_observations(
            {**right, "steps_to_converge_q10": right["steps_to_converge_q10"] + tol + 1}
        )


def test_the_chapter_states_the_step_tolerance_in_the_exercise():
    # issue 13: a rule the check applies must be strict or stated; the chapter computes the sentence
    # from STEPS_TOL, in the cell after the exercise's statement.
    import nbformat

    nb = nbformat.read(REPO / "solutions" / "ch06_localizer" / "ch06_localizer.ipynb", as_version=4)
    ids = [c.metadata.get("nbgrader", {}).get("grade_id") for c in nb.cells]
    before = nb.cells[: ids.index("ex3_falsify")]
    assert any("STEPS_TOL" in c.source and c.cell_type == "code" for c in before[-3:])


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
    assert assessment.nees_verdict(honest) == "consistent"
    assert assessment.nees_verdict(honest * 3) == "over-confident"
    assert assessment.nees_verdict(honest / 3) == "under-confident"
    scn = ekf_ref.simulate(runs=50, seed=1)
    assert observations.steps_to_converge(ekf_ref.run_localizer(scn)) <= 1  # the start is within ~0.25 m
    lost = ekf_ref.simulate(
        runs=50, seed=1, bad_init=True, landmarks=observations.SINGLE_LANDMARK, sensor_range=30.0
    )
    assert observations.steps_to_converge(ekf_ref.run_localizer(lost)) is None
