"""The mistake catalogue's rules (autograder.checks.mistakes): each test fails if its rule is wrong.

The cases are small made-up functions whose right answers are known by hand: f(x) = 2x, so that the
mistake "x²" gives the right answer exactly at x = 2 and a wrong one anywhere else.
"""

from typing import NamedTuple

import numpy as np
import pytest

import ekf_ref
from autograder.checks.mistakes import PRECISION_HINT, Mistake, diagnose
from autograder.checks.update_mistakes import (
    KF_GAIN_MISTAKES,
    KF_UPDATE_MEAN_MISTAKES,
    Linearized,
    UpdateCase,
)


class Point(NamedTuple):
    x: float


SQUARED = Mistake("x² instead of 2x", lambda c: c.x**2)
HALVED = Mistake("x instead of 2x", lambda c: c.x)
PLUS_ONE = Mistake("2x + 1", lambda c: 2 * c.x + 1)


def _loose(a, b):
    """A match that forgives 1e-3: looser than the verdict below, as real checks' matches are."""
    return abs(a - b) < 1e-3


def _strict(a, b):
    return abs(a - b) < 1e-12


# --- one input ------------------------------------------------------------------------------------------


def test_the_first_mistake_that_reproduces_the_answer_is_named():
    assert diagnose(9.0, 6.0, Point(3.0), [HALVED, SQUARED, PLUS_ONE]) == "x² instead of 2x"
    assert diagnose(3.0, 6.0, Point(3.0), [SQUARED, HALVED]) == "x instead of 2x"


def test_order_decides_between_two_mistakes_that_both_reproduce_the_answer():
    same = Mistake("also 2x + 1", lambda c: 2 * c.x + 1)
    assert diagnose(7.0, 6.0, Point(3.0), [PLUS_ONE, same]) == "2x + 1"
    assert diagnose(7.0, 6.0, Point(3.0), [same, PLUS_ONE]) == "also 2x + 1"


def test_an_answer_no_mistake_explains_gets_none():
    assert diagnose(100.0, 6.0, Point(3.0), [SQUARED, HALVED, PLUS_ONE]) is None


def test_a_mistake_that_is_right_at_this_input_is_skipped():
    # At x = 2, x² = 4 = 2x: the answer 4.0001 is wrong by the strict verdict and matches x² under
    # the loose comparison, but x² cannot be what went wrong here.
    got = 4.0001
    assert diagnose(got, 4.0, Point(2.0), [SQUARED], close=_loose, right=_strict) is None
    # ...and the next mistake that does fit is named instead.
    near = Mistake("off by a hair", lambda c: 2 * c.x + 1e-4)
    assert diagnose(got, 4.0, Point(2.0), [SQUARED, near], close=_loose, right=_strict) == "off by a hair"
    # Where x² is wrong it is named as usual.
    assert diagnose(9.0001, 6.0, Point(3.0), [SQUARED], close=_loose, right=_strict) == "x² instead of 2x"


def test_the_skip_rule_uses_the_checks_own_verdict():
    # With the verdict as loose as the match, 4.0001 would count as right, and so does x²: skipped.
    # With a strict verdict x² = 4 is still right (exactly): skipped too. With a verdict that calls
    # everything wrong, x² is named.
    assert diagnose(4.0001, 4.0, Point(2.0), [SQUARED], close=_loose) is None
    assert diagnose(4.0001, 4.0, Point(2.0), [SQUARED], close=_loose, right=lambda a, b: False) == (
        "x² instead of 2x"
    )


def test_a_mistake_that_raises_is_skipped_and_the_next_one_tried():
    singular = Mistake("inverted a singular matrix", lambda c: np.linalg.inv(np.zeros((2, 2))))
    by_zero = Mistake("divided by zero", lambda c: 1 / (c.x - c.x))
    assert diagnose(9.0, 6.0, Point(3.0), [singular, by_zero, SQUARED]) == "x² instead of 2x"


def test_a_mistake_that_only_warns_does_not_reach_stderr(capsys):
    warns = Mistake("log of a negative number", lambda c: np.log(-np.ones(2)))
    assert diagnose(np.array([9.0, 9.0]), np.array([6.0, 6.0]), Point(3.0), [warns]) is None
    assert capsys.readouterr().err == ""


def test_a_mistake_that_does_not_apply_is_skipped():
    never = Mistake("x² (never here)", lambda c: c.x**2, applies=lambda c: False)
    none = Mistake("no formula here", lambda c: None)
    assert diagnose(9.0, 6.0, Point(3.0), [never, none]) is None
    assert diagnose(9.0, 6.0, Point(3.0), [never, none, SQUARED]) == "x² instead of 2x"


