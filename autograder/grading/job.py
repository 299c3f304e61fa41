"""One job: grade one submission in a course directory of its own, data in and data out.

The bottom of the batch: :func:`grade_job` is what the local pool (:mod:`.pool`) and a Dask worker
(:mod:`.cluster`) run, :func:`_job_main` runs it in a process of its own and :func:`_wait` /
:func:`_outcome` turn that process into an outcome under its wall-clock limit. Nothing here imports
the rest of the batch.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import sys
import tempfile
import time
import warnings
from pathlib import Path

from ..run.limits import Limits
from .settings import MAX_NOTEBOOK_OUTPUT

COURSE_ID = "ekf-lesson7"

SEED_ENV = "EKF_GRADING_SEED"

#: Put in front of every report.csv reason of a batch graded with ``--no-sandbox``.
UNPROTECTED = "UNPROTECTED (graded with --no-sandbox: learner code ran as the grader)"


def _ensure_path() -> None:
    """nbgrader runs ``alembic`` by name: put this interpreter's bin folder on PATH."""
    from ..run.pipeline import ensure_alembic

    ensure_alembic()


def _config(root: Path, timeout: int, db: Path | None = None, sandbox: bool = True, limits=None, caps=None):
    """nbgrader's configuration for a course directory at ``root``; ``caps``: the job's run caps
    (``output``: characters of output of the whole notebook, ``run_seconds``: seconds its cells may
    take in all), given to the executor."""
    from traitlets.config import Config

    from ..run.pipeline import configure

    cfg = Config()
    cfg.CourseDirectory.root = str(root)
    cfg.CourseDirectory.course_id = COURSE_ID
    cfg.CourseDirectory.source_directory = "source"
    cfg.CourseDirectory.release_directory = "release"
    cfg.CourseDirectory.db_url = f"sqlite:///{db or root / 'gradebook.db'}"
    cfg = configure(cfg, sandbox=sandbox, limits=limits, timeout=timeout)
    caps = caps or {}
    cfg.GuardedExecute.max_notebook_output_chars = int(caps.get("output") or MAX_NOTEBOOK_OUTPUT)
    if caps.get("run_seconds"):
        cfg.GuardedExecute.run_seconds = int(caps["run_seconds"])
    return cfg


def _api(root: Path, timeout: int = 60, db: Path | None = None, sandbox: bool = True, limits=None, caps=None):
    from nbgrader.apps import NbGraderAPI

    return NbGraderAPI(config=_config(root, timeout, db, sandbox, limits, caps))


def grade_job(job: dict, course: dict, root: Path) -> dict:
    """Grade one submission: data in, data out. The one job function, run in a process of its own by
    the local pool (:func:`.pool._run_jobs`) and on a Dask worker (:mod:`.cluster`) alike.

    ``job``: the submission (``notebook`` bytes, ``timestamp`` bytes or None, ``student``,
    ``assignment``, ``seed``, ``timeout``, ``sandbox``, ``limits``); ``course``: the chapter as the
    submitting side has it (``gradebook``: the template gradebook's bytes, ``source``: the chapter's
    source files, relative path → bytes). ``root``: an empty folder, made into the job's own small
    course directory. Returns nbgrader's verdict, the job gradebook's rows, the exercises read from the
    autograded notebook and ``files``: the ``autograded/`` and ``feedback/`` files (course-relative path
    → bytes). It writes nothing outside ``root``, so running it twice is harmless (idempotent)."""
    if job.get("problem"):  # the submission could not be read again as collect read it
        return {"rejected": job["problem"]}
    _materialize(job, course, root)
    os.environ[SEED_ENV] = str(job["seed"])
    os.environ["MPLBACKEND"] = "agg"
    warnings.filterwarnings("ignore")
    _ensure_path()
    limits = Limits(**job["limits"]) if job.get("limits") else None
    api = _api(root, job["timeout"], sandbox=job.get("sandbox", True), limits=limits, caps=job.get("caps"))
    student, assignment = job["student"], job["assignment"]
    result = {"autograde": None, "feedback": None}
    try:
        r = api.autograde(assignment, student, force=True, create=True)
        result["autograde"] = {
            "success": r["success"],
            "error": r.get("error"),
            "log": (r.get("log") or "")[-4000:],
        }
        if r["success"]:
            f = api.generate_feedback(assignment, student, force=True)
            result["feedback"] = {"success": f["success"], "log": (f.get("log") or "")[-2000:]}
            # What the merge needs, read here (in parallel) rather than in the parent.
            result["grades"] = _read_grades(root / "gradebook.db", assignment, student)
            graded = root / "autograded" / student / assignment / f"{assignment}.ipynb"
            if graded.exists():
                result["exercises"], result["problems"] = _read_autograded(graded)
            result["files"] = {
                str(path.relative_to(root)): path.read_bytes()
                for folder in ("autograded", "feedback")
                for path in sorted((root / folder / student / assignment).rglob("*"))
                if path.is_file()
            }
    except BaseException as exc:  # noqa: BLE001 - anything ends up in the report
        result["crash"] = f"{type(exc).__name__}: {exc}"
    return result


