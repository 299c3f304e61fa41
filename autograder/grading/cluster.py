"""Grading on a Dask cluster: ``ekf-course grade SUBMISSIONS --scheduler tcp://HOST:8786``.

A class is one independent job per submission, so it can go to a Dask ``distributed`` cluster that
a university already runs (dask-jobqueue starts one on Slurm or PBS, dask-kubernetes next to
JupyterHub). This module is imported only when ``--scheduler`` is given, and it is the only one that
imports dask: the course never needs it otherwise (``pip install -e '.[cluster]'`` adds it).

What goes where, and why:

- **One job function.** A worker runs :func:`autograder.grading.job.grade_job` — the function the local
  pool runs — in a process of its own under the same wall-clock limit, with the same executor, the same
  sandbox default (every kernel in bubblewrap, so each worker needs bubblewrap) and the same seed.
  The job is data in, data out: the submitting side sends the notebook's bytes, the seed and the
  limits, and once per chapter (scattered, not re-sent with every job) the template gradebook and the
  chapter's source files; the worker returns nbgrader's verdict, the job gradebook's rows, the
  exercises and the ``autograded/`` and ``feedback/`` files. Nothing is read from or written to a
  shared filesystem.
- **The one gradebook is written here**, on the submitting side, as each result arrives, and so are
  ``grades.csv`` and ``report.csv``: the same code as for local jobs, so the CSVs are byte-identical to
  a local ``--jobs 1`` run with the same ``--seed`` (tested).
- **A lost worker loses nothing.** Dask reschedules the tasks of a worker that dies on the others (up
  to ``distributed.scheduler.allowed-failures`` times, then the submission is recorded as failed, with
  that reason). A job writes only into its own fresh temporary folder and returns data, so running it
  twice is harmless; results are recorded once per submission (the first that arrives). The job's
  process dies with the worker (``PR_SET_PDEATHSIG``), and its kernel with it.
- **Before any job is sent**, every worker is asked (:data:`_PROBE_SOURCE`, sent by value, so that
  it runs even where the course is not installed) for its course version, its nbgrader and Python
  versions, a fingerprint of ``ekf_ref``, ``autograder``, ``ekf_course`` and each chapter's source
  (:func:`fingerprint`), and, unless ``--no-sandbox``, whether it can make a sandbox. A worker without
  the course, with different code, or without a sandbox stops the batch with a one-line error naming
  it. A worker that joins later is checked by each job it runs: a job on a mismatching worker fails
  that submission with the reason, it does not grade it with other code.
- **Processes on a worker.** A Dask worker process is daemonic by default
  (``distributed.worker.daemon``), and Python refuses to start a ``multiprocessing`` child from a daemonic
  process. The job process is started through a ``forkserver`` (:mod:`.cluster_preload`) that does
  once what ``ekf-course grade`` does before it forks a local job: it imports the grading code (a
  spawned interpreter would import nbgrader again for every job: about 2 s of CPU), runs the trial
  sandbox and grades the first job's chapter once without a kernel (the warm-up), and it runs the
  worker's main script once, which a job would otherwise run again. The first job starts it, with
  the daemon check lifted for that one call (:func:`_start`); the job process is itself daemonic, so
  a worker that shuts down stops it. The worker process itself never imports nbgrader, and its
  statistical profiler is paused while it grades (:func:`_unprofiled`).
- **Parallelism** is the cluster's: a worker runs as many jobs at once as it has threads. Start
  workers with ``--nthreads 1`` per core you give to grading (each job is a process with a kernel).
  A worker's own event loop takes about 3 % of a core while it grades (its 20 ms tick and 500 ms
  system monitor); where every core grades, ``distributed.admin.tick.interval: 200ms`` and
  ``distributed.admin.system-monitor.interval: 2s`` in the workers' Dask configuration bring that to
  about 1 % (``bench/README.md``).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import secrets
import shutil
import sys
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

from ..course_files import REPO, SOURCE, files_digest, tree_files
from ..errors import GradeError
from .job import UNPROTECTED, _job_main, _wait

CLUSTER_EXTRA = "install the cluster extra: pip install -e '.[cluster]'"
PACKAGES = ("ekf_ref", "autograder", "ekf_course")
#: What the worker's forkserver imports once (the grading code, the trial sandbox, the warm-up), so a
#: job starts warm.
PRELOAD = ["autograder.grading.cluster_preload"]
#: Set by the worker for its forkserver (:mod:`.cluster_preload`) before the first job starts it: the
#: batch's sandbox limits (JSON), for the trial sandbox; the worker's main script, run there once; and
#: a file with the first job's chapter, to warm up with.
LIMITS_ENV = "EKF_FORKSERVER_LIMITS"
MAIN_ENV = "EKF_FORKSERVER_MAIN"
WARM_UP_ENV = "EKF_FORKSERVER_WARM_UP"

# Sent to every worker by value (a function of a module nobody can import is pickled whole), so that it
# answers even on a worker where ``import autograder`` fails.
_PROBE_SOURCE = """
def probe(assignments, sandbox, limits):
    try:
        from autograder.grading import cluster
    except Exception as exc:
        return {"missing": f"{type(exc).__name__}: {exc}"}
    return cluster.worker_facts(assignments, sandbox, limits)
