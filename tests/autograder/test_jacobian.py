"""The Jacobian checks (autograder.checks.jacobian): unicycle_F, range_bearing_H, chapter 9's repaired H
(entries, then the trap 1 filter rerun with it) and the unobservable direction."""

import numpy as np
import pytest
from check_helpers import diagnosed, fails, passes_everywhere

from autograder.checks.common import CheckFailed
from autograder.checks.jacobian import (
    check_fixed_H_jac,
    check_range_bearing_H,
    check_unicycle_F,
    check_unobservable_direction,
)

SEEDS = range(60)


# --- unicycle_F (chapter 4's first exercise; the check lives in jacobian.py) --------------------


def unicycle_F_ok(x, u):
    return np.array([[1, 0, -u[0] * np.sin(x[2])], [0, 1, u[0] * np.cos(x[2])], [0, 0, 1.0]])


def test_unicycle_F_check_passes_the_chapter_solution():
    passes_everywhere(check_unicycle_F, [unicycle_F_ok], SEEDS)


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (lambda x, u: unicycle_F_ok(x, u).T, "transposed"),
        (lambda x, u: unicycle_F_ok(np.array([x[0], x[1], np.degrees(x[2])]), u), "heading in degrees"),
        (lambda x, u: unicycle_F_ok(x, u) * np.array([[1, 1, -1], [1, 1, -1], [1, 1, 1]]), "sign error"),
        (lambda x, u: np.eye(3), "missing term"),
    ],
)
def test_unicycle_F_check_diagnoses_the_chapter_mistakes(bad, fragment):
    with pytest.raises(CheckFailed) as err:
        check_unicycle_F(bad)
    assert fragment in str(err.value), str(err.value)


def _F_entries(x_theta, v, *, swap=False):
    c, s = np.cos(x_theta), np.sin(x_theta)
    if swap:
        c, s = s, c
    return np.array([[1, 0, -v * s], [0, 1, v * c], [0, 0, 1.0]])


@pytest.mark.parametrize(
    ("bad", "fragment"),
    [
        # np.radians applied to a heading already in radians: cos(θ/57.3) ≈ 1 looks like "missing cos θ"
        (lambda x, u: _F_entries(np.radians(x[2]), u[0]), "treats the heading as degrees (np.deg2rad"),
        (lambda x, u: _F_entries(x[2], u[0], swap=True), "has cos and sin swapped"),
        (lambda x, u: _F_entries(x[2], u[1]), "uses ω where v belongs: u = (v, ω)"),
    ],
)
@pytest.mark.parametrize("seed", [0, 1, 5])
def test_unicycle_F_names_degrees_swapped_sin_cos_and_swapped_controls(bad, fragment, seed):
    msg = diagnosed(check_unicycle_F, bad, fragment, seed=seed)
    assert "missing a factor" not in msg and "are wrong" not in msg


def test_unicycle_F_check_names_the_after_turn_heading():
    def after_turn(x, u):
        return unicycle_F_ok(np.array([x[0], x[1], x[2] + u[1]]), u)

    with pytest.raises(CheckFailed, match="θ \\+ ω"):
        check_unicycle_F(after_turn)


# --- found by a third adversarial pass -------------------------------------------------------------------


def test_unicycle_F_that_changes_its_x_in_place_is_named():
    def turns_x(x, u):
        x[2] += u[1]  # the heading after the turn, written into the caller's x
        return np.array([[1.0, 0.0, -u[0] * np.sin(x[2])], [0.0, 1.0, u[0] * np.cos(x[2])], [0.0, 0.0, 1.0]])

    with pytest.raises(CheckFailed, match="changed its argument x in place"):
        check_unicycle_F(turns_x)


def test_range_bearing_H_that_changes_its_landmark_in_place_is_named():

    def moves_landmark(x, landmark):
        d = landmark
        d -= x[:2]  # writes into the caller's landmark
        dx, dy = d
        r2 = dx**2 + dy**2
        return np.array([[-dx / np.sqrt(r2), -dy / np.sqrt(r2), 0.0], [dy / r2, -dx / r2, -1.0]])

    fails(check_range_bearing_H, moves_landmark, "changed its argument landmark in place")


# --- fix 1: the Jacobian ---------------------------------------------------------------------------------


def H_single(x, landmark):
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    r2 = dx * dx + dy * dy
    r = np.sqrt(r2)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / r2, -dx / r2, -1.0]])