#: The student of :func:`_warm_up`'s throwaway run (never in a batch's course directory).
WARM_UP_STUDENT = "warm-up"


def _warm_up(course: dict, template: Path) -> None:
    """Do once, in this process, what every job does on first use, so that the jobs forked from it
    start with it done (:func:`warm_up_with` of the chapter's untouched release, ``template``'s: not a
    submission, no job's notebook is ever opened here)."""
    assignment = course["assignment"]
    try:
        release = (template / "release" / assignment / f"{assignment}.ipynb").read_bytes()
    except (OSError, TypeError):  # no release: the jobs do the work themselves
        return
    warm_up_with(course, release)


def warm_up_with(course: dict, notebook: bytes) -> bool:
    """Grade ``notebook`` (a chapter's release or source, never a submission) once in a throwaway
    course folder, so that what every job does on first use is done in this process and the jobs
    forked from it start with it: nbgrader's autograde (its sanitizing preprocessors,
    ``SaveAutoGrades``, the gradebook's queries) and ``generate_feedback`` (the HTML exporter, its
    templates, code highlighting, markdown and the sanitizer), then reading the results back. Forked
    from a cold process, a job spends about 0.3 s more CPU on its feedback alone (``bench/README.md``).

    The executor is taken out of the pipeline: no kernel is started and no code of the notebook runs.
    Nothing of it reaches the batch: not its files (the folder is removed), not the environment
    (:func:`grade_job` sets the seed in its own process only; here nothing is set), not the main
    gradebook. A warm-up that fails costs nothing but its speed-up: the jobs do the same work
    themselves. Returns whether the feedback was made (the whole warm-up ran)."""
    assignment = course["assignment"]
    work = Path(tempfile.mkdtemp(prefix="ekf-warm-up-"))
    try:
        from nbgrader.apps import NbGraderAPI

        from ..run.executor import GuardedExecute

        job = {"student": WARM_UP_STUDENT, "assignment": assignment, "notebook": notebook}
        _materialize(job, course, work)
        cfg = _config(work, 60)
        cfg.Autograde.autograde_preprocessors = [
            p for p in cfg.Autograde.autograde_preprocessors if p is not GuardedExecute
        ]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            api = NbGraderAPI(config=cfg)
            if not api.autograde(assignment, WARM_UP_STUDENT, force=True, create=True)["success"]:
                return False
            made = api.generate_feedback(assignment, WARM_UP_STUDENT, force=True)["success"]
            _read_grades(work / "gradebook.db", assignment, WARM_UP_STUDENT)
            graded = work / "autograded" / WARM_UP_STUDENT / assignment / f"{assignment}.ipynb"
            if graded.exists():
                _read_autograded(graded)
            return bool(made)
    except Exception:  # noqa: BLE001 - only a speed-up: the jobs do this work anyway
        return False
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _materialize(job: dict, course: dict, root: Path) -> None:
    """The job's course directory: its submission, the chapter's source and a template gradebook."""
    student, assignment = job["student"], job["assignment"]
    folder = root / "submitted" / student / assignment
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{assignment}.ipynb").write_bytes(job["notebook"])
    if job.get("timestamp") is not None:
        (folder / "timestamp.txt").write_bytes(job["timestamp"])
    for rel, data in course["source"].items():
        target = root / "source" / assignment / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    (root / "gradebook.db").write_bytes(course["gradebook"])


