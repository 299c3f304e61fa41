"""Chapter 5's update checks (autograder.checks.update) on learner-style answers: right ones pass at
many seeds, each bug class fails with the message a learner needs."""

import numpy as np
import pytest
from check_helpers import fails

import ekf_ref
from autograder.checks.finite_difference import check_forward_jacobian
from autograder.checks.update import check_ekf_update, check_scalar_update

SEEDS = range(40)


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


@pytest.mark.parametrize("answer", [fj_right, fj_vectorized])
@pytest.mark.parametrize("seed", SEEDS)
def test_forward_jacobian_passes_right_answers(answer, seed, capsys):
    check_forward_jacobian(answer, seed=seed)
    assert "integer x" in capsys.readouterr().out


def test_forward_jacobian_names_an_integer_x():
    fails(check_forward_jacobian, fj_int_copy, "integer x = [1, -1, 0]", "dtype=float")


def test_forward_jacobian_names_division_by_2eps():
    fails(check_forward_jacobian, fj_over_2eps, "did you divide by 2ε?")


def test_forward_jacobian_names_a_transposed_result():
    fails(check_forward_jacobian, fj_transposed, "shape")


# --- scalar_ekf_update ----------------------------------------------------------------------------------


def scalar_right(x, P, z, z_pred, H, R):
    y = ekf_ref.wrap_angle(z - z_pred)
    S = H * P * H + R
    K = P * H / S
    return x + K * y, (1 - K * H) * P, K


def scalar_joseph(x, P, z, z_pred, H, R):
    y = (z - z_pred + np.pi) % (2 * np.pi) - np.pi
    S = H * P * H + R
    K = P * H / S
    return x + K * y, (1 - K * H) ** 2 * P + K * R * K, K


def scalar_no_wrap(x, P, z, z_pred, H, R):
    S = H * P * H + R
    K = P * H / S
    return x + K * (z - z_pred), (1 - K * H) * P, K


def scalar_wrap_upper_only(x, P, z, z_pred, H, R):
    y = z - z_pred
    if y > np.pi:
        y -= 2 * np.pi
    S = H * P * H + R
    K = P * H / S
    return x + K * y, (1 - K * H) * P, K


def scalar_wrap_lower_only(x, P, z, z_pred, H, R):
    y = z - z_pred
    if y < -np.pi:
        y += 2 * np.pi
    S = H * P * H + R
    K = P * H / S
    return x + K * y, (1 - K * H) * P, K


@pytest.mark.parametrize("answer", [scalar_right, scalar_joseph])
@pytest.mark.parametrize("seed", SEEDS)
def test_scalar_update_passes_right_answers(answer, seed, capsys):
    check_scalar_update(answer, seed=seed)
    assert "K = −0.8" in capsys.readouterr().out


def test_scalar_update_names_a_missing_wrap():
    msg = fails(check_scalar_update, scalar_no_wrap, "must be wrapped", "angle-wrap bug)")
    assert "one side only" not in msg


@pytest.mark.parametrize("answer", [scalar_wrap_upper_only, scalar_wrap_lower_only])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scalar_update_catches_a_wrap_on_one_side_only_at_any_seed(answer, seed):
    msg = fails(check_scalar_update, answer, "bearing across ±π", "one side only?", seed=seed)
    assert "np.float64" not in msg


# --- ekf_update -------------------------------------------------------------------------------------------


def update_right(x, P, z, R, h, H_jac):
    H = H_jac(x)
    y = z - h(x)
    y[1] = ekf_ref.wrap_angle(y[1])
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    A = np.eye(3) - K @ H
    return x + K @ y, A @ P @ A.T + K @ R @ K.T


def update_mutates(x, P, z, R, h, H_jac):
    H = H_jac(x)
    y = z - h(x)
    y[1] = ekf_ref.wrap_angle(y[1])
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x += K @ y
    P -= K @ S @ K.T
    return x, P


def update_no_wrap(x, P, z, R, h, H_jac):
    H = H_jac(x)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (z - h(x)), (np.eye(3) - K @ H) @ P


@pytest.mark.parametrize("seed", SEEDS)
def test_ekf_update_passes_a_right_answer(seed, capsys):
    check_ekf_update(update_right, seed=seed)
    assert "matches the reference update" in capsys.readouterr().out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ekf_update_catches_an_update_written_into_its_inputs(seed):
    fails(check_ekf_update, update_mutates, "changed its argument x in place", seed=seed)


def test_ekf_update_names_a_missing_wrap():
    fails(check_ekf_update, update_no_wrap, "angle-wrap bug")


def update_wrap_upper_only(x, P, z, R, h, H_jac):
    H = H_jac(x)
    y = z - h(x)
    if y[1] > np.pi:
        y[1] -= 2 * np.pi
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    return x + K @ y, (np.eye(3) - K @ H) @ P @ (np.eye(3) - K @ H).T + K @ R @ K.T