"""


def _probe_function():
    namespace = {"__name__": "ekf_course_worker_probe"}
    exec(compile(_PROBE_SOURCE, "<ekf-course worker probe>", "exec"), namespace)  # noqa: S102
    return namespace["probe"]


# --- what a worker runs ----------------------------------------------------------------------------------


def fingerprint(assignments, root: Path | None = None) -> dict[str, str]:
    """A digest of each course package's Python files as this process imports them, and of each
    chapter's source folder (``solutions/<chapter>``; ``"missing"`` where there is none)."""
    import importlib

    parts = {}
    for name in PACKAGES:
        folder = Path(importlib.import_module(name).__file__).parent
        parts[name] = files_digest(tree_files(folder, "**/*.py"), folder)
    root = Path(root) if root is not None else REPO
    for assignment in assignments:
        folder = root / SOURCE / assignment
        parts[f"{SOURCE}/{assignment}"] = (
            files_digest(tree_files(folder), folder) if folder.is_dir() else "missing"
        )
    return parts


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    return {
        "ekf-course": installed("ekf-course"),
        "nbgrader": installed("nbgrader"),
        "python": ".".join(map(str, sys.version_info[:2])),
    }


def worker_facts(assignments, sandbox: bool, limits: dict | None) -> dict:
    """What the submitting side compares before it sends a job (run on each worker)."""
    from ..run import sandbox as sandboxing
    from ..run.limits import Limits

    facts = {"versions": _versions(), "fingerprint": fingerprint(assignments), "sandbox": None}
    if sandbox:
        facts["sandbox"] = sandboxing.unavailable(Limits(**limits) if limits else None)
    return facts


_START_LOCK = threading.Lock()
_CHECKED: dict = {}


def _start(spec: dict):
    """The job's process, from a forkserver that has the grading code imported and warmed up;
    daemonic workers allowed."""
    import json
    from multiprocessing import spawn

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    proc = ctx.Process(target=_job_main, args=(spec,), daemon=True)
    warm = None
    with _START_LOCK:  # the environment is read when the forkserver starts, with the first job
        if spec.get("sandbox", True) and LIMITS_ENV not in os.environ:
            os.environ[LIMITS_ENV] = json.dumps(spec.get("limits") or {})
        if MAIN_ENV not in os.environ:
            os.environ[MAIN_ENV] = spawn.get_preparation_data("job").get("init_main_from_path") or ""
        if WARM_UP_ENV not in os.environ and spec.get("course"):
            warm = _warm_up_file(spec["course"])
            os.environ[WARM_UP_ENV] = warm
        config = multiprocessing.current_process()._config
        was = config.get("daemon")
        config["daemon"] = False  # multiprocessing's check for daemonic parents; see the module docstring
        try:
            proc.start()  # returns once the forkserver has forked it: its preload (and warm-up) is done
        finally:
            if was is None:
                config.pop("daemon", None)
            else:
                config["daemon"] = was
            if warm is not None:
                Path(warm).unlink(missing_ok=True)
    return proc


def _warm_up_file(course: dict) -> str:
    """The chapter's data for the forkserver's warm-up (:mod:`.cluster_preload`), in a file of this
    worker's user only (JSON, so that reading it runs nothing); the forkserver removes it as soon as
    it has read it, this worker once the forkserver runs."""
    import base64
    import json

    data = {
        "assignment": course["assignment"],
        "gradebook": base64.b64encode(course["gradebook"]).decode("ascii"),
        "source": {rel: base64.b64encode(b).decode("ascii") for rel, b in course["source"].items()},
    }
    fd, path = tempfile.mkstemp(prefix="ekf-warm-up-", suffix=".json")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump(data, f)
    return path


