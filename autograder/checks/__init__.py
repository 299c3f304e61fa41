"""The checks the notebooks' test cells call, each a declaration over the engine of :mod:`.kit`.

One module per kind of function a learner writes (see CONTRIBUTING.md, "Checks"): a notebook imports
each check from its module, ``from autograder.checks.update import check_ekf_update``, and calls it
on the learner's function. A check prints one ✓ line, or raises :class:`CheckFailed` with what is
wrong and why. The same check runs in the learner's kernel (the visible test) and, during grading,
in the judge outside it (:mod:`autograder.run.judge`), which calls the learner's functions in the
kernel and decides there.
"""

from ..errors import CheckFailed
from .common import VISIBLE_SEED
from .kit import CHECKS

__all__ = ["CHECKS", "VISIBLE_SEED", "CheckFailed"]

# How a failed check reads under nbgrader's own Validate (autograder/nbgrader_validate.py): a no-op
# unless nbgrader is validating.
from ..nbgrader_validate import install as _install_validate_display  # noqa: E402

_install_validate_display()
