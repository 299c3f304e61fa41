"""Chapter 0's checks: range_to and slope_column pass right answers and diagnose the usual slips."""

import math

import numpy as np
import pytest
from check_helpers import fails

from autograder.checks.finite_difference import check_slope_column, reference_slope_column
from autograder.checks.models import check_range_to

SEEDS = range(60)


# --- reference answers, written independently of ekf_ref --------------------------------------------


def range_sqrt(x, y):
    return np.sqrt(np.asarray(x, dtype=float) ** 2 + np.asarray(y, dtype=float) ** 2)


def range_power(x, y):
    return (x**2 + y**2) ** 0.5  # plain operators work on numbers and arrays alike


def slope_loop(xs, y):
    out = []
    for i in range(len(xs) - 1):
        out.append((math.hypot(xs[i + 1], y) - math.hypot(xs[i], y)) / (xs[i + 1] - xs[i]))
    return np.array(out)


def slope_diff(xs, y):
    r = np.hypot(xs, y)
    return np.diff(r) / np.diff(xs)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [range_sqrt, range_power, np.hypot])
def test_range_to_passes_right_answers(answer, seed, capsys):
    check_range_to(answer, seed=seed)
    assert "✓ range_to" in capsys.readouterr().out


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [slope_loop, slope_diff])
def test_slope_column_passes_right_answers(answer, seed, capsys):
    check_slope_column(answer, seed=seed)
    assert "✓ slope_column" in capsys.readouterr().out


def test_reference_slope_column_reproduces_the_lesson_to_two_decimals():
    # Unrounded the steps are 0.162, 0.443, 0.637; the lesson's 0.45 and 0.63 subtract printed rows.
    np.testing.assert_allclose(reference_slope_column([0, 1, 2, 3], 3.0), [0.1623, 0.4432, 0.6371], atol=1e-4)


def test_visible_ok_message_quotes_the_table(capsys):
    check_range_to(np.hypot)
    out = capsys.readouterr().out
    assert "3.00, 3.16, 3.61, 4.24, 10.44" in out


# --- range_to bugs ------------------------------------------------------------------------------------


def _fails(check, fn, *fragments, seed=0):
    """These tests run each check at seed 0 unless they say otherwise."""
    return fails(check, fn, *fragments, seed=seed)


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (lambda x, y: x**2 + y**2, "squared distance"),
        (lambda x, y: np.abs(x) + np.abs(y), "|x| + |y|"),
        (lambda x, y: x**2 + y**2**0.5, "Python reads `y**(2**0.5)`"),
        (lambda x, y: (x**2 + y**2) ** 1 / 2, "`** 1/2` means `(** 1) / 2`"),
        (lambda x, y: x + y, "x + y"),
        (lambda x, y: np.abs(x) + 0 * y, "y argument is ignored"),
        (lambda x, y: np.sqrt(np.abs(x**2 - y**2)), "added, not subtracted"),
        (lambda x, y: np.round(np.hypot(x, y), 2), "rounded"),
    ],
)
def test_range_to_diagnoses_a_wrong_formula(bug, fragment):
    _fails(check_range_to, bug, fragment)


def test_range_to_built_on_math_sqrt_is_told_to_use_numpy():
    _fails(check_range_to, lambda x, y: math.sqrt(x**2 + y**2), "whole numpy arrays", "np.sqrt")


def test_range_to_with_an_if_on_the_input_is_told_to_use_numpy():
    def with_if(x, y):
        if x < 0:
            x = -x
        return np.hypot(x, y)

    _fails(check_range_to, with_if, "no `if` or `for`")


def test_range_to_returning_a_list_for_a_number_is_a_shape_error():
    _fails(check_range_to, lambda x, y: [np.hypot(x, y)], "shape (1,), expected ()")


def test_range_to_that_forgets_return_is_told_so():
    _fails(check_range_to, lambda x, y: None, "forget `return`")


def test_range_to_not_implemented_says_so():
    def stub(x, y):
        raise NotImplementedError()

    _fails(check_range_to, stub, "not implemented yet")


def test_range_to_nan_is_reported():
    _fails(check_range_to, lambda x, y: np.hypot(x, y) / 0.0 * 0.0, "NaN")


# --- slope_column bugs --------------------------------------------------------------------------------


def test_slope_column_padded_to_n_values_is_told_to_drop_the_first_row():
    _fails(
        check_slope_column,
        lambda xs, y: np.concatenate([[np.nan], slope_diff(xs, y)]),
        "no value for the first row",
    )


def test_slope_column_with_an_off_by_one_loop_is_told_so():
    _fails(check_slope_column, lambda xs, y: slope_diff(xs, y)[:-1], "off-by-one")


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (lambda xs, y: np.diff(np.hypot(xs, y)), "not divided by the steps"),
        (lambda xs, y: -slope_diff(xs, y), "sign is flipped"),
        (lambda xs, y: np.diff(xs**2 + y**2) / np.diff(xs), "missing its square root"),
        (lambda xs, y: np.diff(np.hypot(xs, y)) / (xs[1] - xs[0]), "divided by the first step only"),
        (lambda xs, y: xs[1:] / np.hypot(xs[1:], y), "local slopes x / r at the later rows"),
        (lambda xs, y: xs[:-1] / np.hypot(xs[:-1], y), "local slopes x / r at the earlier rows"),
        (lambda xs, y: np.round(slope_diff(xs, y), 2), "rounded"),
        (lambda xs, y: np.diff(np.hypot(xs, 3.0)) / np.diff(xs), "random uneven rows"),
    ],
)
def test_slope_column_diagnoses_a_wrong_column(bug, fragment):
    _fails(check_slope_column, bug, fragment)


def test_slope_column_not_divided_by_step_passes_the_unit_table_but_fails_uneven_rows():
    msg = _fails(check_slope_column, lambda xs, y: np.diff(np.hypot(xs, y)), "uneven")
    assert "lesson's table" not in msg


def test_slope_column_returning_a_scalar_is_a_shape_error():
    _fails(check_slope_column, lambda xs, y: 0.5, "shape (), expected (3,)")


def test_range_to_names_an_input_changed_in_place():
    def range_squares_in_place(x, y):
        x = np.asarray(x, dtype=float)
        if x.ndim:
            x **= 2  # writes into the caller's array
            return np.sqrt(x + np.asarray(y) ** 2)
        return math.sqrt(x * x + y * y)

    _fails(check_range_to, range_squares_in_place, "changed its input x in place")
