"""Every boundary check: the message names the argument, what was expected and what came in."""

import numpy as np
import pytest

from ekf_ref import (
    ekf_predict,
    ekf_predict_batch,
    ekf_step,
    ekf_update,
    ekf_update_batch,
    kf_predict,
    kf_update,
    range_bearing_H,
    range_bearing_h,
    range_bearing_h_multi,
    unicycle_F,
    unicycle_f,
)
from ekf_ref._validate import PSD_RTOL, as_covariance

X = np.array([2.0, 1.0, 0.3])
P = np.diag([0.04, 0.04, 0.01])
U = np.array([0.5, 0.05])
Q = np.diag([0.03, 0.03, 0.01]) ** 2
R = np.diag([0.15, 0.03]) ** 2
Z = np.array([4.6, 0.55])
LM = np.array([5.0, 5.0])


def h(s):
    return range_bearing_h(s, LM)


def H(s):
    return range_bearing_H(s, LM)


def predict(**kw):
    args = {"x": X, "P": P, "u": U, "Q": Q, "f": unicycle_f, "F_jac": unicycle_F} | kw
    return ekf_predict(**args)


def update(**kw):
    args = {"x": X, "P": P, "z": Z, "R": R, "h": h, "H_jac": H} | kw
    return ekf_update(**args)


# --- shapes ------------------------------------------------------------------------------------


def test_model_names_the_argument_and_both_shapes():
    with pytest.raises(ValueError, match=r"^x: expected shape \(3,\), got \(2,\)$"):
        unicycle_f([1.0, 2.0], U)
    with pytest.raises(ValueError, match=r"^u: expected shape \(2,\), got \(3,\)$"):
        unicycle_F(X, [1.0, 2.0, 3.0])


def test_model_stack_with_the_wrong_width_names_the_run_axis():
    with pytest.raises(ValueError, match=r"^x: expected shape \(N, 3\), got \(4, 2\)$"):
        range_bearing_h(np.zeros((4, 2)), LM)


@pytest.mark.parametrize("call", [lambda: unicycle_f(X[:, None], U), lambda: range_bearing_H(X[:, None], LM)])
def test_model_given_a_column_gets_the_ravel_hint(call):
    with pytest.raises(ValueError, match=r"x: expected shape \(3,\), got \(3, 1\) .*use x\.ravel\(\)"):
        call()


def test_filter_given_a_column_state_gets_the_ravel_hint():
    with pytest.raises(ValueError, match=r"x: expected shape \(n,\), got \(3, 1\) .*use x\.ravel\(\)"):
        predict(x=X[:, None])


def test_filter_given_a_column_measurement_gets_the_ravel_hint():
    with pytest.raises(ValueError, match=r"z: expected shape \(n,\), got \(2, 1\) .*use z\.ravel\(\)"):
        update(z=Z[:, None])


def test_covariance_must_match_the_state():
    with pytest.raises(ValueError, match=r"^P: expected shape \(3, 3\), got \(2, 2\)$"):
        predict(P=np.eye(2))


def test_process_noise_must_match_the_state():
    with pytest.raises(ValueError, match=r"^Q: expected shape \(3, 3\), got \(2, 2\)$"):
        predict(Q=np.eye(2))


def test_measurement_noise_must_match_the_measurement():
    with pytest.raises(ValueError, match=r"^R: expected shape \(2, 2\), got \(3, 3\)$"):
        update(R=np.eye(3))


def test_kf_measurement_matrix_must_be_m_by_n():
    with pytest.raises(ValueError, match=r"^H: expected shape \(2, 3\), got \(3, 2\)$"):
        kf_update(X, P, Z, np.zeros((3, 2)), R)


def test_kf_transition_matrix_must_be_n_by_n():
    with pytest.raises(ValueError, match=r"^F: expected shape \(3, 3\), got \(3, 2\)$"):
        kf_predict(X, P, np.zeros((3, 2)), Q)


def test_kf_control_needs_both_B_and_u():
    with pytest.raises(ValueError, match="B and u: give both"):
        kf_predict(X, P, np.eye(3), Q, B=np.eye(3))


def test_stacked_landmarks_must_be_k_by_2():
    with pytest.raises(ValueError, match=r"^landmarks: expected shape \(n, 2\), got \(3, 3\)$"):
        range_bearing_h_multi(X, np.zeros((3, 3)))


