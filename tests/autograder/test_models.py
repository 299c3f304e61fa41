"""The models' checks (autograder.checks.models): range_to, unicycle_f and range_bearing_h pass right
answers written without ekf_ref at many seeds, and each classic slip fails with the message that names it."""

import math

import numpy as np
import pytest
from check_helpers import diagnosed, every_case, fails, passes_everywhere

import ekf_ref
from autograder.checks.models import ARRIVES_AT_PI, check_range_bearing_h, check_range_to, check_unicycle_f

SEEDS = range(60)


# --- reference answers, written independently of ekf_ref --------------------------------------------


def range_sqrt(x, y):
    return np.sqrt(np.asarray(x, dtype=float) ** 2 + np.asarray(y, dtype=float) ** 2)


def range_power(x, y):
    return (x**2 + y**2) ** 0.5  # plain operators work on numbers and arrays alike


def test_range_to_passes_right_answers():
    passes_everywhere(check_range_to, [range_sqrt, range_power, np.hypot], SEEDS, "✓ range_to")


def test_visible_ok_message_quotes_the_table(capsys):
    check_range_to(np.hypot)
    out = capsys.readouterr().out
    assert "3.00, 3.16, 3.61, 4.24, 10.44" in out


# --- range_to bugs ------------------------------------------------------------------------------------


def _fails(check, fn, *fragments, seed=0):
    """These tests run each check at seed 0 unless they say otherwise."""
    return fails(check, fn, *fragments, seed=seed)


@pytest.mark.parametrize(
    ("bug", "fragment"),
    [
        (lambda x, y: x**2 + y**2, "squared distance"),
        (lambda x, y: np.abs(x) + np.abs(y), "|x| + |y|"),
        (lambda x, y: x**2 + y**2**0.5, "Python reads `y**(2**0.5)`"),
        (lambda x, y: (x**2 + y**2) ** 1 / 2, "`** 1/2` means `(** 1) / 2`"),
        (lambda x, y: x + y, "x + y"),
        (lambda x, y: np.abs(x) + 0 * y, "y argument is ignored"),
        (lambda x, y: np.sqrt(np.abs(x**2 - y**2)), "added, not subtracted"),
        (lambda x, y: np.round(np.hypot(x, y), 2), "rounded"),
    ],
)
def test_range_to_diagnoses_a_wrong_formula(bug, fragment):
    _fails(check_range_to, bug, fragment)


def test_range_to_built_on_math_sqrt_is_told_to_use_numpy():
    _fails(check_range_to, lambda x, y: math.sqrt(x**2 + y**2), "whole numpy arrays", "np.sqrt")


def test_range_to_with_an_if_on_the_input_is_told_to_use_numpy():
    def with_if(x, y):
        if x < 0:
            x = -x
        return np.hypot(x, y)

    _fails(check_range_to, with_if, "no `if` or `for`")


def test_range_to_returning_a_list_for_a_number_is_a_shape_error():
    _fails(check_range_to, lambda x, y: [np.hypot(x, y)], "shape (1,), expected ()")


def test_range_to_that_forgets_return_is_told_so():
    _fails(check_range_to, lambda x, y: None, "forget `return`")


def test_range_to_not_implemented_says_so():
    def stub(x, y):
        raise NotImplementedError()

    _fails(check_range_to, stub, "not implemented yet")


def test_range_to_nan_is_reported():
    _fails(check_range_to, lambda x, y: np.hypot(x, y) / 0.0 * 0.0, "NaN")


def test_range_to_names_an_input_changed_in_place():
    def range_squares_in_place(x, y):
        x = np.asarray(x, dtype=float)
        if x.ndim:
            x **= 2  # writes into the caller's array
            return np.sqrt(x + np.asarray(y) ** 2)
        return math.sqrt(x * x + y * y)

    _fails(check_range_to, range_squares_in_place, "changed its argument x in place")


# --- right answers, written without ekf_ref -------------------------------------------------------------


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def unicycle_plain(x, u):
    v, om = u
    return np.array([x[0] + v * np.cos(x[2]), x[1] + v * np.sin(x[2]), wrap(x[2] + om)])


def unicycle_mod(x, u):
    th = np.pi - (np.pi - (x[2] + u[1])) % (2 * np.pi)  # (-π, π]: keeps π, sends -π to π
    return np.array([x[0] + u[0] * math.cos(x[2]), x[1] + u[0] * math.sin(x[2]), th])


def rb_plain(x, landmark):
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    return np.array([math.hypot(dx, dy), wrap(math.atan2(dy, dx) - x[2])])


def rb_list(x, landmark):
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    phi = np.arctan2(dy, dx) - x[2]
    return [np.sqrt(dx**2 + dy**2), np.arctan2(np.sin(phi), np.cos(phi))]


