"""How each notebook of a batch is graded (:class:`JobSettings`) and the defaults of those settings,
written once for :func:`.batch.grade` and the flags of ``ekf-course grade``.

A leaf: it imports nothing but :mod:`autograder.run.limits`, so ``ekf-course grade --help`` shows the
defaults on a learner's install, where nbgrader (the ``grade`` extra) is not there.
"""

from __future__ import annotations

import dataclasses

from ..run.limits import Limits

#: Seconds one cell may run (``--timeout``).
CELL_TIMEOUT = 60

#: Seconds of a job's wall-clock limit (``--job-timeout``): a fixed ceiling for one notebook, its
#: kernel, nbgrader and the feedback, whatever the number of cells (the per-cell timeout times the
#: cells would give a notebook of 10,000 cells about 7 days). A chapter's notebook is graded in
#: 10-20 s here.
JOB_TIMEOUT = 300

#: Seconds of the job's limit kept for what follows the last cell (nbgrader's saving, the feedback):
#: the cells stop at ``job_timeout - JOB_SLACK`` (later tests score 0, "not run"), before the job is
#: killed, so the tests that ran keep their points.
JOB_SLACK = 60

#: Characters of output (data and metadata) kept in a whole notebook (``--max-output``); each cell
#: keeps at most :data:`autograder.run.run_caps.MAX_OUTPUT_CHARS` of it.
MAX_NOTEBOOK_OUTPUT = 5_000_000


@dataclasses.dataclass(frozen=True)
class JobSettings:
    """How each notebook of a batch is graded: ``timeout`` seconds per cell (``--timeout``),
    ``job_timeout`` seconds per notebook (``--job-timeout``), ``max_output`` characters of output
    per notebook (``--max-output``), each kernel in a sandbox with ``limits`` unless ``sandbox`` is
    False (``--no-sandbox``)."""

    timeout: int = CELL_TIMEOUT
    job_timeout: int = JOB_TIMEOUT
    max_output: int = MAX_NOTEBOOK_OUTPUT
    sandbox: bool = True
    limits: Limits = dataclasses.field(default_factory=Limits)
