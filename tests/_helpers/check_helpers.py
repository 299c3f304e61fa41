"""Helpers for the tests of the autograder's checks."""

from __future__ import annotations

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
