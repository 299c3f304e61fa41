"""Helpers for the tests of the autograder's checks."""

from __future__ import annotations

import contextlib
import io

import pytest

from autograder.checks.common import CheckFailed


def fails(check, candidate, *fragments, **kw) -> str:
    """Run ``check(candidate, **kw)``, assert that it fails, and that its message contains every
    fragment; return the message."""
    with pytest.raises(CheckFailed) as info:
        check(candidate, **kw)
    msg = str(info.value)
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in:\n{msg}"
    return msg


#: The longest diagnosis the course's message shape allows (the first paragraph: about three lines).
DIAGNOSIS_MAX = 400


def diagnosed(check, candidate, *fragments, **kw) -> str:
    """:func:`fails`, with every fragment in the message's *diagnosis*: its first paragraph (before
    the first blank line), which a display never folds away. The diagnosis is one short paragraph;
    returns the whole message."""
    msg = fails(check, candidate, **kw)
    first = msg.split("\n\n", 1)[0]
    for fragment in fragments:
        assert fragment in first, f"{fragment!r} not in the diagnosis:\n{first}\n\n(message:\n{msg})"
    assert len(first) <= DIAGNOSIS_MAX and "\n" not in first, (
        f"the diagnosis is not one short paragraph:\n{first}"
    )
    return msg


# --- one test over a table of cases ------------------------------------------------------------------------


def every_case(cases, run) -> int:
    """Run ``run(*case)`` for each case of the table, as one test; returns the number of cases.

    A case fails by raising anything a test can fail with (an ``assert``, a ``CheckFailed``, a
    ``pytest.raises`` that saw nothing). Every failing case is collected, and the test fails once at
    the end with a message naming each of them and why, so one failure hides none of the others."""
    cases = [case if isinstance(case, tuple) else (case,) for case in cases]
    failures = []
    for case in cases:
        try:
            run(*case)
        except (Exception, pytest.fail.Exception) as exc:
            failures.append(f"[{', '.join(map(_label, case))}] {type(exc).__name__}: {_short(exc)}")
    assert cases, "the table has no cases"
    assert not failures, f"{len(failures)} of {len(cases)} cases failed:\n" + "\n".join(failures)
    return len(cases)


def passes(check, *answers, seed, shows: str | None = None, **kw) -> str:
    """``check(*answers, seed=seed, **kw)`` passes and prints a line holding ``shows`` (when
    given); returns what it printed."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        check(*answers, seed=seed, **kw)
    printed = out.getvalue()
    assert shows is None or shows in printed, f"printed {printed!r}, without {shows!r}"
    return printed


def passes_everywhere(check, answers, seeds, shows: str | None = None, **kw) -> int:
    """:func:`passes` for every answer at every seed, as one test (:func:`every_case`)."""
    table = [(answer, seed) for answer in answers for seed in seeds]
    return every_case(table, lambda answer, seed: passes(check, answer, seed=seed, shows=shows, **kw))


def _label(value) -> str:
    return getattr(value, "__name__", None) or repr(value)[:60]


def _short(exc: BaseException, limit: int = 600) -> str:
    text = str(exc)
    return text if len(text) <= limit else text[:limit] + " …"
