"""The finite-difference checks (autograder.checks.finite_difference): slope_column, forward_jacobian and
fd_jacobian pass right answers at many seeds and name each slip: steps not divided, one-sided or
wrongly divided differences, an ignored eps, nudges never undone, a transposed result, an integer x."""

import math

import numpy as np
import pytest
from check_helpers import diagnosed, fails, passes_everywhere

from autograder.checks.finite_difference import (
    check_fd_jacobian,
    check_forward_jacobian,
    check_slope_column,
    reference_slope_column,
)

SEEDS = range(60)


# --- reference answers, written independently of ekf_ref --------------------------------------------


def slope_loop(xs, y):
    out = []
    for i in range(len(xs) - 1):
        out.append((math.hypot(xs[i + 1], y) - math.hypot(xs[i], y)) / (xs[i + 1] - xs[i]))
    return np.array(out)


def slope_diff(xs, y):
    r = np.hypot(xs, y)
    return np.diff(r) / np.diff(xs)


def test_slope_column_passes_right_answers():
    passes_everywhere(check_slope_column, [slope_loop, slope_diff], SEEDS, "✓ slope_column")


def test_reference_slope_column_reproduces_the_lesson_to_two_decimals():
    # Unrounded the steps are 0.162, 0.443, 0.637; the lesson's 0.45 and 0.63 subtract printed rows.
    np.testing.assert_allclose(reference_slope_column([0, 1, 2, 3], 3.0), [0.1623, 0.4432, 0.6371], atol=1e-4)


def _fails(check, fn, *fragments, seed=0):
    """These tests run each check at seed 0 unless they say otherwise."""
    return fails(check, fn, *fragments, seed=seed)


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


FORWARD_SEEDS = range(40)


# --- forward_jacobian ---------------------------------------------------------------------------------


def fj_right(fun, x, eps=1e-5):
    x = np.asarray(x, dtype=float)
    f0 = np.asarray(fun(x))
    J = np.zeros((f0.size, x.size))
    for j in range(x.size):
        step = np.zeros_like(x)
        step[j] = eps
        J[:, j] = (np.asarray(fun(x + step)) - f0) / eps
    return J


def fj_vectorized(fun, x, eps=1e-5):
    x = np.asarray(x, dtype=float)
    f0 = fun(x)
    return np.column_stack([(fun(x + eps * e) - f0) / eps for e in np.eye(x.size)])


def fj_int_copy(fun, x, eps=1e-5):
    f0 = fun(x)
    cols = []
    for j in range(len(x)):
        nudged = np.copy(x)  # keeps an integer dtype: x + eps is truncated
        nudged[j] += eps
        cols.append((fun(nudged) - f0) / eps)
    return np.column_stack(cols)


def fj_over_2eps(fun, x, eps=1e-5):
    return fj_right(fun, x, eps) / 2


def fj_transposed(fun, x, eps=1e-5):
    return fj_right(fun, x, eps).T


def test_forward_jacobian_passes_right_answers():
    passes_everywhere(check_forward_jacobian, [fj_right, fj_vectorized], FORWARD_SEEDS, "integer x")


def test_forward_jacobian_names_an_integer_x():
    fails(check_forward_jacobian, fj_int_copy, "integer x = [1, -1, 0]", "dtype=float")


def test_forward_jacobian_names_division_by_2eps():
    fails(check_forward_jacobian, fj_over_2eps, "did you divide by 2ε?")


def test_forward_jacobian_names_a_transposed_result():
    fails(check_forward_jacobian, fj_transposed, "shape")


# --- forward_jacobian slips ---------------------------------------------------------------------------


def fj_central(fun, x, eps=1e-5):
    x = np.asarray(x, dtype=float)
    return np.column_stack([(fun(x + eps * e) - fun(x - eps * e)) / (2 * eps) for e in np.eye(x.size)])


def test_forward_jacobian_names_a_central_difference_with_enough_digits():
    msg = fails(check_forward_jacobian, fj_central, "central difference", "forward one")
    assert "is -0.600000, expected -0.599936" in msg, msg  # digits enough to tell them apart


