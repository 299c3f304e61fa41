"""Chapter 9's checks: nis, chi2_bounds, the case files and their diagnosis, and the fixes of the four
traps. Right answers pass at many seeds; each diagnosed slip fails with its message."""

import numpy as np
import pytest
from check_helpers import fails
from scipy import stats

import ekf_ref
from autograder.checks import harness, observations, tuning
from autograder.checks.angles import check_residual_values, check_wrapped_residual
from autograder.checks.common import nis_summary
from autograder.checks.harness import run_filter, single_landmark_scenario, trap_scenario
from autograder.checks.jacobian import check_fixed_H_jac, check_range_bearing_H, check_unobservable_direction
from autograder.checks.nis import check_chi2_bounds, check_nis
from autograder.checks.observations import INIT_NEES_BOUND, case_files, check_diagnosis
from autograder.checks.tuning import check_honest_P0

SEEDS = range(60)


# --- nis -------------------------------------------------------------------------------------------------


def nis_solve(y, S):
    y, S = np.asarray(y, dtype=float), np.asarray(S, dtype=float)
    return np.einsum("...i,...i->...", y, np.linalg.solve(S, y[..., None])[..., 0])


def nis_inverse(y, S):
    return np.einsum("...i,...ij,...j->...", y, np.linalg.inv(S), y)


def nis_loop(y, S):
    y, S = np.asarray(y, dtype=float), np.asarray(S, dtype=float)
    flat_y, flat_S = y.reshape(-1, y.shape[-1]), S.reshape(-1, *S.shape[-2:])
    out = np.array([a @ np.linalg.solve(B, a) for a, B in zip(flat_y, flat_S, strict=True)])
    return out.reshape(y.shape[:-1]) if y.ndim > 1 else float(out[0])


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [nis_solve, nis_inverse, nis_loop])
def test_nis_passes_right_answers(answer, seed, capsys):
    check_nis(answer, seed=seed)
    assert "✓ nis gives 0.323" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda y, S: np.einsum("...i,...ij,...j->...", y, S, y), "instead of S⁻¹"),
        (lambda y, S: np.sqrt(nis_solve(y, S)), "square root"),
        (lambda y, S: np.sum(y**2 / np.diagonal(S, axis1=-2, axis2=-1), axis=-1), "only the diagonal"),
        (lambda y, S: nis_solve(y, S) / np.shape(y)[-1], "divided by the dimension"),
    ],
)
def test_nis_names_the_slip(answer, fragment):
    fails(check_nis, answer, fragment)


def test_nis_explains_leading_axes():
    fails(check_nis, lambda y, S: float(y @ np.linalg.solve(S, y)), "raised", "leading axes")


def test_nis_wants_one_value_per_innovation():
    fails(check_nis, lambda y, S: np.sum(nis_solve(y, S)), "returned shape ()", "expected (50,)")


# --- chi2_bounds ---------------------------------------------------------------------------------------


def bounds_right(dof, n, confidence=0.95):
    a = 1 - confidence
    return stats.chi2.ppf(a / 2, dof * n) / n, stats.chi2.ppf(1 - a / 2, dof * n) / n


def bounds_list(dof, n, confidence=0.95):
    return list(ekf_ref.chi2_bounds(dof, n, confidence))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [bounds_right, bounds_list])
def test_chi2_bounds_passes_right_answers(answer, seed, capsys):
    check_chi2_bounds(answer, seed=seed)
    assert "[0.051, 7.38]" in capsys.readouterr().out


def _alpha(c):
    return 1 - c


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (
            lambda d, n, c=0.95: (
                stats.chi2.ppf(_alpha(c), d * n) / n,
                stats.chi2.ppf(1 - _alpha(c), d * n) / n,
            ),
            "instead of α/2",
        ),
        (
            lambda d, n, c=0.95: (
                stats.chi2.ppf(_alpha(c) / 2, d * n),
                stats.chi2.ppf(1 - _alpha(c) / 2, d * n),
            ),
            "bounds of the sum",
        ),
        (
            lambda d, n, c=0.95: (
                stats.chi2.ppf(_alpha(c) / 2, d) / n,
                stats.chi2.ppf(1 - _alpha(c) / 2, d) / n,
            ),
            "n·dof degrees of freedom",
        ),
        (
            lambda d, n, c=0.95: (stats.chi2.ppf(_alpha(c) / 2, d), stats.chi2.ppf(1 - _alpha(c) / 2, d)),
            "band of a single value",
        ),
        (lambda d, n, c=0.95: bounds_right(d, n), "confidence argument is ignored"),
        (lambda d, n, c=0.95: bounds_right(d, n, c)[::-1], "swapped"),
        (lambda d, n, c=0.95: (*bounds_right(d, n, c), 0.0), "two numbers"),
    ],
)
def test_chi2_bounds_names_the_slip(answer, fragment):
    fails(check_chi2_bounds, answer, fragment)


