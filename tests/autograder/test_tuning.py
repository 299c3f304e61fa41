"""The noise-tuning checks (autograder.checks.tuning): q_scale and chapter 9's honest P0."""

import numpy as np
import pytest
from check_helpers import fails

from autograder.checks import tuning
from autograder.checks.tuning import (
    NOMINAL_Q,
    QTUNE_TRUE_FACTOR,
    check_honest_P0,
    check_q_scale,
    q_tuning_scenario,
    tuned_nis,
)

# --- q_scale -------------------------------------------------------------------------------------------------


def test_the_tuning_scenario_has_a_consistent_band_around_the_true_scale():
    # The truth's process noise is QTUNE_TRUE_FACTOR × the nominal std: a variance scale of 4. The
    # graded scenario must accept it, and a band of reasonable width around it.
    assert QTUNE_TRUE_FACTOR**2 == 4.0
    for s in (3.6, 4.0, 4.5, 5.0):
        assert tuned_nis(s).verdict == "consistent", s
    assert tuned_nis(1.0).verdict == "over-confident"
    assert tuned_nis(8.0).verdict == "under-confident"


def test_the_tuning_scenario_is_the_loop_with_more_process_noise():
    scn = q_tuning_scenario()
    assert scn.truth.shape[0] == 8
    np.testing.assert_allclose(scn.Q, QTUNE_TRUE_FACTOR**2 * NOMINAL_Q)


@pytest.mark.parametrize("value", [4, 4.0, np.float64(4.5), np.array(3.8), [4.0]])
def test_q_scale_passes_consistent_scales(value, capsys):
    check_q_scale(value)
    assert "✓ q_scale" in capsys.readouterr().out


def test_q_scale_says_over_confident_with_numbers():
    fails(check_q_scale, 1.0, "over-confident", "NIS averages 2.908", "band", "Increase q_scale")


def test_q_scale_says_under_confident_with_numbers():
    fails(check_q_scale, 16.0, "under-confident", "Decrease q_scale")


@pytest.mark.parametrize(
    ("value", "fragment"),
    [
        (None, "not implemented yet"),
        ("4", "without quotes"),
        (True, "a bool"),
        ([4, 4], "one number"),
        (-1.0, "> 0"),
        (np.nan, "> 0"),
        ({"s": 4}, "not a number"),
    ],
)
def test_q_scale_gates_the_value(value, fragment):
    fails(check_q_scale, value, fragment)


# --- more q_scale slips -------------------------------------------------------------------------------


def test_q_scale_too_large_for_a_float_is_named():
    fails(check_q_scale, 10**400, "too large for a float")


# --- fix 2: an honest P0 ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "std",
    [(1.0, 1.0, 0.5), (1.5, 1.5, np.pi / 4), (3.0, 3.0, np.pi / 2), (2.0, 1.2, 1.0), (10.0, 10.0, np.pi)],
)
def test_honest_P0_passes_honest_starts(std, capsys):
    check_honest_P0(np.diag(std) ** 2)
    assert "✓ P0_honest" in capsys.readouterr().out


def test_honest_P0_passes_a_correlated_covariance(capsys):
    A = np.diag([1.5, 1.5, 0.8])
    C = np.array([[1.0, 0.3, 0.1], [0.3, 1.0, -0.2], [0.1, -0.2, 1.0]])
    check_honest_P0(A @ C @ A)
    assert "✓" in capsys.readouterr().out


def test_honest_P0_rejects_the_confident_start_naming_the_component():
    fails(check_honest_P0, np.diag([0.05, 0.05, 0.01]) ** 2, "off in θ", "σ", "within 3 σ", "σ²")


def test_honest_P0_rejects_a_heading_std_too_small():
    fails(check_honest_P0, np.diag([2.0, 2.0, 0.2]) ** 2, "off in θ")


def test_honest_P0_rejects_a_huge_P0_by_its_first_innovations():
    fails(
        check_honest_P0, np.diag([30.0, 30.0, 3.0]) ** 2, "first 10 steps", "much larger than the installer"
    )


def test_honest_P0_reports_a_filter_that_does_not_settle(monkeypatch):
    monkeypatch.setattr(tuning, "CONVERGED_ERROR", 0.01)
    fails(check_honest_P0, np.diag([1.5, 1.5, 0.8]) ** 2, "does not settle")


@pytest.mark.parametrize(
    ("value", "fragment"),
    [
        (None, "not implemented yet"),
        (np.zeros((3, 3)), "eigenvalue"),
        (np.diag([1.0, 1.0, -0.1]), "eigenvalue"),
        (np.array([[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]]), "not symmetric"),
        (np.ones(3), "shape (3,), expected (3, 3)"),
        (np.full((3, 3), np.nan), "NaN"),
    ],
)
def test_honest_P0_gates_the_matrix(value, fragment):
    fails(check_honest_P0, value, fragment)


# --- more honest P0 slips -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("heading_std", "fragment"), [(45.0, "a σ in degrees?"), (2 * np.pi, "more than half a turn")]
)
def test_honest_P0_rejects_a_heading_std_wider_than_half_a_turn(heading_std, fragment):
    fails(check_honest_P0, np.diag([1.5, 1.5, heading_std]) ** 2, "σ_θ", fragment)


# --- the values come back as data (issue 20) -----------------------------------------------------------


def test_q_scale_that_is_an_object_is_named_by_its_type():
    class Scale:
        def __float__(self):
            return 4.0

    fails(check_q_scale, Scale(), "q_scale is a ", "Scale, not a number")


def test_honest_P0_that_is_an_object_is_named_by_its_type():
    fails(check_honest_P0, object(), "P0_honest returned a object")
