"""Checks called from the notebooks' test cells. Each raises CheckFailed with a learner-facing
message, or prints one line of what it verified.

One module per kind of function a learner writes (see CONTRIBUTING.md, "Checks"): a notebook imports
each check from its module, ``from autograder.checks.update import check_ekf_update``, and its hidden
cells re-import that module with ``fresh_checks("autograder.checks.update")``.
"""

from .common import SEED_ENV, VISIBLE_SEED, CheckFailed, grading_seed

__all__ = ["SEED_ENV", "VISIBLE_SEED", "CheckFailed", "grading_seed"]

# How a failed check reads under nbgrader's own Validate (autograder/nbgrader_validate.py): a no-op
# unless nbgrader is validating.
from ..nbgrader_validate import install as _install_validate_display  # noqa: E402

_install_validate_display()
