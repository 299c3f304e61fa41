"""Chapter 3's checks: tangent and max_step_within pass right answers and name each slip."""

import math

import numpy as np
import pytest
from check_helpers import every_case, fails, passes_everywhere

from autograder.checks.linearization import (
    check_max_step_within,
    check_tangent,
    gap,
    reference_max_step,
    reference_tangent,
)

SEEDS = range(60)


# --- right answers, written independently of the check -----------------------------------------------


def tangent_chain_rule(x0, y=3.0):
    r = math.sqrt(x0**2 + y**2)
    return r, x0 / r


def tangent_central_difference(x0, y=3.0):
    h = 1e-5
    return math.hypot(x0, y), (math.hypot(x0 + h, y) - math.hypot(x0 - h, y)) / (2 * h)


def max_step_closed_form(x0, tol=0.05, y=3.0):
    # gap(d) = tol ⇔ (1 − s²) d² − 2 s tol d − (2 r0 tol + tol²) = 0 with s = x0 / r0: the positive root.
    r0 = math.hypot(x0, y)
    s = x0 / r0
    a, b, c = 1 - s * s, -2 * s * tol, -(2 * r0 * tol + tol * tol)
    return (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)


def max_step_bisection(x0, tol=0.05, y=3.0):
    r0, s = math.hypot(x0, y), x0 / math.hypot(x0, y)

    def err(d):
        return math.hypot(x0 + d, y) - (r0 + s * d)

    lo, hi = 0.0, 1.0
    while err(hi) <= tol:
        lo, hi = hi, 2 * hi
    while hi - lo > 1e-9:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if err(mid) <= tol else (lo, mid)
    return lo


def max_step_scan(x0, tol=0.05, y=3.0):
    d = np.arange(0.0, 100.0, 5e-4)
    ok = np.abs(np.hypot(x0 + d, y) - (np.hypot(x0, y) + x0 / np.hypot(x0, y) * d)) <= tol
    return float(d[np.argmin(ok) - 1])


def test_reference_tangent_reproduces_the_lesson():
    value, slope = reference_tangent(3.0)
    assert round(value, 3) == 4.243 and round(slope, 3) == 0.707


def test_lesson_numbers_near_and_far_from_the_anchor():
    assert round(gap(3.0, 0.1), 3) == 0.001 and gap(3.0, 0.1) < 1e-3
    assert round(float(np.hypot(8.0, 3.0)) - gap(3.0, 5.0), 2) == 7.78
    assert round(gap(3.0, 5.0), 2) == 0.77  # the lesson's "off by 0.76" subtracts the rounded 8.54 - 7.78


def test_reference_max_step_agrees_with_the_closed_form():
    def agrees(seed):
        rng = np.random.default_rng(seed)
        x0, tol, y = rng.uniform(-10, 10), rng.uniform(0.005, 0.5), rng.choice([-1, 1]) * rng.uniform(0.5, 6)
        assert reference_max_step(x0, tol, y) == pytest.approx(max_step_closed_form(x0, tol, y), abs=1e-9)

    every_case(range(200), agrees)


def test_reach_is_shortest_beside_the_beacon_where_the_curve_bends_most():
    assert reference_max_step(0.0) == pytest.approx(math.sqrt(3.05**2 - 9), abs=1e-12)  # √(d² + 9) − 3 = 0.05
    assert reference_max_step(0.0) < reference_max_step(3.0) < reference_max_step(10.0)


def test_tangent_passes_right_answers():
    passes_everywhere(
        check_tangent,
        [tangent_chain_rule, tangent_central_difference],
        SEEDS,
        "✓ tangent(3.0) = (4.243, 0.707)",
    )


def test_max_step_passes_right_answers():
    passes_everywhere(
        check_max_step_within,
        [max_step_closed_form, max_step_bisection, max_step_scan],
        SEEDS,
        "✓ max_step_within(3.0) = 0.997 m",
    )