def test_a_mistake_of_another_shape_does_not_match():
    row = Mistake("a (1, 2) row", lambda c: np.array([[1.0, 2.0]]))
    assert diagnose(np.array([1.0, 2.0]), np.array([3.0, 4.0]), None, [row]) is None


def test_a_mistakes_own_comparison_overrides_the_default():
    rough = Mistake("roughly x²", lambda c: c.x**2, close=lambda a, b: abs(a - b) < 0.5)
    assert diagnose(9.3, 6.0, Point(3.0), [SQUARED]) is None
    assert diagnose(9.3, 6.0, Point(3.0), [rough]) == "roughly x²"


def test_a_hint_can_quote_the_case():
    quoting = Mistake(lambda c: f"x² = {c.x**2:g} at x = {c.x:g}", lambda c: c.x**2)
    assert diagnose(9.0, 6.0, Point(3.0), [quoting]) == "x² = 9 at x = 3"


def test_then_carries_a_mistake_through_a_later_step():
    # A wrong gain K, and the wrong mean x + K y it gives.
    class Update(NamedTuple):
        x: float
        y: float

    no_inverse = Mistake("K = S instead of 1/S", lambda c: 2.0)
    mean = no_inverse.then(lambda c, K: c.x + K * c.y)
    assert mean.hint == no_inverse.hint
    assert diagnose(1.0 + 2.0 * 3.0, 1.0 + 0.5 * 3.0, Update(1.0, 3.0), [mean]) == "K = S instead of 1/S"
    assert mean.then(lambda c, v: v, hint="renamed").hint == "renamed"


def test_catalogues_over_the_same_case_add():
    first, second = [HALVED], [SQUARED]
    assert diagnose(9.0, 6.0, Point(3.0), first) is None
    assert diagnose(9.0, 6.0, Point(3.0), first + second) == "x² instead of 2x"


# --- the precision rule ---------------------------------------------------------------------------------


def test_an_answer_right_to_single_precision_in_float32_gets_the_precision_hint():
    want = np.array([1.0, 2.0, 3.0]) / 7
    got = want.astype(np.float32)
    assert not np.allclose(got, want, rtol=1e-12, atol=0)  # wrong by a strict verdict
    hint = diagnose(got.astype(float), want, None, [], dtype=got.dtype)
    assert hint == PRECISION_HINT.format(dtype=np.dtype(np.float32))
    assert "float32" in hint
    assert diagnose(got.astype(float), want, None, [], dtype=np.dtype(np.float16)) is not None


def test_float64_or_an_unknown_dtype_gets_no_precision_hint():
    want = np.array([1.0, 2.0, 3.0]) / 7
    got = want.astype(np.float32).astype(float)
    assert diagnose(got, want, None, [], dtype=np.dtype(float)) is None
    assert diagnose(got, want, None, []) is None


def test_an_answer_wrong_beyond_single_precision_gets_no_precision_hint():
    want = np.array([1.0, 2.0, 3.0]) / 7
    assert diagnose(want * 1.001, want, None, [], dtype=np.dtype(np.float32)) is None


def test_a_mistake_that_explains_the_answer_comes_before_the_precision_hint():
    nearly = Mistake("a rounded constant", lambda c: 6.0000001)
    hint = diagnose(6.0000001, 6.0, Point(3.0), [nearly], close=_strict, dtype=np.dtype(np.float32))
    assert hint == "a rounded constant"


def test_the_precision_hint_can_be_reworded():
    hint = diagnose(
        np.float32(1 / 3), 1 / 3, None, [], dtype=np.dtype(np.float32), precision="K came back as {dtype}"
    )
    assert hint == "K came back as float32"


# --- several inputs -------------------------------------------------------------------------------------

XS = [Point(1.0), Point(2.0), Point(3.0)]
WANT = [2.0, 4.0, 6.0]


def test_across_a_mistake_must_reproduce_every_answer():
    assert diagnose([1.0, 4.0, 9.0], WANT, XS, [SQUARED], across=True) == "x² instead of 2x"
    # Right at x = 1 and 2 (as 2x), x² at x = 3: x² does not explain the answer at x = 1.
    assert diagnose([2.0, 4.0, 9.0], WANT, XS, [SQUARED], across=True) is None


