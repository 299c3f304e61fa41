"""Chapter 8's checks (wrap_angle, fd_jacobian, test_jacobian, q_scale) and chapter 10's kalman_gain:
they pass right answers at many seeds and fail each slip they claim to diagnose, with its message."""

import numpy as np
import pytest
from check_helpers import fails

import ekf_ref
from autograder.checks.angles import check_wrap_angle
from autograder.checks.finite_difference import check_fd_jacobian
from autograder.checks.learner_tests import check_jacobian_test
from autograder.checks.tuning import NOMINAL_Q, QTUNE_TRUE_FACTOR, check_q_scale, q_tuning_scenario, tuned_nis
from autograder.checks.update import check_kalman_gain

SEEDS = range(60)


# --- wrap_angle: answers written without ekf_ref ---------------------------------------------------------


def wrap_mod(a):
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2 * np.pi)
    w = np.where(w <= -np.pi, np.pi, w)
    return float(w) if w.ndim == 0 else w


def wrap_atan2_fixed(a):
    w = np.arctan2(np.sin(a), np.cos(a))
    w = np.where(np.isclose(w, -np.pi, atol=1e-12), np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def wrap_floor(a):
    a = np.asarray(a, dtype=float)
    w = a - 2 * np.pi * np.ceil((a - np.pi) / (2 * np.pi))
    return float(w) if w.ndim == 0 else w


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [wrap_mod, wrap_floor, ekf_ref.wrap_angle])
def test_wrap_angle_passes_right_answers(answer, seed, capsys):
    check_wrap_angle(answer, seed=seed)
    assert "✓ wrap_angle" in capsys.readouterr().out


def test_wrap_angle_accepts_arctan2_with_the_boundary_fixed(capsys):
    check_wrap_angle(wrap_atan2_fixed)
    assert "✓" in capsys.readouterr().out


def test_wrap_angle_names_the_half_open_interval_on_the_wrong_side():
    fails(check_wrap_angle, lambda a: (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi,
          "wrap_angle(π) = -3.142, expected +3.142", "[−π, π)")  # fmt: skip


def test_wrap_angle_names_arctan2_at_minus_pi():
    fails(check_wrap_angle, lambda a: np.arctan2(np.sin(a), np.cos(a)), "wrap_angle(−π)", "arctan2")


def test_wrap_angle_names_the_zero_to_two_pi_interval():
    fails(check_wrap_angle, lambda a: np.mod(a, 2 * np.pi), "[0, 2π)")


def test_wrap_angle_names_a_single_subtraction():
    def one_turn(a):
        a = np.asarray(a, dtype=float)
        w = np.where(a > np.pi, a - 2 * np.pi, np.where(a <= -np.pi, a + 2 * np.pi, a))
        return float(w) if w.ndim == 0 else w

    fails(check_wrap_angle, one_turn, "whole turns")


def test_wrap_angle_explains_an_if_that_cannot_take_arrays():
    def scalar_only(a):
        while a > np.pi:
            a -= 2 * np.pi
        while a <= -np.pi:
            a += 2 * np.pi
        return a

    fails(check_wrap_angle, scalar_only, "truth value of an array", "np.mod, np.where")


def test_wrap_angle_refuses_to_modify_its_input():
    def in_place(a):
        if np.ndim(a) == 0:
            return wrap_mod(a)
        a -= 2 * np.pi * np.ceil((a - np.pi) / (2 * np.pi))
        return a

    fails(check_wrap_angle, in_place, "changed its input array in place")


def test_wrap_angle_wants_a_number_for_a_number():
    fails(check_wrap_angle, lambda a: np.atleast_1d(wrap_mod(a)), "returned shape (1,), expected ()")


def test_wrap_angle_reports_an_unimplemented_function():
    def todo(a):
        raise NotImplementedError()

    fails(check_wrap_angle, todo, "not implemented yet")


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


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [fd_central, fd_columns_then_stack])
def test_fd_jacobian_passes_right_answers(answer, seed, capsys):
    check_fd_jacobian(answer, seed=seed)
    assert "✓ fd_jacobian" in capsys.readouterr().out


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

    fails(check_fd_jacobian, in_place, "changed its input x")


# --- test_jacobian: a test that can fail -----------------------------------------------------------------


def good_test(H_jac, h, x):
    J, J_num = np.asarray(H_jac(x), dtype=float), ekf_ref.fd_jacobian(h, x)
    assert J.shape == J_num.shape
    assert np.allclose(J, J_num, rtol=1e-6, atol=1e-6)


def asserts_with_numpy_testing(H_jac, h, x):
    # np.testing.assert_allclose also compares the shapes
    np.testing.assert_allclose(H_jac(x), ekf_ref.fd_jacobian(h, x), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [good_test, asserts_with_numpy_testing])
def test_jacobian_test_passes_tests_that_can_fail(answer, seed, capsys):
    check_jacobian_test(answer, seed=seed)
    assert "✓ test_jacobian passes 6 correct Jacobians and fails all" in capsys.readouterr().out


def test_jacobian_test_rejects_a_test_that_cannot_fail():
    fails(check_jacobian_test, lambda H_jac, h, x: None, "cannot fail is a defect", "sign flipped")


def test_jacobian_test_rejects_a_loose_tolerance():
    def loose(H_jac, h, x):
        J, J_num = np.asarray(H_jac(x)), ekf_ref.fd_jacobian(h, x)
        assert J.shape == J_num.shape
        assert np.allclose(J, J_num, atol=0.05)

    fails(check_jacobian_test, loose, "passed a wrong Jacobian", "off by 2 %")


def test_jacobian_test_rejects_a_shape_only_test():
    fails(
        check_jacobian_test,
        lambda H_jac, h, x: np.shape(H_jac(x)) == (2, 3) or None,
        "passed a wrong Jacobian",
    )