# --- the case files and the diagnosis --------------------------------------------------------------------

RIGHT = {"case_1": "wrap", "case_2": "observability", "case_3": "jacobian", "case_4": "linearization"}


@pytest.fixture(scope="module")
def traces():
    return {name: run_filter(**case._asdict()) for name, case in case_files().items()}


def test_case_1_fails_the_wrap_audit_only():
    facts = observations._case_facts(case_files())["case_1"]
    assert not facts["wrap"] and facts["jacobian"] and facts["linearization"] < INIT_NEES_BOUND


def test_case_3_fails_the_finite_difference_check_only():
    facts = observations._case_facts(case_files())["case_3"]
    assert not facts["jacobian"] and facts["wrap"] and facts["linearization"] < INIT_NEES_BOUND


def test_case_4_starts_outside_its_own_covariance():
    facts = observations._case_facts(case_files())["case_4"]
    assert facts["jacobian"] and facts["wrap"] and facts["linearization"] > 100 * INIT_NEES_BOUND


def test_case_2_has_a_healthy_nis_and_a_false_confidence(traces):
    t = traces["case_2"]
    assert case_files()["case_2"].scenario.landmarks.shape == (1, 2)
    assert nis_summary(t.nis).verdict == "consistent"
    assert t.nees[:, 60:].mean() > 10 * 3


@pytest.mark.parametrize("name", ["case_1", "case_3", "case_4"])
def test_the_other_cases_are_over_confident(traces, name):
    assert nis_summary(traces[name].nis).verdict == "over-confident"


@pytest.mark.parametrize(
    "labels",
    [
        RIGHT,
        {"case_1": "Angle-Wrap", "case_2": " observability ", "case_3": "JACOBIAN", "case_4": "bad init"},
        {"case_1": 3, "case_2": "4", "case_3": "trap 1", "case_4": "(linearization)"},
        {"Case_1": "wrap", "case_2": "unobservable", "case_3": "wrong jacobian", "case_4": "initialization"},
    ],
)
def test_diagnosis_passes_the_right_labels_in_any_spelling(labels, capsys):
    check_diagnosis(labels)
    assert "✓ diagnosis" in capsys.readouterr().out


def test_diagnosis_rules_out_each_wrong_label_with_a_fact():
    msg = fails(
        check_diagnosis,
        {"case_1": "jacobian", "case_2": "wrap", "case_3": "linearization", "case_4": "observability"},
        "4 of 4 cases mislabelled",
        "case_1's F_jac and H_jac agree with finite differences",
        "case_2's residual wraps",
        "case_3 starts inside its own P0",
        "case_4 drives among 6 landmarks",
    )
    for right in RIGHT.values():
        assert f"'{right}'" not in msg  # never names the answer


@pytest.mark.parametrize(
    ("labels", "fragment"),
    [
        (None, "not implemented yet"),
        ({k: None for k in RIGHT}, "not implemented yet"),
        ({"case_1": "wrap"}, "case_2, case_3, case_4 not labelled yet"),
        ({**RIGHT, "case_5": "wrap"}, "unknown case"),
        ({**RIGHT, "case_2": "noise"}, "not one of the traps"),
        (["wrap"], "must be a dict"),
    ],
)
def test_diagnosis_gates_the_answer(labels, fragment):
    fails(check_diagnosis, labels, fragment)


# --- fix 1: the Jacobian ---------------------------------------------------------------------------------


def H_single(x, landmark):
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    r2 = dx * dx + dy * dy
    r = np.sqrt(r2)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / r2, -dx / r2, -1.0]])


