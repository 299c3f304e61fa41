"""The measurement-update checks (autograder.checks.update): kf_update, scalar_ekf_update, ekf_update and
kalman_gain pass right answers at many seeds and name each classic slip of the gain, the mean and the
covariance."""

import numpy as np
import pytest
from check_helpers import diagnosed, fails, passes_everywhere
from learner_variants import update_inv, update_joseph

import ekf_ref
from autograder.checks.update import check_ekf_update, check_kalman_gain, check_kf_update, check_scalar_update

SEEDS = range(60)


# --- textbook answers, written without ekf_ref ----------------------------------------------------------


def update_lists(x, P, z, H, R):
    x_new, P_new = update_joseph(x, P, z, H, R)
    return [x_new.tolist(), P_new.tolist()]


def test_update_passes_textbook_answers():
    passes_everywhere(check_kf_update, [update_inv, update_joseph, update_lists], SEEDS, "✓ kf_update")


def _fails(check, fn, *fragments, seed=0):
    """These tests run each check at seed 0 unless they say otherwise."""
    return fails(check, fn, *fragments, seed=seed)


# --- update bugs --------------------------------------------------------------------------------------


def _update_with_gain(gain):
    def update(x, P, z, H, R):
        S = H @ P @ H.T + R
        K = gain(P, H, S, R)
        return x + K @ (z - H @ x), (np.eye(len(x)) - K @ H) @ P

    return update


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (_update_with_gain(lambda P, H, S, R: P @ H.T @ S), "S must be inverted"),
        (_update_with_gain(lambda P, H, S, R: P @ H.T @ np.linalg.inv(H @ P @ H.T)), "R is missing from S"),
        (_update_with_gain(lambda P, H, S, R: H.T @ np.linalg.inv(S)), "the gain has no P"),
        (_update_with_gain(lambda P, H, S, R: np.linalg.solve(S, H @ P)), "is Kᵀ, so add .T"),
        (_update_with_gain(lambda P, H, S, R: np.linalg.inv(S) @ P @ H.T), "mismatched shapes"),
        (_update_with_gain(lambda P, H, S, R: P @ H.T / S), "entry by entry"),
    ],
)
def test_update_diagnoses_a_wrong_gain(bug, fragment):
    _fails(check_kf_update, bug, fragment)


def _with(x_rule=None, P_rule=None):
    def update(x, P, z, H, R):
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        eye = np.eye(len(x))
        x_new = x + K @ (z - H @ x) if x_rule is None else x_rule(x, K, z, H)
        P_new = (eye - K @ H) @ P if P_rule is None else P_rule(P, K, H, R, eye)
        return x_new, P_new

    return update


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (_with(x_rule=lambda x, K, z, H: x - K @ (z - H @ x)), "wrong sign"),
        (_with(x_rule=lambda x, K, z, H: x + K @ (H @ x - z)), "wrong sign"),
        (_with(x_rule=lambda x, K, z, H: x + K @ z), "not z alone"),
        (_with(x_rule=lambda x, K, z, H: x), "x came back unchanged"),
        (_with(P_rule=lambda P, K, H, R, eye: (eye + K @ H) @ P), "(I + K H) P"),
        (_with(P_rule=lambda P, K, H, R, eye: P), "P came back unchanged"),
        (_with(P_rule=lambda P, K, H, R, eye: P @ (eye - K @ H)), "the order matters"),
        (_with(P_rule=lambda P, K, H, R, eye: (eye - K @ H) @ P @ (eye - K @ H).T), "without the + K R Kᵀ"),
        (_with(P_rule=lambda P, K, H, R, eye: P - K @ H), "P − K H"),
    ],
)
def test_update_diagnoses_a_wrong_mean_or_covariance(bug, fragment):
    _fails(check_kf_update, bug, fragment)


def test_update_non_symmetric_covariance_is_named():
    def skewed(x, P, z, H, R):
        x_new, P_new = update_joseph(x, P, z, H, R)
        P_new[0, 1] += 1e-3
        return x_new, P_new

    _fails(check_kf_update, skewed, "not symmetric")


def test_update_column_vector_is_named():
    _fails(
        check_kf_update, lambda x, P, z, H, R: (update_inv(x, P, z, H, R)[0][:, None], P), "vectors are 1-D"
    )


def test_update_writing_into_x_is_caught():
    def in_place(x, P, z, H, R):
        x_new, P_new = update_joseph(x, P, z, H, R)
        x += 0.0 * x + (x_new - x)
        return x, P_new

    _fails(check_kf_update, in_place, "changed its argument x in place")


