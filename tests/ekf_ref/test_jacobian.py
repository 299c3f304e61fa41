"""Analytic Jacobians against central differences, including across the ±π seam."""

import numpy as np
import pytest

from ekf_ref import fd_jacobian, range_bearing_H, range_bearing_h, unicycle_F, unicycle_f, wrap_angle
from ekf_ref.jacobian import FD_EPS

N_RANDOM = 300
# Central-difference error at ε = 1e-5 is ~1e-10 (truncation) + ~1e-11 (rounding) for these models.
FD_ATOL = 1e-6


def _random_poses(rng, n):
    return np.column_stack([rng.uniform(-20, 20, n), rng.uniform(-20, 20, n), rng.uniform(-np.pi, np.pi, n)])


def _landmark_at(pose, distance, bearing):
    """The landmark seen at ``distance`` and ``bearing`` (relative to the heading) from ``pose``."""
    a = pose[2] + bearing
    return pose[:2] + distance * np.array([np.cos(a), np.sin(a)])


def test_unicycle_F_matches_fd_at_random_poses_and_controls():
    rng = np.random.default_rng(101)
    for x, v, w in zip(
        _random_poses(rng, N_RANDOM), rng.uniform(-3, 3, N_RANDOM), rng.uniform(-1, 1, N_RANDOM), strict=True
    ):
        u = np.array([v, w])
        fd = fd_jacobian(lambda s, u=u: unicycle_f(s, u), x)
        np.testing.assert_allclose(unicycle_F(x, u), fd, atol=FD_ATOL)


def test_unicycle_F_matches_fd_when_the_new_heading_is_within_1e_6_of_pi():
    rng = np.random.default_rng(102)
    for _ in range(N_RANDOM):
        w = rng.uniform(-1, 1)
        target = rng.choice([np.pi, -np.pi]) + rng.uniform(-1e-6, 1e-6)
        x = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), wrap_angle(target - w)])
        u = np.array([rng.uniform(-2, 2), w])
        fd = fd_jacobian(lambda s, u=u: unicycle_f(s, u), x)
        np.testing.assert_allclose(unicycle_F(x, u), fd, atol=FD_ATOL)


def test_range_bearing_H_matches_fd_at_random_poses_and_landmarks():
    rng = np.random.default_rng(103)
    for x in _random_poses(rng, N_RANDOM):
        lm = _landmark_at(x, rng.uniform(0.5, 30), rng.uniform(-np.pi, np.pi))
        fd = fd_jacobian(lambda s, lm=lm: range_bearing_h(s, lm), x)
        np.testing.assert_allclose(range_bearing_H(x, lm), fd, atol=FD_ATOL)


@pytest.mark.parametrize("width", [1e-3, 1e-6])
def test_range_bearing_H_matches_fd_when_the_bearing_is_near_pi(width):
    # landmark (almost) straight behind the robot: the bearing sits within `width` of ±π
    rng = np.random.default_rng(104)
    for x in _random_poses(rng, N_RANDOM):
        bearing = rng.choice([np.pi, -np.pi]) + rng.uniform(-width, width)
        lm = _landmark_at(x, rng.uniform(0.5, 30), bearing)
        fd = fd_jacobian(lambda s, lm=lm: range_bearing_h(s, lm), x)
        np.testing.assert_allclose(range_bearing_H(x, lm), fd, atol=FD_ATOL)


def test_range_bearing_H_matches_fd_when_the_heading_is_within_1e_6_of_pi():
    rng = np.random.default_rng(105)
    for _ in range(N_RANDOM):
        heading = rng.choice([np.pi, -np.pi]) + rng.uniform(-1e-6, 1e-6)
        x = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), wrap_angle(heading)])
        lm = _landmark_at(x, rng.uniform(0.5, 30), rng.uniform(-np.pi, np.pi))
        fd = fd_jacobian(lambda s, lm=lm: range_bearing_h(s, lm), x)
        np.testing.assert_allclose(range_bearing_H(x, lm), fd, atol=FD_ATOL)


def _pose_with_bearing_on_the_seam():
    """A pose whose bearing to the landmark is π - ε/10: a ±ε nudge of θ crosses the ±π seam."""
    x = np.array([1.0, 2.0, 0.4])
    return x, _landmark_at(x, 4.0, np.pi - FD_EPS / 10)


def test_unwrapped_central_difference_is_wrong_across_the_seam():
    x, lm = _pose_with_bearing_on_the_seam()
    plain = fd_jacobian(lambda s: range_bearing_h(s, lm), x, angle_outputs=())
    # the bearing jumps by 2π between the two evaluations: slope ≈ 2π / 2ε instead of -1
    assert abs(plain[1, 2]) > 1e5
    assert plain[1, 2] == pytest.approx(-1.0 + 2 * np.pi / (2 * FD_EPS), rel=1e-3)


def test_wrapped_central_difference_is_right_across_the_seam():
    x, lm = _pose_with_bearing_on_the_seam()
    for angle_outputs in ("auto", [1]):
        wrapped = fd_jacobian(lambda s: range_bearing_h(s, lm), x, angle_outputs=angle_outputs)
        np.testing.assert_allclose(wrapped, range_bearing_H(x, lm), atol=FD_ATOL)
        assert wrapped[1, 2] == pytest.approx(-1.0, abs=FD_ATOL)


def test_fd_jacobian_of_a_linear_map_is_the_matrix():
    A = np.array([[1.0, -2.0, 0.5], [3.0, 0.0, 4.0]])
    np.testing.assert_allclose(fd_jacobian(lambda s: A @ s, np.array([0.3, -1.0, 2.0])), A, atol=1e-9)


def test_fd_jacobian_of_a_scalar_function_is_a_row():
    # f(x) = x0² x1 + sin x2: gradient [2 x0 x1, x0², cos x2]
    x = np.array([1.5, -2.0, 0.7])
    J = fd_jacobian(lambda s: s[0] ** 2 * s[1] + np.sin(s[2]), x)
    assert J.shape == (1, 3)
    np.testing.assert_allclose(J, [[2 * 1.5 * -2.0, 1.5**2, np.cos(0.7)]], atol=1e-8)


@pytest.mark.parametrize("eps", [0.0, -1e-5, np.inf, np.nan, [1e-5]])
def test_fd_jacobian_rejects_a_bad_step(eps):
    with pytest.raises(ValueError, match="eps: expected a finite step > 0"):
        fd_jacobian(np.sin, np.array([0.1]), eps=eps)


def test_fd_jacobian_rejects_angle_indices_out_of_range():
    with pytest.raises(ValueError, match=r"angle_outputs: indices \[2\] out of range for 2 outputs"):
        fd_jacobian(lambda s: s[:2], np.zeros(3), angle_outputs=[2])


def test_fd_jacobian_rejects_a_matrix_valued_function():
    with pytest.raises(ValueError, match=r"fun: expected it to return a vector \(m,\), got shape \(2, 2\)"):
        fd_jacobian(lambda s: np.eye(2), np.zeros(2))
