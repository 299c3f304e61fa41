"""Fresh copies of the checker for hidden test cells.

Learner code runs in the same kernel as the tests and may have replaced a check function, numpy's
``allclose`` or ``ekf_ref`` itself. A hidden cell therefore asks for :func:`fresh_checks`, which
loads ``ekf_ref`` and ``autograder.checks`` again from their files into new module objects, with
numpy's own modules reloaded underneath, and hands back the new ``autograder.checks``.
"""

from __future__ import annotations

import importlib
import sys

_OURS = ("ekf_ref", "autograder")


def fresh_checks(module: str = "autograder.checks"):
    """Re-import ekf_ref and autograder from disk and return a fresh ``module`` (a checks module)."""
    saved = {k: v for k, v in sys.modules.items() if k.split(".")[0] in _OURS}
    for key in saved:
        del sys.modules[key]
    try:
        return importlib.import_module(module)
    finally:
        # Leave the fresh modules in place: learner code that kept references to the old ones
        # keeps them, the hidden checks use only the new ones.
        pass