def fj_no_restore(fun, x, eps=1e-5):
    x = np.array(x, dtype=float)
    f0 = fun(x)
    cols = []
    for j in range(x.size):
        x[j] += eps  # never undone: the next column starts from a nudged x
        cols.append((fun(x) - f0) / eps)
    return np.column_stack(cols)


def test_forward_jacobian_names_nudges_that_are_never_undone():
    fails(check_forward_jacobian, fj_no_restore, "keeps the earlier nudges")


# --- found by a third adversarial pass -------------------------------------------------------------------


def test_forward_jacobian_of_a_fixed_2_by_3_size_is_named():
    def fixed_size(fun, x, eps=1e-3):
        x = np.asarray(x, dtype=float)
        f0, J = np.asarray(fun(x)), np.zeros((2, 3))
        for j in range(3):
            nudged = x.copy()
            nudged[j] += eps
            J[:, j] = (np.asarray(fun(nudged)) - f0) / eps
        return J

    fails(check_forward_jacobian, fixed_size, "from R² to R³", "size J from f(x) and x")


# --- fd_jacobian ------------------------------------------------------------------------------------------


def fd_central(fun, x, eps=1e-5):
    x = np.asarray(x, dtype=float)
    J = np.zeros((np.asarray(fun(x)).size, x.size))
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = eps
        J[:, j] = (np.asarray(fun(x + e)) - np.asarray(fun(x - e))) / (2 * eps)
    return J


def fd_columns_then_stack(fun, x, eps=1e-5):
    x = np.array(x, dtype=float)
    cols = []
    for j in range(len(x)):
        hi, lo = x.copy(), x.copy()
        hi[j] += eps
        lo[j] -= eps
        cols.append((np.asarray(fun(hi)) - np.asarray(fun(lo))) / (2 * eps))
    return np.column_stack(cols).tolist()


def fd_forward(fun, x, eps=1e-5):
    x = np.asarray(x, dtype=float)
    f0 = np.asarray(fun(x))
    J = np.zeros((f0.size, x.size))
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = eps
        J[:, j] = (np.asarray(fun(x + e)) - f0) / eps
    return J


def test_fd_jacobian_passes_right_answers():
    passes_everywhere(check_fd_jacobian, [fd_central, fd_columns_then_stack], SEEDS, "✓ fd_jacobian")


def test_fd_jacobian_names_a_forward_difference_and_measures_its_order():
    fails(check_fd_jacobian, fd_forward, "forward difference", "10× smaller for a 10× smaller step", "ε^1.0")


def test_fd_jacobian_names_a_backward_difference():
    def backward(fun, x, eps=1e-5):
        return -fd_forward(lambda s: fun(2 * np.asarray(x, dtype=float) - s), x, eps)

    fails(check_fd_jacobian, backward, "backward difference")


def test_fd_jacobian_names_the_wrong_divisor():
    fails(
        check_fd_jacobian,
        lambda f, x, eps=1e-5: 2 * fd_central(f, x, eps),
        "divided the central difference by ε",
    )


def test_fd_jacobian_names_a_one_sided_difference_over_two_eps():
    fails(
        check_fd_jacobian,
        lambda f, x, eps=1e-5: fd_forward(f, x, eps) / 2,
        "divided a one-sided difference by 2ε",
    )


def test_fd_jacobian_names_an_ignored_eps():
    fails(check_fd_jacobian, lambda f, x, eps=1e-5: fd_central(f, x), "ignored the eps argument")


def test_fd_jacobian_names_a_transposed_result():
    fails(check_fd_jacobian, lambda f, x, eps=1e-5: fd_central(f, x, eps).T, "transposed")


def test_fd_jacobian_names_a_square_transposed_result():
    def transposed_if_square(f, x, eps=1e-5):
        J = fd_central(f, x, eps)
        return J.T if J.shape[0] == J.shape[1] else J

    fails(check_fd_jacobian, transposed_if_square, "transposed: column j is the nudge of input j")