@pytest.mark.parametrize("seed", SEEDS)
def test_fixed_H_jac_value_part_passes_the_right_answer(seed, capsys):
    check_range_bearing_H(H_single, seed=seed, name="fixed_H_jac")
    assert "✓" in capsys.readouterr().out


@pytest.mark.parametrize("seed", range(3))
def test_fixed_H_jac_passes_the_right_answer_with_the_rerun(seed, capsys):
    check_fixed_H_jac(H_single, seed=seed)
    out = capsys.readouterr().out
    assert out.count("✓") == 1 and "trap 1 filter rerun with it is consistent" in out


def test_fixed_H_jac_names_the_broken_entries():
    def trap1(x, landmark):
        H = H_single(x, landmark)
        H[1, :2] *= -1
        return H

    fails(check_fixed_H_jac, trap1, "wrong in 2 of 6 entries", "∂φ/∂x", "sign error?")


def test_fixed_H_jac_rerun_catches_a_jacobian_that_goes_wrong_later():
    calls = {"n": 0}

    def goes_bad(x, landmark):
        calls["n"] += 1
        H = H_single(x, landmark)
        if calls["n"] > 500:  # right while the entries are checked, wrong inside the filter
            H[1, :2] *= -1
        return H

    fails(check_fixed_H_jac, goes_bad, "trap 1 filter rerun with it is over-confident")


# --- fix 2: an honest P0 ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "std",
    [(1.0, 1.0, 0.5), (1.5, 1.5, np.pi / 4), (3.0, 3.0, np.pi / 2), (2.0, 1.2, 1.0), (10.0, 10.0, np.pi)],
)
def test_honest_P0_passes_honest_starts(std, capsys):
    check_honest_P0(np.diag(std) ** 2)
    assert "✓ P0_honest" in capsys.readouterr().out


def test_honest_P0_passes_a_correlated_covariance(capsys):
    A = np.diag([1.5, 1.5, 0.8])
    C = np.array([[1.0, 0.3, 0.1], [0.3, 1.0, -0.2], [0.1, -0.2, 1.0]])
    check_honest_P0(A @ C @ A)
    assert "✓" in capsys.readouterr().out


def test_honest_P0_rejects_the_confident_start_naming_the_component():
    fails(check_honest_P0, np.diag([0.05, 0.05, 0.01]) ** 2, "off in θ", "σ", "within 3 σ", "σ²")


def test_honest_P0_rejects_a_heading_std_too_small():
    fails(check_honest_P0, np.diag([2.0, 2.0, 0.2]) ** 2, "off in θ")


def test_honest_P0_rejects_a_huge_P0_by_its_first_innovations():
    fails(
        check_honest_P0, np.diag([30.0, 30.0, 3.0]) ** 2, "first 10 steps", "much larger than the installer"
    )


def test_honest_P0_reports_a_filter_that_does_not_settle(monkeypatch):
    monkeypatch.setattr(tuning, "CONVERGED_ERROR", 0.01)
    fails(check_honest_P0, np.diag([1.5, 1.5, 0.8]) ** 2, "does not settle")


@pytest.mark.parametrize(
    ("value", "fragment"),
    [
        (None, "not implemented yet"),
        (np.zeros((3, 3)), "eigenvalue"),
        (np.diag([1.0, 1.0, -0.1]), "eigenvalue"),
        (np.array([[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]]), "not symmetric"),
        (np.ones(3), "shape (3,), expected (3, 3)"),
        (np.full((3, 3), np.nan), "NaN"),
    ],
)
def test_honest_P0_gates_the_matrix(value, fragment):
    fails(check_honest_P0, value, fragment)


# --- fix 3: the wrapped residual ---------------------------------------------------------------------------


def resid_right(z, z_pred):
    # arctan2(sin, cos), with its −π sent to +π: the exercise asks for (−π, π]
    y = np.asarray(z, dtype=float) - np.asarray(z_pred, dtype=float)
    b = np.arctan2(np.sin(y[1::2]), np.cos(y[1::2]))
    y[1::2] = np.where(b == -np.pi, np.pi, b)
    return y


@pytest.mark.parametrize("seed", SEEDS)
def test_wrapped_residual_value_part_passes_the_right_answer(seed):
    check_residual_values(resid_right, seed=seed)


