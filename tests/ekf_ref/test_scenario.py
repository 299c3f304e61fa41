"""The seeded scenario, and chapter 6's falsification sequence run on it."""

import functools

import numpy as np
import pytest

from ekf_ref import Scenario, chi2_bounds, run_localizer, simulate, verdict
from ekf_ref.scenario import (
    BAD_INIT_OFFSET,
    BAD_INIT_P0_STD,
    DEFAULT_P0_STD,
    DEFAULT_Q_STD,
    DEFAULT_R_STD,
    DEFAULT_SENSOR_RANGE,
)

T = 60


def _arrays(scn):
    return {name: value for name, value in scn._asdict().items() if isinstance(value, np.ndarray)}


# --- the generator ------------------------------------------------------------------------------


def test_simulate_is_deterministic_for_a_seed():
    a, b = simulate(T, seed=3), simulate(T, seed=3)
    for name, value in _arrays(a).items():
        np.testing.assert_array_equal(value, getattr(b, name), err_msg=name)


def test_different_seeds_give_different_noise():
    a, b = simulate(T, seed=3), simulate(T, seed=4)
    assert not np.array_equal(a.truth, b.truth)
    assert not np.array_equal(a.z, b.z)
    assert not np.array_equal(a.x0, b.x0)
    np.testing.assert_array_equal(a.controls, b.controls)  # the commanded loop is the same
    np.testing.assert_array_equal(a.landmarks, b.landmarks)


def test_single_run_shapes_match_the_scenario_docstring():
    scn = simulate(T, seed=1)
    L = scn.landmarks.shape[0]
    assert isinstance(scn, Scenario)
    expected = {
        "truth": (T + 1, 3),
        "controls": (T, 2),
        "z": (T, L, 2),
        "visible": (T, L),
        "landmarks": (L, 2),
        "x0": (3,),
        "P0": (3, 3),
        "Q": (3, 3),
        "R": (2, 2),
        "process_noise": (T, 3),
        "sensor_noise": (T, L, 2),
    }
    assert {name: value.shape for name, value in _arrays(scn).items()} == expected
    assert scn.visible.dtype == bool
    assert scn.seed == 1


def test_runs_adds_a_leading_run_axis_to_the_per_run_arrays():
    N = 4
    scn = simulate(T, seed=1, runs=N)
    L = scn.landmarks.shape[0]
    assert scn.truth.shape == (N, T + 1, 3)
    assert scn.z.shape == (N, T, L, 2)
    assert scn.visible.shape == (N, T, L)
    assert scn.x0.shape == (N, 3)
    assert scn.process_noise.shape == (N, T, 3)
    assert scn.sensor_noise.shape == (N, T, L, 2)
    assert scn.controls.shape == (T, 2) and scn.P0.shape == (3, 3)  # shared by all runs


def test_runs_are_independent_draws():
    scn = simulate(T, seed=1, runs=5)
    for i in range(5):
        for j in range(i):
            assert not np.array_equal(scn.process_noise[i], scn.process_noise[j])
            assert not np.array_equal(scn.x0[i], scn.x0[j])


def test_noise_covariances_are_the_squared_standard_deviations():
    scn = simulate(T, seed=1)
    np.testing.assert_allclose(scn.Q, np.diag(np.square(DEFAULT_Q_STD)))
    np.testing.assert_allclose(scn.R, np.diag(np.square(DEFAULT_R_STD)))
    np.testing.assert_allclose(scn.P0, np.diag(np.square(DEFAULT_P0_STD)))


def test_noise_free_loop_closes_on_its_start():
    # v forward then ω turn, n times with n ω = 2π: a closed regular polygon
    scn = simulate(T, seed=0, q_std=(0, 0, 0))
    np.testing.assert_allclose(scn.truth[-1, :2], scn.truth[0, :2], atol=1e-9)
    assert scn.truth[-1, 2] == pytest.approx(0.0, abs=1e-9)


def test_truth_moves_by_the_unicycle_plus_process_noise():
    scn = simulate(T, seed=2)
    x, (v, w) = scn.truth[:-1], scn.controls.T
    expected = np.column_stack([x[:, 0] + v * np.cos(x[:, 2]), x[:, 1] + v * np.sin(x[:, 2]), x[:, 2] + w])
    expected += scn.process_noise
    err = scn.truth[1:] - expected
    np.testing.assert_allclose(err[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * err[:, 2])), 0.0, atol=1e-12)  # equal up to 2π


