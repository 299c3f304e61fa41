"""The whole-step check (autograder.checks.step): ekf_step passes right steps, including one without a
sighting and a model that is not the unicycle, and names each classic slip of the predict and update."""

import learner_variants
import numpy as np
import pytest
from check_helpers import diagnosed, passes_everywhere

import ekf_ref
from autograder.checks.common import CheckFailed
from autograder.checks.step import check_ekf_step

SEEDS = range(60)


# --- ekf_step (chapter 6's first exercise) ------------------------------------------------------


#: A right ekf_step, written as a learner would (tests/_helpers/learner_variants.py).
step_ok = learner_variants.step()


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


def test_step_check_passes_the_reference():
    passes_everywhere(check_ekf_step, [step_ok], SEEDS, "✓ ekf_step matches")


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


# --- issue 13: the whole update catalogue, the wraps and the states h and H are evaluated at --------------


def _step_slip(h_at_prior=False, H_at_prior=False, wrap="both", gain=None, innovation=None, P_rule=None):
    def step(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        F = F_jac(x, u)
        x_pred, P_pred = f(x, u), F @ P @ F.T + Q
        if z is None:
            return x_pred, P_pred, None, None
        y = z - h(x if h_at_prior else x_pred)
        if wrap == "both":
            y[1] = ekf_ref.wrap_angle(y[1])
        elif wrap == "mod":
            y[1] = np.mod(y[1], 2 * np.pi)
        elif wrap == "atan2":
            y[1] = np.arctan2(np.sin(y[1]), np.cos(y[1]))
        elif wrap == "upper" and y[1] > np.pi:
            y[1] -= 2 * np.pi
        elif wrap == "lower" and y[1] < -np.pi:
            y[1] += 2 * np.pi
        H = H_jac(x if H_at_prior else x_pred)
        S = H @ P_pred @ H.T + R
        K = gain(P_pred, H, S, R) if gain else np.linalg.solve(S, H @ P_pred).T
        dx = K @ (innovation(y, z) if innovation else y)
        A = np.eye(3) - K @ H
        P_new = P_rule(P_pred, K, H, R) if P_rule else A @ P_pred @ A.T + K @ R @ K.T
        return x_pred + dx, P_new, y, S

    return step


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (_step_slip(H_at_prior=True), "H is evaluated at the state before the move (h at the prediction)"),
        (_step_slip(h_at_prior=True), "h is evaluated at the state before the move (H at the prediction)"),
        (_step_slip(wrap="mod"), "np.mod into [0, 2π)"),
        (_step_slip(wrap="upper"), "wrapped above +π only"),
        (_step_slip(wrap="lower"), "wrapped below −π only"),
        (_step_slip(gain=lambda P, H, S, R: P @ H.T @ S), "K = P Hᵀ S: S must be inverted"),
        (_step_slip(gain=lambda P, H, S, R: P @ H.T @ np.linalg.inv(H @ P @ H.T)), "R is missing from S"),
        (_step_slip(innovation=lambda y, z: z), "not z alone"),
        (_step_slip(P_rule=lambda P, K, H, R: P - K @ H), "P − K H subtracts a gain"),
        (_step_slip(P_rule=lambda P, K, H, R: (np.eye(3) + K @ H) @ P), "the sign in (I − K H) is flipped"),
    ],
)
@pytest.mark.parametrize("seed", [0, 3, 777])
def test_step_check_names_the_whole_update_catalogue_first(bug, fragment, seed):
    diagnosed(check_ekf_step, bug, fragment, seed=seed)


def test_step_check_wants_exactly_four_things_back():
    with pytest.raises(CheckFailed, match="got a tuple of 5 items"):
        check_ekf_step(lambda *a: (*step_ok(*a), None))


@pytest.mark.parametrize("seed", SEEDS[:10])
def test_step_check_passes_a_wrap_by_arctan2(seed, capsys):
    check_ekf_step(_step_slip(wrap="atan2"), seed=seed)
    assert "✓" in capsys.readouterr().out


def step_float32(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    # a right step computed in single precision, P symmetrized (the tolerance policy accepts it)
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    F, P32 = f32(F_jac(x, u)), f32(P)
    x_pred, P_pred = f32(f(x, u)), F @ P32 @ F.T + f32(Q)
    if z is None:
        return x_pred, P_pred, None, None
    H = f32(H_jac(x_pred))
    y = f32(z) - f32(h(x_pred))
    y[1] = ekf_ref.wrap_angle(float(y[1]))
    S = H @ P_pred @ H.T + f32(R)
    K = P_pred @ H.T @ np.linalg.inv(S)
    P_new = (np.eye(3, dtype=np.float32) - K @ H) @ P_pred
    return x_pred + K @ y, (P_new + P_new.T) / 2, y, S


def step_off_by_1e6(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    x_new, P_new, y, S = step_ok(x, P, u, z, Q, R, f, h, F_jac, H_jac)
    return x_new + 1e-6, P_new, y, S


def test_a_right_step_in_single_precision_passes():
    passes_everywhere(check_ekf_step, [step_float32], range(10), "✓ ekf_step matches the reference step")


def test_a_float64_step_off_by_a_millionth_fails_and_shows_the_digits_that_differ():
    with pytest.raises(CheckFailed) as info:
        check_ekf_step(step_off_by_1e6)
    message = str(info.value)
    yours = next(line for line in message.splitlines() if line.strip().startswith("x_new: yours"))
    got, want = (part.split("[")[1].split("]")[0] for part in yours.split(", expected"))
    assert got != want, yours  # the values shown differ on screen