def test_across_a_mistake_right_everywhere_is_not_named():
    right_everywhere = Mistake("2x written otherwise", lambda c: c.x + c.x)
    assert (
        diagnose([2.0, 4.0, 6.0001], WANT, XS, [right_everywhere], close=_loose, right=_strict, across=True)
        is None
    )


def test_across_a_mistake_that_does_not_apply_where_the_answer_is_wrong_is_not_named():
    only_small = Mistake("x² (small x only)", lambda c: c.x**2 if c.x < 3 else None)
    assert diagnose([1.0, 4.0, 9.0], WANT, XS, [only_small], across=True) is None
    # Not applicable where the answer is right: the mistake still explains the others.
    assert diagnose([1.0, 4.0, 6.0], WANT, XS, [only_small], across=True) == "x² (small x only)"


def test_across_a_mistake_that_raises_anywhere_explains_nothing():
    breaks_at_2 = Mistake("x² (breaks at 2)", lambda c: c.x**2 if c.x != 2 else 1 / 0)
    assert diagnose([1.0, 4.0, 9.0], WANT, XS, [breaks_at_2, SQUARED], across=True) == "x² instead of 2x"
    assert diagnose([1.0, 4.0, 9.0], WANT, XS, [breaks_at_2], across=True) is None


def test_across_needs_equal_lengths():
    with pytest.raises(ValueError):
        diagnose([1.0, 4.0], WANT, XS, [SQUARED], across=True)


# --- the catalogues of the checks ------------------------------------------------------------------------


def test_the_gain_catalogue_skips_s_not_inverted_when_s_is_one():
    # H P Hᵀ + R = 1: K = P Hᵀ S is the right gain, and a gain off by a hair must not be called it.
    P, H, R = np.array([[0.5]]), np.array([[1.0]]), np.array([[0.5]])
    case = UpdateCase(None, P, None, H, R)
    assert np.allclose(case.S, 1.0)
    got = case.K * (1 + 1e-6)
    close = lambda a, b: np.allclose(a, b, rtol=1e-5)  # noqa: E731
    hint = diagnose(
        got, case.K, case, KF_GAIN_MISTAKES, close=close, right=lambda a, b: np.allclose(a, b, rtol=1e-9)
    )
    assert hint is None
    # With S = 2 the same mistake is named.
    case = UpdateCase(None, P, None, H, np.array([[1.5]]))
    assert diagnose(case.P @ case.H.T @ case.S, case.K, case, KF_GAIN_MISTAKES, close=close) == (
        "K = P Hᵀ S: S must be inverted, K = P Hᵀ S⁻¹"
    )


class _Fields(NamedTuple):
    """The names a linear update's catalogue reads, filled in by hand."""

    x: np.ndarray
    P: np.ndarray
    z: np.ndarray
    H: np.ndarray
    R: np.ndarray
    y: np.ndarray
    S: np.ndarray
    K: np.ndarray
    eye: np.ndarray


def test_the_linear_updates_catalogue_applies_to_an_ekf_update_unchanged():
    # Linearized has UpdateCase's names (H, y, S, K derived from the EKF's own h and H_jac): each
    # mistake of the linear update computes at an EKF case what it computes from those fields written
    # out by hand from the lesson's numbers (H from the formula, y with the bearing unwrapped: no
    # bearing here is near ±π).
    x, lm = np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0])
    P, R = np.diag([0.04, 0.04, 0.04]), np.diag([0.15**2, 0.03**2])
    z = np.array([5.1, 0.6])
    ekf = Linearized(
        x, P, z, R, lambda s: ekf_ref.range_bearing_h(s, lm), lambda s: ekf_ref.range_bearing_H(s, lm)
    )
    dx, dy = lm - x[:2]
    r = np.hypot(dx, dy)
    H = np.array([[-dx / r, -dy / r, 0.0], [dy / r**2, -dx / r**2, -1.0]])
    y = z - np.array([r, np.arctan2(dy, dx) - x[2]])
    S = H @ P @ H.T + R
    hand = _Fields(x, P, z, H, R, y, S, P @ H.T @ np.linalg.inv(S), np.eye(3))
    for mistake in KF_GAIN_MISTAKES + KF_UPDATE_MEAN_MISTAKES:
        if mistake.applies is not None and not mistake.applies(hand):  # S⁻¹ on the wrong side
            assert mistake.answer(ekf) is None  # needs a square H; this one is 2 × 3
            continue
        np.testing.assert_allclose(
            mistake.answer(ekf), mistake.answer(hand), rtol=1e-9, atol=1e-15, err_msg=mistake.hint
        )