def _fails(check, fn, *fragments, seed=0):
    """These tests run each check at seed 0 unless they say otherwise."""
    return fails(check, fn, *fragments, seed=seed)


# --- tangent slips --------------------------------------------------------------------------------------


def _tangent_with_slope(slope):
    def tangent(x0, y=3.0):
        return math.hypot(x0, y), slope(x0, y, math.hypot(x0, y))

    return tangent


@pytest.mark.parametrize(
    ("slope", "fragment"),
    [
        (lambda x0, y, r: 2 * x0, "slope of x² + y² without the square root"),
        (lambda x0, y, r: x0 / (2 * r), "cancels the 2"),
        (lambda x0, y, r: 1 / (2 * r), "without the inner derivative"),
        (lambda x0, y, r: x0 / r**2, "divide by r, not r²"),
        (lambda x0, y, r: y / r, "slope with respect to y"),
        (lambda x0, y, r: abs(x0) / r, "sign is lost for negative x0"),
        (lambda x0, y, r: -x0 / r, "sign is flipped"),
        (lambda x0, y, r: math.hypot(x0 + 1, y) - r, "change over a whole metre"),
        (lambda x0, y, r: r - math.hypot(x0 - 1, y), "metre before x0"),
        (lambda x0, y, r: x0 / math.hypot(x0, 3.0), "use the y argument"),
        (lambda x0, y, r: (math.hypot(x0 + 1e-3, y) - r) / 1e-3, "a finite difference?"),
    ],
)
def test_tangent_names_a_wrong_slope(slope, fragment):
    _fails(check_tangent, _tangent_with_slope(slope), fragment)


def test_tangent_swapped_pair_is_named():
    _fails(check_tangent, lambda x0, y=3.0: tangent_chain_rule(x0, y)[::-1], "swapped")


def test_tangent_squared_value_is_named():
    _fails(check_tangent, lambda x0, y=3.0: (x0**2 + y**2, tangent_chain_rule(x0, y)[1]), "squared distance")


def test_tangent_returning_a_function_is_told_to_return_the_pair():
    def tangent(x0, y=3.0):
        r, s = tangent_chain_rule(x0, y)
        return lambda x: r + s * (x - x0)

    _fails(check_tangent, tangent, "returned a function")


def test_tangent_with_a_wrong_default_is_named():
    _fails(check_tangent, lambda x0, y=1.0: tangent_chain_rule(x0, y), "the default must be y = 3.0")


def test_tangent_without_a_default_says_what_went_wrong():
    _fails(check_tangent, lambda x0, y: tangent_chain_rule(x0, y), "missing 1 required positional argument")


# --- max_step slips --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (lambda x0, tol=0.05, y=3.0: x0 + max_step_closed_form(x0, tol, y), "the position x0 + d"),
        (lambda x0, tol=0.05, y=3.0: max_step_closed_form(-x0, tol, y), "the reach to the left"),
        (
            lambda x0, tol=0.05, y=3.0: min(
                max_step_closed_form(x0, tol, y), max_step_closed_form(-x0, tol, y)
            ),
            "the smaller of the two sides",
        ),
        (lambda x0, tol=0.05, y=3.0: max_step_closed_form(x0, 0.05, y), "tol argument is ignored"),
        (lambda x0, tol=0.05, y=3.0: max_step_closed_form(x0, tol, 3.0), "y argument is ignored"),
        (
            lambda x0, tol=0.05, y=3.0: math.sqrt(2 * tol * math.hypot(x0, y) ** 3 / y**2),
            "quadratic estimate",
        ),
        (
            lambda x0, tol=0.05, y=3.0: -max_step_closed_form(x0, tol, y),
            "d must be ≥ 0: it is a distance, the step to the right",
        ),
        (lambda x0, tol=0.05, y=3.0: round(max_step_closed_form(x0, tol, y), 1), "search finer"),
    ],
)
def test_max_step_names_the_slip(bug, fragment):
    every_case(range(10), lambda seed: _fails(check_max_step_within, bug, fragment, seed=seed))


