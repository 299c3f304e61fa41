"""``python -m autograder.selfcheck NOTEBOOK``: the self-check, as ``ekf-course check`` runs it."""

import sys

from . import _cli

sys.exit(_cli())