def test_measurements_are_range_and_bearing_of_the_next_pose_plus_noise():
    scn = simulate(T, seed=2)
    pose = scn.truth[1:, None, :]  # (T, 1, 3) against (L, 2)
    d = scn.landmarks[None] - pose[..., :2]
    r = np.hypot(d[..., 0], d[..., 1]) + scn.sensor_noise[..., 0]
    phi = np.arctan2(d[..., 1], d[..., 0]) - pose[..., 2] + scn.sensor_noise[..., 1]
    np.testing.assert_allclose(scn.z[..., 0], r, atol=1e-12)
    np.testing.assert_allclose(np.exp(1j * scn.z[..., 1]), np.exp(1j * phi), atol=1e-12)
    assert np.all(np.abs(scn.z[..., 1]) <= np.pi)


def test_visible_means_within_sensor_range_of_the_true_pose():
    scn = simulate(T, seed=2, runs=3)
    for n in range(3):
        for k in range(T):
            for j, lm in enumerate(scn.landmarks):
                dist = np.hypot(*(lm - scn.truth[n, k + 1, :2]))
                assert scn.visible[n, k, j] == (dist <= DEFAULT_SENSOR_RANGE)
    assert 0 < scn.visible.mean() < 1  # some landmarks in view, not all


def test_bad_init_is_offset_and_claims_a_small_covariance():
    scn = simulate(T, seed=5, runs=300, bad_init=True)
    offset = scn.x0 - scn.truth[:, 0]
    offset[:, 2] = np.angle(np.exp(1j * offset[:, 2]))
    # mean offset = BAD_INIT_OFFSET, within 4 standard errors of the p0_std draw
    tol = 4 * np.asarray(DEFAULT_P0_STD) / np.sqrt(300)
    np.testing.assert_array_less(np.abs(offset.mean(axis=0) - BAD_INIT_OFFSET), tol)
    np.testing.assert_allclose(scn.P0, np.diag(np.square(BAD_INIT_P0_STD)))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_steps": 0}, "n_steps: expected an integer >= 1"),
        ({"n_steps": 2.5}, "n_steps: expected an integer >= 1"),
        ({"runs": 0}, "runs: expected None or an integer >= 1"),
        ({"q_std": (0.1, 0.1)}, "q_std: expected 3 finite standard deviations >= 0"),
        ({"r_std": (0.1, -0.1)}, "r_std: expected 2 finite standard deviations >= 0"),
        ({"p0_std": (0.1, np.nan, 0.1)}, "p0_std: expected 3 finite standard deviations >= 0"),
        ({"landmarks": [1.0, 2.0, 3.0]}, r"landmarks: expected shape \(L, 2\)"),
    ],
)
def test_simulate_rejects_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        simulate(**kwargs)


# --- chapter 6: falsify the localizer -------------------------------------------------------------
# 200 runs of the default 120-step loop per case, seeds 0-2. Thresholds sit well inside what was
# measured on seeds 0-5 (numbers in each test) so that they hold for every seed tried here.

RUNS = 200
SEEDS = [0, 1, 2]


def _position_error(run):
    return np.hypot(run.error[..., 0], run.error[..., 1])  # (N, T+1)


def _nees_per_step(run):
    """Average NEES over the runs at each step: (T+1,), chi²(3 N) / N if the filter is honest."""
    return run.nees.mean(axis=0)


def _average_nis(run):
    values = run.nis[~np.isnan(run.nis)]
    return float(values.mean()), values.size


@functools.cache
def _default_case(seed):
    return run_localizer(simulate(seed=seed, runs=RUNS))


@functools.cache
def _noisy_case(seed):
    q_std, r_std = 3 * np.asarray(DEFAULT_Q_STD), 3 * np.asarray(DEFAULT_R_STD)
    return run_localizer(simulate(seed=seed, runs=RUNS, q_std=q_std, r_std=r_std))


@functools.cache
def _bad_init_case(seed, Q_scale):
    scn = simulate(seed=seed, runs=RUNS, bad_init=True)
    return run_localizer(scn, Q=scn.Q * Q_scale)


