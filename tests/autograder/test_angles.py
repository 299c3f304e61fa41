"""The angle checks (autograder.checks.angles): wrap_angle and the wrapped residual pass right answers
at many seeds, on both sides of ±π, and name each wrong interval or one-sided wrap."""

import math

import numpy as np
import pytest
from check_helpers import fails, passes_everywhere

import ekf_ref
from autograder.checks.angles import check_residual_values, check_wrap_angle, check_wrapped_residual

SEEDS = range(60)


# --- wrap_angle: answers written without ekf_ref ---------------------------------------------------------


def wrap_mod(a):
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2 * np.pi)
    w = np.where(w <= -np.pi, np.pi, w)
    return float(w) if w.ndim == 0 else w


def wrap_atan2_fixed(a):
    w = np.arctan2(np.sin(a), np.cos(a))
    w = np.where(np.isclose(w, -np.pi, atol=1e-12), np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def wrap_floor(a):
    a = np.asarray(a, dtype=float)
    w = a - 2 * np.pi * np.ceil((a - np.pi) / (2 * np.pi))
    return float(w) if w.ndim == 0 else w


def test_wrap_angle_passes_right_answers():
    passes_everywhere(check_wrap_angle, [wrap_mod, wrap_floor], SEEDS, "✓ wrap_angle")


def test_wrap_angle_accepts_arctan2_with_the_boundary_fixed(capsys):
    check_wrap_angle(wrap_atan2_fixed)
    assert "✓" in capsys.readouterr().out


def test_wrap_angle_names_the_half_open_interval_on_the_wrong_side():
    fails(check_wrap_angle, lambda a: (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi,
          "wrap_angle(π) = -3.142, expected +3.142", "[−π, π)")  # fmt: skip


def test_wrap_angle_names_arctan2_at_minus_pi():
    fails(check_wrap_angle, lambda a: np.arctan2(np.sin(a), np.cos(a)), "wrap_angle(−π)", "arctan2")


def test_wrap_angle_names_the_zero_to_two_pi_interval():
    fails(check_wrap_angle, lambda a: np.mod(a, 2 * np.pi), "[0, 2π)")


def test_wrap_angle_names_a_single_subtraction():
    def one_turn(a):
        a = np.asarray(a, dtype=float)
        w = np.where(a > np.pi, a - 2 * np.pi, np.where(a <= -np.pi, a + 2 * np.pi, a))
        return float(w) if w.ndim == 0 else w

    fails(check_wrap_angle, one_turn, "whole turns")


def test_wrap_angle_explains_an_if_that_cannot_take_arrays():
    def scalar_only(a):
        while a > np.pi:
            a -= 2 * np.pi
        while a <= -np.pi:
            a += 2 * np.pi
        return a

    fails(check_wrap_angle, scalar_only, "truth value of an array", "np.mod, np.where")


def test_wrap_angle_refuses_to_modify_its_input():
    def in_place(a):
        if np.ndim(a) == 0:
            return wrap_mod(a)
        a -= 2 * np.pi * np.ceil((a - np.pi) / (2 * np.pi))
        return a

    fails(check_wrap_angle, in_place, "changed its argument a in place")


def test_wrap_angle_wants_a_number_for_a_number():
    fails(check_wrap_angle, lambda a: np.atleast_1d(wrap_mod(a)), "returned shape (1,), expected ()")


def test_wrap_angle_reports_an_unimplemented_function():
    def todo(a):
        raise NotImplementedError()

    fails(check_wrap_angle, todo, "not implemented yet")


# --- more wrap_angle slips ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda a: a, "came back unchanged"),
        # rounded to single precision but returned as float64: not a float32 answer, and not right
        (lambda a: np.asarray(wrap_mod(a)).astype(np.float32).astype(float), "single precision (float32)"),
        (lambda a: 180 - np.mod(180 - np.asarray(a, dtype=float), 360), "as for degrees"),
    ],
)
def test_wrap_angle_names_more_slips(answer, fragment):
    fails(check_wrap_angle, answer, fragment)


def test_wrap_angle_quotes_enough_digits_to_show_a_difference():
    msg = fails(check_wrap_angle, lambda a: np.asarray(wrap_mod(a)).astype(np.float32).astype(float))
    assert "+3.14159274, expected +3.14159265" in msg  # the fewest digits that differ (kit.shown)


# --- issue 20: one precision policy ------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_wrap_angle_accepts_a_right_answer_in_single_precision(seed, capsys):
    # the course's tolerance policy: a right answer that comes back as float32 is right (kit.Tol)
    check_wrap_angle(lambda a: np.asarray(wrap_mod(a)).astype(np.float32), seed=seed)
    assert "✓ wrap_angle" in capsys.readouterr().out


