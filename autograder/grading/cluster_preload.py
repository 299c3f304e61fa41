"""Imported once by a Dask worker's forkserver (:mod:`autograder.grading.cluster`), before it forks any job.

A local job is forked from ``ekf-course grade``, which has by then imported the grading code, found
out, once, what every job needs to know — whether a sandbox can be made with the batch's limits (a
trial kernel in bubblewrap, 1–2 s) and where matplotlib's font list is (a subprocess, about 0.5 s) —
and graded the chapter once without a kernel (:func:`.job._warm_up`: what nbgrader and the feedback
exporter load on first use, about 0.3 s of CPU a job). This module does the same in the forkserver,
so that a job process forked on a worker starts with all of it too instead of paying for it on every
submission. What it needs comes from the environment, set by the worker from its first job before
that job starts the forkserver (:func:`.cluster._start`): the limits (:data:`.cluster.LIMITS_ENV`),
the worker's main script (:data:`.cluster.MAIN_ENV`) and a file with the chapter
(:data:`.cluster.WARM_UP_ENV`).
"""

from __future__ import annotations

import base64
import json
import os

from ..optional_imports import skip_slow_optional_imports
from .cluster import LIMITS_ENV, MAIN_ENV, WARM_UP_ENV


def _read_warm_up(path: str | None) -> dict | None:
    """The chapter in the file at ``path`` (:func:`.cluster._warm_up_file`), read and removed before
    anything else is imported, so that a worker killed while its forkserver starts leaves no copy of
    the chapter behind; None when there is none (a restarted forkserver) or it cannot be read."""
    if not path:
        return None
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
        course = {
            "assignment": data["assignment"],
            "gradebook": base64.b64decode(data["gradebook"]),
            "source": {rel: base64.b64decode(b) for rel, b in data["source"].items()},
        }
        if f"{course['assignment']}.ipynb" not in course["source"]:
            return None
        return course
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass


_COURSE = _read_warm_up(os.environ.get(WARM_UP_ENV))
skip_slow_optional_imports()  # before nbformat is imported: a forkserver is a fresh interpreter

import nbgrader.api  # noqa: E402, F401 - imported here once, not in every job
import nbgrader.apps  # noqa: E402, F401

from ..run import executor, notebooks, pipeline, sandboxed_kernel  # noqa: E402, F401
from ..run import sandbox as sandboxing  # noqa: E402
from ..run.limits import Limits  # noqa: E402
from . import job  # noqa: E402 - what the job process runs


def _import_main(path: str) -> None:
    """The worker's main script, run here once as ``__mp_main__``, so that a job forked from here finds
    it run and does not run it again (a ``dask worker``'s is dask's command line: 0.1 s of CPU a job).
    This is what ``set_forkserver_preload(["__main__"])`` is for, but CPython's forkserver never passes
    it the script's path (it asks for a ``main_path`` that the preparation data does not have)."""
    from multiprocessing import process, spawn

    process.current_process()._inheriting = True
    try:
        spawn.import_main_path(path)
    except Exception:  # noqa: BLE001, S110 - each job then runs it itself, as it would anyway
        pass
    finally:
        del process.current_process()._inheriting


def _warm_up(course: dict | None) -> bool:
    """:func:`.job.warm_up_with` of the chapter's source notebook (not a submission's), as
    ``ekf-course grade`` does with the release before it forks a local job; False when there is
    nothing to warm up with or it failed."""
    if course is None:
        return False
    return job.warm_up_with(course, course["source"][f"{course['assignment']}.ipynb"])


if os.environ.get(MAIN_ENV):
    _import_main(os.environ[MAIN_ENV])
if os.environ.get(LIMITS_ENV):
    sandboxing.unavailable(Limits(**json.loads(os.environ[LIMITS_ENV])))
_warm_up(_COURSE)
_COURSE = None  # not kept in every job's memory
