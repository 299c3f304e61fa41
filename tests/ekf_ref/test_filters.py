"""KF / EKF steps: the EKF reduces to the KF on a linear model, the lesson's worked update, batching."""

import numpy as np
import pytest

from ekf_ref import (
    Update,
    cv_F,
    cv_H,
    cv_Q,
    ekf_predict,
    ekf_predict_batch,
    ekf_step,
    ekf_step_batch,
    ekf_update,
    ekf_update_batch,
    kf_predict,
    kf_update,
    range_bearing_H,
    range_bearing_h,
    range_bearing_H_multi,
    range_bearing_h_multi,
    range_bearing_residual,
    subtract_residual,
    unicycle_F,
    unicycle_f,
)


def _h(lm):
    return lambda s: range_bearing_h(s, lm)


def _H(lm):
    return lambda s: range_bearing_H(s, lm)


# --- an independent textbook Kalman filter (explicit inverse, simple covariance form) -------------


def textbook_predict(x, P, F, Q):
    return F @ x, F @ P @ F.T + Q


def textbook_update(x, P, z, H, R):
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ (z - H @ x)
    P = (np.eye(len(x)) - K @ H) @ P
    return x, P, S, K


def _linear_track(rng, steps, dt=0.1, q=0.5, r_std=0.3, dims=2):
    """Positions of a white-acceleration track and noisy measurements of them."""
    F, Q = cv_F(dt, dims), cv_Q(dt, q, dims)
    truth = np.zeros(2 * dims)
    zs = []
    for _ in range(steps):
        truth = F @ truth + rng.multivariate_normal(np.zeros(2 * dims), Q)
        zs.append(truth[:dims] + r_std * rng.standard_normal(dims))
    return zs