def _mismatch(assignment: str, expected: dict) -> str:
    """How this process's course differs from ``expected`` for one chapter (empty when it does not);
    the fingerprint is computed once per chapter and process."""
    with _START_LOCK:
        if assignment not in _CHECKED:
            _CHECKED[assignment] = fingerprint([assignment])
        mine = _CHECKED[assignment]
    return _differences(
        mine, {k: v for k, v in expected.items() if k in PACKAGES or k == f"{SOURCE}/{assignment}"}
    )


_PROFILER_LOCK = threading.Lock()
#: Grading tasks running in this worker process, and whether they stopped its profiler.
_UNPROFILED = {"tasks": 0, "stopped": False}


@contextmanager
def _unprofiled(worker):
    """The worker's statistical profiler (``distributed.worker.profile``: the stack of every running
    task, 100 times a second) paused while grading tasks run, and started again after the last one
    ends. A grading task's thread only waits for its job process; sampling that wait cost a worker
    2–3 % of a core, what the job process and its kernel then lack (``bench/README.md``). Nothing is
    paused on a worker whose profiler is off; the callback is stopped and started on the worker's
    event loop, where it runs."""
    profile = getattr(worker, "periodic_callbacks", {}).get("profile")
    if profile is None:
        yield
        return
    with _PROFILER_LOCK:
        _UNPROFILED["tasks"] += 1
        if _UNPROFILED["tasks"] == 1 and profile.is_running():
            _UNPROFILED["stopped"] = True
            _on_loop(worker, profile.stop)
    try:
        yield
    finally:
        with _PROFILER_LOCK:
            _UNPROFILED["tasks"] -= 1
            if _UNPROFILED["tasks"] == 0 and _UNPROFILED["stopped"]:
                _UNPROFILED["stopped"] = False
                _on_loop(worker, profile.start)


def _on_loop(worker, callback) -> None:
    try:
        worker.loop.add_callback(callback)
    except RuntimeError:  # the worker's loop is closed: it is shutting down
        pass


def grade_task(job: dict, course: dict, expected: dict) -> dict:
    """A Dask task: :func:`autograder.grading.job.grade_job` of one submission, in its own process in a
    fresh temporary folder (removed after), under the job's wall-clock limit; its outcome as data,
    with the worker's address. ``expected`` is the submitting side's :func:`fingerprint`."""
    from distributed import get_worker

    worker = get_worker()
    address = worker.address
    differs = _mismatch(job["assignment"], expected)
    if differs:
        return {
            "crash": f"worker {address} runs a different course ({differs})",
            "worker": address,
            "seconds": 0.0,
        }
    root = Path(tempfile.mkdtemp(prefix=f"ekf-grade-{job['key'][:60]}-"))
    try:
        spec = {**job, "root": str(root / "job"), "course": course}
        with _unprofiled(worker):
            proc = _start(spec)
            outcome = _wait(proc, spec)
        log = root / "job" / "job.log"
        if "files" not in outcome and log.exists():  # not graded: the log helps, as a local job's does
            outcome["job_log"] = log.read_text(encoding="utf-8", errors="replace")[-20000:]
    finally:
        shutil.rmtree(root, ignore_errors=True)
    outcome["worker"] = address
    return outcome


# --- the submitting side -----------------------------------------------------------------------------------


def _differences(theirs: dict, ours: dict) -> str:
    return ", ".join(
        f"{name}: {theirs.get(name, 'missing')} there, {value} here"
        for name, value in sorted(ours.items())
        if theirs.get(name) != value
    )


def connect(address: str, timeout: float = 10.0, log=print) -> Cluster:
    """A client of the scheduler at ``address``; a :class:`GradeError` (one line) when dask is not
    installed, the scheduler does not answer within ``timeout`` seconds, or it has no worker."""
    try:
        import distributed
    except ImportError:
        raise GradeError(
            f"--scheduler needs dask.distributed, which is not installed: {CLUSTER_EXTRA}"
        ) from None
    import logging

    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # its connection retries would print tracebacks; restored by close()
    try:
        client = distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        quiet.setLevel(level)
        why = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise GradeError(
            f"cannot reach the Dask scheduler at {address} within {timeout:g} s ({why}): "
            "is it running, and is the address (tcp://HOST:PORT) right?"
        ) from None
    cluster = Cluster(client, address, log, restore=(quiet, level))
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (TimeoutError, OSError):
        cluster.close()
        raise GradeError(f"the Dask scheduler at {address} has no worker (waited {timeout:g} s)") from None
    return cluster