# --- values ------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_state_with_a_non_finite_value_is_reported_with_its_index(bad):
    with pytest.raises(ValueError, match=rf"^x: contains a non-finite value \({bad}\) at index \(1,\)$"):
        predict(x=[0.0, bad, 0.0])


def test_noise_with_a_non_finite_value_is_reported_with_its_index():
    with pytest.raises(ValueError, match=r"R: contains a non-finite value \(nan\) at index \(1, 1\)"):
        update(R=np.array([[0.01, 0.0], [0.0, np.nan]]))


def test_non_symmetric_covariance_is_rejected():
    P_bad = P.copy()
    P_bad[0, 1] = 0.01
    with pytest.raises(
        ValueError, match=r"P: covariance is not symmetric \(largest \|P - P.T\| entry is 0.01\)"
    ):
        predict(P=P_bad)


def test_tiny_asymmetry_from_rounding_is_accepted():
    P_round = P.copy()
    P_round[0, 1] = P_round[1, 0] + 1e-18
    predict(P=P_round)


def test_non_psd_covariance_is_rejected_with_its_smallest_eigenvalue():
    with pytest.raises(
        ValueError, match=r"Q: covariance is not positive semi-definite \(smallest eigenvalue -0.5\)"
    ):
        predict(Q=np.diag([1.0, -0.5, 1.0]))


def test_symmetric_covariance_with_a_negative_eigenvalue_but_positive_diagonal_is_rejected():
    # eigenvalues 3 and -1: every entry positive, still not a covariance
    with pytest.raises(ValueError, match="R: covariance is not positive semi-definite"):
        update(R=np.array([[1.0, 2.0], [2.0, 1.0]]))


def test_singular_psd_covariance_is_accepted():
    # a state component known exactly, and a rank-one correlation: both legitimate
    predict(P=np.diag([0.04, 0.04, 0.0]))
    update(R=np.array([[0.01, 0.01], [0.01, 0.01]]))


@pytest.mark.parametrize("name", ["x", "P", "Q"])
def test_none_is_rejected_by_name(name):
    with pytest.raises(ValueError, match=rf"^{name}: expected an array of shape .*, got None$"):
        predict(**{name: None})


def test_model_given_none_names_the_argument():
    with pytest.raises(ValueError, match=r"^x: expected an array of shape \(3,\), got None$"):
        unicycle_f(None, U)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: predict(x="abc"), r"x: expected numbers in an array of shape \(n,\), got str 'abc'"),
        (lambda: update(z="4.6, 0.55"), r"z: expected numbers in an array of shape \(n,\), got str"),
        (lambda: unicycle_f("abc", U), r"x: expected numbers in an array of shape \(3,\), got str 'abc'"),
        (
            lambda: range_bearing_h(X, "ab"),
            r"landmark: expected numbers in an array of shape \(2,\), got str",
        ),
        (
            lambda: range_bearing_h_multi(X, "ab"),
            r"landmarks: expected numbers in an array of shape \(n, 2\)",
        ),
        (
            lambda: unicycle_f([[1.0, 2.0], [3.0]], U),
            r"x: expected numbers in an array of shape \(3,\), got list",
        ),
    ],
)
def test_strings_and_ragged_lists_are_rejected_by_name(call, message):
    with pytest.raises(ValueError, match=message):
        call()


@pytest.mark.parametrize(
    "call", [lambda: range_bearing_h([5.0, 5.0, 0.3], LM), lambda: update(x=[5.0, 5.0, 0.3])]
)
def test_landmark_on_top_of_the_robot_is_rejected(call):
    with pytest.raises(
        ValueError, match=r"landmark: lies on top of the robot \(range 0 at landmark \(5.0, 5.0\)\)"
    ):
        call()


def test_landmark_on_top_of_the_robot_is_rejected_for_the_jacobian_too():
    with pytest.raises(ValueError, match="bearing is undefined"):
        range_bearing_H([5.0, 5.0, 0.3], LM)


# --- model functions inside the filter ------------------------------------------------------------


def test_wrong_shape_from_F_jac_is_reported_by_name():
    with pytest.raises(ValueError, match=r"^F_jac: returned shape \(2, 2\), expected \(3, 3\)$"):
        predict(F_jac=lambda x, u: np.eye(2))


def test_wrong_shape_from_f_is_reported_by_name():
    with pytest.raises(ValueError, match=r"^f: returned shape \(2,\), expected \(3,\)$"):
        predict(f=lambda x, u: x[:2])