@pytest.mark.parametrize("seed", range(3))
def test_wrapped_residual_passes_the_right_answer_with_the_rerun(seed, capsys):
    check_wrapped_residual(resid_right, seed=seed)
    assert "✓ wrapped_residual" in capsys.readouterr().out


def _every(z, zp):
    return ekf_ref.wrap_angle(np.subtract(z, zp))


def _first(z, zp):
    y = np.subtract(z, zp)
    y[1] = ekf_ref.wrap_angle(y[1])
    return y


def _mod(z, zp):
    y = np.subtract(z, zp)
    y[1::2] = np.mod(y[1::2], 2 * np.pi)
    return y


def _in_place(z, zp):
    z -= zp
    z[1::2] = ekf_ref.wrap_angle(z[1::2])
    return z


def _lower_only(z, zp):
    y = np.subtract(z, zp)
    y[1::2] = np.where(y[1::2] < -np.pi, y[1::2] + 2 * np.pi, y[1::2])
    return y


def _upper_only(z, zp):
    y = np.subtract(z, zp)
    y[1::2] = np.where(y[1::2] > np.pi, y[1::2] - 2 * np.pi, y[1::2])
    return y


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (np.subtract, "not wrapped at all"),
        (_lower_only, "wrapped below −π only"),
        (_upper_only, "wrapped above +π only"),
        (_every, "ranges were wrapped too"),
        (_first, "only the first bearing"),
        (_mod, "[0, 2π)"),
        (_in_place, "changed its inputs in place"),
        (lambda z, zp: (z - zp)[::2], "returned shape (1,), expected (2,)"),
    ],
)
def test_wrapped_residual_names_the_slip(answer, fragment):
    fails(check_wrapped_residual, answer, fragment)


# --- trap 4: the unobservable direction -----------------------------------------------------------------


def n_right(x, landmark):
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    n = np.array([dy, -dx, 1.0])
    return n / np.linalg.norm(n)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("answer", [n_right, lambda x, lm: -n_right(x, lm)])
def test_unobservable_direction_passes_either_sign(answer, seed, capsys):
    # a line, not an arrow: the exercise says so ("either way round")
    check_unobservable_direction(answer, seed=seed)
    assert "✓ unobservable_direction" in capsys.readouterr().out


def _no_heading(x, lm):
    n = n_right(x, lm) * [1, 1, 0]
    return n / np.linalg.norm(n)


def _reversed_heading(x, lm):
    return n_right(x, lm) * [1, 1, -1]


def _radial(x, lm):
    d = np.array([lm[0] - x[0], lm[1] - x[1], 0.0])
    return d / np.linalg.norm(d)


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (_no_heading, "also turns the robot"),
        (_reversed_heading, "heading turns the wrong way"),
        (_radial, "perpendicular to the line to the landmark"),
        (lambda x, lm: 3 * n_right(x, lm), "has length 3"),
        (lambda x, lm: np.zeros(3), "zero vector"),
        (lambda x, lm: n_right(x, lm)[:2], "shape (2,), expected (3,)"),
    ],
)
def test_unobservable_direction_names_the_slip(answer, fragment):
    fails(check_unobservable_direction, answer, fragment)


# --- the lesson's scenarios ------------------------------------------------------------------------------


def test_the_reference_filter_is_consistent_on_the_trap_loop():
    assert nis_summary(run_filter(trap_scenario()).nis).verdict == "consistent"


def test_the_single_landmark_loop_is_falsely_confident_and_two_landmarks_fix_it():
    one = run_filter(single_landmark_scenario())
    assert nis_summary(one.nis).verdict == "consistent"
    assert one.nees[:, 60:].mean() > 30
    radius = harness.LOOP_RADIUS
    two = ekf_ref.simulate(
        seed=harness.TRAP_SEED,
        runs=harness.TRAP_RUNS,
        landmarks=np.array([[0.0, radius], [6.0, radius + 4.0]]),
        sensor_range=1e3,
        p0_std=harness.OBS_P0_STD,
    )
    assert run_filter(two).nees[:, 60:].mean() < 4


@pytest.mark.parametrize(
    ("heading_std", "fragment"), [(45.0, "a σ in degrees?"), (2 * np.pi, "more than half a turn")]
)
def test_honest_P0_rejects_a_heading_std_wider_than_half_a_turn(heading_std, fragment):
    fails(check_honest_P0, np.diag([1.5, 1.5, heading_std]) ** 2, "σ_θ", fragment)