def update_wrap_lower_only(x, P, z, R, h, H_jac):
    H = H_jac(x)
    y = z - h(x)
    if y[1] < -np.pi:
        y[1] += 2 * np.pi
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    return x + K @ y, (np.eye(3) - K @ H) @ P @ (np.eye(3) - K @ H).T + K @ R @ K.T


@pytest.mark.parametrize("answer", [update_wrap_upper_only, update_wrap_lower_only])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ekf_update_catches_a_wrap_on_one_side_at_every_seed(answer, seed):
    fails(
        check_ekf_update, answer, "a landmark behind the robot, read across ±π", "angle-wrap bug", seed=seed
    )


def fj_central(fun, x, eps=1e-5):
    x = np.asarray(x, dtype=float)
    return np.column_stack([(fun(x + eps * e) - fun(x - eps * e)) / (2 * eps) for e in np.eye(x.size)])


def test_forward_jacobian_names_a_central_difference_with_enough_digits():
    msg = fails(check_forward_jacobian, fj_central, "central difference", "forward one")
    assert "is -0.600000, expected -0.599936" in msg, msg  # digits enough to tell them apart


def update_mod_2pi(x, P, z, R, h, H_jac):
    H = H_jac(x)
    y = z - h(x)
    y[1] = np.mod(y[1], 2 * np.pi)
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    A = np.eye(3) - K @ H
    return x + K @ y, A @ P @ A.T + K @ R @ K.T


def test_ekf_update_names_a_wrap_into_0_2pi():
    fails(check_ekf_update, update_mod_2pi, "np.mod wraps into [0, 2π)")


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


def test_update_may_wrap_the_posterior_heading(capsys):
    def wraps_heading(x, P, z, R, h, H_jac):
        x_new, P_new = update_right(x, P, z, R, h, H_jac)
        x_new[2] = ekf_ref.wrap_angle(x_new[2])
        return x_new, P_new

    for seed in (7, 9, 10, 13, 29):  # seeds where a posterior heading crosses ±π
        check_ekf_update(wraps_heading, seed=seed)
    assert capsys.readouterr().out.count("✓") == 5


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda x, P, K, H, R: (np.eye(3) + K @ H) @ P, "the sign in (I − K H) is flipped"),
        (lambda x, P, K, H, R: (np.eye(3) - K @ H) @ P @ (np.eye(3) - K @ H).T, "missing its + K R Kᵀ term"),
        (lambda x, P, K, H, R: P, "P_new is the prior P"),
    ],
)
def test_update_names_the_covariance_slip_when_the_mean_is_right(edit, fragment):
    def covariance_slip(x, P, z, R, h, H_jac):
        x_new, _ = update_right(x, P, z, R, h, H_jac)
        H = H_jac(x)
        K = np.linalg.solve(H @ P @ H.T + R, H @ P).T
        return x_new, edit(x, P, K, H, R)

    msg = fails(check_ekf_update, covariance_slip, "P_new differs", fragment)
    assert "check S = H P Hᵀ + R" not in msg


def test_range_bearing_H_that_changes_its_landmark_in_place_is_named():
    from autograder.checks.jacobian import check_range_bearing_H

    def moves_landmark(x, landmark):
        d = landmark
        d -= x[:2]  # writes into the caller's landmark
        dx, dy = d
        r2 = dx**2 + dy**2
        return np.array([[-dx / np.sqrt(r2), -dy / np.sqrt(r2), 0.0], [dy / r2, -dx / r2, -1.0]])

    fails(check_range_bearing_H, moves_landmark, "changed its argument landmark in place")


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


def _scalar(
    x, P, z, z_pred, H, R, *, K_of=lambda P, H, S: P * H / S, y_of=lambda z, zp: ekf_ref.wrap_angle(z - zp)
):
    K = K_of(P, H, H * P * H + R)
    return x + K * y_of(z, z_pred), (1 - K * H) * P, K


def test_scalar_update_accepts_its_three_numbers_in_an_array(capsys):
    check_scalar_update(lambda *a: np.array(_scalar(*a)))
    assert "✓" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda *a: _scalar(*a, K_of=lambda P, H, S: P / S), "H belongs in the numerator"),
        (lambda *a: _scalar(*a, y_of=lambda z, zp: np.mod(z - zp, 2 * np.pi)), "np.mod wraps the innovation"),
        (
            lambda *a: _scalar(*a, y_of=lambda z, zp: ekf_ref.wrap_angle(zp - z)),
            "the innovation has the wrong sign",
        ),
        (lambda *a: (lambda r: (r[0], r[2], r[1]))(_scalar(*a)), "in the order (x_new, P_new, K)"),
    ],
)
def test_scalar_update_names_more_slips(answer, fragment):
    fails(check_scalar_update, answer, fragment)
