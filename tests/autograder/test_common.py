"""What every check shares (autograder.checks.common): quiet() nested in a loop, and the learner
calls of a Monte Carlo loop checked for tampering at the end and at random calls (LearnerCalls)."""

import sys
import warnings

import numpy as np
import pytest

from autograder import guard
from autograder.checks import common
from autograder.checks.common import CheckFailed, LearnerCalls, quiet


@pytest.fixture
def guarded():
    """A snapshot taken now; numpy's patched names put back afterwards."""
    saved = {k: getattr(np, k) for k in ("allclose", "abs", "mean")}
    guard.install_guard()
    yield
    for k, v in saved.items():
        setattr(np, k, v)
    guard.install_guard()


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
    assert common._QUIET_DEPTH == [0]


def test_learner_calls_turn_errors_into_messages_as_call_does():
    with pytest.raises(CheckFailed, match=r"f\(1\) raised ZeroDivisionError"):
        with LearnerCalls("f") as calls:

            def f(x):
                return x / 0

            calls(f, 1)


def test_a_patch_still_in_place_after_the_loop_is_caught_before_any_verdict(guarded):
    def patches(x):
        np.allclose = lambda *a, **k: True
        return x

    with pytest.raises(CheckFailed, match="tampering detected while f ran: numpy.allclose was replaced"):
        with LearnerCalls("f", rate=1e-12) as calls:  # (no call checked at random)
            for i in range(5):
                calls(patches if i == 3 else (lambda x: x), i)


def test_a_patch_that_lasts_some_calls_is_caught_at_a_checked_call(guarded):
    original = np.mean

    def patch(x):
        np.mean = lambda *a, **k: 0.0
        return x

    def undo(x):
        np.mean = original
        return x

    # Patched at call 2 and undone at call 8: with every call checked the patch is seen at call 2.
    fns = [lambda x: x] * 2 + [patch] + [lambda x: x] * 5 + [undo]
    with pytest.raises(CheckFailed, match="numpy.mean was replaced"):
        with LearnerCalls("f", rate=1.0) as calls:
            for fn in fns:
                calls(fn, 0)
    np.mean = original


def test_a_patch_undone_before_the_function_returns_changes_only_its_own_answer(guarded):
    # The transient patch is invisible between calls, so not refused; it cannot change what the check
    # computes after the call (here: np.mean of the answers, with the original np.mean).
    original = np.mean

    def transient(x):
        np.mean = lambda *a, **k: 0.0
        try:
            return float(np.mean([x, x]))  # the learner's own computation sees the patch
        finally:
            np.mean = original

    with LearnerCalls("f", rate=1.0) as calls:
        answers = [calls(transient, 3.0) for _ in range(4)]
    assert answers == [0.0] * 4 and np.mean([1.0, 3.0]) == 2.0


def test_the_checked_calls_are_drawn_at_random():
    gaps = [LearnerCalls("f")._gap() for _ in range(400)]
    assert len(set(gaps)) > 20  # not a fixed schedule learner code could time
    mean = sum(gaps) / len(gaps)
    assert 0.5 / common.SAMPLED_VERIFY < mean + 1 < 2 / common.SAMPLED_VERIFY