def test_wrap_angle_in_single_precision_still_keeps_the_convention():
    # float32 widens the tolerance, not the interval: −π for π is a turn off
    fails(check_wrap_angle, lambda a: _wrap_idiom_half_open(a).astype(np.float32), "[−π, π)")


@pytest.mark.parametrize("seed", range(3))
def test_wrapped_residual_accepts_a_right_answer_in_single_precision(seed, capsys):
    check_wrapped_residual(lambda z, zp: resid_right(z, zp).astype(np.float32), seed=seed)
    assert "✓ wrapped_residual" in capsys.readouterr().out


# --- fix 3: the wrapped residual ---------------------------------------------------------------------------


def resid_right(z, z_pred):
    # arctan2(sin, cos), with its −π sent to +π: the exercise asks for (−π, π]
    y = np.asarray(z, dtype=float) - np.asarray(z_pred, dtype=float)
    b = np.arctan2(np.sin(y[1::2]), np.cos(y[1::2]))
    y[1::2] = np.where(b == -np.pi, np.pi, b)
    return y


def test_wrapped_residual_value_part_passes_the_right_answer():
    passes_everywhere(check_residual_values, [resid_right], SEEDS)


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
        (_in_place, "changed its argument z in place"),
        (lambda z, zp: (z - zp)[::2], "returned shape (1,), expected (2,)"),
    ],
)
def test_wrapped_residual_names_the_slip(answer, fragment):
    fails(check_wrapped_residual, answer, fragment)


# --- found by a third adversarial pass -------------------------------------------------------------------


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


def _remainder(z, zp):  # math.remainder(a, 2π), one bearing at a time: −π for half a turn too
    y = np.asarray(z, float) - np.asarray(zp, float)
    y[1::2] = [math.remainder(b, 2 * math.pi) for b in y[1::2]]
    return y


@pytest.mark.parametrize("seed", range(5))
def test_wrapped_residual_wants_every_stack_wrapped(seed):
    fails(
        check_residual_values,
        _single_landmark_only,
        "this stack's bearings were not wrapped at all, though single ones were",
        seed=seed,
    )


# --- issue 13: a residual is an angle that is used, and ±π are the same surprise --------------------------


def test_wrapped_residual_accepts_either_sign_at_exactly_half_a_turn():
    passes_everywhere(check_residual_values, [_half_open, _atan2, _remainder], SEEDS)


@pytest.mark.parametrize("answer", [_half_open, _atan2, _remainder])
def test_wrapped_residual_gives_full_marks_to_the_common_wrap_idioms(answer, capsys):
    check_wrapped_residual(answer, seed=3)
    assert "✓ wrapped_residual" in capsys.readouterr().out


def test_wrapped_residual_still_wants_half_a_turn_not_one_and_a_half():
    # the leniency is for the sign of exactly ±π, not for a turn too many
    def plus_a_turn_at_pi(z, zp):
        y = resid_right(z, zp)
        y[1::2] = np.where(np.isclose(np.abs(y[1::2]), np.pi), 3 * np.pi, y[1::2])
        return y

    fails(check_residual_values, plus_a_turn_at_pi, "exactly half a turn", seed=0)


def test_wrap_angle_keeps_the_convention_it_teaches():
    # chapter 8's exercise is about (−π, π] itself: there −π for π stays wrong, with its message
    fails(check_wrap_angle, _wrap_idiom_half_open, "wrap_angle(π) = -3.142, expected +3.142", "[−π, π)")


def _wrap_idiom_half_open(a):
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def test_wrap_angle_that_is_the_reference_is_refused():
    fails(check_wrap_angle, ekf_ref.wrap_angle, "is ekf_ref.wrap_angle itself", "write the wrap yourself")


def test_wrap_angle_that_calls_the_reference_is_refused():
    fails(check_wrap_angle, lambda a: ekf_ref.wrap_angle(a), "calls ekf_ref.wrap_angle", "no points")


def test_wrapped_residual_that_calls_the_reference_residual_is_refused():
    fails(
        check_wrapped_residual,
        lambda z, zp: ekf_ref.range_bearing_residual(z, zp),
        "calls ekf_ref.range_bearing_residual",
        "You may use ekf_ref.wrap_angle",
    )


def test_wrap_angle_may_return_a_0d_array_for_a_number(capsys):
    # np.where on a number gives a 0-d array: it is a number, and crosses the wire as one (shape ())
    check_wrap_angle(lambda a: np.where(wrap_mod(a) <= -np.pi, np.pi, wrap_mod(a)))
    assert "✓ wrap_angle" in capsys.readouterr().out
