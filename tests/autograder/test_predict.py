"""The predict and step checks: they pass correct answers for many seeds and name each classic mistake."""

import numpy as np
import pytest

import ekf_ref
from autograder.checks.common import CheckFailed
from autograder.checks.jacobian import check_unicycle_F
from autograder.checks.predict import check_ekf_predict
from autograder.checks.step import check_ekf_step

SEEDS = range(60)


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


@pytest.mark.parametrize("seed", SEEDS)
def test_predict_check_passes_the_reference(seed, capsys):
    check_ekf_predict(predict_ok, seed=seed)
    assert "✓ ekf_predict matches" in capsys.readouterr().out


@pytest.mark.parametrize("seed", SEEDS[:10])
def test_predict_check_passes_ekf_ref_itself_and_list_outputs(seed):
    check_ekf_predict(lambda *a: tuple(ekf_ref.ekf_predict(*a)), seed=seed)
    check_ekf_predict(predict_list_output, seed=seed)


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
        (predict_in_place, ["changed its input P in place"]),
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
    with pytest.raises(CheckFailed, match="must return a pair"):
        check_ekf_predict(lambda x, P, u, Q, f, F_jac: f(x, u))
    with pytest.raises(CheckFailed, match="returned None"):
        check_ekf_predict(lambda x, P, u, Q, f, F_jac: (None, P))
    with pytest.raises(CheckFailed, match=r"shape \(3, 1\)"):
        check_ekf_predict(lambda x, P, u, Q, f, F_jac: (f(x, u)[:, None], P + Q))
    with pytest.raises(CheckFailed, match="NaN"):
        check_ekf_predict(lambda x, P, u, Q, f, F_jac: (f(x, u) * np.nan, P))


# --- unicycle_F (chapter 4's first exercise; the check lives in jacobian.py) --------------------


def unicycle_F_ok(x, u):
    return np.array([[1, 0, -u[0] * np.sin(x[2])], [0, 1, u[0] * np.cos(x[2])], [0, 0, 1.0]])


@pytest.mark.parametrize("seed", SEEDS)
def test_unicycle_F_check_passes_the_chapter_solution(seed):
    check_unicycle_F(unicycle_F_ok, seed=seed)


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (lambda x, u: unicycle_F_ok(x, u).T, "transposed"),
        (lambda x, u: unicycle_F_ok(np.array([x[0], x[1], np.degrees(x[2])]), u), "∂x'/∂θ"),
        (lambda x, u: unicycle_F_ok(x, u) * np.array([[1, 1, -1], [1, 1, -1], [1, 1, 1]]), "sign error"),
        (lambda x, u: np.eye(3), "missing term"),
    ],
)
def test_unicycle_F_check_diagnoses_the_chapter_mistakes(bad, fragment):
    with pytest.raises(CheckFailed) as err:
        check_unicycle_F(bad)
    assert fragment in str(err.value), str(err.value)


def test_unicycle_F_check_names_the_after_turn_heading():
    def after_turn(x, u):
        return unicycle_F_ok(np.array([x[0], x[1], x[2] + u[1]]), u)

    with pytest.raises(CheckFailed, match="θ \\+ ω"):
        check_unicycle_F(after_turn)


# --- ekf_step (chapter 6's first exercise) ------------------------------------------------------