def test_update_exception_is_reported_with_its_input():
    def broken(x, P, z, H, R):
        raise KeyError("oops")

    _fails(check_kf_update, broken, "kf_update(", "raised KeyError")


# --- more kf_update slips -----------------------------------------------------------------------------


def update_fixed_eye(x, P, z, H, R):
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (z - H @ x), (np.eye(2) - K @ H) @ P


def test_update_names_an_identity_of_fixed_size():
    # the lesson's cart has 2 states; the random cases have up to 4
    _fails(check_kf_update, update_fixed_eye, "np.eye(len(x))")


def test_update_names_a_symmetrization_without_its_half():
    def update_no_half(x, P, z, H, R):
        x_new, P_new = update_joseph(x, P, z, H, R)
        return x_new, P_new + P_new.T

    _fails(check_kf_update, update_no_half, "twice the answer", "(P + Pᵀ) / 2")


EKF_SEEDS = range(40)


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


def test_scalar_update_passes_right_answers():
    passes_everywhere(check_scalar_update, [scalar_right, scalar_joseph], EKF_SEEDS, "K = −0.8")


def test_scalar_update_names_a_missing_wrap():
    msg = fails(check_scalar_update, scalar_no_wrap, "must be wrapped", "angle-wrap bug)")
    assert "one side only" not in msg


@pytest.mark.parametrize("answer", [scalar_wrap_upper_only, scalar_wrap_lower_only])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scalar_update_catches_a_wrap_on_one_side_only_at_any_seed(answer, seed):
    msg = fails(check_scalar_update, answer, "bearing across ±π", "one side only?", seed=seed)
    assert "np.float64" not in msg


# --- ekf_update -------------------------------------------------------------------------------------------


def update_float32_joseph(x, P, z, R, h, H_jac):
    # the Joseph form in single precision, not symmetrized: symmetric to float32's rounding only
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    H, P32, R32 = f32(H_jac(x)), f32(P), f32(R)
    y = f32(z) - f32(h(x))
    y[1] = ekf_ref.wrap_angle(float(y[1]))
    S = H @ P32 @ H.T + R32
    K = np.linalg.solve(S, H @ P32).T
    A = np.eye(3, dtype=np.float32) - K @ H
    return f32(x) + K @ y, A @ P32 @ A.T + K @ R32 @ K.T


def test_a_right_update_in_single_precision_passes():
    passes_everywhere(
        check_ekf_update, [update_float32_joseph], EKF_SEEDS[:10], "matches the reference update"
    )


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


def test_ekf_update_passes_a_right_answer():
    passes_everywhere(check_ekf_update, [update_right], EKF_SEEDS, "matches the reference update")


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

    msg = fails(check_ekf_update, covariance_slip, "returns a wrong P_new", fragment)
    assert "check S = H P Hᵀ + R" not in msg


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


# --- kalman_gain --------------------------------------------------------------------------------------------


def gain_solve(P, H, R):
    return np.linalg.solve(H @ P @ H.T + R, H @ P).T


def gain_inverse(P, H, R):
    return P @ H.T @ np.linalg.inv(H @ P @ H.T + R)


def test_kalman_gain_passes_right_answers():
    passes_everywhere(
        check_kalman_gain, [gain_solve, gain_inverse], SEEDS, "✓ kalman_gain reproduces K = −0.8"
    )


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


def test_kalman_gain_names_p_changed_in_place_with_advice_about_p():
    def updates_P_too(P, H, R):
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        P -= K @ H @ P
        return K

    msg = fails(check_kalman_gain, updates_P_too, "changed its argument P in place", "P -= ...")
    assert "S = R" not in msg


# --- issue 13: the whole catalogue in every update, the diagnosis first, the pair strict -----------------