def test_fd_jacobian_names_a_nudge_of_an_integer_copy():
    def int_copy(fun, x, eps=1e-5):
        J = np.zeros((np.asarray(fun(x)).size, len(x)))
        for j in range(len(x)):
            hi, lo = x.copy(), x.copy()
            hi[j] += eps
            lo[j] -= eps
            J[:, j] = (fun(hi) - fun(lo)) / (2 * eps)
        return J

    fails(check_fd_jacobian, int_copy, "integer array", "np.asarray(x, dtype=float)")


def test_fd_jacobian_refuses_to_modify_x():
    def in_place(fun, x, eps=1e-5):
        J = np.zeros((np.asarray(fun(x)).size, len(x)))
        for j in range(len(x)):
            x[j] += eps
            hi = np.asarray(fun(x))
            x[j] -= 2 * eps
            J[:, j] = (hi - np.asarray(fun(x))) / (2 * eps)
        return J

    fails(check_fd_jacobian, in_place, "changed its argument x")


# --- issue 13: a hard-coded step is not called a central difference ---------------------------------------


def _fj_fixed_step(step, kind="forward"):
    """A difference that ignores its eps argument and uses ``step`` instead."""

    def fj(fun, x, eps=1e-3):
        x = np.asarray(x, dtype=float)
        f0 = np.asarray(fun(x))
        cols = []
        for e in np.eye(x.size) * step:
            if kind == "forward":
                cols.append((np.asarray(fun(x + e)) - f0) / step)
            else:
                cols.append((np.asarray(fun(x + e)) - np.asarray(fun(x - e))) / (2 * step))
        return np.column_stack(cols)

    return fj


@pytest.mark.parametrize("step", [1e-6, 1e-7, 1e-8])
def test_forward_jacobian_with_a_hard_coded_step_is_not_called_central(step):
    msg = diagnosed(
        check_forward_jacobian,
        _fj_fixed_step(step),
        f"a forward difference with ε = {step:g}",
        "eps argument is ignored",
    )
    assert "central" not in msg


def test_forward_jacobian_with_an_unlisted_step_says_what_was_measured():
    msg = diagnosed(
        check_forward_jacobian, _fj_fixed_step(3e-7), "measured", "from the true slope", "eps argument"
    )
    assert "central" not in msg


def test_forward_jacobian_names_a_central_difference_only_at_the_step_given():
    diagnosed(check_forward_jacobian, fj_central, "that is a central difference")  # at its own eps: ε given
    msg = diagnosed(
        check_forward_jacobian, _fj_fixed_step(1e-5, "central"), "central difference with ε = 1e-05"
    )
    assert "that is a central difference (" not in msg


def test_fd_jacobian_that_ignores_eps_says_so_first():
    diagnosed(check_fd_jacobian, lambda f, x, eps=1e-5: fd_central(f, x), "ignored the eps argument")


def test_fd_jacobian_forward_difference_measures_its_order_after_the_diagnosis():
    msg = diagnosed(check_fd_jacobian, fd_forward, "you used a forward difference")
    assert "10× smaller for a 10× smaller step" in msg.split("\n\n", 1)[1]


# --- issue 20: one precision policy, digits that differ, the slip named --------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_slope_column_accepts_a_right_answer_in_single_precision(seed, capsys):
    check_slope_column(lambda xs, y: slope_diff(xs, y).astype(np.float32), seed=seed)
    assert "✓ slope_column" in capsys.readouterr().out


def test_slope_column_quotes_enough_digits_to_show_a_difference():
    # off by 1e-6: at four decimals "returned [0.1623, ...], expected [0.1623, ...]" says nothing
    msg = _fails(check_slope_column, lambda xs, y: slope_diff(xs, y) + 1e-6)
    yours, expected = msg.split("slope_column returned ", 1)[1].split(", expected ")
    assert yours != expected.strip(), msg


@pytest.mark.parametrize("seed", range(5))
def test_forward_jacobian_accepts_a_right_answer_in_single_precision(seed, capsys):
    check_forward_jacobian(lambda f, x, eps=1e-3: fj_right(f, x, eps).astype(np.float32), seed=seed)
    assert "✓ forward_jacobian" in capsys.readouterr().out


