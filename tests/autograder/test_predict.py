"""The time-update checks (autograder.checks.predict): kf_predict and ekf_predict pass textbook answers
written without ekf_ref and name each classic slip of the mean and the covariance."""

import numpy as np
import pytest
from check_helpers import diagnosed, fails, passes_everywhere

import ekf_ref
from autograder.checks.common import CheckFailed
from autograder.checks.predict import check_ekf_predict, check_kf_predict

SEEDS = range(60)


# --- textbook answers, written without ekf_ref ----------------------------------------------------------


def predict_plain(x, P, F, Q):
    return F @ x, F @ P @ F.T + Q


def test_predict_passes_the_textbook_answer():
    passes_everywhere(check_kf_predict, [predict_plain], SEEDS, "✓ kf_predict")


def _fails(check, fn, *fragments, seed=0):
    """These tests run each check at seed 0 unless they say otherwise."""
    return fails(check, fn, *fragments, seed=seed)


# --- predict bugs -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (lambda x, P, F, Q: (F @ x, F @ P), "this is F P without Fᵀ"),
        (lambda x, P, F, Q: (F @ x, F @ P + Q), "this is F P (+ Q)"),
        (lambda x, P, F, Q: (F @ x, F @ P @ F.T), "Q is missing"),
        (lambda x, P, F, Q: (F @ x, F.T @ P @ F + Q), "Fᵀ P F + Q"),
        (lambda x, P, F, Q: (F @ x, F @ P @ F + Q), "F P F + Q"),
        (lambda x, P, F, Q: (F @ x, P + Q), "P + Q"),
        (lambda x, P, F, Q: (F @ x, F @ P @ F.T + 2 * Q), "Q is added twice"),
        (lambda x, P, F, Q: (x @ F, F @ P @ F.T + Q), "x @ F multiplies by Fᵀ"),
        (lambda x, P, F, Q: (x, F @ P @ F.T + Q), "x came back unchanged"),
        (lambda x, P, F, Q: ((F @ x)[:, None], F @ P @ F.T + Q), "vectors are 1-D"),
        (lambda x, P, F, Q: (F @ P @ F.T + Q, F @ x), "return them in the order (x, P)"),
        (lambda x, P, F, Q: F @ x, "must return the pair (x, P)"),
        (lambda x, P, F, Q: None, "forget `return x, P`"),
    ],
)
def test_predict_diagnoses_the_slip(bug, fragment):
    _fails(check_kf_predict, bug, fragment)


def test_predict_non_symmetric_covariance_is_named():
    def skewed(x, P, F, Q):
        P_new = F @ P @ F.T + Q
        P_new[0, 1] += 0.1
        return F @ x, P_new

    _fails(check_kf_predict, skewed, "not symmetric")


def test_predict_writing_into_its_input_is_caught():
    def in_place(x, P, F, Q):
        P[:] = F @ P @ F.T + Q
        return F @ x, P

    _fails(check_kf_predict, in_place, "changed its argument P in place")


def test_predict_nan_is_caught():
    _fails(check_kf_predict, lambda x, P, F, Q: (F @ x * np.nan, F @ P @ F.T + Q), "NaN")


# --- more kf_predict slips ----------------------------------------------------------------------------


def predict_zeros_like(x, P, F, Q):
    """Fills arrays made like the inputs: integer inputs truncate the result."""
    n = len(x)
    x_pred, P_pred = np.zeros_like(x), np.zeros_like(P)
    FP = F @ P
    for i in range(n):
        x_pred[i] = F[i] @ x
        for j in range(n):
            P_pred[i, j] = FP[i] @ F[j] + Q[i, j]
    return x_pred, P_pred


def test_predict_names_a_result_truncated_by_integer_inputs():
    _fails(check_kf_predict, predict_zeros_like, "integer inputs", "np.zeros_like")


def test_predict_with_float_arrays_made_like_the_inputs_passes_when_written_with_float_zeros(capsys):
    def predict_float_zeros(x, P, F, Q):
        return predict_zeros_like(np.asarray(x, float), np.asarray(P, float), F, Q)

    check_kf_predict(predict_float_zeros, seed=0)
    assert "integer inputs" in capsys.readouterr().out


def test_predict_names_Q_inside_the_sandwich():
    _fails(check_kf_predict, lambda x, P, F, Q: (F @ x, F @ (P + Q) @ F.T), "Q is inside the sandwich")


def test_predict_names_entry_by_entry_products():
    fails(check_kf_predict, lambda x, P, F, Q: (F @ x, F * P * F.T + Q), "`*` multiplies entry by entry")


# --- learner-style answers: right, and wrong in one way each ------------------------------------