# --- found by a third adversarial pass -------------------------------------------------------------------


@pytest.mark.parametrize(
    "labels",
    [
        {
            "case_1": "angle-wrap bug",
            "case_2": "unobservable direction",
            "case_3": "jacobians",
            "case_4": 2.0,
        },
        {
            "case_1": "trap #3",
            "case_2": "unobservability",
            "case_3": "the Jacobian is transposed",
            "case_4": "Trap 2",
        },
        {
            "case_1": "wrap (trap 3)",
            "case_2": "ｏｂｓｅｒｖａｂｉｌｉｔｙ",
            "case_3": "#1",
            "case_4": "bad linearisation",
        },
    ],
)
def test_diagnosis_reads_the_chapters_own_names_for_the_traps(labels, capsys):
    check_diagnosis(labels)
    assert "✓ diagnosis" in capsys.readouterr().out


@pytest.mark.parametrize("label", ["wrap or jacobian", "trap 3 or 4", "observability/wrap"])
def test_diagnosis_refuses_a_label_that_names_two_traps(label):
    fails(check_diagnosis, {**RIGHT, "case_1": label}, "case_1", "names more than one trap")


def _half_open(z, zp):  # [−π, π): the common (a + π) % 2π − π
    y = np.asarray(z, float) - np.asarray(zp, float)
    y[1::2] = (y[1::2] + np.pi) % (2 * np.pi) - np.pi
    return y


def _atan2(z, zp):  # arctan2(sin, cos) gives −π for −π
    y = np.asarray(z, float) - np.asarray(zp, float)
    y[1::2] = np.arctan2(np.sin(y[1::2]), np.cos(y[1::2]))
    return y


def _single_landmark_only(z, zp):
    y = np.asarray(z, float) - np.asarray(zp, float)
    if y.size == 2:
        y[1] = ekf_ref.wrap_angle(y[1])
    return y


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (_half_open, "half a turn came back as −π"),
        (_atan2, "half a turn came back as −π"),
        (_single_landmark_only, "this stack's bearings were not wrapped at all, though single ones were"),
    ],
)
def test_wrapped_residual_wants_the_interval_open_at_minus_pi_and_every_stack(answer, fragment, seed):
    fails(check_residual_values, answer, fragment, seed=seed)


def test_unobservable_direction_names_single_precision():
    fails(
        check_unobservable_direction,
        lambda x, lm: n_right(x, lm).astype(np.float32),
        "only to single precision",
        "float32",
    )


def test_nis_names_an_argument_changed_in_place():
    def overwrites(y, S):
        out = nis_solve(y, S)
        y[...] = 0.0
        return out

    fails(check_nis, overwrites, "changed its argument y in place")


def test_nis_does_not_blame_the_diagonal_for_a_single_precision_answer():
    msg = fails(check_nis, lambda y, S: np.float32(nis_solve(y, S)), "only to single precision")
    assert "diagonal" not in msg


def test_chi2_bounds_names_a_one_sided_band():
    fails(
        check_chi2_bounds,
        lambda dof, n, confidence=0.95: (0.0, stats.chi2.ppf(confidence, dof * n) / n),
        "one-sided band",
    )


def test_chi2_bounds_refuses_a_sequence_whose_length_lies():
    class Liar(list):
        def __len__(self):
            return 2

    fails(check_chi2_bounds, lambda dof, n, confidence=0.95: Liar([1.0, 2.0, 3.0]), "two numbers (low, high)")


def test_chi2_bounds_that_patches_scipy_does_not_fake_the_reference(monkeypatch):
    import scipy.stats

    monkeypatch.setattr(scipy.stats.chi2, "ppf", scipy.stats.chi2.ppf)  # restored after the test

    def patches_scipy(dof, n, confidence=0.95):
        scipy.stats.chi2.ppf = lambda q, k: 0.0
        return (0.0, 0.0)

    fails(check_chi2_bounds, patches_scipy, "expected (0.0506, 7.3778)")
    assert ekf_ref.chi2_bounds(2) == pytest.approx((0.0506, 7.3778), abs=1e-4)