def step_ok(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    F = F_jac(x, u)
    x_pred, P_pred = f(x, u), F @ P @ F.T + Q
    if z is None:
        return x_pred, P_pred, None, None
    y = z - h(x_pred)
    y[1] = ekf_ref.wrap_angle(y[1])
    H = H_jac(x_pred)
    S = H @ P_pred @ H.T + R
    K = np.linalg.solve(S, H @ P_pred).T
    A = np.eye(len(x)) - K @ H
    P_new = A @ P_pred @ A.T + K @ R @ K.T
    return x_pred + K @ y, 0.5 * (P_new + P_new.T), y, S


def _step_with(**bugs):
    def step(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        F = F_jac(f(x, u) if bugs.get("F_at_pred") else x, u)
        if bugs.get("no_predict"):
            x_pred, P_pred = x, P
        else:
            x_pred, P_pred = f(x, u), F @ P @ F.T + (0 if bugs.get("no_Q") else Q)
        if z is None:
            return x_pred, P_pred, None, None
        at = x if bugs.get("lin_at_prior") else x_pred
        y = h(at) - z if bugs.get("flip") else z - h(at)
        if not bugs.get("no_wrap"):
            y[1] = ekf_ref.wrap_angle(y[1])
        H = H_jac(at)
        S = H @ P_pred @ H.T + R
        K = P_pred @ H.T @ np.linalg.inv(S)
        P_new = (np.eye(3) - K @ H) @ P_pred
        if bugs.get("asym"):
            P_new = P_new + np.array([[0, 1e-3, 0], [0, 0, 0], [0, 0, 0]])
        base = x if bugs.get("correct_prior") else x_pred
        return base + K @ y, P_new, y, S

    return step


@pytest.mark.parametrize("seed", SEEDS)
def test_step_check_passes_the_reference(seed, capsys):
    check_ekf_step(step_ok, seed=seed)
    assert "✓ ekf_step matches" in capsys.readouterr().out


@pytest.mark.parametrize("seed", SEEDS[:10])
def test_step_check_passes_ekf_ref_and_the_textbook_covariance_form(seed):
    check_ekf_step(lambda *a: tuple(ekf_ref.ekf_step(*a))[:4], seed=seed)
    check_ekf_step(_step_with(), seed=seed)  # (I − KH) P⁻ with an explicit inverse: equal to rounding


@pytest.mark.parametrize(
    "bugs, fragment",
    [
        ({"no_wrap": True}, "not wrapped"),
        ({"lin_at_prior": True}, "before the move"),
        ({"no_predict": True}, "predict is skipped"),
        ({"F_at_pred": True}, "F is evaluated at the predicted state"),
        ({"no_Q": True}, "Q is missing"),
        ({"flip": True}, "wrong sign"),
        ({"asym": True}, "P_new"),
        ({"correct_prior": True}, "added to the estimate before the move"),
    ],
)
@pytest.mark.parametrize("seed", [0, 3, 777])
def test_step_check_names_the_mistake(bugs, fragment, seed):
    with pytest.raises(CheckFailed) as err:
        check_ekf_step(_step_with(**bugs), seed=seed)
    assert fragment in str(err.value), str(err.value)


def step_ignores_f_and_F_jac(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    return step_ok(x, P, u, z, Q, R, ekf_ref.unicycle_f, h, ekf_ref.unicycle_F, H_jac)


def step_ignores_h(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    lm = np.array([5.0, 5.0])
    return step_ok(
        x,
        P,
        u,
        z,
        Q,
        R,
        f,
        lambda s: ekf_ref.range_bearing_h(s, lm),
        F_jac,
        lambda s: ekf_ref.range_bearing_H(s, lm),
    )


@pytest.mark.parametrize("seed", [0, 3, 777])
def test_step_check_catches_a_step_that_calls_the_unicycle_itself(seed):
    with pytest.raises(CheckFailed) as err:
        check_ekf_step(step_ignores_f_and_F_jac, seed=seed)
    msg = str(err.value)
    assert "a made-up model that is not the unicycle" in msg and "calls the unicycle itself" in msg, msg


def test_step_check_catches_a_step_with_its_own_measurement_model():
    with pytest.raises(CheckFailed):
        check_ekf_step(step_ignores_h, seed=0)


def test_step_check_requires_z_none_to_return_the_prediction():
    def no_none(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        return step_ok(x, P, u, np.zeros(2) if z is None else z, Q, R, f, h, F_jac, H_jac)

    with pytest.raises(CheckFailed, match="z = None"):
        check_ekf_step(no_none)


def test_step_check_asks_for_the_innovation_and_its_covariance():
    with pytest.raises(CheckFailed, match=r"\(x_new, P_new, y, S\)"):
        check_ekf_step(lambda *a: step_ok(*a)[:2])
    check_ekf_step(lambda *a: step_ok(*a)[:2], with_innovation=False)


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


def step_y_aliases_z(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    if z is None:
        return step_ok(x, P, u, z, Q, R, f, h, F_jac, H_jac)
    F = F_jac(x, u)
    x_pred, P_pred = f(x, u), F @ P @ F.T + Q
    y = z
    y -= h(x_pred)  # writes into the caller's z
    y[1] = ekf_ref.wrap_angle(y[1])
    H = H_jac(x_pred)
    S = H @ P_pred @ H.T + R
    K = np.linalg.solve(S, H @ P_pred).T
    A = np.eye(3) - K @ H
    return x_pred + K @ y, A @ P_pred @ A.T + K @ R @ K.T, y, S


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_step_check_catches_an_innovation_written_into_z(seed):
    with pytest.raises(CheckFailed, match="changed its argument z in place"):
        check_ekf_step(step_y_aliases_z, seed=seed)


# --- found by a third adversarial pass -------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(0, 32, 3))
def test_a_step_that_never_wraps_the_bearing_fails_at_every_seed(seed):
    def no_wrap(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        r = ekf_ref.ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac, residual=ekf_ref.subtract_residual)
        return r.x, r.P, r.y, r.S

    with pytest.raises(CheckFailed, match="the bearing innovation is not wrapped"):
        check_ekf_step(no_wrap, seed=seed)


def test_a_step_may_wrap_the_posterior_heading(capsys):
    def wraps_heading(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        x_new, P_new, y, S = step_ok(x, P, u, z, Q, R, f, h, F_jac, H_jac)
        x_new = x_new.copy()
        x_new[2] = ekf_ref.wrap_angle(x_new[2])
        return x_new, P_new, y, S

    for seed in (7, 13):  # seeds where a posterior heading crosses ±π
        check_ekf_step(wraps_heading, seed=seed)
    assert capsys.readouterr().out.count("✓") == 2


def test_unicycle_F_that_changes_its_x_in_place_is_named():
    def turns_x(x, u):
        x[2] += u[1]  # the heading after the turn, written into the caller's x
        return np.array([[1.0, 0.0, -u[0] * np.sin(x[2])], [0.0, 1.0, u[0] * np.cos(x[2])], [0.0, 0.0, 1.0]])

    with pytest.raises(CheckFailed, match="changed its argument x in place"):
        check_unicycle_F(turns_x)