def test_ekf_on_a_linear_model_equals_the_kf_and_the_textbook_filter():
    rng = np.random.default_rng(2024)
    dt, q, dims = 0.1, 0.5, 2
    F, H, Q, R = cv_F(dt, dims), cv_H(dims), cv_Q(dt, q, dims), np.diag([0.09, 0.16])
    x0, P0 = rng.normal(size=4), np.diag([1.0, 1.0, 4.0, 4.0])
    ekf = kf = book = (x0, P0)
    for z in _linear_track(rng, 300, dt, q, dims=dims):
        ekf = ekf_predict(*ekf, None, Q, lambda x, u: F @ x, lambda x, u: F)
        ekf_up = ekf_update(*ekf, z, R, lambda x: H @ x, lambda x: H, residual=subtract_residual)
        ekf = (ekf_up.x, ekf_up.P)

        kf = kf_predict(*kf, F, Q)
        kf_up = kf_update(*kf, z, H, R)
        kf = (kf_up.x, kf_up.P)

        book = textbook_predict(*book, F, Q)
        bx, bP, bS, bK = textbook_update(*book, z, H, R)
        book = (bx, bP)

        np.testing.assert_allclose(ekf[0], kf[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ekf[1], kf[1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ekf_up.S, kf_up.S, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ekf_up.K, kf_up.K, rtol=0, atol=1e-12)
        # the Joseph form equals (I - KH)P when K is the optimal gain
        np.testing.assert_allclose(ekf[0], book[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ekf[1], book[1], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ekf_up.K, bK, rtol=1e-9, atol=1e-9)


def test_kf_predict_applies_the_control_input():
    F, Q = cv_F(1.0), np.zeros((2, 2))
    B, u = np.array([[0.5], [1.0]]), np.array([2.0])  # a = 2 m/s² for 1 s
    pred = kf_predict([0.0, 0.0], np.eye(2), F, Q, B=B, u=u)
    np.testing.assert_allclose(pred.x, [1.0, 2.0])
    np.testing.assert_allclose(pred.P, [[2.0, 1.0], [1.0, 1.0]])


def test_joseph_form_keeps_the_covariance_symmetric_and_psd():
    # Precise measurements of a vague state are where (I - KH)P loses symmetry and definiteness.
    rng = np.random.default_rng(77)
    worst_joseph, worst_simple = 0.0, 0.0
    for _ in range(500):
        A = rng.normal(size=(3, 3))
        P = A @ A.T * 10 ** rng.uniform(0, 8) + 1e-3 * np.eye(3)
        H, R = rng.normal(size=(2, 3)), 10 ** rng.uniform(-12, -6) * np.eye(2)
        z = rng.normal(size=2)
        up = kf_update(np.zeros(3), P, z, H, R)
        np.testing.assert_array_equal(up.P, up.P.T)
        scale = np.abs(P).max()
        worst_joseph = min(worst_joseph, np.linalg.eigvalsh(up.P).min() / scale)
        _, P_simple, _, _ = textbook_update(np.zeros(3), P, z, H, R)
        P_simple = 0.5 * (P_simple + P_simple.T)
        worst_simple = min(worst_simple, np.linalg.eigvalsh(P_simple).min() / scale)
    assert worst_joseph > -1e-14
    # the guard has teeth: the simple form, even symmetrized, goes negative on the same cases
    assert worst_simple < -1e-14


# --- chapter 4: the 1-D bearing update ------------------------------------------------------------

THETA = 0.3
PHI_PRED = np.arctan2(4.0, 3.0) - THETA  # 0.627: the bearing to (5, 5) from (2, 1) facing 0.3 rad


def _bearing_h(x):
    return np.array([np.arctan2(4.0, 3.0) - x[0]])


def test_one_d_bearing_update_of_the_lesson_with_ekf_update():
    up = ekf_update([THETA], [[0.04]], [0.50], [[0.01]], _bearing_h, lambda x: np.array([[-1.0]]))
    assert round(float(up.y[0]), 4) == -0.1273  # 0.50 - 0.6273
    assert up.S[0, 0] == pytest.approx(0.05)
    assert up.K[0, 0] == pytest.approx(-0.8)
    assert round(float(up.K[0, 0] * up.y[0]), 3) == 0.102
    assert up.x[0] == pytest.approx(THETA + 0.8 * (PHI_PRED - 0.50))
    assert up.P[0, 0] == pytest.approx(0.008)


def test_one_d_bearing_update_of_the_lesson_with_kf_update():
    # linear stand-in: H x = -θ, so z_lin = y + H x makes the innovation the lesson's y
    y = 0.50 - PHI_PRED
    up = kf_update([THETA], [[0.04]], [y - THETA], [[-1.0]], [[0.01]])
    assert up.y[0] == pytest.approx(y)
    assert up.S[0, 0] == pytest.approx(0.05)
    assert up.K[0, 0] == pytest.approx(-0.8)
    assert round(float(up.x[0] - THETA), 3) == 0.102
    assert up.P[0, 0] == pytest.approx(0.008)


# --- the bearing residual --------------------------------------------------------------------------


def test_bearing_residual_is_wrapped_across_pi():
    y = range_bearing_residual(np.array([4.0, 3.1]), np.array([4.0, -3.1]))
    assert y[1] == pytest.approx(6.2 - 2 * np.pi)  # -0.083, not 6.2
    assert round(float(y[1]), 3) == -0.083
    assert y[0] == 0.0


def test_bearing_residual_wraps_every_bearing_of_a_stack():
    z = np.array([[1.0, 3.1, 2.0, -3.0], [5.0, 0.1, 6.0, 0.2]])
    z_pred = np.array([[1.5, -3.1, 2.5, 3.0], [4.0, 0.0, 6.5, 0.1]])
    expected = np.array([[-0.5, 6.2 - 2 * np.pi, -0.5, 2 * np.pi - 6.0], [1.0, 0.1, -0.5, 0.1]])
    np.testing.assert_allclose(range_bearing_residual(z, z_pred), expected, atol=1e-12)


def test_ekf_update_subtracts_by_default_and_wraps_the_bearing_when_asked():
    x, lm = np.array([0.0, 0.0, 0.0]), np.array([-4.0, -4.0 * np.tan(0.0416)])  # bearing ≈ -π + 0.04
    z_pred = range_bearing_h(x, lm)
    assert z_pred[1] == pytest.approx(-3.1, abs=1e-3)
    z, P, R = [z_pred[0], 3.1], np.eye(3) * 0.01, np.diag([0.01, 0.01])
    plain = ekf_update(x, P, z, R, _h(lm), _H(lm))  # any sensor: z - h(x), nothing wrapped
    assert plain.y[1] == pytest.approx(3.1 - z_pred[1])
    up = ekf_update(x, P, z, R, _h(lm), _H(lm), range_bearing_residual)
    assert up.y[1] == pytest.approx(3.1 - z_pred[1] - 2 * np.pi)
    assert abs(up.y[1]) < 0.1


def test_a_measurement_without_angles_is_never_wrapped():
    """A position-velocity reading [p, v] with v = 4 rad-sized: the default leaves v alone (the old
    default wrapped every odd component of any measurement)."""
    x, P = np.array([0.0, 0.0]), np.eye(2)
    up = ekf_update(x, P, [0.0, 4.0], np.eye(2), lambda s: s, lambda s: np.eye(2))
    assert up.y == pytest.approx([0.0, 4.0])


# --- step = predict + update ------------------------------------------------------------------------


LM = np.array([5.0, 5.0])
X0 = np.array([2.0, 1.0, 0.3])
P0 = np.diag([0.04, 0.04, 0.01])
U = np.array([0.5, 0.05])
Q = np.diag([0.03, 0.03, 0.01]) ** 2
R = np.diag([0.15, 0.03]) ** 2
Z = np.array([4.6, 0.55])


def test_ekf_step_is_the_textbook_predict_then_update_at_the_predicted_pose():
    step = ekf_step(X0, P0, U, Z, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM))
    # written out independently: F and H by hand, the inverse of S, the simple covariance form
    th, v = X0[2], U[0]
    x_pred = X0 + np.array([v * np.cos(th), v * np.sin(th), U[1]])
    F = np.array([[1.0, 0.0, -v * np.sin(th)], [0.0, 1.0, v * np.cos(th)], [0.0, 0.0, 1.0]])
    P_pred = F @ P0 @ F.T + Q
    dx, dy = LM - x_pred[:2]
    r2 = dx * dx + dy * dy
    H = np.array([[-dx, -dy, 0.0] / np.sqrt(r2), [dy / r2, -dx / r2, -1.0]])
    y = Z - np.array([np.sqrt(r2), np.arctan2(dy, dx) - x_pred[2]])
    S = H @ P_pred @ H.T + R
    K = P_pred @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(step.y, y, rtol=1e-12)
    np.testing.assert_allclose(step.S, S, rtol=1e-12)
    np.testing.assert_allclose(step.K, K, rtol=1e-10)
    np.testing.assert_allclose(step.x, x_pred + K @ y, rtol=1e-12)
    np.testing.assert_allclose(step.P, (np.eye(3) - K @ H) @ P_pred, rtol=1e-9, atol=1e-15)


def test_ekf_step_without_a_measurement_returns_the_prediction():
    step = ekf_step(X0, P0, U, None, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM))
    pred = ekf_predict(X0, P0, U, Q, unicycle_f, unicycle_F)
    assert isinstance(step, Update)
    np.testing.assert_array_equal(step.x, pred.x)
    np.testing.assert_array_equal(step.P, pred.P)
    assert step.y is None and step.S is None and step.K is None


def test_ekf_step_validate_false_gives_the_same_numbers():
    checked = ekf_step(X0, P0, U, Z, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM))
    unchecked = ekf_step(X0, P0, U, Z, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM), validate=False)
    for a, b in zip(checked, unchecked, strict=True):
        np.testing.assert_array_equal(a, b)


