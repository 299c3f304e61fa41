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
