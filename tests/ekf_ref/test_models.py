"""Motion and measurement models against the lesson's worked numbers and closed forms."""

import numpy as np
import pytest
from scipy.integrate import quad_vec

from ekf_ref import (
    cv_F,
    cv_H,
    cv_Q,
    fd_jacobian,
    range_bearing_H,
    range_bearing_h,
    range_bearing_H_multi,
    range_bearing_h_multi,
    range_to,
    unicycle_F,
    unicycle_f,
)

# --- chapter 0: the range table, landmark at the origin, robot on the line y = 3 ------------------


@pytest.mark.parametrize(
    ("x", "expected"),
    [(0, 3.00), (1, 3.16), (2, 3.61), (3, 4.24), (10, 10.44)],
)
def test_range_table_of_chapter_0(x, expected):
    assert round(float(range_to(x, 3.0)), 2) == expected


def test_range_table_slope_column_is_the_difference_of_the_printed_rows():
    # The lesson subtracts the 2-decimal rows it prints (3.61 - 3.16 = 0.45); the unrounded
    # differences are 0.162, 0.443, 0.637, which would print as 0.16, 0.44, 0.64.
    printed = np.round(range_to(np.array([0.0, 1.0, 2.0, 3.0]), 3.0), 2)
    np.testing.assert_allclose(np.diff(printed), [0.16, 0.45, 0.63], atol=1e-12)


def test_range_slope_at_x_10_is_almost_one():
    # The "≈ +0.96 (almost 1:1 now)" of row (10, 3) is the slope there, x / r = 10 / sqrt(109) = 0.958;
    # the one-metre difference r(10) - r(9) is 0.953 and would print as 0.95.
    slope = fd_jacobian(lambda x: range_to(x[0], 3.0), np.array([10.0]))[0, 0]
    assert round(slope, 2) == 0.96
    assert slope == pytest.approx(10.0 / np.sqrt(109.0), abs=1e-9)


def test_range_to_accepts_a_landmark_away_from_the_origin():
    assert float(range_to(4.0, 7.0, landmark=(1.0, 3.0))) == pytest.approx(5.0)


# --- chapter 0: the tangent at x0 = 3 -------------------------------------------------------------


def _r_on_line(x):
    return range_to(x[0], 3.0)


def test_tangent_at_x0_3_has_range_4_243_and_slope_0_707():
    x0 = np.array([3.0])
    slope = fd_jacobian(_r_on_line, x0)[0, 0]
    assert round(float(_r_on_line(x0)), 3) == 4.243
    assert round(slope, 3) == 0.707  # closed form 3 / sqrt(18)


def test_tangent_is_good_near_x0_and_poor_far_from_it():
    x0 = np.array([3.0])
    r0 = float(_r_on_line(x0))
    slope = fd_jacobian(_r_on_line, x0)[0, 0]
    near_tangent, near_truth = r0 + slope * 0.1, float(range_to(3.1, 3.0))
    far_tangent, far_truth = r0 + slope * 5.0, float(range_to(8.0, 3.0))
    # The lesson prints 4.314 for both, adding the rounded 4.243 + 0.0707; unrounded, the tangent
    # gives 4.3134 and the truth is 4.3139: they agree to within 0.001 m.
    assert round(near_truth, 3) == 4.314
    assert abs(near_tangent - near_truth) < 1e-3
    assert round(far_tangent, 2) == 7.78
    assert round(far_truth, 2) == 8.54


# --- chapter 3: the unicycle predict at (2, 1) facing 30° -----------------------------------------


def test_unicycle_predict_of_the_lesson():
    x = np.array([2.0, 1.0, np.deg2rad(30.0)])
    out = unicycle_f(x, [1.0, 0.0])
    np.testing.assert_allclose(out[:2].round(3), [2.866, 1.5])
    assert out[2] == pytest.approx(np.deg2rad(30.0))


def test_unicycle_F_of_the_lesson():
    F = unicycle_F([2.0, 1.0, np.deg2rad(30.0)], [1.0, 0.0])
    expected = np.eye(3)
    expected[0, 2] = -0.5
    expected[1, 2] = np.sqrt(3) / 2  # 0.866
    np.testing.assert_allclose(F, expected, atol=1e-12)
    assert round(F[1, 2], 3) == 0.866