class Cluster:
    """A connected scheduler, the batch's runner with ``ekf-course grade --scheduler``: check its
    workers, run a batch's jobs on them. The other runner is :class:`.pool.LocalPool`."""

    #: The jobs run in the workers' processes, not forked from this one.
    forks = False

    def __init__(self, client, address: str, log=print, restore=None):
        self.client, self.address, self.log = client, address, log
        self.expected: dict = {}
        self._restore = restore

    def workers(self) -> dict:
        """The scheduler's workers (all of them: newer versions list only five unless asked)."""
        import inspect

        if "n_workers" in inspect.signature(self.client.scheduler_info).parameters:
            return self.client.scheduler_info(n_workers=-1)["workers"]
        return self.client.scheduler_info()["workers"]

    def describe(self) -> str:
        workers = self.workers()
        threads = sum(w.get("nthreads", 1) for w in workers.values())
        return f"the Dask cluster at {self.address} ({len(workers)} workers, {threads} threads)"

    def check(self, assignments, root: Path, sandbox: bool, limits) -> None:
        """Every worker has this course (same versions and fingerprint) and, unless told otherwise, a
        sandbox; else a :class:`GradeError` naming the first worker that does not."""
        import dataclasses

        self.expected = fingerprint(assignments, root)
        ours = _versions()
        answers = self.client.run(
            _probe_function(), list(assignments), sandbox, dataclasses.asdict(limits), on_error="return"
        )
        for address, facts in sorted(answers.items()):
            if isinstance(facts, BaseException):
                raise GradeError(
                    f"worker {address} could not be checked ({type(facts).__name__}: {facts}); "
                    "is the course installed there?"
                )
            if "missing" in facts:
                raise GradeError(
                    f"worker {address} lacks the course package ({facts['missing']}): install it there "
                    "as here (pip install -e '.[cluster]' in a clone of the same commit)"
                )
            differs = _differences(facts["versions"], ours) or _differences(
                facts["fingerprint"], self.expected
            )
            if differs:
                raise GradeError(
                    f"worker {address} runs a different course than this machine ({differs}): "
                    "install the same commit on every worker"
                )
            if sandbox and facts["sandbox"]:
                raise GradeError(f"worker {address} cannot sandbox the kernels: {facts['sandbox']}")
        if sandbox:
            self.log(f"each kernel runs in a sandbox on its worker: {limits.describe()}")
        else:
            self.log(f"WARNING: {UNPROTECTED}. Use it only for notebooks you trust.")

    def run_jobs(self, specs: list[dict], prepare, finished, heartbeat=None) -> None:
        """Send every job, then record each outcome as it arrives (``finished``, in this thread),
        with the ``heartbeat`` (:class:`autograder.console.Heartbeat`) ticking in a thread of its own
        meanwhile. A task lost too often with its workers is recorded as failed; the batch goes on."""
        from distributed import as_completed

        batch = secrets.token_hex(4)
        shared: dict = {}
        futures = {}
        for spec in specs:
            prepare(spec)
            course = spec["course"]
            if course["assignment"] not in shared:
                (shared[course["assignment"]],) = self.client.scatter([course], hash=False)
            job = {k: v for k, v in spec.items() if k not in ("root", "course")}
            future = self.client.submit(
                grade_task,
                job,
                shared[course["assignment"]],
                self.expected,
                key=f"ekf-grade-{batch}-{spec['key']}",
                pure=False,
            )
            futures[future] = spec
        done = 0
        with heartbeat if heartbeat is not None else contextlib.nullcontext():
            for future in as_completed(list(futures), loop=self.client.loop):
                spec = futures.pop(future)
                try:
                    outcome = future.result()
                except BaseException as exc:  # noqa: BLE001 - lost too often (KilledWorker), cancelled...
                    why = " ".join(str(exc).split())[:300]
                    outcome = {"crash": f"the cluster gave up on this job ({type(exc).__name__}: {why})"}
                future.release()
                done += 1
                finished(done, len(specs), spec, outcome)

    def close(self) -> None:
        self.client.close()
        if self._restore is not None:
            logger, level = self._restore
            logger.setLevel(level)


__all__ = ["CLUSTER_EXTRA", "Cluster", "connect", "fingerprint", "grade_task", "worker_facts"]
