"""Chapter 1's checks: kf_predict, kf_update, and their NIS on simulated targets."""

import re

import numpy as np
import pytest
from check_helpers import fails

from autograder.checks.consistency import GRADING_CONFIDENCE, check_kf_consistency, nis_verdict
from autograder.checks.harness import filter_nis, simulate_tracks
from autograder.checks.predict import check_kf_predict
from autograder.checks.update import check_kf_update
from ekf_ref import chi2_bounds

SEEDS = range(60)


# --- textbook answers, written without ekf_ref ----------------------------------------------------------


def predict_plain(x, P, F, Q):
    return F @ x, F @ P @ F.T + Q


def update_inv(x, P, z, H, R):
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (z - H @ x), (np.eye(len(x)) - K @ H) @ P


def update_joseph(x, P, z, H, R):
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    A = np.eye(len(x)) - K @ H
    P_new = A @ P @ A.T + K @ R @ K.T
    return x + K @ (z - H @ x), 0.5 * (P_new + P_new.T)


def update_lists(x, P, z, H, R):
    x_new, P_new = update_joseph(x, P, z, H, R)
    return [x_new.tolist(), P_new.tolist()]


@pytest.mark.parametrize("seed", SEEDS)
def test_predict_passes_the_textbook_answer(seed, capsys):
    check_kf_predict(predict_plain, seed=seed)
    assert "✓ kf_predict" in capsys.readouterr().out


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [update_inv, update_joseph, update_lists])
def test_update_passes_textbook_answers(answer, seed, capsys):
    check_kf_update(answer, seed=seed)
    assert "✓ kf_update" in capsys.readouterr().out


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


# --- NIS consistency ------------------------------------------------------------------------------------


def batched_reference_nis(tracks):
    """The optimal filter over all runs at once (written here, without the check's loop): (runs, T)."""
    F, Q, H, R = tracks.F, tracks.Q, tracks.H, tracks.R
    runs, steps, _ = tracks.z.shape
    x = np.tile(tracks.x0, (runs, 1))
    P = np.tile(tracks.P0, (runs, 1, 1))
    out = np.zeros((runs, steps))
    for k in range(steps):
        x, P = x @ F.T, F @ P @ F.T + Q
        y = tracks.z[:, k] - x @ H.T
        S = H @ P @ H.T + R
        out[:, k] = np.einsum("ri,ri->r", y, np.linalg.solve(S, y[..., None])[..., 0])
        K = np.linalg.solve(S, H @ P).transpose(0, 2, 1)
        x = x + np.einsum("rij,rj->ri", K, y)
        P = (np.eye(x.shape[1]) - K @ H) @ P
    return out


def test_batched_reference_agrees_with_the_checks_loop():
    tracks = simulate_tracks(11)
    np.testing.assert_allclose(
        batched_reference_nis(tracks), filter_nis(predict_plain, update_joseph, tracks), rtol=1e-9
    )


def test_grading_band_passes_the_optimal_filter_at_1000_seeds():
    # A correct filter's NIS depends only on the seed (the noise), not on how the steps are coded, so
    # the band's false-alarm rate is measured on the batched reference: 1000 seeds, not one failure.
    for seed in range(1000):
        avg, low, high, verdict = nis_verdict(batched_reference_nis(simulate_tracks(seed)), 2)
        assert verdict == "consistent", (seed, avg, low, high)


@pytest.mark.parametrize("seed", range(30))
def test_reference_filter_passes_the_check(seed, capsys):
    check_kf_consistency(predict_plain, update_joseph, seed=seed)
    assert "is consistent" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(30, 200))
def test_reference_filter_passes_the_check_at_170_more_seeds(seed, capsys):
    # ~0.5 s each: the check calls learner code 4000 times; the band itself is tested at 1000 seeds above.
    check_kf_consistency(predict_plain, update_inv, seed=seed)
    assert "is consistent" in capsys.readouterr().out


def test_nis_band_is_the_documented_one():
    low, high = chi2_bounds(2, 40 * 50, GRADING_CONFIDENCE)
    assert 1.75 < low < 1.8 and 2.2 < high < 2.25


def test_reference_filter_average_nis_is_close_to_the_dimension():
    values = filter_nis(predict_plain, update_inv, simulate_tracks(3))
    assert values.shape == (40, 50)
    assert abs(values.mean() - 2.0) < 0.15


@pytest.mark.parametrize("seed", range(8))
def test_forgotten_q_is_over_confident_with_a_growing_trend(seed):
    msg = _fails(
        lambda p, seed: check_kf_consistency(p, update_joseph, seed=seed),
        lambda x, P, F, Q: (F @ x, F @ P @ F.T),
        "over-confident",
        "Q left out",
        seed=seed,
    )
    found = re.search(r"first \d+ steps is (\d+\.\d+), over the last \d+ (\d+\.\d+)", msg)
    first, last = float(found.group(1)), float(found.group(2))
    assert last > first


@pytest.mark.parametrize("seed", range(8))
def test_shrunk_r_in_the_update_is_over_confident(seed):
    _fails(
        lambda u, seed: check_kf_consistency(predict_plain, u, seed=seed),
        lambda x, P, z, H, R: update_joseph(x, P, z, H, R / 10),
        "over-confident",
        seed=seed,
    )


@pytest.mark.parametrize("seed", range(8))
def test_inflated_r_in_the_update_is_under_confident(seed):
    _fails(
        lambda u, seed: check_kf_consistency(predict_plain, u, seed=seed),
        lambda x, P, z, H, R: update_joseph(x, P, z, H, R * 10),
        "under-confident",
        seed=seed,
    )


@pytest.mark.parametrize("seed", range(8))
def test_update_that_keeps_p_is_under_confident(seed):
    _fails(
        lambda u, seed: check_kf_consistency(predict_plain, u, seed=seed),
        lambda x, P, z, H, R: (update_joseph(x, P, z, H, R)[0], P),
        "under-confident",
        "does not shrink P",
        seed=seed,
    )


def test_consistency_reports_a_crash_with_run_and_step():
    calls = {"n": 0}

    def flaky(x, P, F, Q):
        calls["n"] += 1
        if calls["n"] == 5:
            return F @ x, np.full_like(P, np.nan)
        return predict_plain(x, P, F, Q)

    _fails(lambda p, seed: check_kf_consistency(p, update_joseph, seed=seed), flaky, "run 0, step 4", "NaN")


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


def update_fixed_eye(x, P, z, H, R):
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (z - H @ x), (np.eye(2) - K @ H) @ P


def test_update_names_an_identity_of_fixed_size():
    # the lesson's cart has 2 states; the random cases have up to 4
    _fails(check_kf_update, update_fixed_eye, "np.eye(len(x))")


def test_predict_names_Q_inside_the_sandwich():
    _fails(check_kf_predict, lambda x, P, F, Q: (F @ x, F @ (P + Q) @ F.T), "Q is inside the sandwich")


def test_update_names_a_symmetrization_without_its_half():
    def update_no_half(x, P, z, H, R):
        x_new, P_new = update_joseph(x, P, z, H, R)
        return x_new, P_new + P_new.T

    _fails(check_kf_update, update_no_half, "twice the answer", "(P + Pᵀ) / 2")


def test_predict_names_entry_by_entry_products():
    fails(check_kf_predict, lambda x, P, F, Q: (F @ x, F * P * F.T + Q), "`*` multiplies entry by entry")