def test_wrong_shape_from_h_is_reported_by_name():
    with pytest.raises(ValueError, match=r"^h: returned shape \(1,\), expected \(2,\)$"):
        update(h=lambda x: h(x)[:1])


def test_wrong_shape_from_H_jac_is_reported_by_name():
    with pytest.raises(ValueError, match=r"^H_jac: returned shape \(3, 2\), expected \(2, 3\)$"):
        update(H_jac=lambda x: H(x).T)


def test_model_function_returning_none_is_reported_by_name():
    with pytest.raises(ValueError, match=r"^F_jac: returned None, expected an array of shape \(3, 3\)$"):
        predict(F_jac=lambda x, u: None)


def test_model_function_returning_a_string_is_reported_by_name():
    with pytest.raises(ValueError, match=r"^f: returned str, expected an array of shape \(3,\)$"):
        predict(f=lambda x, u: "next pose")


def test_model_function_returning_a_non_finite_value_is_reported_by_name():
    with pytest.raises(ValueError, match="^h: returned a non-finite value$"):
        update(h=lambda x: np.array([np.nan, 0.0]))


def test_ekf_step_reports_the_update_model_by_name():
    with pytest.raises(ValueError, match=r"^H_jac: returned shape \(2, 2\), expected \(2, 3\)$"):
        ekf_step(X, P, U, Z, Q, R, unicycle_f, h, unicycle_F, lambda x: np.eye(2))


def test_ekf_step_checks_the_measurement_noise():
    with pytest.raises(ValueError, match=r"^R: expected shape \(2, 2\), got \(3, 3\)$"):
        ekf_step(X, P, U, Z, Q, np.eye(3), unicycle_f, h, unicycle_F, H)


# --- batched -----------------------------------------------------------------------------------

N = 4
XS = np.tile(X, (N, 1))
PS = np.tile(P, (N, 1, 1))
ZS = np.tile(Z, (N, 1))


def test_batch_needs_a_leading_run_axis():
    with pytest.raises(ValueError, match=r"^x: expected shape \(N, n\), got \(3,\)$"):
        ekf_predict_batch(X, P, U, Q, unicycle_f, unicycle_F)


def test_batch_covariances_must_have_one_per_run():
    with pytest.raises(ValueError, match="^P: expected 4 runs like x, got 3$"):
        ekf_predict_batch(XS, PS[:3], U, Q, unicycle_f, unicycle_F)


def test_batch_process_noise_per_run_must_have_one_per_run():
    with pytest.raises(ValueError, match="^Q: expected 4 runs, got 3$"):
        ekf_predict_batch(XS, PS, U, np.tile(Q, (3, 1, 1)), unicycle_f, unicycle_F)


def test_batch_measurements_must_have_one_per_run():
    with pytest.raises(ValueError, match="^z: expected 4 runs like x, got 3$"):
        ekf_update_batch(XS, PS, ZS[:3], R, h, H)


def test_batch_mask_must_have_one_entry_per_run():
    with pytest.raises(ValueError, match=r"^mask: expected shape \(4,\), got \(2,\)$"):
        ekf_update_batch(XS, PS, ZS, R, h, H, mask=[True, False])


def test_batch_non_psd_covariance_in_one_run_is_rejected():
    bad = PS.copy()
    bad[2] = np.diag([0.04, -0.04, 0.01])
    with pytest.raises(ValueError, match="P: covariance is not positive semi-definite"):
        ekf_predict_batch(XS, bad, U, Q, unicycle_f, unicycle_F)


def test_batch_model_output_of_the_wrong_shape_is_reported_by_name():
    with pytest.raises(ValueError, match=r"^h: returned shape \(4, 3\), expected \(4, 2\)$"):
        ekf_update_batch(XS, PS, ZS, R, lambda s: s, H)


# --- float64 arrays get the messages lists get -------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_float_array_state_with_a_non_finite_value_is_reported_with_its_index(bad):
    with pytest.raises(ValueError, match=rf"^x: contains a non-finite value \({bad}\) at index \(1,\)$"):
        predict(x=np.array([0.0, bad, 0.0]))


@pytest.mark.parametrize("name", ["P", "Q"])
def test_float_array_covariance_with_a_non_finite_value_is_reported_with_its_index(name):
    C = np.diag([0.04, 0.04, 0.01])
    C[2, 1] = np.inf
    with pytest.raises(ValueError, match=rf"^{name}: contains a non-finite value \(inf\) at index \(2, 1\)$"):
        predict(**{name: C})


