"""Imported once by a Dask worker's forkserver (:mod:`autograder.grading.cluster`), before it forks any job.

A local job is forked from ``ekf-course grade``, which has by then imported the grading code and found
out, once, what every job needs to know: whether a sandbox can be made with the batch's limits (a
trial kernel in bubblewrap, 1–2 s) and where matplotlib's font list is (a subprocess, about 0.5 s).
This module does the same in the forkserver, so that a job process forked on a worker starts with
them too instead of paying for them on every submission. The limits come from
:data:`LIMITS_ENV`, set by the worker from its first job before it starts the forkserver.
"""

from __future__ import annotations

import json
import os

import nbgrader.api  # noqa: F401 - imported here once, not in every job
import nbgrader.apps  # noqa: F401

from ..run import executor, notebooks, pipeline, sandboxed_kernel  # noqa: F401
from ..run import sandbox as sandboxing
from ..run.limits import Limits
from . import job  # noqa: F401 - what the job process runs

LIMITS_ENV = "EKF_FORKSERVER_LIMITS"

if os.environ.get(LIMITS_ENV):
    sandboxing.unavailable(Limits(**json.loads(os.environ[LIMITS_ENV])))
