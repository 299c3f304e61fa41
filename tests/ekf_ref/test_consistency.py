"""NIS / NEES, their chi-squared bounds, and the verdict they give on right and wrong filters."""

import numpy as np
import pytest
from scipy import stats

from ekf_ref import CONFIDENCE, chi2_bounds, nees, nis, run_localizer, simulate, verdict

# --- the quadratic forms -----------------------------------------------------------------------


def test_nis_with_a_diagonal_S_is_a_sum_of_squared_z_scores():
    y, S = np.array([1.0, 2.0]), np.diag([4.0, 0.25])
    assert nis(y, S) == pytest.approx(1.0**2 / 4.0 + 2.0**2 / 0.25)  # 16.25


def test_nees_with_a_diagonal_P_is_a_sum_of_squared_z_scores():
    e, P = np.array([0.3, -0.4, 0.05]), np.diag([0.09, 0.04, 0.01])
    assert nees(e, P) == pytest.approx(1.0 + 4.0 + 0.25)


def test_nis_with_a_correlated_S_uses_the_inverse():
    # S⁻¹ of [[a, b], [b, d]] is [[d, -b], [-b, a]] / (ad - b²)
    a, b, d = 2.0, 0.6, 1.0
    y = np.array([0.7, -1.1])
    expected = (d * y[0] ** 2 - 2 * b * y[0] * y[1] + a * y[1] ** 2) / (a * d - b * b)
    assert nis(y, np.array([[a, b], [b, d]])) == pytest.approx(expected)


def test_nis_of_a_stack_has_the_leading_shape():
    y = np.array([[[1.0, 0.0], [0.0, 3.0]], [[2.0, 2.0], [0.0, 0.0]]])  # (2, 2, 2)
    S = np.broadcast_to(np.diag([1.0, 9.0]), (2, 2, 2, 2))
    np.testing.assert_allclose(nis(y, S), [[1.0, 1.0], [4.0 + 4.0 / 9.0, 0.0]])


def test_nis_rejects_a_covariance_of_the_wrong_shape():
    with pytest.raises(ValueError, match=r"S: expected shape \(2, 2\) to match y \(2,\), got \(3, 3\)"):
        nis(np.zeros(2), np.eye(3))


def test_nis_rejects_a_scalar_innovation():
    with pytest.raises(ValueError, match="y: expected a vector"):
        nis(1.0, np.eye(1))


def test_nees_rejects_non_finite_values():
    with pytest.raises(ValueError, match="e, P: contain a non-finite value"):
        nees(np.array([np.nan, 0.0]), np.eye(2))


def test_nis_rejects_a_singular_covariance():
    with pytest.raises(ValueError, match="S: is singular"):
        nis(np.ones(2), np.zeros((2, 2)))


# --- the chi-squared bounds --------------------------------------------------------------------


def test_chi2_bounds_one_sample_two_dof_match_the_table():
    low, high = chi2_bounds(2)
    assert round(low, 4) == 0.0506
    assert round(high, 4) == 7.3778


def test_chi2_bounds_one_sample_one_dof_match_the_table():
    low, high = chi2_bounds(1)
    assert round(low, 6) == 0.000982
    assert round(high, 4) == 5.0239


@pytest.mark.parametrize(("dof", "n"), [(1, 1), (2, 40), (3, 200), (2, 8000)])
def test_chi2_bounds_of_an_average_scale_the_pooled_quantiles(dof, n):
    # n · average ~ chi²(n · dof)
    expected = (stats.chi2.ppf(0.025, n * dof) / n, stats.chi2.ppf(0.975, n * dof) / n)
    np.testing.assert_allclose(chi2_bounds(dof, n), expected, rtol=1e-12)


def test_chi2_bounds_default_level_is_95_percent_two_sided():
    assert CONFIDENCE == 0.95
    np.testing.assert_allclose(
        chi2_bounds(3, 10, confidence=0.99), np.array(stats.chi2.ppf([0.005, 0.995], 30)) / 10
    )


def test_chi2_bounds_narrow_around_the_dof_as_samples_grow():
    widths = [high - low for low, high in (chi2_bounds(2, n) for n in (10, 100, 1000, 10_000))]
    assert widths == sorted(widths, reverse=True)
    low, high = chi2_bounds(2, 10_000)
    assert low < 2.0 < high and high - low < 0.12


@pytest.mark.parametrize(("dof", "n", "conf"), [(0, 1, 0.95), (2, 0, 0.95), (2, 1, 1.0), (2, 1, 0.0)])
def test_chi2_bounds_reject_bad_arguments(dof, n, conf):
    with pytest.raises(ValueError, match="expected"):
        chi2_bounds(dof, n, conf)


# --- the verdict -------------------------------------------------------------------------------


def test_verdict_at_and_inside_the_bounds_is_consistent():
    low, high = chi2_bounds(2, 100)
    for average in (low, 2.0, high):
        assert verdict(average, 2, 100) == "consistent"


def test_verdict_above_the_upper_bound_is_over_confident():
    _, high = chi2_bounds(2, 100)
    assert verdict(np.nextafter(high, np.inf), 2, 100) == "over-confident"


def test_verdict_below_the_lower_bound_is_under_confident():
    low, _ = chi2_bounds(2, 100)
    assert verdict(np.nextafter(low, -np.inf), 2, 100) == "under-confident"


@pytest.mark.parametrize("average", [np.nan, np.inf])
def test_verdict_of_a_non_finite_average_is_over_confident(average):
    assert verdict(average, 2, 100) == "over-confident"


# --- a right and two wrong filters on simulated data ---------------------------------------------

SEEDS = range(10)
RUNS = 50


def _average_nis(seed, R_scale=1.0):
    scn = simulate(seed=seed, runs=RUNS)
    run = run_localizer(scn, R=scn.R * R_scale)
    values = run.nis[~np.isnan(run.nis)]
    return float(values.mean()), values.size


def test_correct_filter_is_nis_consistent_for_every_seed():
    # Measured: averages 1.975 (seed 7) … 2.031 (seed 3) over ~8300 sightings per seed, against
    # 95 % bounds of about (1.957, 2.043). Each seed's draw is fixed, so the test is deterministic;
    # it fails for the tuning errors below by a wide margin.
    verdicts = {}
    for seed in SEEDS:
        average, n = _average_nis(seed)
        verdicts[seed] = (round(average, 4), n, verdict(average, 2, n))
    assert all(v[2] == "consistent" for v in verdicts.values()), verdicts


@pytest.mark.parametrize("seed", [0, 5, 9])
def test_filter_told_a_quarter_of_R_is_over_confident(seed):
    average, n = _average_nis(seed, R_scale=0.25)  # measured ≈ 6.3
    assert verdict(average, 2, n) == "over-confident"


@pytest.mark.parametrize("seed", [0, 5, 9])
def test_filter_told_four_times_R_is_under_confident(seed):
    average, n = _average_nis(seed, R_scale=4.0)  # measured ≈ 0.62
    assert verdict(average, 2, n) == "under-confident"