@pytest.mark.parametrize("seed", SEEDS)
def test_1_true_noise_nis_is_consistent(seed):
    # measured: 1.985 … 2.009 against (1.979, 2.022)
    run = _default_case(seed)
    average, n = _average_nis(run)
    assert verdict(average, 2, n) == "consistent"


@pytest.mark.parametrize("seed", SEEDS)
def test_1_true_noise_nees_is_consistent_step_by_step(seed):
    # measured: 94-98 % of the 121 steps inside the 95 % band of a 200-run average, median 2.96 … 3.03
    run = _default_case(seed)
    low, high = chi2_bounds(3, RUNS)
    per_step = _nees_per_step(run)
    assert np.mean((per_step >= low) & (per_step <= high)) >= 0.9
    assert low <= np.median(per_step) <= high


@pytest.mark.parametrize("seed", SEEDS)
def test_1_true_noise_final_position_error_is_small(seed):
    # measured: median 0.068 … 0.076 m
    run = _default_case(seed)
    assert np.median(_position_error(run)[:, -1]) < 0.15


@pytest.mark.parametrize("seed", SEEDS)
def test_2_three_times_the_noise_is_still_nearly_consistent(seed):
    # Measured: per-step NEES median 3.04 … 3.14 (band 2.67 … 3.35); NIS average 2.003 … 2.028.
    # The strict 95 % NIS test over ~16 000 sightings flags seeds 2 and 3 (2.027, 2.028 > 2.022):
    # at this noise the linearization leaves the EKF ~1 % over-confident. We check the NIS to 2 %.
    run = _noisy_case(seed)
    low, high = chi2_bounds(3, RUNS)
    assert low <= np.median(_nees_per_step(run)) <= high
    average, _ = _average_nis(run)
    assert abs(average / 2.0 - 1.0) < 0.02


@pytest.mark.parametrize("seed", SEEDS)
def test_2_three_times_the_noise_degrades_gracefully(seed):
    # Measured: median error after step 20 is 0.224-0.226 m vs 0.073-0.074 m (×3.0, like the noise);
    # 95th percentile of the final error 0.52 … 0.71 m.
    noisy, default = _position_error(_noisy_case(seed)), _position_error(_default_case(seed))
    ratio = np.median(noisy[:, 20:]) / np.median(default[:, 20:])
    assert 2.0 < ratio < 4.0
    assert np.percentile(noisy[:, -1], 95) < 1.0


@pytest.mark.parametrize("seed", SEEDS)
def test_3_bad_init_with_true_Q_is_over_confident(seed):
    # measured: median NEES over steps 0-19 is 72.7 … 77.3, against an upper bound of 3.35
    run = _bad_init_case(seed, Q_scale=1.0)
    _, high = chi2_bounds(3, RUNS)
    assert np.median(run.nees[:, :20]) > 10 * high
    average, n = _average_nis(run)
    assert verdict(average, 2, n) == "over-confident"


@pytest.mark.parametrize("seed", SEEDS)
def test_3_bad_init_with_true_Q_is_slow_to_recover(seed):
    # measured: median position error at step 10 is 0.465 … 0.479 m
    run = _bad_init_case(seed, Q_scale=1.0)
    assert np.median(_position_error(run)[:, 10]) > 0.3


@pytest.mark.parametrize("seed", SEEDS)
def test_4_bad_init_with_ten_times_Q_is_rescued_quickly(seed):
    # measured: median position error at step 6 is 0.080 … 0.094 m (0.72 m with the true Q)
    run = _bad_init_case(seed, Q_scale=10.0)
    assert np.median(_position_error(run)[:, 6]) < 0.2


@pytest.mark.parametrize("seed", SEEDS)
def test_4_bad_init_with_ten_times_Q_has_honest_early_nees(seed):
    # measured: median NEES over steps 0-19 is 1.95 … 2.08, the median of chi²(3) being 2.37
    # (and 72.7 … 77.3 with the true Q)
    run = _bad_init_case(seed, Q_scale=10.0)
    _, high = chi2_bounds(3, RUNS)
    assert 1.0 < np.median(run.nees[:, :20]) < high
