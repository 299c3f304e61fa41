"""check_jacobian_test (autograder.checks.learner_tests): a learner's test must pass every right Jacobian
and fail every wrong one, loudly."""

import numpy as np
import pytest
from check_helpers import fails, passes_everywhere

import ekf_ref
from autograder.checks.learner_tests import check_jacobian_test

SEEDS = range(60)


# --- test_jacobian: a test that can fail -----------------------------------------------------------------


def good_test(H_jac, h, x):
    J, J_num = np.asarray(H_jac(x), dtype=float), ekf_ref.fd_jacobian(h, x)
    assert J.shape == J_num.shape
    assert np.allclose(J, J_num, rtol=1e-6, atol=1e-6)


def asserts_with_numpy_testing(H_jac, h, x):
    # np.testing.assert_allclose also compares the shapes
    np.testing.assert_allclose(H_jac(x), ekf_ref.fd_jacobian(h, x), rtol=1e-6, atol=1e-7)


def test_jacobian_test_passes_tests_that_can_fail():
    passes_everywhere(
        check_jacobian_test,
        [good_test, asserts_with_numpy_testing],
        SEEDS,
        "✓ test_jacobian passes 6 correct Jacobians and fails all",
    )


def test_jacobian_test_rejects_a_test_that_cannot_fail():
    fails(check_jacobian_test, lambda H_jac, h, x: None, "cannot fail is a defect", "sign flipped")


def test_jacobian_test_rejects_a_loose_tolerance():
    def loose(H_jac, h, x):
        J, J_num = np.asarray(H_jac(x)), ekf_ref.fd_jacobian(h, x)
        assert J.shape == J_num.shape
        assert np.allclose(J, J_num, atol=0.05)

    fails(check_jacobian_test, loose, "passed a wrong Jacobian", "off by 2 %")


def test_jacobian_test_rejects_a_shape_only_test():
    fails(
        check_jacobian_test,
        lambda H_jac, h, x: np.shape(H_jac(x)) == (2, 3) or None,
        "passed a wrong Jacobian",
    )


def test_jacobian_test_rejects_a_test_blind_to_square_transposes():
    def either_way(H_jac, h, x):
        J, J_num = np.asarray(H_jac(x)), ekf_ref.fd_jacobian(h, x)
        assert J.shape == J_num.shape
        assert np.allclose(J, J_num, atol=1e-6) or np.allclose(J.T, J_num, atol=1e-6)

    fails(check_jacobian_test, either_way, "transposed (same 3 × 3 shape")


def test_jacobian_test_rejects_a_test_that_returns_a_bool():
    def returns(H_jac, h, x):
        J, J_num = np.asarray(H_jac(x)), ekf_ref.fd_jacobian(h, x)
        return J.shape == J_num.shape and bool(np.allclose(J, J_num, atol=1e-6))

    fails(check_jacobian_test, returns, "returned False", "instead of raising")


def test_jacobian_test_rejects_a_tolerance_tighter_than_the_finite_difference():
    def strict(H_jac, h, x):
        assert np.array_equal(np.asarray(H_jac(x)), ekf_ref.fd_jacobian(h, x))

    fails(check_jacobian_test, strict, "fails on a correct Jacobian", "tolerance")


def test_jacobian_test_rejects_a_test_of_a_global_instead_of_its_argument():
    def global_H(H_jac, h, x):
        good_test(lambda s: ekf_ref.fd_jacobian(h, s), h, x)

    fails(check_jacobian_test, global_H, "passed a wrong Jacobian")


def test_jacobian_test_reports_an_unimplemented_test():
    def todo(H_jac, h, x):
        raise NotImplementedError()

    fails(check_jacobian_test, todo, "not implemented yet")


# --- more tests that cannot fail ----------------------------------------------------------------------


def test_jacobian_test_without_a_shape_check_is_caught():
    def test_allclose_only(H_jac, h, x):
        assert np.allclose(H_jac(x), ekf_ref.fd_jacobian(h, x), rtol=1e-6, atol=1e-6)

    fails(check_jacobian_test, test_allclose_only, "np.allclose broadcasts it away")


def test_jacobian_test_at_a_point_of_its_own_is_caught():
    def own_point(H_jac, h, x):
        x0 = np.zeros_like(x) + 0.1  # ignores the x it is given
        J, Jn = np.asarray(H_jac(x0), dtype=float), ekf_ref.fd_jacobian(h, x0)
        assert J.shape == Jn.shape
        assert np.allclose(J, Jn, atol=1e-6)

    fails(check_jacobian_test, own_point, "wrong at the pose x only", "test at the x you are given")


def test_jacobian_test_that_exits_is_named():
    import sys

    fails(check_jacobian_test, lambda H_jac, h, x: sys.exit(0), "called sys.exit(0)")


# --- the Jacobians go to the kernel as descriptions (issue 20) -----------------------------------------


@pytest.mark.parametrize("seed", [0, 7])
def test_every_wrong_jacobian_is_built_from_its_description_and_is_wrong_at_x(seed):
    from autograder.checks.learner_tests import jacobian_test_cases
    from autograder.kernel.callbacks import build
    from autograder.wire import Callback

    for case in jacobian_test_cases(np.random.default_rng(seed)):
        assert isinstance(case.h, Callback) and isinstance(case.right, Callback)
        right = np.asarray(build(case.right)(case.x.copy()))
        np.testing.assert_allclose(right, ekf_ref.fd_jacobian(build(case.h), case.x), atol=1e-6)
        for what, wrong in case.wrong:
            assert isinstance(wrong, Callback), what
            got = np.asarray(build(wrong)(case.x.copy()))
            assert got.shape != right.shape or not np.allclose(got, right, atol=1e-6), what


def test_jacobian_test_that_patches_the_reference_gains_nothing(monkeypatch):
    # the kernel builds the Jacobians from its own ekf_ref: a test that patches it changes only what
    # its own calls see, and the verdict is still read from pass or fail
    monkeypatch.setattr(ekf_ref, "range_bearing_H", ekf_ref.range_bearing_H)  # put back afterwards

    def patches(H_jac, h, x):
        ekf_ref.range_bearing_H = lambda s, lm: np.zeros((2, 3))

    fails(check_jacobian_test, patches, "passed a wrong Jacobian")