def test_jacobian_test_rejects_a_test_blind_to_square_transposes():
    def either_way(H_jac, h, x):
        J, J_num = np.asarray(H_jac(x)), ekf_ref.fd_jacobian(h, x)
        assert J.shape == J_num.shape
        assert np.allclose(J, J_num, atol=1e-6) or np.allclose(J.T, J_num, atol=1e-6)

    fails(check_jacobian_test, either_way, "transposed (same 3 × 3 shape")


def test_jacobian_test_rejects_a_test_that_returns_a_bool():
    def returns(H_jac, h, x):
        J, J_num = np.asarray(H_jac(x)), ekf_ref.fd_jacobian(h, x)
        return J.shape == J_num.shape and bool(np.allclose(J, J_num, atol=1e-6))

    fails(check_jacobian_test, returns, "returned False", "instead of raising")


def test_jacobian_test_rejects_a_tolerance_tighter_than_the_finite_difference():
    def strict(H_jac, h, x):
        assert np.array_equal(np.asarray(H_jac(x)), ekf_ref.fd_jacobian(h, x))

    fails(check_jacobian_test, strict, "fails on a correct Jacobian", "tolerance")


def test_jacobian_test_rejects_a_test_of_a_global_instead_of_its_argument():
    def global_H(H_jac, h, x):
        good_test(lambda s: ekf_ref.fd_jacobian(h, s), h, x)

    fails(check_jacobian_test, global_H, "passed a wrong Jacobian")


def test_jacobian_test_reports_an_unimplemented_test():
    def todo(H_jac, h, x):
        raise NotImplementedError()

    fails(check_jacobian_test, todo, "not implemented yet")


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


# --- kalman_gain --------------------------------------------------------------------------------------------


def gain_solve(P, H, R):
    return np.linalg.solve(H @ P @ H.T + R, H @ P).T


def gain_inverse(P, H, R):
    return P @ H.T @ np.linalg.inv(H @ P @ H.T + R)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [gain_solve, gain_inverse])
def test_kalman_gain_passes_right_answers(answer, seed, capsys):
    check_kalman_gain(answer, seed=seed)
    assert "✓ kalman_gain reproduces K = −0.8" in capsys.readouterr().out


def test_kalman_gain_names_a_missing_R():
    fails(
        check_kalman_gain,
        lambda P, H, R: P @ H.T @ np.linalg.inv(H @ P @ H.T),
        "K[0, 0] = -1.000",
        "R is missing",
    )


def test_kalman_gain_names_a_multiplied_S():
    fails(check_kalman_gain, lambda P, H, R: P @ H.T @ (H @ P @ H.T + R), "multiplied, not inverted")


def test_kalman_gain_names_S_on_the_wrong_side():
    fails(check_kalman_gain, lambda P, H, R: np.linalg.inv(H @ P @ H.T + R) @ H @ P, "is Kᵀ — add .T")


def test_kalman_gain_names_a_solve_without_its_transpose():
    fails(check_kalman_gain, lambda P, H, R: np.linalg.solve(H @ P @ H.T + R, H @ P), "K has shape", "add .T")


def test_kalman_gain_names_division_by_a_matrix_S():
    fails(check_kalman_gain, lambda P, H, R: P @ H.T / (H @ P @ H.T + R), "divides entry by entry", "solve")


def test_kalman_gain_catches_S_built_in_the_callers_R():
    def gain_aliasing_R(P, H, R):
        S = R
        S += H @ P @ H.T
        return P @ H.T @ np.linalg.inv(S)

    fails(check_kalman_gain, gain_aliasing_R, "changed its argument R in place")


def test_jacobian_test_without_a_shape_check_is_caught():
    def test_allclose_only(H_jac, h, x):
        assert np.allclose(H_jac(x), ekf_ref.fd_jacobian(h, x), rtol=1e-6, atol=1e-6)

    fails(check_jacobian_test, test_allclose_only, "np.allclose broadcasts it away")


def test_jacobian_test_at_a_point_of_its_own_is_caught():
    def own_point(H_jac, h, x):
        x0 = np.zeros_like(x) + 0.1  # ignores the x it is given
        J, Jn = np.asarray(H_jac(x0), dtype=float), ekf_ref.fd_jacobian(h, x0)
        assert J.shape == Jn.shape
        assert np.allclose(J, Jn, atol=1e-6)

    fails(check_jacobian_test, own_point, "wrong at the pose x only", "test at the x you are given")


def test_jacobian_test_that_exits_is_named():
    import sys

    fails(check_jacobian_test, lambda H_jac, h, x: sys.exit(0), "called sys.exit(0)")


def test_q_scale_too_large_for_a_float_is_named():
    fails(check_q_scale, 10**400, "too large for a float")


def test_kalman_gain_names_p_changed_in_place_with_advice_about_p():
    def updates_P_too(P, H, R):
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        P -= K @ H @ P
        return K

    msg = fails(check_kalman_gain, updates_P_too, "changed its argument P in place", "P -= ...")
    assert "S = R" not in msg


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda a: a, "came back unchanged"),
        (lambda a: np.asarray(ekf_ref.wrap_angle(a)).astype(np.float32), "single precision (float32)"),
        (lambda a: 180 - np.mod(180 - np.asarray(a, dtype=float), 360), "as for degrees"),
    ],
)
def test_wrap_angle_names_more_slips(answer, fragment):
    fails(check_wrap_angle, answer, fragment)


def test_wrap_angle_quotes_enough_digits_to_show_a_difference():
    msg = fails(check_wrap_angle, lambda a: np.asarray(ekf_ref.wrap_angle(a)).astype(np.float32))
    assert "+3.141592741, expected +3.141592654" in msg