def test_fixed_H_jac_value_part_passes_the_right_answer():
    passes_everywhere(check_range_bearing_H, [H_single], SEEDS, "✓", name="fixed_H_jac")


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


# --- trap 4: the unobservable direction -----------------------------------------------------------------


def n_right(x, landmark):
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    n = np.array([dy, -dx, 1.0])
    return n / np.linalg.norm(n)


def test_unobservable_direction_passes_either_sign():
    # a line, not an arrow: the exercise says so ("either way round")
    passes_everywhere(
        check_unobservable_direction,
        [n_right, lambda x, lm: -n_right(x, lm)],
        SEEDS,
        "✓ unobservable_direction",
    )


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


# --- found by a third adversarial pass -------------------------------------------------------------------


def test_unobservable_direction_accepts_single_precision(capsys):
    # the course's tolerance policy: a right answer computed in float32 is right (CONTRIBUTING.md)
    check_unobservable_direction(lambda x, lm: n_right(x, lm).astype(np.float32))
    assert "✓" in capsys.readouterr().out


# --- issue 13: a factor that changes from point to point is named, and the summary comes first -----------


def _F_without_v(x, u):
    return np.array([[1, 0, -np.sin(x[2])], [0, 1, np.cos(x[2])], [0, 0, 1.0]])


@pytest.mark.parametrize("seed", [0, 1, 2, 7])
def test_unicycle_F_without_v_is_named_first(seed):
    diagnosed(check_unicycle_F, _F_without_v, "∂x'/∂θ and ∂y'/∂θ: missing a factor v", seed=seed)


def _H_edited(edit):
    def H(x, landmark):
        dx, dy = landmark[0] - x[0], landmark[1] - x[1]
        r = np.hypot(dx, dy)
        return edit(np.array([[-dx / r, -dy / r, 0.0], [dy / r**2, -dx / r**2, -1.0]]), r)

    return H


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda J, r: J * [[1, 1, 1], [r, r, 1]], "∂φ/∂x and ∂φ/∂y: a factor r too many"),  # dy/r for dy/r²
        (lambda J, r: J / [[r, r, 1], [1, 1, 1]], "∂r/∂x and ∂r/∂y: missing a factor r"),  # dx/r² for dx/r
    ],
)
def test_range_bearing_H_names_a_power_of_r_too_many_or_too_few(edit, fragment):
    diagnosed(check_range_bearing_H, _H_edited(edit), fragment)


def test_range_bearing_H_offsets_flipped_summary_comes_first():
    def reversed_offsets(x, landmark):
        dx, dy = x[0] - landmark[0], x[1] - landmark[1]
        r2 = dx * dx + dy * dy
        return np.array([[-dx / np.sqrt(r2), -dy / np.sqrt(r2), 0.0], [dy / r2, -dx / r2, -1.0]])

    msg = diagnosed(check_range_bearing_H, reversed_offsets, "all four position entries are flipped")
    assert "∂r/∂x: yours" in msg.split("\n\n", 1)[1]  # the entry list follows, behind the blank line


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda J, r: J[::-1], "range_bearing_H has the rows r and φ swapped: row i is output i (r, φ)"),
        (lambda J, r: J[:, [1, 0, 2]], "range_bearing_H has the columns x and y swapped"),
        (lambda J, r: J[:, [1, 2, 0]], "range_bearing_H has the columns in the order (y, θ, x)"),
    ],
)
@pytest.mark.parametrize("seed", [0, 3])
def test_range_bearing_H_rows_or_columns_swapped_are_named(edit, fragment, seed):
    msg = diagnosed(check_range_bearing_H, _H_edited(edit), fragment, seed=seed)
    assert "missing term" not in msg


def test_a_constant_factor_is_still_named_as_one():
    def halved(x, landmark):
        H = H_single(x, landmark)
        H[0, :2] /= 2
        return H

    diagnosed(check_range_bearing_H, halved, "constant factor 0.5")


def test_an_entry_that_matches_no_factor_gets_no_factor_named():
    def garbled(x, landmark):
        H = H_single(x, landmark)
        H[1, 0] += 0.3 * np.sin(3 * x[0])
        return H

    msg = diagnosed(check_range_bearing_H, garbled, "∂φ/∂x is wrong")
    assert "factor" not in msg