def predict_ok(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    return f(x, u), F @ P @ F.T + Q


def predict_list_output(x, P, u, Q, f, F_jac):
    F = np.asarray(F_jac(x, u))
    return list(f(x, u)), (F @ P @ F.T + Q).tolist()


def predict_F_at_predicted(x, P, u, Q, f, F_jac):
    x = f(x, u)
    F = F_jac(x, u)
    return x, F @ P @ F.T + Q


def predict_transposed_sandwich(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    return f(x, u), F.T @ P @ F + Q


def predict_P_Ft_F(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    return f(x, u), P @ F.T @ F + Q


def predict_no_Q(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    return f(x, u), F @ P @ F.T


def predict_Q_twice(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    return f(x, u), F @ P @ F.T + Q + Q


def predict_mean_by_F(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    return F @ x, F @ P @ F.T + Q


def predict_unicycle_by_hand_unwrapped(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    x_pred = np.array([x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), x[2] + u[1]])
    return x_pred, F @ P @ F.T + Q


def predict_not_symmetric(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    P_pred = F @ P @ F.T + Q
    P_pred[0, 1] += 1e-3
    return f(x, u), P_pred


def predict_in_place(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    P[:] = F @ P @ F.T
    P += Q
    return f(x, u), P


def predict_not_implemented(x, P, u, Q, f, F_jac):
    raise NotImplementedError()


def predict_float32(x, P, u, Q, f, F_jac):
    # computed in single precision: F P Fᵀ is then off its transpose by a few float32 rounding steps
    F = np.asarray(F_jac(x, u), np.float32)
    P32, Q32 = np.asarray(P, np.float32), np.asarray(Q, np.float32)
    return np.asarray(f(x, u), np.float32), F @ P32 @ F.T + Q32


def predict_asymmetric_by_1e7(x, P, u, Q, f, F_jac):
    # float64, off its transpose by 1e-7 of its largest entry: more than rounding in float64
    F = F_jac(x, u)
    P_pred = F @ P @ F.T + Q
    P_pred[0, 1] += 1e-7 * np.max(np.abs(P_pred))
    return f(x, u), P_pred


def test_a_right_predict_in_single_precision_passes_and_its_rounding_is_not_called_asymmetric():
    # The tolerance policy accepts a right float32 answer; its P was failed as "not symmetric"
    passes_everywhere(check_ekf_predict, [predict_float32], SEEDS[:10], "✓ ekf_predict matches")


def test_a_float64_predict_off_its_transpose_by_more_than_rounding_is_still_asymmetric():
    fails(check_ekf_predict, predict_asymmetric_by_1e7, "P_pred is not symmetric")


def test_predict_check_passes_the_reference():
    passes_everywhere(check_ekf_predict, [predict_ok], SEEDS, "✓ ekf_predict matches")


@pytest.mark.parametrize("seed", SEEDS[:10])
def test_predict_check_passes_list_outputs(seed):
    check_ekf_predict(predict_list_output, seed=seed)


def test_predict_check_refuses_a_predict_that_calls_ekf_ref():
    # it gives the right numbers, but the exercise asks for the predict itself (issue 13)
    fails(check_ekf_predict, lambda *a: tuple(ekf_ref.ekf_predict(*a)), "calls ekf_ref.ekf_predict")


def predict_global_unicycle_F(x, P, u, Q, f, F_jac):
    """Uses the unicycle's Jacobian (a notebook global) instead of the F_jac argument."""
    F = ekf_ref.unicycle_F(x, u) if len(x) == 3 else F_jac(x, u)
    return f(x, u), F @ P @ F.T + Q


@pytest.mark.parametrize(
    "bad, fragments",
    [
        (predict_F_at_predicted, ["P_pred", "F is evaluated at the predicted state"]),
        (predict_transposed_sandwich, ["F P Fᵀ, not Fᵀ P F"]),
        (predict_P_Ft_F, ["not P Fᵀ F"]),
        (predict_no_Q, ["Q is missing"]),
        (predict_Q_twice, ["Q is added twice"]),
        (predict_mean_by_F, ["x_pred", "F @ x"]),
        (predict_unicycle_by_hand_unwrapped, ["x_pred", "not wrapped", "turning across"]),
        (predict_not_symmetric, ["not symmetric"]),
        (predict_in_place, ["changed its argument P in place"]),
        (predict_not_implemented, ["not implemented yet"]),
        (predict_global_unicycle_F, ["P_pred", "ignores the F_jac you were given"]),
    ],
)
@pytest.mark.parametrize("seed", [0, 1, 2, 12345])
def test_predict_check_names_the_mistake(bad, fragments, seed):
    with pytest.raises(CheckFailed) as err:
        check_ekf_predict(bad, seed=seed)
    for fragment in fragments:
        assert fragment in str(err.value), str(err.value)


def test_predict_check_quotes_the_lesson_numbers_when_the_mean_is_wrong():
    def shifted(x, P, u, Q, f, F_jac):
        x_pred, P_pred = predict_ok(x, P, u, Q, f, F_jac)
        return x_pred + 0.1, P_pred

    with pytest.raises(CheckFailed) as err:
        check_ekf_predict(shifted)
    assert "the lesson's pose" in str(err.value) and "2.866" in str(err.value)


def test_predict_check_catches_a_hard_coded_unicycle_on_the_generic_model():
    def by_hand(x, P, u, Q, f, F_jac):
        F = F_jac(x, u)
        x_pred = np.array(
            [x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), ekf_ref.wrap_angle(x[2] + u[1])]
        )
        return x_pred, F @ P @ F.T + Q

    with pytest.raises(CheckFailed) as err:
        check_ekf_predict(by_hand)
    assert "ignores the f you were given" in str(err.value) or "any f" in str(err.value)


def test_predict_check_rejects_wrong_shapes_and_types():
    with pytest.raises(CheckFailed, match="must return the pair"):
        check_ekf_predict(lambda x, P, u, Q, f, F_jac: f(x, u))
    with pytest.raises(CheckFailed, match="returned None"):
        check_ekf_predict(lambda x, P, u, Q, f, F_jac: (None, P))
    with pytest.raises(CheckFailed, match=r"shape \(3, 1\)"):
        check_ekf_predict(lambda x, P, u, Q, f, F_jac: (f(x, u)[:, None], P + Q))
    with pytest.raises(CheckFailed, match="NaN"):
        check_ekf_predict(lambda x, P, u, Q, f, F_jac: (f(x, u) * np.nan, P))


# --- more ekf_predict slips ---------------------------------------------------------------------------


def test_predict_check_fails_a_function_that_only_handles_three_states():
    def three_only(x, P, u, Q, f, F_jac):
        F = F_jac(x, u)
        return f(x, u)[:3], (F @ P @ F.T + Q)[:3, :3]

    with pytest.raises(CheckFailed, match="any state size"):
        check_ekf_predict(three_only)


def test_predict_check_names_outputs_in_the_wrong_order():
    with pytest.raises(
        CheckFailed, match=r"returned \(P_pred, x_pred\): return them in the order \(x_pred, P_pred\)"
    ):
        check_ekf_predict(lambda *a: predict_ok(*a)[::-1])


# --- issue 13: the pair is a pair, the diagnosis comes first ----------------------------------------------


def test_kf_predict_returning_a_triple_is_refused():
    # the exercise says "returns the pair (x_pred, P_pred)": a third item is not part of the answer
    fails(check_kf_predict, lambda x, P, F, Q: (*predict_plain(x, P, F, Q), F), "got a tuple of 3 items")


def test_ekf_predict_returning_a_triple_is_refused():
    fails(check_ekf_predict, lambda *a: (*predict_ok(*a), None), "got a tuple of 3 items")


def test_kf_predict_puts_its_diagnosis_before_the_numbers():
    msg = diagnosed(check_kf_predict, lambda x, P, F, Q: (F @ x, F @ P @ F.T), "Q is missing")
    assert "expected" in msg.split("\n\n", 1)[1]


def test_ekf_predict_puts_its_diagnosis_before_the_numbers():
    diagnosed(check_ekf_predict, predict_F_at_predicted, "F is evaluated at the predicted state")


def predict_entry_by_entry(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    return f(x, u), F * P * F.T + Q


def predict_Q_diagonal_only(x, P, u, Q, f, F_jac):
    F = F_jac(x, u)
    return f(x, u), F @ P @ F.T + Q * np.eye(3)


def test_predict_check_names_entry_by_entry_products_and_a_diagonal_Q():
    fails(check_ekf_predict, predict_entry_by_entry, "`*` multiplies entry by entry", "F @ P @ F.T + Q")
    fails(check_ekf_predict, predict_Q_diagonal_only, "only Q's diagonal is added")


def test_predict_check_says_the_order_of_f_and_F_jac_s_arguments():
    def jac_swapped(x, P, u, Q, f, F_jac):
        F = F_jac(u, x)
        return f(x, u), F @ P @ F.T + Q

    def f_swapped(x, P, u, Q, f, F_jac):
        F = F_jac(x, u)
        return f(u, x), F @ P @ F.T + Q

    fails(check_ekf_predict, jac_swapped, "F_jac is called F_jac(x, u): the pose x, shape (3,), first")
    fails(check_ekf_predict, f_swapped, "f is called f(x, u)", "the other way round")