def test_ekf_predict_propagates_covariance_through_the_jacobian():
    pred = ekf_predict(X0, P0, U, Q, unicycle_f, unicycle_F)
    F = np.eye(3)
    F[0, 2], F[1, 2] = -U[0] * np.sin(X0[2]), U[0] * np.cos(X0[2])
    np.testing.assert_allclose(pred.P, F @ P0 @ F.T + Q, atol=1e-15)


# --- batched = looping run by run -----------------------------------------------------------------

N_RUNS = 25


def _batch_inputs(seed):
    rng = np.random.default_rng(seed)
    x = np.column_stack(
        [rng.uniform(-3, 3, N_RUNS), rng.uniform(-3, 3, N_RUNS), rng.uniform(-np.pi, np.pi, N_RUNS)]
    )
    A = rng.normal(size=(N_RUNS, 3, 3)) * 0.2
    P = A @ A.transpose(0, 2, 1) + 0.01 * np.eye(3)
    u = np.column_stack([rng.uniform(0, 1, N_RUNS), rng.uniform(-0.3, 0.3, N_RUNS)])
    z = np.column_stack([rng.uniform(3, 9, N_RUNS), rng.uniform(-np.pi, np.pi, N_RUNS)])
    Rs = np.array([np.diag(rng.uniform(0.01, 0.1, 2)) for _ in range(N_RUNS)])
    return x, P, u, z, Rs