def test_unicycle_passes_right_answers():
    passes_everywhere(
        check_unicycle_f,
        [unicycle_plain, unicycle_mod],
        SEEDS,
        "✓ unicycle_f drives (2, 1, 30°) to (2.866, 1.500)",
    )


def test_range_bearing_passes_right_answers():
    passes_everywhere(check_range_bearing_h, [rb_plain, rb_list], SEEDS, "r = 5.000, φ = 0.627")


# --- unicycle slips ----------------------------------------------------------------------------------


def _uni(**kw):
    def f(x, u):
        v, om = u
        th = x[2] + om if kw.get("turn_first") else x[2]
        if kw.get("degrees"):
            th = np.deg2rad(th)
        c, s = np.cos(th), np.sin(th)
        if kw.get("swap"):
            c, s = s, c
        heading = x[2] + om if not kw.get("no_turn") else x[2]
        heading = heading if kw.get("no_wrap") else wrap(heading)
        return np.array([x[0] + v * c, x[1] + v * s, heading])

    return f


@pytest.mark.parametrize(
    ("kw", "fragment"),
    [
        ({"turn_first": True}, "you turn first and then drive (cos(θ + ω)"),
        ({"swap": True}, "cos and sin are swapped"),
        ({"degrees": True}, "treated as degrees"),
        ({"no_turn": True}, "the heading does not change"),
        ({"no_wrap": True}, "not wrapped into (−π, π]"),
        ({"turn_first": True, "no_wrap": True}, "you turn first"),
    ],
)
def test_unicycle_names_the_slip(kw, fragment):
    every_case(range(10), lambda seed: _fails(check_unicycle_f, _uni(**kw), fragment, seed=seed))


def test_unicycle_heading_in_0_2pi_is_a_wrap_error():
    _fails(
        check_unicycle_f,
        lambda x, u: np.array([*unicycle_plain(x, u)[:2], (x[2] + u[1]) % (2 * np.pi)]),
        "not wrapped",
    )


def test_unicycle_case_arrives_at_exactly_pi():
    x, u = ARRIVES_AT_PI
    assert x[2] + u[1] == np.pi  # 170° + 10° in float64
    assert ekf_ref.unicycle_f(x, u)[2] == np.pi


def test_unicycle_wrap_into_minus_pi_pi_open_at_pi_is_named():
    """The popular one-liner `(a + π) % (2π) − π` wraps into [−π, π): π comes back as −π."""

    def popular(x, u):
        return np.array([*unicycle_plain(x, u)[:2], (x[2] + u[1] + np.pi) % (2 * np.pi) - np.pi])

    every_case(
        range(5),
        lambda seed: _fails(
            check_unicycle_f,
            popular,
            "on heading 170°, turning +10° (to exactly 180°): π came back as −π",
            "[−π, π)",
            "`π − (π − a) % (2π)`",
            seed=seed,
        ),
    )


def test_unicycle_unknown_slip_names_the_component():
    _fails(check_unicycle_f, lambda x, u: unicycle_plain(x, u) + [0.0, 0.1, 0.0], "wrong in y'")


def test_unicycle_writing_into_x_is_caught():
    def in_place(x, u):
        new = unicycle_plain(x, u)
        x[:] = new
        return x

    _fails(check_unicycle_f, in_place, "changed its argument x in place")


def test_unicycle_column_is_named():
    _fails(check_unicycle_f, lambda x, u: unicycle_plain(x, u)[:, None], "vectors are 1-D")


def test_unicycle_two_outputs_is_a_shape_error():
    _fails(check_unicycle_f, lambda x, u: unicycle_plain(x, u)[:2], "shape (2,), expected (3,)")


# --- range-bearing slips -------------------------------------------------------------------------------


def _rb(angle="atan2", flip=False, relative="minus", wrapped=True, degrees=False, squared=False):
    def h(x, lm):
        dx, dy = lm[0] - x[0], lm[1] - x[1]
        if flip:
            dx, dy = -dx, -dy
        a = {"atan2": np.arctan2(dy, dx), "arctan": np.arctan(dy / dx), "swapped": np.arctan2(dx, dy)}[angle]
        b = {"minus": a - x[2], "none": a, "reversed": x[2] - a}[relative]
        b = wrap(b) if wrapped else b
        r = dx**2 + dy**2 if squared else np.hypot(dx, dy)
        return np.array([r, np.degrees(b) if degrees else b])

    return h


