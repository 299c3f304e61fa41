"""wrap_angle: every angular residual in the course goes through it."""

import math

import numpy as np
import pytest

from ekf_ref import wrap_angle


@pytest.mark.parametrize("a", [np.pi, -np.pi, 3 * np.pi, -3 * np.pi])
def test_odd_multiples_of_pi_wrap_to_plus_pi(a):
    assert wrap_angle(a) == np.pi


def test_scalar_in_gives_python_float_out():
    assert isinstance(wrap_angle(0.5), float)


def test_input_just_above_pi_wraps_to_plus_pi_not_minus_pi():
    # np.mod rounds the tiny negative argument π - a up to 2π here; the result must stay in (-π, π].
    assert wrap_angle(np.nextafter(np.pi, 4.0)) == np.pi
    assert wrap_angle(np.array([np.nextafter(np.pi, 4.0)]))[0] == np.pi


def test_array_keeps_its_shape_and_wraps_elementwise():
    a = np.array([[0.0, 2 * np.pi + 0.25], [-2 * np.pi - 0.25, 7 * np.pi]])
    out = wrap_angle(a)
    assert out.shape == (2, 2)
    np.testing.assert_allclose(out, [[0.0, 0.25], [-0.25, np.pi]], atol=1e-12)


def test_values_inside_the_interval_are_unchanged():
    a = np.linspace(-np.pi + 1e-9, np.pi, 1001)
    np.testing.assert_allclose(wrap_angle(a), a, rtol=0, atol=1e-15)


def test_range_is_half_open_minus_pi_to_pi_for_random_values():
    rng = np.random.default_rng(20240501)
    a = np.concatenate(
        [
            rng.uniform(-1e3, 1e3, 100_000),
            # multiples of π and their float neighbours, where the boundary is decided
            np.pi * np.arange(-41, 42),
            np.nextafter(np.pi * np.arange(-41, 42), np.inf),
            np.nextafter(np.pi * np.arange(-41, 42), -np.inf),
        ]
    )
    w = wrap_angle(a)
    assert np.all(w > -np.pi)
    assert np.all(w <= np.pi)


def test_result_differs_from_input_by_a_multiple_of_two_pi():
    rng = np.random.default_rng(3)
    a = rng.uniform(-50, 50, 10_000)
    turns = (a - wrap_angle(a)) / (2 * np.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)


def test_matches_atan2_of_sin_cos_away_from_the_boundary():
    rng = np.random.default_rng(11)
    a = rng.uniform(-100, 100, 10_000)
    reference = np.array([math.atan2(math.sin(v), math.cos(v)) for v in a])
    away = np.abs(np.abs(reference) - np.pi) > 1e-6
    assert away.sum() > 9_900
    np.testing.assert_allclose(wrap_angle(a)[away], reference[away], atol=1e-12)


def test_float_path_matches_the_array_path_bit_for_bit():
    # One Python float is wrapped with math and %, an array with np.mod: they must agree exactly,
    # at the boundary cases too.
    rng = np.random.default_rng(8)
    a = np.concatenate(
        [
            rng.uniform(-1e3, 1e3, 20_000),
            np.pi * np.arange(-41, 42),
            np.nextafter(np.pi * np.arange(-41, 42), np.inf),
            np.nextafter(np.pi * np.arange(-41, 42), -np.inf),
        ]
    )
    one_by_one = np.array([wrap_angle(v) for v in a.tolist()])
    np.testing.assert_array_equal(one_by_one, wrap_angle(a))


def test_numpy_scalar_in_gives_python_float_out():
    out = wrap_angle(np.float64(3 * np.pi))
    assert type(out) is float
    assert out == np.pi


def test_non_finite_float_wraps_to_nan_like_the_array_path():
    assert math.isnan(wrap_angle(math.nan))
    with np.errstate(invalid="ignore"):
        assert np.isnan(wrap_angle(np.array([np.inf]))[0])
    assert math.isnan(wrap_angle(math.inf))