def test_batched_predict_equals_looping_predict():
    x, P, u, _, _ = _batch_inputs(1)
    batch = ekf_predict_batch(x, P, u, Q, unicycle_f, unicycle_F)
    for i in range(N_RUNS):
        one = ekf_predict(x[i], P[i], u[i], Q, unicycle_f, unicycle_F)
        np.testing.assert_allclose(batch.x[i], one.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.P[i], one.P, rtol=0, atol=1e-12)


def test_batched_update_equals_looping_update():
    x, P, _, z, Rs = _batch_inputs(2)
    batch = ekf_update_batch(x, P, z, Rs, _h(LM), _H(LM))
    for i in range(N_RUNS):
        one = ekf_update(x[i], P[i], z[i], Rs[i], _h(LM), _H(LM))
        for name in Update._fields:
            np.testing.assert_allclose(getattr(batch, name)[i], getattr(one, name), rtol=0, atol=1e-12)


def test_batched_step_equals_looping_step():
    x, P, u, z, _ = _batch_inputs(3)
    batch = ekf_step_batch(x, P, u, z, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM))
    for i in range(N_RUNS):
        one = ekf_step(x[i], P[i], u[i], z[i], Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM))
        for name in Update._fields:
            np.testing.assert_allclose(getattr(batch, name)[i], getattr(one, name), rtol=0, atol=1e-12)


def test_batched_step_with_a_mask_updates_only_the_masked_runs():
    x, P, u, z, _ = _batch_inputs(4)
    mask = np.arange(N_RUNS) % 3 != 0
    batch = ekf_step_batch(x, P, u, z, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM), mask=mask)
    for i in range(N_RUNS):
        if mask[i]:
            one = ekf_step(x[i], P[i], u[i], z[i], Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM))
            np.testing.assert_allclose(batch.x[i], one.x, rtol=0, atol=1e-12)
            np.testing.assert_allclose(batch.P[i], one.P, rtol=0, atol=1e-12)
            np.testing.assert_allclose(batch.y[i], one.y, rtol=0, atol=1e-12)
            np.testing.assert_allclose(batch.K[i], one.K, rtol=0, atol=1e-12)
        else:
            pred = ekf_predict(x[i], P[i], u[i], Q, unicycle_f, unicycle_F)
            np.testing.assert_allclose(batch.x[i], pred.x, rtol=0, atol=1e-12)
            np.testing.assert_allclose(batch.P[i], pred.P, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(batch.y[i], 0.0)
            np.testing.assert_array_equal(batch.K[i], 0.0)


def test_batched_step_without_a_measurement_returns_the_prediction():
    x, P, u, _, _ = _batch_inputs(5)
    batch = ekf_step_batch(x, P, u, None, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM))
    pred = ekf_predict_batch(x, P, u, Q, unicycle_f, unicycle_F)
    np.testing.assert_array_equal(batch.x, pred.x)
    np.testing.assert_array_equal(batch.P, pred.P)
    assert batch.y is None and batch.S is None and batch.K is None


def test_batched_update_with_two_landmarks_equals_looping_update():
    # m = 4: the batched gain is solved rather than taken in closed form
    x, P, _, _, _ = _batch_inputs(6)
    lms = np.array([[5.0, 5.0], [-4.0, 1.0]])
    rng = np.random.default_rng(6)
    z = np.column_stack([rng.uniform(3, 9, N_RUNS), rng.uniform(-3, 3, N_RUNS)] * 2)
    R4 = np.diag([0.02, 0.001, 0.03, 0.002])
    h, H = (lambda s: range_bearing_h_multi(s, lms)), (lambda s: range_bearing_H_multi(s, lms))
    batch = ekf_update_batch(x, P, z, R4, h, H)
    for i in range(N_RUNS):
        one = ekf_update(x[i], P[i], z[i], R4, h, H)
        for name in Update._fields:
            np.testing.assert_allclose(getattr(batch, name)[i], getattr(one, name), rtol=0, atol=1e-12)


def test_batched_update_with_a_scalar_measurement_equals_looping_update():
    x, P, _, z, _ = _batch_inputs(7)
    h = lambda s: range_bearing_h(s, LM)[..., 1:]  # noqa: E731 - bearing only, m = 1
    H = lambda s: range_bearing_H(s, LM)[..., 1:, :]  # noqa: E731
    batch = ekf_update_batch(x, P, z[:, 1:], [[0.01]], h, H)
    for i in range(N_RUNS):
        one = ekf_update(x[i], P[i], z[i, 1:], [[0.01]], h, H)
        for name in Update._fields:
            np.testing.assert_allclose(getattr(batch, name)[i], getattr(one, name), rtol=0, atol=1e-12)