def test_unicycle_turn_is_applied_after_driving_and_heading_is_wrapped():
    out = unicycle_f([0.0, 0.0, np.pi - 0.1], [2.0, 0.3])
    np.testing.assert_allclose(out[:2], [2.0 * np.cos(np.pi - 0.1), 2.0 * np.sin(np.pi - 0.1)])
    assert out[2] == pytest.approx(-np.pi + 0.2)


def test_unicycle_accepts_a_stack_of_poses():
    xs = np.array([[2.0, 1.0, 0.5], [0.0, -1.0, -2.0]])
    u = [0.7, 0.1]
    np.testing.assert_allclose(unicycle_f(xs, u), [unicycle_f(x, u) for x in xs])
    np.testing.assert_allclose(unicycle_F(xs, u), [unicycle_F(x, u) for x in xs])


# --- chapter 4: the range-bearing update at (2, 1, 0.3), landmark (5, 5) ----------------------------

POSE = np.array([2.0, 1.0, 0.3])
LANDMARK = np.array([5.0, 5.0])


def test_range_bearing_of_the_lesson():
    r, phi = range_bearing_h(POSE, LANDMARK)
    assert r == pytest.approx(5.0)  # a 3-4-5 triangle
    assert round(phi, 3) == 0.627  # atan2(4, 3) - 0.3


def test_range_bearing_H_of_the_lesson():
    H = range_bearing_H(POSE, LANDMARK)
    np.testing.assert_allclose(H.round(3), [[-0.600, -0.800, 0.0], [0.160, -0.120, -1.000]])


def test_finite_difference_of_the_lesson():
    # nudge x from 2 to 2.001: the range shrinks by 0.6 mm
    r_nudged = range_bearing_h(POSE + [0.001, 0.0, 0.0], LANDMARK)[0]
    assert round(r_nudged, 6) == 4.999400
    assert round((round(r_nudged, 6) - 5.0) / 0.001, 3) == -0.600


def test_bearing_is_wrapped_into_minus_pi_pi():
    # landmark straight behind a robot facing +x, slightly to its right: bearing just above -π
    _, phi = range_bearing_h([0.0, 0.0, 0.0], [-1.0, -1e-3])
    assert phi == pytest.approx(-np.pi + 1e-3, abs=1e-9)
    # and turning the robot by 2π changes nothing
    _, phi_turned = range_bearing_h([0.0, 0.0, 2 * np.pi], [-1.0, -1e-3])
    assert phi_turned == pytest.approx(phi, abs=1e-12)


def test_range_bearing_accepts_a_stack_of_poses():
    xs = np.array([[2.0, 1.0, 0.3], [-1.0, 4.0, 3.0], [9.0, 9.0, -1.0]])
    np.testing.assert_allclose(range_bearing_h(xs, LANDMARK), [range_bearing_h(x, LANDMARK) for x in xs])
    np.testing.assert_allclose(range_bearing_H(xs, LANDMARK), [range_bearing_H(x, LANDMARK) for x in xs])


# --- several landmarks at once ------------------------------------------------------------------


def test_stacked_h_is_the_per_landmark_h_in_order():
    lms = np.array([[5.0, 5.0], [-3.0, 2.0], [0.5, -7.0]])
    expected = np.concatenate([range_bearing_h(POSE, lm) for lm in lms])
    np.testing.assert_array_equal(range_bearing_h_multi(POSE, lms), expected)
    assert expected.shape == (6,)


def test_stacked_H_is_the_per_landmark_H_two_rows_each():
    lms = np.array([[5.0, 5.0], [-3.0, 2.0], [0.5, -7.0]])
    expected = np.vstack([range_bearing_H(POSE, lm) for lm in lms])
    np.testing.assert_array_equal(range_bearing_H_multi(POSE, lms), expected)
    assert expected.shape == (6, 3)


def test_stacked_models_take_a_single_landmark_as_one_row():
    np.testing.assert_array_equal(range_bearing_h_multi(POSE, LANDMARK), range_bearing_h(POSE, LANDMARK))
    np.testing.assert_array_equal(range_bearing_H_multi(POSE, LANDMARK), range_bearing_H(POSE, LANDMARK))


# --- chapter 1: the linear constant-velocity model ---------------------------------------------


def test_cv_F_one_dimension():
    np.testing.assert_array_equal(cv_F(0.5), [[1.0, 0.5], [0.0, 1.0]])


