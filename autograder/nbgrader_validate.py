"""A failed check as nbgrader's own Validate shows it (``nbgrader validate``, the *Validate* button).

nbgrader's validator prints each failed test cell's traceback with every line indented by four
spaces and cut at ``Validator.width - 3`` characters (90 by default, so 83 characters of text),
with "..." in place of the rest. A check's diagnosis is a long sentence, and IPython's traceback
of a ``CheckFailed`` is mostly the checker's internals: the validator cut the cause off and showed
the frames. The Validate button reads the nbgrader configuration of the student's own Jupyter
server, not this repository's ``nbgrader_config.py``, so a wider ``Validator.width`` there would
not reach the students of an nbgrader class.

So the kernel shows it differently while nbgrader validates (nbgrader sets ``NBGRADER_VALIDATING=1``
in the environment the kernel inherits): :func:`install`, run when a notebook imports its checks
(``autograder.checks``), registers an IPython handler for ``AssertionError`` whose traceback is
``CheckFailed: <the message>`` alone, wrapped to :data:`WIDTH` columns (continuation lines indented),
its blank lines kept, so every line fits the validator and the diagnosis comes first. Any other
assertion (a learner's own ``assert``) gets IPython's usual traceback. The error's name and message
are unchanged, so a validated cell fails exactly as before; outside validation nothing is installed
(grading and ``ekf-course check`` read the message itself, not the traceback).
"""

from __future__ import annotations

import os

from .console import ANSI, wrap

#: Columns of a wrapped line: 4 of the validator's indent + 80 fit its default cut at 87.
WIDTH = 80


def wrap_message(text: str, width: int = WIDTH) -> list[str]:
    """``text`` as lines of at most ``width`` characters (:func:`autograder.console.wrap`)."""
    return wrap(text, width)


def _is_check_failed(etype) -> bool:
    # By name and package, not identity: a module imported twice (a kernel that reloads it) makes two classes.
    return any(c.__name__ == "CheckFailed" and c.__module__.startswith("autograder.") for c in etype.__mro__)


def _handler(shell, etype, value, tb, tb_offset=None):
    # IPython discards what a custom handler returns: it shows the traceback itself, as
    # showtraceback would (ipykernel sends it as the cell's error output and reply).
    if _is_check_failed(etype):
        stb = wrap_message(f"{etype.__name__}: {ANSI.sub('', str(value))}")
        name = etype.__name__
        stb[0] = f"\x1b[0;31m{name}\x1b[0m" + stb[0][len(name) :]
    else:
        stb = shell.InteractiveTB.structured_traceback(etype, value, tb, tb_offset=tb_offset)
    shell._showtraceback(etype, value, stb)
    return stb


def install() -> bool:
    """Register the handler in the running IPython shell when nbgrader is validating; True if it did."""
    if os.environ.get("NBGRADER_VALIDATING") != "1":
        return False
    try:
        from IPython import get_ipython
    except ImportError:  # pragma: no cover - the course always has IPython
        return False
    shell = get_ipython()
    if shell is None:
        return False
    shell.set_custom_exc((AssertionError,), _handler)
    return True