@pytest.mark.parametrize("seed", range(5))
def test_fd_jacobian_accepts_a_right_answer_in_single_precision(seed, capsys):
    check_fd_jacobian(lambda f, x, eps=1e-5: fd_central(f, x, eps).astype(np.float32), seed=seed)
    assert "✓ fd_jacobian" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["forward", "central"])
def test_forward_jacobian_not_divided_by_eps_is_named(kind):
    # issue 20: was "your ∂r/∂x is 6.0e-01 from the forward difference ... and 6.0e-01 from the true slope"
    def not_divided(fun, x, eps=1e-3):
        J = fj_right(fun, x, eps) if kind == "forward" else fd_central(fun, x, eps)
        return J * eps

    msg = diagnosed(check_forward_jacobian, not_divided, "ε times the slope", "not divided by ε")
    assert "6.0e-01" not in msg


# --- the loop's slips, named; a difference in single precision ------------------------------------------


def _loop(kind, slip=None, dtype=float):
    """A difference loop of ``kind`` ("forward" or "central") in ``dtype``, with one ``slip``."""

    def jac(fun, x, eps=1e-5):
        x = np.asarray(x, dtype=dtype)
        f0 = np.asarray(fun(x), dtype=dtype)
        J = np.zeros((f0.size, x.size), dtype=dtype)
        cols = {"first column": range(1, x.size), "last column": range(x.size - 1)}.get(slip, range(x.size))
        for j in cols:
            e = np.full(x.size, eps, dtype=dtype) if slip == "all at once" else np.zeros(x.size, dtype=dtype)
            e[j] = eps
            hi = np.asarray(fun(x + e), dtype=dtype)
            lo = np.asarray(fun(x - e), dtype=dtype) if kind == "central" else f0
            if slip == "backward":
                hi, lo = f0, np.asarray(fun(x - e), dtype=dtype)
            diff = lo - hi if slip == "negated" else hi - lo
            J[:, j] = diff / (dtype(2 * eps) if kind == "central" else dtype(eps))
        return J

    return jac


_SLIPS = [
    ("negated", "every entry has the wrong sign: the nudged-up value comes first"),
    ("first column", "the loop skips j = 0 (`range(1, n)`?)"),
    ("last column", "the last column is all zeros: the loop stops one short (`range(n - 1)`?)"),
    ("all at once", "every column is the same: all coordinates are nudged at once (x + ε)"),
]


@pytest.mark.parametrize(("slip", "fragment"), _SLIPS)
@pytest.mark.parametrize("seed", [0, 4])
def test_forward_jacobian_names_the_loops_slip(slip, fragment, seed):
    diagnosed(check_forward_jacobian, _loop("forward", slip), fragment, seed=seed)


@pytest.mark.parametrize(("slip", "fragment"), _SLIPS)
@pytest.mark.parametrize("seed", [0, 4])
def test_fd_jacobian_names_the_loops_slip(slip, fragment, seed):
    msg = diagnosed(check_fd_jacobian, _loop("central", slip), fragment, seed=seed)
    assert "is not the central difference" not in msg


def test_forward_jacobian_names_a_backward_difference():
    diagnosed(
        check_forward_jacobian,
        _loop("forward", "backward"),
        "that is a backward difference (r(x) − r(x − ε)) / ε; this exercise asks for the forward one",
    )


@pytest.mark.parametrize("seed", [0, 4])
def test_forward_jacobian_computed_in_float32_is_told_single_precision(seed):
    diagnosed(
        check_forward_jacobian,
        _loop("forward", dtype=np.float32),
        "it came back as float32: single precision keeps about 7 digits of f",
        "compute in float64",
        seed=seed,
    )


@pytest.mark.parametrize("seed", [0, 4])
def test_fd_jacobian_computed_in_float32_is_told_single_precision(seed):
    msg = diagnosed(
        check_fd_jacobian,
        _loop("central", dtype=np.float32),
        "it came back as float32: single precision keeps about 7 digits of f",
        "divides their rounding by 2ε",
        seed=seed,
    )
    assert "not right even to single precision" not in msg
