"""Classroom grading through nbgrader: ``ekf-course grade SUBMISSIONS_DIR [--jobs N] [--out DIR]``.

Input: one folder per student holding that student's notebooks, either directly
(``alice/ch05_ekf_update.ipynb``) or in nbgrader's layout (``alice/ch05_ekf_update/ch05_ekf_update.ipynb``).
A notebook is matched to its chapter by the nbgrader cells it contains, so a renamed file
(``ch05 (1).ipynb``) is still graded; a file named after one chapter that holds another's exercises,
one that is not valid JSON, or one that is not a notebook is *rejected* with a reason, never lost.

Output: ``--out`` (default ``./grading``) is an ordinary nbgrader course directory —
``source/`` (a copy of ``solutions/``), ``release/``, ``submitted/<student>/<chapter>/``,
``autograded/``, ``feedback/`` and ``gradebook.db`` (nbgrader's own SQLite gradebook) — so an
instructor can continue in formgrader. Next to it:

- ``grades.csv``: nbgrader's CSV export of the gradebook (every student in the input is in the
  gradebook, so every student is in it), with a text cell that a spreadsheet would read as a
  formula quoted, as in every CSV of the batch (:mod:`.report`);
- ``report.csv``: the same rows with ``status`` (graded / rejected / failed / stopped / missing),
  ``reason``, ``flags`` (code worth a look: replacing numpy, the checker or IPython), the hidden
  inputs' ``seed`` and the file that was graded;
- a summary table (students × chapters) on stdout, after a line per job as it ends (and a "still
  grading" line when none has ended for :data:`QUIET_FOR` seconds).

How it works, and why:

1. **Course.** nbgrader's ``generate_assignment`` runs once for the chapters in the batch into a
   template gradebook, cached under ``$EKF_COURSE_CACHE`` (default ``~/.cache/ekf-course``) by a
   hash of the source notebooks and the nbgrader version; the main gradebook starts as a copy.
2. **One job per submission, in parallel.** nbgrader's autograde is serial (nbgrader issue #174) and
   its gradebook is SQLite, so each submission gets its own small course directory
   (``.work/<student>--<chapter>/``, with a copy of the template gradebook) and a process forked
   from this one (nothing is imported again; before the first fork this process grades the chapter's
   untouched release once without a kernel, :func:`.job._warm_up`, so that what nbgrader and the
   feedback exporter load on first use is loaded once). There the real ``nbgrader autograde`` runs — its
   sanitizing (locked test cells restored from the gradebook, deleted ones re-added), its
   execution and ``SaveAutoGrades`` — with :class:`autograder.run.executor.GuardedExecute` in place
   of ``Execute`` (configured by :mod:`autograder.run.pipeline`, as the repository's ``nbgrader_config.py``
   is), then ``generate_feedback`` (hidden tests cleared, HTML sanitized). One repair is made first,
   in the job's copy only: a deleted *solution* cell is put back blank, because nbgrader cannot
   re-add a test cell whose solution cell is gone (it would fail the notebook).
   The job itself is one function, data in and data out (:func:`.job.grade_job`: the notebook's bytes,
   the seed, the limits and the chapter's template gradebook and source in; nbgrader's verdict, the
   rows, the exercises and the ``autograded/`` and ``feedback/`` files out), so that with
   ``--scheduler tcp://HOST:8786`` the same function runs on the workers of a Dask cluster
   (:mod:`autograder.grading.cluster`) while everything below still happens here.
   **The kernel runs in a sandbox** (:mod:`autograder.run.sandbox`): nbgrader, the job's gradebook and its
   output stay in the job process; only the kernel, where learner code runs, is inside, and it sees
   none of them, nor any other submission, nor this course directory. Without a sandbox the batch
   refuses to start, unless ``sandbox=False`` (``--no-sandbox``), which is printed on every run and
   written into every row of ``report.csv``.
3. **Every job ends.** Each job has a wall-clock limit (``--job-timeout``, :data:`.settings.JOB_TIMEOUT` by
   default, whatever the number of cells); a job over it is killed with its kernel, and the student recorded as "stopped". A job whose nbgrader run
   fails is recorded as "failed" with nbgrader's last error. The batch never aborts.
4. **Merge.** As each job ends, this process checks the job's grades against the notebook's own
   test-cell outputs (a mismatch fails the submission with a reason: it is never exported), then
   copies its grades and comments into the main gradebook with nbgrader's ``Gradebook`` API (the
   rows ``SaveAutoGrades`` wrote, field by field, with ``manual_score`` and ``extra_credit`` reset:
   nothing but the autograder gives points here),
   and its ``autograded/`` and ``feedback/`` folders into the course directory, while the other
   jobs run. Students are created in sorted order before any job starts, and the seeds do not
   depend on ``--jobs``, so the export is the same whatever the order in which jobs finish:
   ``--jobs 2`` gives exactly the CSV of ``--jobs 1`` (tested). Before the export every graded
   submission's rows in the main gradebook are checked once more against its own results; rows
   changed meanwhile (only possible from outside a sandbox) are restored, and the reason says so.
5. **Seeds.** The hidden inputs of each submission come from ``EKF_GRADING_SEED``, derived from a
   batch seed (``--seed``, random by default and printed) and the student and chapter; it is in
   ``report.csv`` and in the feedback, so one disputed grade can be re-run exactly: grade a folder
   holding only that student with the same ``--seed`` (the seed depends on the student, not on the
   rest of the batch), or with ``EKF_GRADING_SEED=<its seed>`` set — when that variable is set,
   every submission of the batch uses it.

Read autograder/SECURITY.md before grading a real class: what the sandbox and the judge guarantee
(a test cell's verdict is decided in the job's process, from the values the learner's functions
return), and what they cannot (a copied answer).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import secrets
import shutil
import time
import warnings
from pathlib import Path

from ..console import Heartbeat, say
from ..course_files import REPO
from ..errors import GradeError
from ..run import sandbox as sandboxing
from ..run.bwrap import readonly_paths
from ..run.limits import NotebookCaps
from .collect import Submission, UnsafeFolder, _submitted_bytes, collect
from .course import _cache_dir, _chapters, _course_data, _course_directory, _releases
from .job import COURSE_ID, SEED_ENV, UNPROTECTED, _ensure_path, _warm_up
from .merge import _fill_scores, _finish, _verify_main
from .pool import LocalPool
from .report import LMS_CSV, _export, summary
from .settings import JOB_SLACK, JobSettings

__all__ = [
    "GradeError",
    "JobSettings",
    "LocalPool",
    "Submission",
    "collect",
    "course_input",
    "grade",
    "summary",
]


def course_input(path, out=None, log=say) -> tuple[Path, Path]:
    """``ekf-course grade``'s input and ``--out``: a folder of student folders as given, or an nbgrader
    course directory (it has ``submitted/``, filled by ``nbgrader collect``), whose ``submitted/`` is
    graded into ``COURSE-grading`` beside it unless ``out`` says otherwise (never into the course
    directory itself: formgrader's gradebook there is left alone)."""
    path = Path(path).expanduser()
    submitted = path / "submitted"
    if submitted.is_dir() and any((path / n).exists() for n in ("gradebook.db", "source", "release")):
        target = Path(out) if out else path.parent / f"{path.name}-grading"
        log(f"{path} is an nbgrader course directory: grading its submitted/ into {target}")
        return submitted, target
    return path, Path(out or "grading")


def _seed(batch: int, student: str, assignment: str) -> int:
    fixed = os.environ.get(SEED_ENV, "").strip()
    if fixed:
        return int(fixed)
    return int.from_bytes(hashlib.sha256(f"{batch}:{student}:{assignment}".encode()).digest()[:4], "big") >> 1


def _repaired(sub: Submission, releases: dict, data: bytes) -> bytes:
    """The notebook the job grades: the submitted file's bytes ``data``, with deleted solution cells
    put back blank (submitted/ keeps the original)."""
    import nbformat

    from ..run.notebooks import restore_missing_solutions

    release = releases.get(sub.assignment)
    if release is None:
        return data
    solutions = {
        c.metadata["nbgrader"]["grade_id"]
        for c in release.cells
        if c.metadata.get("nbgrader", {}).get("solution")
    }
    if solutions <= sub.ids:
        return data
    nb = nbformat.reads(data.decode("utf-8"), as_version=4)
    notes = restore_missing_solutions(nb, release)
    if not notes:
        return data
    sub.reason = "; ".join(notes + ([sub.reason] if sub.reason else []))
    text = nbformat.writes(nb)
    return (text if text.endswith("\n") else text + "\n").encode("utf-8")


def grade(
    submissions,
    out="grading",
    *,
    runner=None,
    settings: JobSettings | None = None,
    caps: NotebookCaps | None = None,
    seed: int | None = None,
    force: bool = False,
    root: Path = REPO,
    log=say,
) -> list[Submission]:
    """Grade every notebook under ``submissions`` into the course directory ``out`` (module docstring).

    ``runner`` runs the jobs: :class:`.pool.LocalPool` (one job at a time by default) or a Dask
    cluster (:func:`autograder.grading.cluster.connect`); the course directory, gradebook and CSV
    are written here all the same, and the runner is closed at the end. ``caps`` bound what a
    submitted file may hold, ``seed`` is the batch's seed (random when None). Raises
    :class:`GradeError` when the batch cannot start; once it has started it never aborts."""
    start = time.perf_counter()
    _ensure_path()
    warnings.filterwarnings("ignore", module="sqlalchemy")
    warnings.filterwarnings("ignore", message=".*not in session.*")
    runner = runner or LocalPool()
    settings = settings or JobSettings()
    try:
        submissions, out = _directories(submissions, out, force, clear=False)
        if runner.forks:  # the kernels run on this machine: its sandbox, and what they can read
            _isolation(settings.sandbox, settings.limits, [submissions, out, _cache_dir()], log)
        seed = secrets.randbelow(2**31) if seed is None else int(seed)
        subs, releases_ = _collect_batch(submissions, root, log, caps)
        todo = [s for s in subs if s.status == "pending"]
        # The gradebook and the exports hold the chapters with a notebook to grade: a file that was
        # rejected adds no chapter (an empty ch09 file would give the whole class a ch09 of zero)
        assignments = sorted({s.assignment for s in todo})
        _say_rejected_only(subs, assignments, log)
        runner.check(assignments, root, settings.sandbox, settings.limits)
        _directories(submissions, out, force)  # --force empties --out only once the batch can start
        log(
            f"grading {len(todo)} submissions of {len({s.student for s in subs})} students "
            f"({', '.join(assignments) or 'no chapter'}) with {runner.describe()}; seed {seed}"
        )
        template = _course_directory(out, root, assignments, log)
        if settings.timeout >= settings.job_timeout:
            log(
                f"note: --timeout {settings.timeout} s per cell is not below --job-timeout "
                f"{settings.job_timeout} s per notebook"
            )
        specs = _job_specs(todo, out, seed, settings)
        maxima = _run_batch(out, subs, specs, template, releases_, runner.run_jobs, log, warm=runner.forks)
    finally:
        runner.close()
    _export(out, subs, maxima, settings.sandbox)
    _tidy(out, todo)
    log("")
    log(summary(subs, maxima))
    log(
        f"\ngradebook {out / 'gradebook.db'}; nbgrader export {out / 'grades.csv'}; "
        f"with reasons {out / 'report.csv'}; for Canvas or Moodle {out / LMS_CSV}"
    )
    log(f"feedback in {out / 'feedback'}; done in {time.perf_counter() - start:.0f} s")
    if not settings.sandbox:
        log(f"WARNING: {UNPROTECTED}.")
    return subs


def _say_rejected_only(subs: list[Submission], assignments: list[str], log) -> None:
    """Name the chapters that only rejected files were matched to (listed in report.csv only)."""
    only = sorted({s.assignment for s in subs if s.assignment and s.assignment not in assignments})
    for name in only:
        log(f"{name}: every file for it was rejected; it is left out of the gradebook (see report.csv)")


def _directories(submissions, out, force: bool, clear: bool = True) -> tuple[Path, Path]:
    """The input folder (it must exist) and the course directory (emptied with ``force`` if ``clear``)."""
    submissions, out = Path(submissions).resolve(), Path(out).resolve()
    if not submissions.is_dir():
        raise GradeError(f"{submissions}: no such folder")
    if out == submissions or _inside(out, submissions) or _inside(submissions, out):
        raise GradeError(f"--out {out} and the submissions {submissions} must not contain each other")
    if (out / "gradebook.db").exists():
        if not force:
            raise GradeError(
                f"{out} already holds a gradebook: choose another --out, or pass --force to replace it"
            )
        if not clear:
            return submissions, out
        for name in ("gradebook.db", "submitted", "autograded", "feedback", ".work", "source", "release"):
            target = out / name
            shutil.rmtree(target, ignore_errors=True) if target.is_dir() else target.unlink(missing_ok=True)
    return submissions, out


def _inside(path: Path, folder: Path) -> bool:
    return path != folder and folder in path.parents


def _isolation(sandbox: bool, limits, private: list[Path], log) -> None:
    """Refuse to start without a sandbox (unless told to), or when a folder the kernels must not see
    lies inside one they can read; warn loudly when told to grade unprotected."""
    if not sandbox:
        log(f"WARNING: {UNPROTECTED}. Use it only for notebooks you trust.")
        return
    why = sandboxing.unavailable(limits)
    if why:
        raise GradeError(f"cannot grade: {why}")
    visible = [Path(p) for p in readonly_paths()]
    for folder in private:
        folder = folder.resolve()
        for shown in visible:
            if folder == shown or _inside(folder, shown) or _inside(shown, folder):
                raise GradeError(
                    f"cannot grade: {folder} and {shown}, which every sandboxed kernel can read, overlap; "
                    "keep the submissions, the course directory and the cache outside the Python "
                    "environment and the course package"
                )
    log(f"each kernel runs in a sandbox: {limits.describe()}")


def _collect_batch(submissions: Path, root: Path, log, caps=None) -> tuple[list[Submission], dict]:
    """Every file of the input matched to a student and a chapter (or rejected), and the releases."""
    sources = _chapters(root)
    releases_ = _releases(root, sources)
    subs, notes = collect(submissions, sources, releases_, caps)
    for note in notes:
        log(f"note: {note}")
    return subs, releases_


def _job_specs(todo: list[Submission], out: Path, seed: int, settings: JobSettings) -> list:
    """One job per submission: its seed, time limit, caps and sandbox limits (plain data;
    :func:`_prepare_job` adds the notebook just before it runs). The wall-clock limit is
    ``job_timeout`` for every job; its cells get ``job_timeout - JOB_SLACK`` of it (at least half)."""
    job_timeout = settings.job_timeout
    run_seconds = max(job_timeout - JOB_SLACK, job_timeout // 2)
    specs = []
    for sub in todo:
        sub.seed = _seed(seed, sub.student, sub.assignment)
        specs.append(
            {
                "key": sub.key,
                "root": str(out / ".work" / sub.key),
                "student": sub.student,
                "assignment": sub.assignment,
                "seed": sub.seed,
                "timeout": settings.timeout,
                "limit": job_timeout,
                "caps": {"output": settings.max_output, "run_seconds": run_seconds},
                "sandbox": settings.sandbox,
                "limits": dataclasses.asdict(settings.limits),
            }
        )
    return specs


def _run_batch(
    out: Path, subs: list[Submission], specs: list, template, releases_: dict, run, log, warm: bool = False
):
    """Run the jobs with ``run(specs, prepare, finished, heartbeat)`` (the local pool or a Dask
    cluster), merging each into the main gradebook as it ends, exactly once per submission, with a
    line per job and a "still grading" line after :data:`QUIET_FOR` seconds without one; the
    chapters' maximum scores. ``warm``: jobs are forked from this process, so :func:`.job._warm_up`
    first."""
    from nbgrader.api import Gradebook

    by_key = {sub.key: sub for sub in subs if sub.status == "pending"}
    courses = {}

    def prepare(spec):
        sub = by_key[spec["key"]]
        if sub.assignment not in courses:
            courses[sub.assignment] = _course_data(out, template, sub.assignment)
            if warm and len(courses) == 1:
                _warm_up(courses[sub.assignment], template)
        _prepare_job(sub, spec, out, releases_)
        spec["course"] = courses[sub.assignment]

    with Gradebook(f"sqlite:///{out / 'gradebook.db'}", COURSE_ID) as gb:
        for student in sorted({sub.student for sub in subs} - {"(none)"}):
            gb.update_or_create_student(student)
        show = _progress(log)
        recorded = set()
        limit = max((spec["limit"] for spec in specs), default=0)
        heartbeat = Heartbeat(
            lambda seconds: log(_still_grading(len(recorded), len(specs), seconds, limit)), QUIET_FOR
        )
        heartbeat.restart()

        def finished(n, total, spec, outcome):
            with heartbeat.lock:
                if spec["key"] in recorded:  # a job run twice (a retried cluster task) counts once
                    return
                recorded.add(spec["key"])
                sub = by_key[spec["key"]]
                _finish(sub, outcome, out, gb)
                show(n, total, sub, outcome.get("worker"))
                heartbeat.restart()

        if specs:
            run(specs, prepare=prepare, finished=finished, heartbeat=heartbeat)
        maxima = {a.name: a.max_score for a in gb.assignments}
        _verify_main(subs, gb)
        _fill_scores(subs, gb, maxima)
    return maxima


def _tidy(out: Path, todo: list[Submission]) -> None:
    """Remove the job folders of graded submissions (the others stay, with their job.log)."""
    for sub in todo:
        if sub.status == "graded":
            shutil.rmtree(out / ".work" / sub.key, ignore_errors=True)
    work = out / ".work"
    if work.exists() and not any(work.iterdir()):
        work.rmdir()


#: Seconds without a job ending before a "still grading" line, and between two.
QUIET_FOR = 30


def _still_grading(done: int, total: int, seconds: float, limit: int) -> str:
    since = "the last one ended" if done else "grading started"
    return f"  … still grading: {done}/{total} done, {seconds:.0f} s since {since} (a job is stopped at {limit} s)"


def _progress(log):
    def show(n, total, sub, worker=None):
        score = f"{sub.exercises_score():g}/{sub.exercises_max():g}" if sub.status == "graded" else ""
        where = f"  (worker {worker})" if worker else ""
        log(
            f"  [{n:>{len(str(total))}}/{total}] {sub.student:<24} {sub.assignment:<24} {sub.status:<8} "
            f"{score:>7} {sub.seconds:5.1f} s{where}"
        )

    return show


def _prepare_job(sub: Submission, spec: dict, out: Path, releases: dict) -> None:
    """The submission in nbgrader's submitted/ layout in the course directory, and in the job's spec
    as data: the notebook it grades (repaired) and its timestamp — the bytes collect read, read again
    with nothing followed and checked to be the same (else the job only reports the problem)."""
    shutil.rmtree(spec["root"], ignore_errors=True)
    spec["timestamp"] = None
    try:
        data = _submitted_bytes(sub) if sub.source is not None else sub.path.read_bytes()
    except (UnsafeFolder, OSError) as exc:
        spec["problem"], spec["notebook"] = str(exc), b""
        return
    dest = out / "submitted" / sub.student / sub.assignment
    dest.mkdir(parents=True, exist_ok=True)
    (dest / f"{sub.assignment}.ipynb").write_bytes(data)
    if sub.stamp is not None:
        (dest / "timestamp.txt").write_bytes(sub.stamp)
        spec["timestamp"] = sub.stamp
    spec["notebook"] = _repaired(sub, releases, data)