def _ekf_update_with(gain=None, innovation=None, P_rule=None):
    """A chapter 5 update with one classic slip (the same ones chapter 1's check names)."""

    def update(x, P, z, R, h, H_jac):
        H = H_jac(x)
        y = z - h(x)
        y[1] = ekf_ref.wrap_angle(y[1])
        y = innovation(y, z) if innovation else y
        S = H @ P @ H.T + R
        K = gain(P, H, S, R) if gain else np.linalg.solve(S, H @ P).T
        A = np.eye(3) - K @ H
        return x + K @ y, (P_rule(P, K, H, R) if P_rule else A @ P @ A.T + K @ R @ K.T)

    return update


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (_ekf_update_with(gain=lambda P, H, S, R: P @ H.T @ S), "K = P Hᵀ S: S must be inverted"),
        (
            _ekf_update_with(gain=lambda P, H, S, R: P @ H.T @ np.linalg.inv(H @ P @ H.T)),
            "R is missing from S",
        ),
        (_ekf_update_with(gain=lambda P, H, S, R: H.T @ np.linalg.inv(S)), "the gain has no P"),
        (_ekf_update_with(gain=lambda P, H, S, R: P @ H.T / np.diag(S)), "inverted entry by entry"),
        (
            _ekf_update_with(innovation=lambda y, z: -y),
            "the correction has the wrong sign: x̂ = x̂⁻ + K (z − h(x̂⁻))",
        ),
        (_ekf_update_with(innovation=lambda y, z: z), "not z alone"),
        (_ekf_update_with(P_rule=lambda P, K, H, R: P @ (np.eye(3) - K @ H)), "the order matters"),
    ],
)
@pytest.mark.parametrize("seed", [0, 4])
def test_ekf_update_names_chapter_1s_mistakes_first_in_its_message(bug, fragment, seed):
    diagnosed(check_ekf_update, bug, fragment, seed=seed)


@pytest.mark.parametrize("answer", [update_wrap_upper_only, update_wrap_lower_only])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ekf_update_says_a_wrap_handles_one_side_only(answer, seed):
    diagnosed(check_ekf_update, answer, "one side only", "angle-wrap bug", seed=seed)


def test_ekf_update_must_return_the_pair_and_nothing_more():
    fails(check_ekf_update, lambda *a: (*update_right(*a), None), "got a tuple of 3 items")


def test_kf_update_must_return_the_pair_and_nothing_more():
    fails(check_kf_update, lambda *a: (*update_joseph(*a), None), "got a tuple of 3 items")


def test_kf_update_names_a_gain_inverted_entry_by_entry():
    _fails(
        check_kf_update, _update_with_gain(lambda P, H, S, R: P @ H.T / np.diag(S)), "inverted entry by entry"
    )


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda *a: _scalar(*a, K_of=lambda P, H, S: P * H * S), "K = P Hᵀ S: S must be inverted"),
        (lambda *a: _scalar(*a, K_of=lambda P, H, S: P * H / (H * P * H)), "R is missing from S"),
        (lambda *a: _scalar(*a, K_of=lambda P, H, S: H / S), "the gain has no P"),
        (lambda *a: _scalar(*a, y_of=lambda z, zp: z), "not z alone"),
    ],
)
def test_scalar_update_names_the_whole_catalogue(answer, fragment):
    diagnosed(check_scalar_update, answer, fragment)


@pytest.mark.parametrize(
    ("P_of", "fragment"),
    [
        (lambda P, K, H, R: (1 - K * H) ** 2 * P, "missing its + K R Kᵀ term"),
        (lambda P, K, H, R: P - K * H, "P − K H subtracts a gain"),
        (lambda P, K, H, R: P, "P_new is the prior P"),
    ],
)
def test_scalar_update_names_a_covariance_slip(P_of, fragment):
    def answer(x, P, z, z_pred, H, R):
        x_new, _, K = _scalar(x, P, z, z_pred, H, R)
        return x_new, P_of(P, K, H, R), K

    diagnosed(check_scalar_update, answer, "returns a wrong P_new", fragment)


def test_scalar_update_may_wrap_its_posterior_heading():
    # the state of this update is a heading: x + K y and its wrap into (−π, π] are the same angle
    def scalar_wrapped(*a):
        x, P, K = scalar_right(*a)
        return ekf_ref.wrap_angle(x), P, K

    passes_everywhere(check_scalar_update, [scalar_wrapped], EKF_SEEDS, "✓")


def test_scalar_update_puts_the_wrap_diagnosis_first():
    diagnosed(check_scalar_update, scalar_no_wrap, "must be wrapped", "angle-wrap bug)")


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda P, H, R: H.T @ np.linalg.inv(H @ P @ H.T + R), "the gain has no P"),
        (lambda P, H, R: P @ H.T / np.diag(H @ P @ H.T + R), "inverted entry by entry"),
        (lambda P, H, R: np.linalg.inv(H @ P @ H.T + R) @ P @ H.T, "a product with mismatched shapes"),
    ],
)
def test_kalman_gain_gets_chapter_1s_gain_mistakes_too(answer, fragment):
    diagnosed(check_kalman_gain, answer, fragment)


# --- issue 20: the slips of S and R named, in chapters 1, 5 and 10 --------------------------------------