def _job_main(spec: dict) -> None:
    """Run in a child process: :func:`grade_job` in ``spec["root"]``, its result in result.json there."""
    os.setsid()
    _die_with_parent()
    root = Path(spec["root"])
    root.mkdir(parents=True, exist_ok=True)
    log = open(root / "job.log", "w", buffering=1)  # noqa: SIM115 - lives as long as the process
    os.dup2(log.fileno(), 1)
    os.dup2(log.fileno(), 2)
    job = {k: v for k, v in spec.items() if k not in ("root", "course")}
    result = grade_job(job, spec["course"], root)
    _write_result(root / "result.json", result)
    log.flush()
    os._exit(0)


def _die_with_parent() -> None:
    """Linux: this job dies when the process that started it dies (a killed Dask worker leaves no
    grading behind; the kernel's bwrap already dies with its parent)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - best effort
        pass


def _write_result(path: Path, result: dict) -> None:
    files = result.pop("files", None)
    if files is not None:
        result["files_b64"] = {k: base64.b64encode(v).decode("ascii") for k, v in files.items()}
    path.write_text(json.dumps(result))


def _read_result(path: Path, exitcode) -> dict:
    if not path.exists():
        return {"crash": f"the grading process exited with {exitcode}"}
    result = json.loads(path.read_text())
    if "files_b64" in result:
        result["files"] = {k: base64.b64decode(v) for k, v in result.pop("files_b64").items()}
    return result


def _kill_tree(pid: int) -> None:
    try:
        import psutil

        parent = psutil.Process(pid)
        for child in parent.children(recursive=True):
            child.kill()
        parent.kill()
    except Exception:  # noqa: BLE001 - psutil missing or the process already gone
        try:
            os.killpg(pid, signal.SIGKILL)
        except OSError:
            pass


def _wait(proc, spec: dict) -> dict:
    """Wait for one started job process under its wall-clock limit, and its outcome (what a Dask
    worker does; the local pool waits for many at once)."""
    from multiprocessing.connection import wait

    start = time.monotonic()
    while proc.is_alive() and time.monotonic() - start <= spec["limit"]:
        wait([proc.sentinel], timeout=0.5)
    return _outcome(proc, spec, start)


def _outcome(proc, spec: dict, start: float) -> dict:
    """A job's outcome once its process has ended or is over its limit (then it is killed)."""
    elapsed = time.monotonic() - start
    if proc.is_alive():
        _kill_tree(proc.pid)
        proc.join(5)
        outcome = {
            "stopped": f"grading took longer than {spec['limit']:.0f} s (--job-timeout) and was stopped"
        }
    else:
        proc.join()
        outcome = _read_result(Path(spec["root"]) / "result.json", proc.exitcode)
    outcome["seconds"] = elapsed
    return outcome


def _read_grades(job_db: Path, assignment: str, student: str) -> dict | None:
    """One submission's rows in a job's gradebook (what ``SaveAutoGrades`` wrote), as plain data."""
    from nbgrader.api import Gradebook, MissingEntry

    with Gradebook(f"sqlite:///{job_db}", COURSE_ID) as src:
        try:
            sub = src.find_submission(assignment, student)
        except MissingEntry:
            return None
        return {
            "timestamp": sub.timestamp.isoformat() if sub.timestamp is not None else None,
            "notebooks": [
                {
                    "name": nb.name,
                    "flagged": nb.flagged,
                    "late_submission_penalty": nb.late_submission_penalty,
                    # manual_score and extra_credit are reset: only the autograder gives points in a
                    # job, so anything else there was forged (by learner code, without a sandbox).
                    "grades": [[g.name, g.auto_score, None, None, g.needs_manual_grade] for g in nb.grades],
                    "comments": [[c.name, c.auto_comment, c.manual_comment] for c in nb.comments],
                }
                for nb in sub.notebooks
            ],
        }


def _read_autograded(path: Path) -> tuple[list[dict], list[str]]:
    import nbformat

    from ..run.executor import run_problems
    from ..run.notebooks import outcomes

    nb = nbformat.v4.reads(path.read_text(encoding="utf-8"))  # nbgrader wrote it: no validation needed
    exercises = [
        {"grade_id": e.grade_id, "points": e.points, "max_points": e.max_points, "message": e.message}
        for e in outcomes(nb)
    ]
    return exercises, run_problems(nb)