def test_max_step_counting_the_change_in_range_is_named():
    def range_change(x0, tol=0.05, y=3.0):
        d = np.linspace(0, 200, 2_000_001)
        moved = np.abs(np.hypot(x0 + d, y) - math.hypot(x0, y)) > tol
        return float(d[np.argmax(moved)])

    _fails(check_max_step_within, range_change, "the range itself changes by tol")


def test_max_step_relative_gap_is_named():
    def relative(x0, tol=0.05, y=3.0):
        d = np.arange(0, 200, 1e-4)
        bad = gap(x0, d, y) / np.hypot(x0 + d, y) > tol
        return float(d[np.argmax(bad)]) if bad.any() else 200.0

    _fails(check_max_step_within, relative, "relative to the range")


def test_max_step_with_wrong_defaults_is_named():
    _fails(
        check_max_step_within,
        lambda x0, tol=0.1, y=3.0: max_step_closed_form(x0, tol, y),
        "the defaults must be",
    )


def test_max_step_returning_an_array_is_a_shape_error():
    _fails(check_max_step_within, lambda x0, tol=0.05, y=3.0: np.array([1.0, 2.0]), "expected ()")


def max_step_scan_capped(x0, tol=0.05, y=3.0):
    """Scans d over [0, 10] m only."""
    r0, slope = tangent_chain_rule(x0, y)
    d = np.linspace(0.0, 10.0, 200001)
    gap = np.abs(np.hypot(x0 + d, y) - (r0 + slope * d))
    return float(d[gap <= tol].max())


def test_max_step_catches_a_search_that_stops_at_10_m():
    _fails(check_max_step_within, max_step_scan_capped, "x0 = 20")


def tangent_sin_arctan(x0, y=3.0):
    """Right for y > 0 only: sin(arctan(x0 / y)) carries the sign of y."""
    return math.hypot(x0, y), math.sin(math.atan(x0 / y))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_tangent_names_a_slope_whose_sign_follows_y(seed):
    _fails(check_tangent, tangent_sin_arctan, "the sign follows y", seed=seed)


# --- issue 20: one precision policy, and messages that are true ------------------------------------------


def tangent_float32(x0, y=3.0):
    r = np.float32(np.hypot(x0, y))
    return r, np.float32(x0) / r


@pytest.mark.parametrize("seed", range(5))
def test_tangent_accepts_a_right_answer_in_single_precision(seed, capsys):
    # computed in float32 throughout: the course accepts a right answer to single precision
    check_tangent(tangent_float32, seed=seed)
    assert "✓ tangent(3.0) = (4.243, 0.707)" in capsys.readouterr().out


def test_tangent_with_the_right_default_is_never_told_the_default_is_wrong(capsys):
    # issue 20: "tangent(3.0) differs from tangent(3.0, 3.0) ... the default must be y = 3.0", said of a
    # float32 answer whose default is 3.0
    check_tangent(lambda x0, y=3.0: np.array(tangent_chain_rule(x0, y), dtype=np.float32))
    assert "default" not in capsys.readouterr().out


def test_tangent_with_a_slightly_wrong_default_shows_digits_that_differ():
    msg = _fails(
        check_tangent, lambda x0, y=3.00001: tangent_chain_rule(x0, y), "the default must be y = 3.0"
    )
    detail = msg.split("\n\n", 1)[1]
    yours, theirs = detail.split("tangent(3.0) returned ", 1)[1].split(", tangent(3.0, 3.0) returned ")
    assert yours != theirs, msg


@pytest.mark.parametrize("seed", range(5))
def test_max_step_accepts_a_right_answer_in_single_precision(seed, capsys):
    check_max_step_within(lambda x0, tol=0.05, y=3.0: np.float32(max_step_closed_form(x0, tol, y)), seed=seed)
    assert "✓ max_step_within(3.0) = 0.997 m" in capsys.readouterr().out