@pytest.mark.parametrize(
    ("kw", "fragments"),
    [
        ({"angle": "arctan"}, ["use np.arctan2(dy, dx)"]),
        ({"angle": "swapped"}, ["arguments of arctan2 are swapped"]),
        ({"flip": True}, ["robot minus landmark"]),
        ({"relative": "none"}, ["measured from east"]),
        ({"relative": "reversed"}, ["θ − atan2(dy, dx)"]),
        ({"degrees": True}, ["in degrees"]),
        ({"wrapped": False}, ["outside (−π, π]"]),
        ({"angle": "arctan", "wrapped": False}, ["np.arctan2(dy, dx)"]),
        ({"relative": "none", "degrees": True}, ["measured from east", "in degrees"]),
        ({"squared": True}, ["squared distance"]),
        ({"squared": True, "angle": "arctan"}, ["squared distance", "np.arctan2"]),
    ],
)
def test_range_bearing_names_the_slip(kw, fragments):
    def named(seed):
        msg = _fails(check_range_bearing_h, _rb(**kw), *fragments, seed=seed)
        if kw == {"angle": "arctan"}:
            assert "offsets" not in msg and "east" not in msg  # the simplest explanation, not a combination

    every_case(range(10), named)


def test_range_bearing_arctan_fails_only_off_the_right_half_plane():
    # arctan is right whenever dx > 0: the failure must come from a landmark with dx < 0
    msg = _fails(check_range_bearing_h, _rb(angle="arctan"), "use np.arctan2")
    assert "dx < 0" in msg or "behind" in msg or "random" in msg


def test_range_bearing_unwrapped_fails_at_the_lessons_behind_case():
    msg = _fails(check_range_bearing_h, _rb(wrapped=False), "outside (−π, π]")
    assert "facing 170°" in msg


def test_range_bearing_manhattan_range_is_named():
    def manhattan(x, lm):
        out = rb_plain(x, lm)
        out[0] = abs(lm[0] - x[0]) + abs(lm[1] - x[1])
        return out

    _fails(check_range_bearing_h, manhattan, "|dx| + |dy|")


def test_range_bearing_writing_into_the_landmark_is_caught():
    def in_place(x, lm):
        lm -= x[:2]
        return rb_plain(np.zeros(3) + [0, 0, x[2]], lm)

    _fails(check_range_bearing_h, in_place, "changed its argument landmark in place")


def test_range_bearing_crash_is_reported():
    _fails(check_range_bearing_h, lambda x, lm: x.foo, "raised AttributeError")


def _unicycle_wrap_one_side(upper):
    def f(x, u):
        th = x[2] + u[1]
        if upper and th > np.pi:
            th -= 2 * np.pi
        if not upper and th < -np.pi:
            th += 2 * np.pi
        return np.array([x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), th])

    return f


def _bearing_wrap_one_side(upper):
    def h(x, landmark):
        dx, dy = landmark[0] - x[0], landmark[1] - x[1]
        phi = np.arctan2(dy, dx) - x[2]
        if upper and phi > np.pi:
            phi -= 2 * np.pi
        if not upper and phi < -np.pi:
            phi += 2 * np.pi
        return np.array([np.hypot(dx, dy), phi])

    return h


@pytest.mark.parametrize("upper", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_wrap_on_one_side_of_pi_only_fails_at_every_seed(upper, seed):
    _fails(check_unicycle_f, _unicycle_wrap_one_side(upper), "wrap", seed=seed)
    _fails(check_range_bearing_h, _bearing_wrap_one_side(upper), "wrap", seed=seed)


def test_a_complex_result_is_named_not_silently_made_real():
    def complex_bearing(x, landmark):
        d = complex(landmark[0] - x[0], landmark[1] - x[1]) * np.exp(-1j * x[2])
        return np.array([abs(d), -1j * np.log(d)])  # the bearing keeps an imaginary part

    fails(check_range_bearing_h, complex_bearing, "returned complex numbers")


class _Unreadable:
    def __array__(self, *args, **kwargs):
        raise RuntimeError("no array for you")


class _Mute(Exception):
    def __str__(self):
        raise RuntimeError("str fails")


class _Base(BaseException):
    pass


def _raise(exc):
    raise exc


@pytest.mark.parametrize(
    ("answer", "fragment"),
    [
        (lambda x, u: _Unreadable(), "cannot be read as numbers (RuntimeError: no array for you)"),
        (lambda x, u: _raise(_Mute()), "raised _Mute: <_Mute whose str() fails>"),
        (lambda x, u: _raise(_Base("boo")), "raised _Base: boo"),
    ],
)
def test_hostile_objects_and_exceptions_become_messages(answer, fragment):
    fails(check_unicycle_f, answer, fragment)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_range_and_bearing_swapped_are_named_alone(seed):
    msg = diagnosed(
        check_range_bearing_h,
        lambda x, lm: rb_plain(x, lm)[::-1].copy(),
        "range_bearing_h returns a wrong answer on the lesson's sighting: the range and the bearing are "
        "swapped: return [r, φ]",
        seed=seed,
    )
    assert "wrong range" not in msg and "wrong bearing" not in msg and "√(dx² + dy²)" not in msg
    assert msg.count("returned") == 1  # one value line