_GAIN_SLIPS = [
    (lambda P, H, S, R: P @ H.T @ np.linalg.inv(H @ P @ H.T + R / 10), "S has R/10 where it needs R"),
    (lambda P, H, S, R: P @ H.T @ np.linalg.inv(H @ P @ H.T + 10 * R), "S has 10 R where it needs R"),
    (lambda P, H, S, R: P @ H.T / S[0, 0], "only S[0, 0] is used"),
    (lambda P, H, S, R: P @ H.T @ (1 / S), "1/S inverts S entry by entry"),
    # the same slip computed in another order: 1/S of a tiny entry is huge, and only relatively close
    (lambda P, H, S, R: (P @ H.T) @ (1.0 / (H @ (P @ H.T) + R)), "1/S inverts S entry by entry"),
]


@pytest.mark.parametrize(("gain", "fragment"), _GAIN_SLIPS)
@pytest.mark.parametrize("seed", [0, 5])
def test_kf_update_names_the_slips_of_S_and_R(gain, fragment, seed):
    diagnosed(check_kf_update, _update_with_gain(gain), fragment, seed=seed)


@pytest.mark.parametrize(("gain", "fragment"), _GAIN_SLIPS)
@pytest.mark.parametrize("seed", [0, 5])
def test_ekf_update_names_the_slips_of_S_and_R(gain, fragment, seed):
    diagnosed(check_ekf_update, _ekf_update_with(gain=gain), fragment, seed=seed)


@pytest.mark.parametrize(("gain", "fragment"), _GAIN_SLIPS)
@pytest.mark.parametrize("seed", [0, 5])
def test_kalman_gain_names_the_slips_of_S_and_R(gain, fragment, seed):
    diagnosed(check_kalman_gain, lambda P, H, R: gain(P, H, H @ P @ H.T + R, R), fragment, seed=seed)


def test_scalar_update_names_a_scaled_R():
    def r_over_10(x, P, z, z_pred, H, R):
        K = P * H / (H * P * H + R / 10)
        return x + K * ekf_ref.wrap_angle(z - z_pred), (1 - K * H) * P, K

    diagnosed(check_scalar_update, r_over_10, "S has R/10 where it needs R")


# --- R where S belongs, H taken again at the updated state ----------------------------------------------

R_FOR_S = "R is used where S belongs"


def test_a_gain_with_R_where_S_belongs_is_named_in_every_update():
    def kf(x, P, z, H, R):
        K = P @ H.T @ np.linalg.inv(R)
        return x + K @ (z - H @ x), (np.eye(len(x)) - K @ H) @ P

    def scalar(x, P, z, z_pred, H, R):
        K = P * H / R
        return x + K * ekf_ref.wrap_angle(z - z_pred), (1 - K * H) * P, K

    def ekf(x, P, z, R, h, H_jac):
        H, y = H_jac(x), z - h(x)
        y[1] = ekf_ref.wrap_angle(y[1])
        K = P @ H.T @ np.linalg.inv(R)
        return x + K @ y, (np.eye(3) - K @ H) @ P

    fails(check_kf_update, kf, R_FOR_S)
    fails(check_scalar_update, scalar, R_FOR_S)
    fails(check_ekf_update, ekf, R_FOR_S)
    fails(check_kalman_gain, lambda P, H, R: P @ H.T @ np.linalg.inv(R), R_FOR_S)


@pytest.mark.parametrize("joseph", [False, True], ids=["simple form", "Joseph form"])
def test_an_update_that_takes_H_again_at_the_updated_state_is_named(joseph):
    def update(x, P, z, R, h, H_jac):
        H, y = H_jac(x), z - h(x)
        y[1] = ekf_ref.wrap_angle(y[1])
        K = np.linalg.solve(H @ P @ H.T + R, H @ P).T
        x_new = x + K @ y
        A = np.eye(3) - K @ H_jac(x_new)
        return x_new, (A @ P @ A.T + K @ R @ K.T) if joseph else A @ P

    fails(check_ekf_update, update, "H is taken again at the updated x for P_new")


def test_a_gain_reshaped_instead_of_transposed_is_named():
    def update(x, P, z, R, h, H_jac):
        H, y = H_jac(x), z - h(x)
        y[1] = ekf_ref.wrap_angle(y[1])
        K = np.linalg.solve(H @ P @ H.T + R, H @ P).reshape(3, 2)
        A = np.eye(3) - K @ H
        return x + K @ y, A @ P @ A.T + K @ R @ K.T

    fails(check_ekf_update, update, "`.reshape(n, m)` is not a transpose")
    fails(
        check_kalman_gain,
        lambda P, H, R: np.linalg.solve(H @ P @ H.T + R, H @ P).reshape(P.shape[0], H.shape[0]),
        "`.reshape(n, m)` is not a transpose",
    )