def test_model_given_a_float_array_with_a_non_finite_value_names_the_argument():
    with pytest.raises(ValueError, match=r"^x: contains a non-finite value \(nan\) at index \(1,\)$"):
        unicycle_f(np.array([0.0, np.nan, 0.0]), U)
    with pytest.raises(ValueError, match=r"^u: contains a non-finite value \(inf\) at index \(0,\)$"):
        unicycle_F(X, np.array([np.inf, 0.0]))


def test_model_output_with_a_non_finite_value_in_a_float_array_is_reported_by_name():
    with pytest.raises(ValueError, match="^H_jac: returned a non-finite value$"):
        update(H_jac=lambda x: np.full((2, 3), np.nan))


def test_huge_finite_values_pass():
    # finite is finite, even where a sum of the entries would overflow
    big = np.array([1e308, 1e308, 0.0])
    np.testing.assert_array_equal(unicycle_f(big, [0.0, 0.0]), big)
    stack = np.full((10, 3), 1e200)
    assert ekf_predict_batch(stack, np.tile(np.eye(3), (10, 1, 1)), U, Q, unicycle_f, unicycle_F).x.shape == (
        10,
        3,
    )
    predict(P=np.diag([1e300, 1e300, 1.0]))


def _matrix_with_smallest_eigenvalue(rng, n, ratio):
    """A symmetric n × n whose smallest eigenvalue is ratio · PSD_RTOL · (its largest |entry|)."""
    Qm, _ = np.linalg.qr(rng.normal(size=(n, n)))
    eig = np.concatenate([[1.0], rng.uniform(0.1, 1.0, n - 1)])
    scale = np.abs(Qm @ np.diag(eig) @ Qm.T).max()  # the tiny eigenvalue barely moves it
    eig[-1] = ratio * PSD_RTOL * scale
    A = Qm @ np.diag(eig) @ Qm.T
    A = 0.5 * (A + A.T)
    return A / np.abs(A).max()  # largest |entry| 1, as the identities it is stacked with below


@pytest.mark.parametrize("n", [2, 3, 5])
@pytest.mark.parametrize("ratio", [-1e3, -3.0, -1.5, -0.5, 0.0, 0.5, 3.0])
def test_psd_check_accepts_exactly_the_eigenvalues_above_minus_the_tolerance(n, ratio):
    # Built from its eigenvalues: the smallest is ratio · PSD_RTOL · scale, so a matrix passes if and
    # only if ratio > -1, alone and in the middle of a stack.
    rng = np.random.default_rng(99 + n)
    for _ in range(20):
        A = _matrix_with_smallest_eigenvalue(rng, n, ratio)
        accepted = ratio > -1.0
        stack = np.stack([np.eye(n), A, np.eye(n)])
        if accepted:
            as_covariance("A", A, n)
            as_covariance("A", stack, n, batch=True)
        else:
            with pytest.raises(ValueError, match="^A: covariance is not positive semi-definite"):
                as_covariance("A", A, n)
            with pytest.raises(ValueError, match="^A: covariance is not positive semi-definite"):
                as_covariance("A", stack, n, batch=True)


def test_one_by_one_covariance_threshold():
    as_covariance("r", [[0.0]], 1)
    with pytest.raises(
        ValueError, match=r"^r: covariance is not positive semi-definite \(smallest eigenvalue -1e-09\)$"
    ):
        as_covariance("r", [[-1e-9]], 1)


def test_batch_asymmetric_covariance_in_one_run_is_rejected():
    bad = PS.copy()
    bad[1, 0, 2] += 0.01
    with pytest.raises(
        ValueError, match=r"P: covariance is not symmetric \(largest \|P - P.T\| entry is 0.01\)"
    ):
        ekf_predict_batch(XS, bad, U, Q, unicycle_f, unicycle_F)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_entry_in_a_large_array_is_named(bad):
    from ekf_ref._validate import as_array

    x = np.ones((50, 3))
    x[37, 2] = bad
    with pytest.raises(ValueError, match=r"x: contains a non-finite value .* at index \(37, 2\)"):
        as_array("x", x, (3,), batch=True)


def test_large_finite_values_whose_sum_overflows_are_accepted():
    from ekf_ref._validate import as_array

    x = np.full((50, 3), 1e308)
    x[::2] = -1e308
    x[1] = 1e308
    assert as_array("x", x, (3,), batch=True) is not None