def test_batched_predict_with_a_process_noise_per_run_equals_looping_predict():
    x, P, u, _, _ = _batch_inputs(8)
    Qs = np.array([np.diag(q) for q in np.random.default_rng(8).uniform(1e-4, 1e-2, (N_RUNS, 3))])
    batch = ekf_predict_batch(x, P, u, Qs, unicycle_f, unicycle_F)
    for i in range(N_RUNS):
        one = ekf_predict(x[i], P[i], u[i], Qs[i], unicycle_f, unicycle_F)
        np.testing.assert_allclose(batch.P[i], one.P, rtol=0, atol=1e-12)


def test_batched_step_results_are_symmetric_and_in_the_documented_layout():
    x, P, u, z, _ = _batch_inputs(9)
    step = ekf_step_batch(x, P, u, z, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM))
    assert step.x.shape == (N_RUNS, 3) and step.P.shape == (N_RUNS, 3, 3)
    assert step.S.shape == (N_RUNS, 2, 2) and step.K.shape == (N_RUNS, 3, 2)
    np.testing.assert_array_equal(step.P, step.P.transpose(0, 2, 1))


def test_ekf_step_validate_false_still_takes_model_functions_returning_lists():
    F_list = lambda x, u: unicycle_F(x, u).tolist()  # noqa: E731
    H_list = lambda x: range_bearing_H(x, LM).tolist()  # noqa: E731
    arrays = ekf_step(X0, P0, U, Z, Q, R, unicycle_f, _h(LM), unicycle_F, _H(LM), validate=False)
    lists = ekf_step(X0, P0, U, Z, Q, R, unicycle_f, _h(LM), F_list, H_list, validate=False)
    for a, b in zip(arrays, lists, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)


def test_singular_innovation_covariance_gives_non_finite_gain_not_an_exception():
    # P = 0 and R = 0: S = 0, a NaN gain rather than a LinAlgError in the middle of a Monte Carlo
    with np.errstate(divide="ignore", invalid="ignore"):
        up = ekf_update(X0, np.zeros((3, 3)), Z, np.zeros((2, 2)), _h(LM), _H(LM), validate=False)
        batch = ekf_update_batch(
            X0[None], np.zeros((1, 3, 3)), Z[None], np.zeros((2, 2)), _h(LM), _H(LM), validate=False
        )
    assert not np.isfinite(up.K).all()
    np.testing.assert_array_equal(np.isfinite(up.K), np.isfinite(batch.K[0]))


def test_one_singular_run_of_a_stack_leaves_the_others_solved():
    x, P, _, z, Rs = _batch_inputs(10)
    P[3], Rs[3] = 0.0, 0.0  # S = 0 in run 3 only
    batch = ekf_update_batch(x, P, z, Rs, _h(LM), _H(LM), validate=False)
    assert np.isnan(batch.K[3]).all()
    for i in (0, 4, N_RUNS - 1):
        one = ekf_update(x[i], P[i], z[i], Rs[i], _h(LM), _H(LM))
        np.testing.assert_allclose(batch.K[i], one.K, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.x[i], one.x, rtol=0, atol=1e-12)


# --- an independent implementation: filterpy (the bench extra) ----------------------------------


def test_ekf_step_follows_filterpys_extended_kalman_filter_around_the_loop():
    kalman = pytest.importorskip("filterpy.kalman")
    from ekf_ref import simulate

    scn = simulate(120, seed=3)
    lm = scn.landmarks[0]

    class Unicycle(kalman.ExtendedKalmanFilter):
        def predict_x(self, u=0):
            self.x = unicycle_f(self.x, u)

    fp = Unicycle(dim_x=3, dim_z=2)
    fp.x, fp.P, fp.Q = scn.x0.copy(), scn.P0.copy(), scn.Q
    x, P = scn.x0, scn.P0
    for u, z in zip(scn.controls, scn.z[:, 0], strict=True):
        x, P, *_ = ekf_step(x, P, u, z, scn.Q, scn.R, unicycle_f, _h(lm), unicycle_F, _H(lm))
        fp.F = unicycle_F(fp.x, u)
        fp.predict(u)
        fp.update(z, _H(lm), _h(lm), scn.R, residual=range_bearing_residual)
        np.testing.assert_allclose(x, fp.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(P, fp.P, rtol=1e-8, atol=1e-12)
