"""The whole-step check (autograder.checks.step): ekf_step passes right steps, including one without a
sighting and a model that is not the unicycle, and names each classic slip of the predict and update."""

import numpy as np
import pytest

import ekf_ref
from autograder.checks.common import CheckFailed
from autograder.checks.step import check_ekf_step

SEEDS = range(60)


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
def test_step_check_passes_the_textbook_covariance_form(seed):
    check_ekf_step(_step_with(), seed=seed)  # (I − KH) P⁻ with an explicit inverse: equal to rounding


def test_step_check_refuses_a_step_that_calls_ekf_ref():
    # right numbers, but the exercise is the step itself (issue 13)
    with pytest.raises(CheckFailed, match="calls ekf_ref.ekf_step"):
        check_ekf_step(lambda *a: tuple(ekf_ref.ekf_step(*a))[:4])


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
    with pytest.raises(CheckFailed, match="the bearing innovation is not wrapped"):
        check_ekf_step(_step_with(no_wrap=True), seed=seed)


def test_a_step_may_wrap_the_posterior_heading(capsys):
    def wraps_heading(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        x_new, P_new, y, S = step_ok(x, P, u, z, Q, R, f, h, F_jac, H_jac)
        x_new = x_new.copy()
        x_new[2] = ekf_ref.wrap_angle(x_new[2])
        return x_new, P_new, y, S

    for seed in (7, 13):  # seeds where a posterior heading crosses ±π
        check_ekf_step(wraps_heading, seed=seed)
    assert capsys.readouterr().out.count("✓") == 2
