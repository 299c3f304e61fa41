"""What every check shares: quiet() around learner calls (autograder.kernel.calls), the Recorder that
calls a learner's function on copies in the kernel, and the kit's one tolerance policy (Tol, shown)."""

import sys
import warnings

import numpy as np
import pytest

from autograder.checks.kit import SINGLE_RTOL, Tol, shown
from autograder.kernel import calls
from autograder.kernel.calls import Recorder, quiet


def test_a_nested_quiet_is_silent_and_the_outer_one_restores_the_warning_state(capsys):
    before = np.geterr()
    with quiet():
        with quiet():
            np.log(np.zeros(1))
            print("debug", file=sys.stderr)
        np.log(np.zeros(1))  # still inside the outer block
    assert np.geterr() == before
    captured = capsys.readouterr()
    assert captured.err == "" and "debug" in captured.out
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        np.log(np.zeros(1))
    assert seen, "the warning filters are back after the outer block"


def test_quiet_is_not_left_open_by_an_exception():
    with pytest.raises(ValueError):
        with quiet():
            raise ValueError
    assert calls._QUIET_DEPTH == [0]


def test_the_recorder_calls_on_copies_and_records_what_changed():
    def f(x, P):
        x[0] = 99.0
        return x + 1

    x = np.zeros(2)
    out = Recorder(f, "f", ("x", "P"))(x, np.eye(2))
    assert x[0] == 0.0, "the caller's array was changed"
    assert list(out.changed) == ["x"] and out.raised is None
    assert np.array_equal(out.value, [100.0, 1.0])


@pytest.mark.parametrize(
    "write, changed",
    [
        (lambda x: None, []),  # untouched
        (lambda x: x.__setitem__(0, x[0]), []),  # the same value written back
        (lambda x: x.__setitem__(1, -0.0), []),  # -0.0 over 0.0: other bytes, the same value
        (lambda x: x.__setitem__(2, np.nan), []),  # NaN over NaN
        (lambda x: x.__setitem__(0, 1.0 + 1e-15), ["x"]),  # one ulp-sized change
        (lambda x: x.__setitem__(slice(None), x[::-1]), ["x"]),  # reversed in place
        (lambda x: setattr(x, "shape", (3, 1)), ["x"]),  # reshaped in place
    ],
)
def test_a_change_in_place_is_a_change_of_value(write, changed):
    def f(x):
        write(x)
        return 0.0

    x = np.array([1.0, 0.0, np.nan])
    assert list(Recorder(f, "f", ("x",))(x).changed) == changed


def test_the_recorder_records_an_exception_as_its_type_and_message():
    out = Recorder(lambda x: x / 0, "f", ("x",))(1)
    assert out.raised.type_name == "ZeroDivisionError" and "division" in out.raised.message


def test_the_recorder_never_swallows_the_graders_interrupt():
    def f():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Recorder(f, "f")()


@pytest.mark.parametrize("dtype", [np.float32, np.float16])
def test_a_correct_single_precision_answer_is_accepted_and_a_wrong_one_is_not(dtype):
    want = np.array([5.0, 0.6273, -1234.5])
    tol = Tol(1e-9, 1e-9)
    got = want.astype(dtype)
    assert tol.close(got, want, got.dtype) == (dtype is np.float32)
    assert not tol.close(got, want)  # compared as float64, it is not within 1e-9
    assert not tol.close(want.astype(np.float32) * (1 + 100 * SINGLE_RTOL), want, np.float32)


def test_two_different_numbers_are_never_shown_as_the_same_text():
    a, b = shown(np.array([5.0, 0.62731]), np.array([5.0, 0.62734]))
    assert a != b and "0.62731" in a and "0.62734" in b