def test_cv_F_two_dimensions_orders_positions_then_velocities():
    dt = 0.1
    expected = np.array(
        [
            [1.0, 0.0, dt, 0.0],
            [0.0, 1.0, 0.0, dt],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    np.testing.assert_array_equal(cv_F(dt, dims=2), expected)


def test_cv_H_measures_positions_only():
    np.testing.assert_array_equal(cv_H(), [[1.0, 0.0]])
    np.testing.assert_array_equal(cv_H(2), [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


def test_cv_Q_closed_form():
    dt, q = 0.2, 3.0
    expected = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    np.testing.assert_allclose(cv_Q(dt, q), expected, rtol=1e-14)


def test_cv_Q_is_the_integral_of_white_acceleration_through_the_dynamics():
    # Q = ∫₀^dt Φ(s) G q Gᵀ Φ(s)ᵀ ds with Φ(s) = [[1, s], [0, 1]] and G = [0, 1]ᵀ, per axis
    dt, q = 0.7, 2.5

    def integrand(s):
        g = np.array([s, 1.0])  # Φ(s) G
        return q * np.outer(g, g)

    per_axis, _ = quad_vec(integrand, 0.0, dt)
    expected = np.kron(per_axis, np.eye(2))
    np.testing.assert_allclose(cv_Q(dt, q, dims=2), expected, rtol=1e-10)


@pytest.mark.parametrize("dt", [0.0, -1.0, np.inf, np.nan])
def test_cv_models_reject_a_bad_time_step(dt):
    with pytest.raises(ValueError, match="dt: expected a finite time step > 0"):
        cv_F(dt)
    with pytest.raises(ValueError, match="dt: expected a finite time step > 0"):
        cv_Q(dt, 1.0)


def test_cv_Q_rejects_a_negative_spectral_density():
    with pytest.raises(ValueError, match="q: expected a finite spectral density >= 0"):
        cv_Q(0.1, -1.0)


# --- one pose (math on floats) against a stack (numpy) ---------------------------------------------

# math and numpy's vectorized loops may round the last bit of atan2 differently
ONE_POSE_ATOL = 1e-14


def _poses_and_controls(seed, count=200):
    rng = np.random.default_rng(seed)
    xs = np.column_stack(
        [rng.uniform(-10, 10, count), rng.uniform(-10, 10, count), rng.uniform(-4, 4, count)]
    )
    us = np.column_stack([rng.uniform(0, 2, count), rng.uniform(-1, 1, count)])
    return xs, us


@pytest.mark.parametrize("model", [unicycle_f, unicycle_F])
def test_motion_model_of_one_pose_matches_the_stacked_computation(model):
    xs, us = _poses_and_controls(21)
    stacked = model(xs, us)
    one_by_one = np.array([model(x, u) for x, u in zip(xs, us, strict=True)])
    np.testing.assert_allclose(one_by_one, stacked, rtol=0, atol=ONE_POSE_ATOL)


@pytest.mark.parametrize("model", [range_bearing_h, range_bearing_H])
def test_measurement_model_of_one_pose_matches_the_stacked_computation(model):
    xs, _ = _poses_and_controls(22)
    stacked = model(xs, LANDMARK)
    one_by_one = np.array([model(x, LANDMARK) for x in xs])
    np.testing.assert_allclose(one_by_one, stacked, rtol=0, atol=ONE_POSE_ATOL)


@pytest.mark.parametrize(
    "call",
    [
        lambda x: unicycle_f(x, [1.0, 0.1]),
        lambda x: unicycle_F(x, [1.0, 0.1]),
        lambda x: range_bearing_h(x, LANDMARK),
        lambda x: range_bearing_H(x, LANDMARK),
    ],
)
def test_lists_and_integer_poses_give_the_float_array_result(call):
    expected = call(np.array([2.0, 1.0, 0.0]))
    np.testing.assert_array_equal(call([2.0, 1.0, 0.0]), expected)
    np.testing.assert_array_equal(call(np.array([2, 1, 0])), expected)


def test_models_return_fresh_arrays():
    F = unicycle_F(POSE, [1.0, 0.2])
    F[0, 0] = 99.0  # must not leak into the next call (the identity is cached read-only)
    assert unicycle_F(POSE, [1.0, 0.2])[0, 0] == 1.0
