"""The local pool: the jobs in processes forked from this one, ``parallel`` at a time, each under
its wall-clock limit."""

from __future__ import annotations

import multiprocessing
import sys
import time

from .job import _job_main, _outcome


def _run_jobs(
    jobs: list[dict], parallel: int, prepare=None, finished=None, heartbeat=None
) -> dict[str, dict]:
    """Run the job specs, ``parallel`` at a time, each under its wall-clock limit (the local pool).

    ``prepare(spec)`` runs just before a job starts and ``finished(n, total, spec, outcome)`` as
    soon as it ends, both in this process while the other jobs run. A ``heartbeat``
    (:class:`autograder.console.Heartbeat`) is ticked from this loop, twice a second, and never
    given a thread: the jobs are forked from this process.
    """
    ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    from multiprocessing.connection import wait

    pending = list(jobs)
    running: dict = {}
    done: dict[str, dict] = {}
    total = len(jobs)
    while pending or running:
        while pending and len(running) < max(1, parallel):
            spec = pending.pop(0)
            if prepare is not None:
                prepare(spec)
            proc = ctx.Process(target=_job_main, args=(spec,), daemon=False)
            proc.start()
            running[proc.sentinel] = (proc, spec, time.monotonic())
        wait(list(running), timeout=0.5)
        if heartbeat is not None:
            heartbeat.tick()
        for sentinel, (proc, spec, start) in list(running.items()):
            if proc.is_alive() and time.monotonic() - start <= spec["limit"]:
                continue
            done[spec["key"]] = _outcome(proc, spec, start)
            del running[sentinel]
            if finished is not None:
                finished(len(done), total, spec, done[spec["key"]])
    return done


class LocalPool:
    """The batch's runner on this machine (``ekf-course grade --jobs N``): ``jobs`` processes at a
    time, forked from the grading process. The other runner is :class:`.cluster.Cluster`."""

    #: The jobs are forked from this process: the batch checks this machine's sandbox and warms
    #: this process up before the first fork.
    forks = True

    def __init__(self, jobs: int = 1):
        self.jobs = max(1, int(jobs))

    def describe(self) -> str:
        return f"{self.jobs} job{'s' * (self.jobs != 1)}"

    def check(self, assignments, root, sandbox: bool, limits) -> None:
        """Nothing more to check: this machine's sandbox was checked before the batch collected."""

    def run_jobs(self, specs: list[dict], prepare, finished, heartbeat=None) -> None:
        _run_jobs(specs, self.jobs, prepare, finished, heartbeat)

    def close(self) -> None:
        """Nothing to release: every job has ended when :meth:`run_jobs` returns."""
