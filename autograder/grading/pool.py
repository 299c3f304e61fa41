"""The local pool: the jobs in processes of their own, ``parallel`` at a time, each under its
wall-clock limit."""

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
