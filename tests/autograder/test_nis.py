"""The statistics checks (autograder.checks.nis): nis and chi2_bounds pass right answers at many seeds
and name each slip."""

import numpy as np
import pytest
from check_helpers import fails, passes_everywhere
from scipy import stats

import ekf_ref
from autograder.checks.nis import check_chi2_bounds, check_nis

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


def test_nis_passes_right_answers():
    passes_everywhere(check_nis, [nis_solve, nis_inverse, nis_loop], SEEDS, "✓ nis gives 0.323")


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda y, S: np.einsum("...i,...ij,...j->...", y, S, y), "instead of S⁻¹"),
        (lambda y, S: np.sqrt(nis_solve(y, S)), "square root"),
        (lambda y, S: np.sum(y**2 / np.diagonal(S, axis1=-2, axis2=-1), axis=-1), "only the diagonal"),
        (lambda y, S: nis_solve(y, S) / np.shape(y)[-1], "divided by the dimension"),
        (lambda y, S: np.sum(y * y, axis=-1), "S⁻¹ is missing: yᵀ y"),
        (lambda y, S: -nis_solve(y, S), "the sign is flipped"),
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
    return list(bounds_right(dof, n, confidence))


def test_chi2_bounds_passes_right_answers():
    passes_everywhere(check_chi2_bounds, [bounds_right, bounds_list], SEEDS, "[0.051, 7.38]")


def test_chi2_bounds_that_returns_the_reference_band_is_refused():
    fails(check_chi2_bounds, lambda dof, n, confidence=0.95: list(ekf_ref.chi2_bounds(dof, n, confidence)),
          "calls ekf_ref.chi2_bounds", "You may use scipy.stats.chi2")  # fmt: skip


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


# --- found by a third adversarial pass -------------------------------------------------------------------


def test_nis_names_an_argument_changed_in_place():
    def overwrites(y, S):
        out = nis_solve(y, S)
        y[...] = 0.0
        return out

    fails(check_nis, overwrites, "changed its argument y in place")


def test_nis_accepts_a_right_answer_in_single_precision(capsys):
    # the one precision policy (issue 20): a right answer computed in float32 is right
    check_nis(lambda y, S: np.float32(nis_solve(y, S)), seed=3)
    assert "✓ nis" in capsys.readouterr().out


def test_nis_names_an_answer_right_only_to_a_few_digits_in_single_precision():
    msg = fails(check_nis, lambda y, S: np.float32(nis_solve(y, S) * (1 + 1e-3)), "digits in float32")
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
