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

- ``grades.csv``: nbgrader's CSV export of the gradebook, untouched (every student in the input
  is in the gradebook, so every student is in it);
- ``report.csv``: the same rows with ``status`` (graded / rejected / failed / stopped / missing),
  ``reason``, ``flags`` (code worth a look: replacing numpy, the checker or IPython), the hidden
  inputs' ``seed`` and the file that was graded;
- a summary table (students × chapters) on stdout, with progress while it works.

How it works, and why:

1. **Course.** nbgrader's ``generate_assignment`` runs once for the chapters in the batch into a
   template gradebook, cached under ``$EKF_COURSE_CACHE`` (default ``~/.cache/ekf-course``) by a
   hash of the source notebooks and the nbgrader version; the main gradebook starts as a copy.
2. **One job per submission, in parallel.** nbgrader's autograde is serial (nbgrader issue #174) and
   its gradebook is SQLite, so each submission gets its own small course directory
   (``.work/<student>--<chapter>/``, with a copy of the template gradebook) and a process forked
   from this one (nothing is imported again; before the first fork this process grades the chapter's
   untouched release once without a kernel, :func:`_warm_up`, so that what nbgrader and the
   feedback exporter load on first use is loaded once). There the real ``nbgrader autograde`` runs — its
   sanitizing (locked test cells restored from the gradebook, deleted ones re-added), its
   execution and ``SaveAutoGrades`` — with :class:`autograder.executor.GuardedExecute` in place
   of ``Execute`` (configured by :mod:`autograder.pipeline`, as the repository's ``nbgrader_config.py``
   is), then ``generate_feedback`` (hidden tests cleared, HTML sanitized). One repair is made first,
   in the job's copy only: a deleted *solution* cell is put back blank, because nbgrader cannot
   re-add a test cell whose solution cell is gone (it would fail the notebook).
   The job itself is one function, data in and data out (:func:`grade_job`: the notebook's bytes,
   the seed, the limits and the chapter's template gradebook and source in; nbgrader's verdict, the
   rows, the exercises and the ``autograded/`` and ``feedback/`` files out), so that with
   ``--scheduler tcp://HOST:8786`` the same function runs on the workers of a Dask cluster
   (:mod:`autograder.cluster`) while everything below still happens here.
   **The kernel runs in a sandbox** (:mod:`autograder.sandbox`): nbgrader, the job's gradebook and its
   output stay in the job process; only the kernel, where learner code runs, is inside, and it sees
   none of them, nor any other submission, nor this course directory. Without a sandbox the batch
   refuses to start, unless ``sandbox=False`` (``--no-sandbox``), which is printed on every run and
   written into every row of ``report.csv``.
3. **Every job ends.** Each job has a wall-clock limit (cells × timeout, plus slack); a job over
   it is killed with its kernel, and the student recorded as "stopped". A job whose nbgrader run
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

Read autograder/SECURITY.md before grading a real class: what the sandbox guarantees, and what it
cannot (the in-kernel checks can still be defeated by a targeted cell).
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import hashlib
import json
import multiprocessing
import os
import re
import secrets
import shutil
import signal
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from . import sandbox as sandboxing
from .notebooks import (
    CHAPTER_RE,
    FLAG_PATTERNS,
    NotebookCaps,
    NotebookProblem,
    flags,
    grade_ids,
    identify,
    read_notebook,
)

__all__ = ["FLAG_PATTERNS", "GradeError", "Submission", "collect", "flags", "grade", "summary"]

REPO = Path(__file__).resolve().parent.parent
COURSE_ID = "ekf-lesson7"
CACHE_ENV = "EKF_COURSE_CACHE"
SEED_ENV = "EKF_GRADING_SEED"
#: Seconds of a job's wall-clock limit (``--job-timeout``): a fixed ceiling for one notebook, its
#: kernel, nbgrader and the feedback, whatever the number of cells (it used to be the per-cell timeout
#: times the cells: about 7 days for a notebook of 10,000 cells, issue 22). A chapter's notebook is
#: graded in 10-20 s here.
JOB_TIMEOUT = 300
#: Seconds of the job's limit kept for what follows the last cell (nbgrader's saving, the feedback):
#: the cells stop at ``job_timeout - JOB_SLACK`` (later tests score 0, "not run"), before the job is
#: killed, so the tests that ran keep their points.
JOB_SLACK = 60
#: Characters of output (data and metadata) kept in a whole notebook (``--max-output``); each cell
#: keeps at most :data:`autograder.executor.MAX_OUTPUT_CHARS` of it.
MAX_NOTEBOOK_OUTPUT = 5_000_000
#: Characters of each failed exercise's diagnosis kept in report.csv.
REASON_CHARS = 1200
STATUSES = ("graded", "rejected", "failed", "stopped", "missing")
#: Put in front of every report.csv reason of a batch graded with ``--no-sandbox``.
UNPROTECTED = "UNPROTECTED (graded with --no-sandbox: learner code ran as the grader)"
_SAFE_ID = re.compile(r"[^A-Za-z0-9_.-]+")


class GradeError(Exception):
    """The batch cannot start (bad arguments, no sandbox, an existing gradebook); the message says why.
    ``ekf-course grade`` prints it and exits with status 1."""


def _print(msg: str = "") -> None:
    print(msg, flush=True)


def _ensure_path() -> None:
    """nbgrader runs ``alembic`` by name: put this interpreter's bin folder on PATH."""
    from .pipeline import ensure_alembic

    ensure_alembic()


def course_input(path, out=None, log=_print) -> tuple[Path, Path]:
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


# --- what was handed in ----------------------------------------------------------------------------


@dataclass
class Submission:
    """One student's file for one chapter (or a file that could not be matched to one)."""

    student: str
    folder: str
    path: Path | None
    assignment: str | None
    status: str = "pending"
    reason: str = ""
    flags: list[str] = field(default_factory=list)
    seed: int | None = None
    score: float = 0.0
    max_score: float = 0.0
    exercises: list[dict] = field(default_factory=list)
    grades: dict | None = None  # the rows merged into the main gradebook (checked against exercises)
    seconds: float = 0.0
    ids: set = field(default_factory=set)  # the grade ids of its cells
    whole: bool = False  # a rejection of the student's whole folder (a link or special file in it)
    source: tuple | None = None  # (submissions folder, path in it, status): where collect read it
    digest: str = ""  # sha256 of the bytes collect read (what is graded must be those)
    stamp: bytes | None = None  # its timestamp.txt, read with it
    feedback: str = ""  # "" (none made: not graded), "ok", or why the feedback page failed

    @property
    def key(self) -> str:
        return f"{self.student}--{self.assignment}"

    def exercises_score(self) -> float:
        return sum(e["points"] for e in self.exercises)

    def exercises_max(self) -> float:
        return sum(e["max_points"] for e in self.exercises)


def _student_id(name: str, taken: set[str]) -> str:
    base = _SAFE_ID.sub("_", name).strip("._") or "student"
    sid, k = base, 2
    while sid in taken:
        sid, k = f"{base}_{k}", k + 1
    taken.add(sid)
    return sid


# --- reading a student's folder, never through a link ----------------------------------------------------

#: Folders within folders a student's folder may hold, and entries in all (a hostile folder must not
#: stall the batch before it starts).
MAX_FOLDER_DEPTH = 16
MAX_FOLDER_ENTRIES = 10_000
#: Bytes of a timestamp.txt (nbgrader's holds one date).
MAX_TIMESTAMP_BYTES = 4096
_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
_FILE_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC


class UnsafeFolder(Exception):
    """A student's folder holds something that is not a plain file or folder (the message says which
    file and why); nothing of that student is read."""


def _kind(st: os.stat_result) -> str | None:
    """Why an entry of a student's folder is refused, by its own (not followed) status; None if fine."""
    import stat

    mode = st.st_mode
    if stat.S_ISLNK(mode):
        return "is a symbolic link"
    if stat.S_ISFIFO(mode):
        return "is a named pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "is a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "is a device"
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        return "is not a file or a folder"
    return None


def _open_dir(base: Path, rel: tuple[str, ...]) -> int:
    """A descriptor of folder ``base/rel``, each component of ``rel`` opened without following a
    link (``base``, the submissions folder the instructor named, is trusted)."""
    fd = os.open(base, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for name in rel:
            new = os.open(name, _DIR_FLAGS, dir_fd=fd)
            os.close(fd)
            fd = new
    except BaseException:
        os.close(fd)
        raise
    return fd


def _scan(base: Path, folder: str) -> list[tuple[tuple[str, ...], os.stat_result]]:
    """Every regular file under ``base/folder`` as ``(path relative to base, status)``, walked through
    descriptors with nothing followed. Raises :class:`UnsafeFolder` for the first link, FIFO, socket,
    device, hard link to a file outside the folder, or a folder too deep or too full."""
    files: list[tuple[tuple[str, ...], os.stat_result]] = []
    count = 0

    def where(rel) -> str:
        return "/".join(rel)

    def walk(rel: tuple[str, ...]) -> None:
        nonlocal count
        if len(rel) > MAX_FOLDER_DEPTH + 1:
            raise UnsafeFolder(f"{where(rel)} is more than {MAX_FOLDER_DEPTH} folders deep: not read")
        try:
            fd = _open_dir(base, rel)
        except OSError as exc:
            raise UnsafeFolder(f"{where(rel)} cannot be opened as a plain folder ({exc.strerror})") from None
        try:
            with os.scandir(fd) as it:
                entries = sorted(it, key=lambda e: e.name)
            for entry in entries:
                count += 1
                if count > MAX_FOLDER_ENTRIES:
                    raise UnsafeFolder(f"{folder} holds more than {MAX_FOLDER_ENTRIES:,} files: not read")
                st = entry.stat(follow_symlinks=False)
                why = _kind(st)
                if why:
                    what = ""
                    if "symbolic" in why:
                        try:
                            what = f" (to {os.readlink(entry.name, dir_fd=fd)})"
                        except OSError:
                            pass
                    raise UnsafeFolder(
                        f"{where(rel + (entry.name,))} {why}{what}: links and special files "
                        "are never followed, nothing of this student was read"
                    )
                if entry.is_dir(follow_symlinks=False):
                    walk(rel + (entry.name,))
                else:
                    files.append((rel + (entry.name,), st))
        finally:
            os.close(fd)

    walk((folder,))
    here: dict = {}
    for _rel, st in files:
        here[(st.st_dev, st.st_ino)] = here.get((st.st_dev, st.st_ino), 0) + 1
    for rel, st in files:
        if st.st_nlink > here[(st.st_dev, st.st_ino)]:
            raise UnsafeFolder(
                f"{where(rel)} is a hard link to a file outside the submission ({st.st_nlink} names, "
                f"{here[(st.st_dev, st.st_ino)]} in this folder): not read"
            )
    return files


def _read_file(base: Path, rel: tuple[str, ...], st: os.stat_result | None, limit: int) -> bytes:
    """The bytes of regular file ``base/rel``, opened with nothing followed and checked to be the file
    that was scanned (``st``: same device and inode; else UnsafeFolder), at most ``limit + 1`` bytes
    (one more than the limit, so that the caller's size check sees a file that grew past it)."""
    import stat

    fd = _open_dir(base, rel[:-1])
    try:
        try:
            ffd = os.open(rel[-1], _FILE_FLAGS, dir_fd=fd)
        except OSError as exc:
            raise UnsafeFolder(f"{'/'.join(rel)} cannot be opened as a plain file ({exc.strerror})") from None
    finally:
        os.close(fd)
    try:
        now = os.fstat(ffd)
        if not stat.S_ISREG(now.st_mode) or (
            st is not None and (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino)
        ):
            raise UnsafeFolder(f"{'/'.join(rel)} was replaced while it was being read: not read")
        chunks, left = [], limit + 1
        while left > 0 and (chunk := os.read(ffd, min(left, 1 << 20))):
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    finally:
        os.close(ffd)


def _is_notebook(rel: tuple[str, ...]) -> bool:
    return (
        rel[-1].endswith(".ipynb")
        and ".ipynb_checkpoints" not in rel
        and not any(part.startswith(".") for part in rel[1:])
    )


def _guess(rel: tuple[str, ...], known) -> str | None:
    stem = rel[-1][: -len(".ipynb")] if rel[-1].endswith(".ipynb") else rel[-1]
    parent = rel[-2] if len(rel) > 2 else ""
    guess = next((m.group(0) for m in map(CHAPTER_RE.search, (stem, parent)) if m), None)
    return guess if guess in known else None


def collect(
    submissions: Path, sources: dict, releases: dict | None = None, caps: NotebookCaps | None = None
) -> tuple[list[Submission], list[str]]:
    """Match every notebook under ``submissions`` to a student and a chapter; returns the
    submissions to grade (and the rejected ones, with reasons) and warnings about the input.

    Nothing is read through a link: a student folder that is a link, or that holds a symbolic link, a
    hard link to a file outside it, a FIFO, a socket or a device anywhere, has all its submissions
    rejected with the file and the reason, and none of its files is opened (:func:`_scan`). Each
    notebook is read once, through descriptors, within ``caps`` (:func:`_read_file`); what is graded
    later is checked to be those same bytes."""
    caps = caps or NotebookCaps()
    submissions = Path(submissions)
    warnings_ = []
    out: list[Submission] = []
    taken: set[str] = set()
    known = dict(sources)
    with os.scandir(submissions) as it:
        top = sorted((e for e in it if not e.name.startswith(".")), key=lambda e: e.name)
    for loose in top:
        if loose.name.endswith(".ipynb") and not loose.is_dir(follow_symlinks=False):
            warnings_.append(
                f"{loose.name} is not in a student folder: not graded "
                "(put it in a folder named after the student)"
            )
            out.append(
                Submission(
                    "(none)", "", submissions / loose.name, None, "rejected", "not in a student folder"
                )
            )
    for entry in top:
        st = entry.stat(follow_symlinks=False)
        why = _kind(st)
        if not why and not entry.is_dir(follow_symlinks=False):
            continue  # a loose file (above) or anything else that is not a folder
        if why and entry.name.endswith(".ipynb"):
            continue  # a loose notebook that is a link: rejected above, never opened
        sid = _student_id(entry.name, taken)
        if sid != entry.name:
            warnings_.append(f"student folder {entry.name!r} is graded as student id {sid!r}")
        if why:
            out.append(
                _rejected_folder(
                    sid,
                    entry.name,
                    submissions / entry.name,
                    None,
                    f"the student folder {entry.name} {why}: not followed, not graded",
                )
            )
            continue
        out += _collect_student(submissions, entry.name, sid, known, releases, caps)
    return out, warnings_


def _rejected_folder(sid, folder, path, assignment, reason) -> Submission:
    sub = Submission(sid, folder, path, assignment, "rejected", reason)
    sub.whole = True
    return sub


def _collect_student(base: Path, folder: str, sid: str, known: dict, releases, caps) -> list[Submission]:
    """One student's submissions (or their rejection, :func:`collect`)."""
    try:
        files = _scan(base, folder)
    except UnsafeFolder as exc:
        return [_rejected_folder(sid, folder, base / folder, None, str(exc))]
    notebooks = [(rel, st) for rel, st in files if _is_notebook(rel)]
    if not notebooks:
        return [Submission(sid, folder, None, None, "missing", "the folder holds no notebook")]
    stamps = {rel[:-1]: (rel, st) for rel, st in files if rel[-1] == "timestamp.txt"}
    out: list[Submission] = []
    chosen: dict[str, Submission] = {}
    for rel, st in notebooks:
        path = base.joinpath(*rel)
        guess = _guess(rel, known)
        try:
            caps.check_size(rel[-1], st.st_size)  # by its size on disk, before a byte is read
            data = _read_file(base, rel, st, caps.file_size)
            nb = read_notebook(path, caps, data=data)
            stamp = None
            if rel[:-1] in stamps:
                srel, sst = stamps[rel[:-1]]
                stamp = _read_file(base, srel, sst, MAX_TIMESTAMP_BYTES)
                if len(stamp) > MAX_TIMESTAMP_BYTES:
                    raise NotebookProblem(
                        f"{'/'.join(srel)} is over {MAX_TIMESTAMP_BYTES} bytes: not a timestamp"
                    )
        except UnsafeFolder as exc:
            return [_rejected_folder(sid, folder, path, guess, str(exc))]
        except NotebookProblem as exc:
            out.append(Submission(sid, folder, path, guess, "rejected", str(exc)))
            continue
        actual = identify(nb, known)
        if actual is None:
            what = (
                "no nbgrader cells: was it copied into a new notebook?"
                if not grade_ids(nb)
                else ("its cells belong to no chapter of this course")
            )
            out.append(Submission(sid, folder, path, guess, "rejected", f"{path.name}: {what}"))
            continue
        if guess and actual != guess:
            out.append(
                Submission(
                    sid,
                    folder,
                    path,
                    guess,
                    "rejected",
                    f"{path.name} is named after {guess} but holds the exercises of {actual} "
                    "(a different assignment)",
                )
            )
            continue
        sub = Submission(sid, folder, path, actual, flags=flags(nb, (releases or {}).get(actual)))
        sub.ids = set(grade_ids(nb))
        sub.source = (base, rel, st)
        sub.digest = hashlib.sha256(data).hexdigest()
        sub.stamp = stamp
        previous = chosen.get(actual)
        if previous is None or _preferred(sub.path, previous.path, actual):
            if previous is not None:
                sub.reason = f"also found {previous.path.name} (not graded)"
            chosen[actual] = sub
        else:
            previous.reason = (
                previous.reason + "; " if previous.reason else ""
            ) + f"also found {path.name} (not graded)"
    return out + list(chosen.values())


def _submitted_bytes(sub: Submission, caps: NotebookCaps | None = None) -> bytes:
    """The notebook collect read, read again the same way; UnsafeFolder if it is not the same file
    with the same bytes any more."""
    base, rel, st = sub.source
    data = _read_file(base, rel, st, (caps or NotebookCaps()).file_size)
    if hashlib.sha256(data).hexdigest() != sub.digest:
        raise UnsafeFolder(f"{'/'.join(rel)} changed after it was read: not graded")
    return data


def _preferred(a: Path, b: Path, assignment: str) -> bool:
    """Of two files for the same chapter, grade the one with the chapter's own name, else the first."""
    rank = lambda p: (p.name != f"{assignment}.ipynb", str(p))  # noqa: E731
    return rank(a) < rank(b)


# --- the course directory ----------------------------------------------------------------------------


def _chapters(root: Path) -> dict:
    import nbformat

    src = root / "solutions"
    return {
        p.name: nbformat.read(p / f"{p.name}.ipynb", as_version=4)
        for p in sorted(src.iterdir())
        if p.is_dir() and CHAPTER_RE.fullmatch(p.name) and (p / f"{p.name}.ipynb").exists()
    }


def _releases(root: Path, names) -> dict:
    from .notebooks import releases

    found = releases(root)
    return {n: found[n] for n in names if n in found}


def _config(root: Path, timeout: int, db: Path | None = None, sandbox: bool = True, limits=None, caps=None):
    """nbgrader's configuration for a course directory at ``root``; ``caps``: the job's run caps
    (``output``: characters of output of the whole notebook, ``run_seconds``: seconds its cells may
    take in all), given to the executor."""
    from traitlets.config import Config

    from .pipeline import configure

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


def _cache_dir() -> Path:
    base = os.environ.get(CACHE_ENV) or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or "~/.cache", "ekf-course"
    )
    return Path(base).expanduser()


def _template(root: Path, assignments: list[str], log=_print) -> Path:
    """A gradebook (and release) holding ``assignments``, generated by nbgrader once and cached."""
    import nbgrader

    digest = hashlib.sha256(f"{nbgrader.__version__}:{COURSE_ID}".encode())
    for name in assignments:
        for path in sorted((root / "solutions" / name).rglob("*")):
            if path.is_file():
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    cache = _cache_dir() / f"template-{digest.hexdigest()[:20]}"
    if (cache / "gradebook.db").exists():
        return cache
    log(f"  generating {', '.join(assignments)} with nbgrader (cached for next time)")
    work = Path(tempfile.mkdtemp(prefix="ekf-template-"))
    (work / "source").mkdir()
    for name in assignments:
        shutil.copytree(root / "solutions" / name, work / "source" / name)
    api = _api(work)
    for name in assignments:
        result = api.generate_assignment(name, force=True)
        if not result["success"]:
            raise RuntimeError(f"nbgrader could not generate {name}:\n{result.get('log', '')[-3000:]}")
    cache.parent.mkdir(parents=True, exist_ok=True)
    staged = Path(tempfile.mkdtemp(prefix="template-", dir=cache.parent))
    shutil.copy(work / "gradebook.db", staged / "gradebook.db")
    shutil.copytree(work / "release", staged / "release")
    try:
        staged.rename(cache)
    except OSError:  # another run made it first
        shutil.rmtree(staged, ignore_errors=True)
    shutil.rmtree(work, ignore_errors=True)
    return cache


# --- one job -------------------------------------------------------------------------------------------


def grade_job(job: dict, course: dict, root: Path) -> dict:
    """Grade one submission: data in, data out. The one job function, run in a process of its own by
    the local pool (:func:`_run_jobs`) and on a Dask worker (:mod:`autograder.cluster`) alike.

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
    limits = sandboxing.Limits(**job["limits"]) if job.get("limits") else None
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
    start with it done: nbgrader's autograde (its sanitizing preprocessors, ``SaveAutoGrades``, the
    gradebook's queries) and ``generate_feedback`` (the HTML exporter, its templates, code
    highlighting, markdown and the sanitizer), then reading the results back — about 0.2 s of CPU per
    job (``bench/README.md``).

    It grades the chapter's untouched release (``template``'s, not a submission: no job's notebook is
    ever opened here) in a throwaway course folder, with the executor taken out of the pipeline: no
    kernel is started and no code of the notebook runs. Nothing of it reaches the batch: not its
    files (the folder is removed), not the environment (:func:`grade_job` sets the seed in its own
    process only; here nothing is set), not the main gradebook. A warm-up that fails costs nothing
    but its speed-up: the jobs do the same work themselves, as before."""
    assignment = course["assignment"]
    work = Path(tempfile.mkdtemp(prefix="ekf-warm-up-"))
    try:
        from nbgrader.apps import NbGraderAPI

        from .executor import GuardedExecute

        release = template / "release" / assignment / f"{assignment}.ipynb"
        job = {"student": WARM_UP_STUDENT, "assignment": assignment, "notebook": release.read_bytes()}
        _materialize(job, course, work)
        cfg = _config(work, 60)
        cfg.Autograde.autograde_preprocessors = [
            p for p in cfg.Autograde.autograde_preprocessors if p is not GuardedExecute
        ]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            api = NbGraderAPI(config=cfg)
            if api.autograde(assignment, WARM_UP_STUDENT, force=True, create=True)["success"]:
                api.generate_feedback(assignment, WARM_UP_STUDENT, force=True)
                _read_grades(work / "gradebook.db", assignment, WARM_UP_STUDENT)
                graded = work / "autograded" / WARM_UP_STUDENT / assignment / f"{assignment}.ipynb"
                if graded.exists():
                    _read_autograded(graded)
    except Exception:  # noqa: BLE001, S110 - only a speed-up: the jobs do this work anyway
        pass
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


def _course_data(out: Path, template: Path, assignment: str) -> dict:
    """What every job of ``assignment`` needs besides its submission (sent once to a cluster)."""
    source = out / "source" / assignment
    return {
        "assignment": assignment,
        "gradebook": (template / "gradebook.db").read_bytes(),
        "source": {
            str(p.relative_to(source)): p.read_bytes() for p in sorted(source.rglob("*")) if p.is_file()
        },
    }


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


def _seed(batch: int, student: str, assignment: str) -> int:
    fixed = os.environ.get(SEED_ENV, "").strip()
    if fixed:
        return int(fixed)
    return int.from_bytes(hashlib.sha256(f"{batch}:{student}:{assignment}".encode()).digest()[:4], "big") >> 1


def _run_jobs(jobs: list[dict], parallel: int, prepare=None, finished=None) -> dict[str, dict]:
    """Run the job specs, ``parallel`` at a time, each under its wall-clock limit (the local pool).

    ``prepare(spec)`` runs just before a job starts and ``finished(n, total, spec, outcome)`` as
    soon as it ends, both in this process while the other jobs run.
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
        for sentinel, (proc, spec, start) in list(running.items()):
            if proc.is_alive() and time.monotonic() - start <= spec["limit"]:
                continue
            done[spec["key"]] = _outcome(proc, spec, start)
            del running[sentinel]
            if finished is not None:
                finished(len(done), total, spec, done[spec["key"]])
    return done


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


# --- merge ----------------------------------------------------------------------------------------------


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


def _write_grades(dst, assignment: str, student: str, rows: dict) -> None:
    """Put a job's rows into the main gradebook (``dst``, open), field by field."""
    dst.update_or_create_student(student)
    kwargs = {"timestamp": rows["timestamp"]} if rows["timestamp"] is not None else {}
    dst.update_or_create_submission(assignment, student, **kwargs)
    for nb in rows["notebooks"]:
        target = dst.find_submission_notebook(nb["name"], assignment, student)
        target.flagged = nb["flagged"]
        target.late_submission_penalty = nb["late_submission_penalty"]
        for name, auto, manual, extra, needs in nb["grades"]:
            t = dst.find_grade(name, nb["name"], assignment, student)
            t.auto_score, t.manual_score, t.extra_credit, t.needs_manual_grade = auto, manual, extra, needs
        for name, auto, manual in nb["comments"]:
            t = dst.find_comment(name, nb["name"], assignment, student)
            t.auto_comment, t.manual_comment = auto, manual
    dst.db.commit()


def _read_autograded(path: Path) -> tuple[list[dict], list[str]]:
    import nbformat

    from .executor import run_problems
    from .notebooks import outcomes

    nb = nbformat.v4.reads(path.read_text(encoding="utf-8"))  # nbgrader wrote it: no validation needed
    exercises = [
        {"grade_id": e.grade_id, "points": e.points, "max_points": e.max_points, "message": e.message}
        for e in outcomes(nb)
    ]
    return exercises, run_problems(nb)


def _describe(sub: Submission, exercises: list[dict], problems: list[str]) -> str:
    failed = [e for e in exercises if e["points"] < e["max_points"]]
    parts = list(problems)
    for e in failed:
        parts.append(f"{e['grade_id']}: {' '.join(e['message'].split())[:REASON_CHARS]}")
    if not parts:
        parts.append("all tests pass")
    return " | ".join(parts)


def _repaired(sub: Submission, releases: dict, data: bytes) -> bytes:
    """The notebook the job grades: the submitted file's bytes ``data``, with deleted solution cells
    put back blank (submitted/ keeps the original)."""
    import nbformat

    from .notebooks import restore_missing_solutions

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


def _nbgrader_error(result: dict) -> str:
    """The exception that made nbgrader give up on a submission, from its log."""
    text = (result.get("log") or "") + "\n" + (result.get("error") or "")
    found = [
        line.strip()
        for line in text.splitlines()
        if re.match(r"^\s*[\w.]*(Error|Exception)\b.*", line) and "NbGraderException" not in line
    ]
    if found:
        return found[-1][:300]
    errors = [line for line in text.splitlines() if "ERROR" in line]
    return errors[-1].split("]", 1)[-1].strip()[:300] if errors else "no details"


def _disagreement(rows: dict, exercises: list[dict]) -> str:
    """Where the grades a job's gradebook holds differ from the points its autograded notebook's test
    cells earn (``nbgrader.utils.determine_grade`` of each output, as ``SaveAutoGrades`` scores
    them); empty when they agree."""
    book = {}
    for nb in rows["notebooks"]:
        for name, auto, manual, extra, _needs in nb["grades"]:
            book[name] = float(auto or 0) + float(manual or 0) + float(extra or 0)
    own = {e["grade_id"]: float(e["points"]) for e in exercises}
    wrong = [
        f"{gid}: gradebook {book.get(gid, 0.0):g}, notebook {own.get(gid, 0.0):g}"
        for gid in sorted(set(book) | set(own))
        if abs(book.get(gid, 0.0) - own.get(gid, 0.0)) > 1e-9
    ]
    return "; ".join(wrong)


def _finish(sub: Submission, outcome: dict, out: Path, gb) -> None:
    """Record one job's outcome: the submission's status and reason, its rows in the main gradebook,
    its autograded/ and feedback/ files (from the outcome's data) in the course directory."""
    a, s = sub.assignment, sub.student
    sub.seconds = outcome.get("seconds", 0.0)
    if outcome.get("job_log") is not None:  # a job that ran elsewhere: keep its log as a local one is
        (out / ".work" / sub.key).mkdir(parents=True, exist_ok=True)
        (out / ".work" / sub.key / "job.log").write_text(outcome["job_log"], encoding="utf-8")
    if "stopped" in outcome:
        sub.status, sub.reason = "stopped", outcome["stopped"]
        return
    if "rejected" in outcome:
        sub.status, sub.reason = "rejected", outcome["rejected"]
        return
    if "crash" in outcome:
        sub.status, sub.reason = "failed", f"the grader crashed: {outcome['crash']}"
        return
    ag = outcome.get("autograde") or {}
    if not ag.get("success") or not outcome.get("grades") or "exercises" not in outcome:
        sub.status = "failed"
        sub.reason = f"nbgrader could not grade it: {_nbgrader_error(ag)}"
        return
    disagree = _disagreement(outcome["grades"], outcome["exercises"])
    if disagree:
        sub.status = "failed"
        sub.reason = (
            f"the job's gradebook disagrees with the notebook's own test outputs ({disagree}): "
            "not exported; look at this submission and grade it again"
        )
        return
    _write_grades(gb, a, s, outcome["grades"])
    sub.grades = outcome["grades"]
    sub.exercises = outcome["exercises"]
    sub.status = "graded"
    sub.reason = _describe(sub, sub.exercises, outcome["problems"]) + (
        f" | {sub.reason}" if sub.reason else ""
    )
    for folder in ("autograded", "feedback"):
        shutil.rmtree(out / folder / s / a, ignore_errors=True)
    own = [out / folder / s / a for folder in ("autograded", "feedback")]
    for rel, data in sorted((outcome.get("files") or {}).items()):
        target = (out / rel).resolve()
        if any(target.is_relative_to(folder) for folder in own):  # the job's own folders only
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
    sub.feedback = _feedback_problem(outcome, s, a)
    if sub.feedback != "ok":
        sub.reason += f" | no feedback page: {sub.feedback}"


def _feedback_problem(outcome: dict, student: str, assignment: str) -> str:
    """ "ok" when the job made the submission's feedback page, else why not (nbgrader's error)."""
    page = f"feedback/{student}/{assignment}/{assignment}.html"
    made = (outcome.get("feedback") or {}).get("success")
    if made and page in (outcome.get("files") or {}):
        return "ok"
    log = (outcome.get("feedback") or {}).get("log") or ""
    if made:
        return "nbgrader reported success but wrote no page"
    return (
        f"generate_feedback failed ({_nbgrader_error({'log': log})})" if log else "generate_feedback failed"
    )


# --- the command -------------------------------------------------------------------------------------------


def grade(
    submissions,
    out="grading",
    jobs: int = 1,
    timeout: int = 60,
    seed: int | None = None,
    force: bool = False,
    root: Path = REPO,
    log=_print,
    sandbox: bool = True,
    limits: sandboxing.Limits | None = None,
    scheduler: str | None = None,
    connect_timeout: float = 10.0,
    caps: NotebookCaps | None = None,
    job_timeout: int = JOB_TIMEOUT,
    max_output: int = MAX_NOTEBOOK_OUTPUT,
) -> list[Submission]:
    """Grade every notebook under ``submissions`` into the course directory ``out`` (module docstring).

    ``scheduler`` (``tcp://HOST:8786``): grade on that Dask cluster (:mod:`autograder.cluster`) instead
    of ``jobs`` local processes; the course directory, gradebook and CSV are written here all the same.
    Raises :class:`GradeError` when the batch cannot start; once it has started it never aborts."""
    start = time.perf_counter()
    _ensure_path()
    warnings.filterwarnings("ignore", module="sqlalchemy")
    warnings.filterwarnings("ignore", message=".*not in session.*")
    limits = limits or sandboxing.Limits()
    submissions, out = _directories(submissions, out, force, clear=False)
    cluster = None
    if scheduler:
        from . import cluster as dask_cluster  # dask is imported only here, and only with --scheduler

        cluster = dask_cluster.connect(scheduler, timeout=connect_timeout, log=log)
        if jobs != 1:
            log(f"note: --jobs {jobs} is for local grading; on the cluster each worker thread grades one")
    try:
        if cluster is None:
            _isolation(sandbox, limits, [submissions, out, _cache_dir()], log)
        seed = secrets.randbelow(2**31) if seed is None else int(seed)
        subs, releases_ = _collect_batch(submissions, root, log, caps)
        todo = [s for s in subs if s.status == "pending"]
        assignments = sorted({s.assignment for s in subs if s.assignment})
        if cluster is not None:
            cluster.check(sorted({s.assignment for s in todo}), root, sandbox, limits)
        _directories(submissions, out, force)  # --force empties --out only once the batch can start
        where = cluster.describe() if cluster else f"{jobs} job{'s' * (jobs != 1)}"
        log(
            f"grading {len(todo)} submissions of {len({s.student for s in subs})} students "
            f"({', '.join(assignments) or 'no chapter'}) with {where}; seed {seed}"
        )
        template = _course_directory(out, root, assignments, log)
        if timeout >= job_timeout:
            log(
                f"note: --timeout {timeout} s per cell is not below --job-timeout {job_timeout} s per notebook"
            )
        specs = _job_specs(todo, out, seed, timeout, sandbox, limits, job_timeout, max_output)
        if cluster is not None:
            run = cluster.run_jobs
        else:
            run = lambda specs, prepare, finished: _run_jobs(specs, jobs, prepare, finished)  # noqa: E731
        maxima = _run_batch(out, subs, specs, template, releases_, run, log, warm=cluster is None)
    finally:
        if cluster is not None:
            cluster.close()
    _export(out, subs, maxima, sandbox)
    _tidy(out, todo)
    log("")
    log(summary(subs, maxima))
    log(
        f"\ngradebook {out / 'gradebook.db'}; nbgrader export {out / 'grades.csv'}; "
        f"with reasons {out / 'report.csv'}; for Canvas or Moodle {out / LMS_CSV}"
    )
    log(f"feedback in {out / 'feedback'}; done in {time.perf_counter() - start:.0f} s")
    if not sandbox:
        log(f"WARNING: {UNPROTECTED}.")
    return subs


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
    visible = [Path(p) for p in sandboxing.readonly_paths()]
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


def _course_directory(out: Path, root: Path, assignments: list[str], log) -> Path | None:
    """``out`` as an nbgrader course directory: sources, release and a gradebook from the template."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "source").mkdir(exist_ok=True)
    for name in assignments:
        shutil.copytree(root / "solutions" / name, out / "source" / name, dirs_exist_ok=True)
    template = _template(root, assignments, log=log) if assignments else None
    if template:
        shutil.copy(template / "gradebook.db", out / "gradebook.db")
        shutil.copytree(template / "release", out / "release", dirs_exist_ok=True)
    else:
        _api(out)  # an empty gradebook, so the export still lists the students
        from nbgrader.api import Gradebook

        Gradebook(f"sqlite:///{out / 'gradebook.db'}", COURSE_ID).close()
    return template


def _job_specs(
    todo: list[Submission],
    out: Path,
    seed: int,
    timeout: int,
    sandbox: bool,
    limits,
    job_timeout: int = JOB_TIMEOUT,
    max_output: int = MAX_NOTEBOOK_OUTPUT,
) -> list:
    """One job per submission: its seed, time limit, caps and sandbox limits (plain data;
    :func:`_prepare_job` adds the notebook just before it runs). The wall-clock limit is
    ``job_timeout`` for every job; its cells get ``job_timeout - JOB_SLACK`` of it (at least half)."""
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
                "timeout": timeout,
                "limit": job_timeout,
                "caps": {"output": max_output, "run_seconds": run_seconds},
                "sandbox": sandbox,
                "limits": dataclasses.asdict(limits),
            }
        )
    return specs


def _run_batch(
    out: Path, subs: list[Submission], specs: list, template, releases_: dict, run, log, warm: bool = False
):
    """Run the jobs with ``run(specs, prepare, finished)`` (the local pool or a Dask cluster), merging
    each into the main gradebook as it ends, exactly once per submission; the chapters' maximum scores.
    ``warm``: jobs are forked from this process, so :func:`_warm_up` first."""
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

        def finished(n, total, spec, outcome):
            if spec["key"] in recorded:  # a job run twice (a retried cluster task) counts once
                return
            recorded.add(spec["key"])
            sub = by_key[spec["key"]]
            _finish(sub, outcome, out, gb)
            show(n, total, sub, outcome.get("worker"))

        if specs:
            run(specs, prepare=prepare, finished=finished)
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


def _main_rows(gb, assignment: str, student: str) -> dict:
    """A submission's grade rows in the main gradebook, shaped like :func:`_read_grades`'s."""
    sub = gb.find_submission(assignment, student)
    return {
        "notebooks": [
            {
                "name": nb.name,
                "grades": [
                    [g.name, g.auto_score, g.manual_score, g.extra_credit, g.needs_manual_grade]
                    for g in nb.grades
                ],
            }
            for nb in sub.notebooks
        ]
    }


def _verify_main(subs: list[Submission], gb) -> None:
    """Before the export: every graded submission's rows in the main gradebook must still give the
    points its notebook's test cells earned. Rows changed while the batch ran (only possible from
    outside the sandbox) are put back from the job's checked rows, and the reason says so."""
    from nbgrader.api import MissingEntry

    gb.db.expire_all()  # read what is on disk now, not what this session cached
    for sub in subs:
        if sub.status != "graded" or sub.grades is None:
            continue
        try:
            changed = _disagreement(_main_rows(gb, sub.assignment, sub.student), sub.exercises)
        except MissingEntry:
            changed = "its rows were deleted"
        if changed:
            _write_grades(gb, sub.assignment, sub.student, sub.grades)
            sub.reason += (
                f" | the main gradebook was changed while the batch ran ({changed}): "
                "restored from this submission's own results"
            )


def _fill_scores(subs: list[Submission], gb, maxima: dict) -> None:
    from nbgrader.api import MissingEntry

    for sub in subs:
        sub.max_score = float(maxima.get(sub.assignment, 0.0))
        if sub.status != "graded":
            sub.score = 0.0
            continue
        try:
            s = gb.find_submission(sub.assignment, sub.student)
            sub.score = max(0.0, float(s.score) - float(s.late_submission_penalty or 0))
        except MissingEntry:
            sub.score = 0.0


_RANK = {"graded": 0, "failed": 1, "stopped": 2, "rejected": 3, "missing": 4, "pending": 5}


def _primary(subs: list[Submission]) -> tuple[dict, list[Submission]]:
    """The submission that speaks for each (student, chapter), and the others (extra report rows)."""
    primary: dict = {}
    for sub in sorted(subs, key=lambda s: (_RANK.get(s.status, 9), _rel(s))):
        if sub.assignment and sub.student != "(none)":
            primary.setdefault((sub.student, sub.assignment), sub)
    chosen = {id(s) for s in primary.values()}
    return primary, [s for s in subs if id(s) not in chosen]


def _export(out: Path, subs: list[Submission], maxima: dict, sandbox: bool = True) -> None:
    """grades.csv through nbgrader's exporter; report.csv = its rows plus status and reason, then a
    row for every file that speaks for no (student, chapter) of the gradebook. Without a sandbox every
    reason starts with :data:`UNPROTECTED`."""
    mark = "" if sandbox else f"{UNPROTECTED} | "
    from nbgrader.api import Gradebook
    from nbgrader.plugins.export import CsvExportPlugin

    with Gradebook(f"sqlite:///{out / 'gradebook.db'}", COURSE_ID) as gb:
        CsvExportPlugin(to=str(out / "grades.csv")).export(gb)
    export_lms(out / "gradebook.db", out / LMS_CSV)
    with open(out / "grades.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    primary, others = _primary(subs)
    extra = ["status", "reason", "flags", "seed", "file", "feedback"]
    folder_rejected = {s.student: s for s in subs if s.whole}
    fields = list(rows[0].keys()) if rows else ["assignment", "student_id", "raw_score", "score", "max_score"]
    listed, said = set(), set()  # said: folder rejections already given as a chapter's row
    with open(out / "report.csv", "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields + extra)
        writer.writeheader()
        for row in rows:
            key = (row["student_id"], row["assignment"])
            listed.add(key)
            sub = primary.get(key)
            whole = folder_rejected.get(row["student_id"])
            if sub is None and whole is not None:  # the student's folder was refused as a whole
                said.add(id(whole))
                row.update(
                    status="rejected",
                    reason=mark + whole.reason,
                    flags="",
                    seed="",
                    file=_rel(whole),
                    feedback="",
                )
            elif sub is None:
                row.update(
                    status="missing",
                    reason=mark + "no notebook for this chapter",
                    flags="",
                    seed="",
                    file="",
                    feedback="",
                )
            else:
                row.update(
                    status=sub.status,
                    reason=mark + sub.reason,
                    flags=" | ".join(sub.flags),
                    seed=sub.seed or "",
                    file=_rel(sub),
                    feedback=sub.feedback,
                )
            writer.writerow(row)
        unlisted = [s for k, s in primary.items() if k not in listed]
        others = [s for s in others if id(s) not in said]
        for sub in sorted(unlisted + others, key=lambda s: (s.student, s.assignment or "", _rel(s))):
            row = dict.fromkeys(fields, "")
            row.update(
                assignment=sub.assignment or "(unknown)",
                student_id=sub.student,
                raw_score="0.0",
                score="0.0",
                max_score=str(maxima.get(sub.assignment, "")),
                status=sub.status,
                reason=mark + sub.reason,
                flags=" | ".join(sub.flags),
                seed="",
                file=_rel(sub),
                feedback="",
            )
            writer.writerow(row)
    report = [
        {
            "student": s.student,
            "folder": s.folder,
            "assignment": s.assignment,
            "status": s.status,
            "reason": s.reason,
            "flags": s.flags,
            "seed": s.seed,
            "score": s.score,
            "max_score": s.max_score,
            "exercises": s.exercises,
            "file": _rel(s),
            "feedback": s.feedback,
            "seconds": round(s.seconds, 2),
        }
        for s in sorted(subs, key=lambda s: (s.student, s.assignment or "", _rel(s)))
    ]
    (out / "report.json").write_text(json.dumps(report, indent=1, ensure_ascii=False), encoding="utf-8")


#: The LMS gradebook export: Canvas's gradebook import matches students by this column, Moodle's
#: CSV import lets the instructor map it to the username (deploy/jupyterhub/README.md, "Grades into
#: an LMS").
LMS_ID = "SIS Login ID"
LMS_CSV = "lms.csv"


def export_lms(db: Path, path: Path, course_id: str = COURSE_ID) -> list[dict]:
    """The gradebook as the CSV an LMS imports: the student id, one column per chapter (points, the
    chapter's maximum in the column's name), ``Total``; one row per student of the gradebook, a
    chapter not submitted counting 0. Returns the rows written."""
    from nbgrader.api import Gradebook, MissingEntry

    _ensure_path()  # a gradebook without its alembic_version table runs alembic when opened
    with Gradebook(f"sqlite:///{db}", course_id) as gb:
        assignments = sorted(gb.assignments, key=lambda a: a.name)
        names = [a.name for a in assignments]
        maxima = {a.name: a.max_score for a in assignments}
        heads = {a: f"{a} ({maxima[a]:g})" for a in names}
        rows = []
        for student in sorted(gb.students, key=lambda s: s.id):
            row = {"Student": student.id, LMS_ID: student.id}
            total = 0.0
            for name in names:
                try:
                    score = gb.find_submission(name, student.id).score
                except MissingEntry:
                    score = 0.0
                row[heads[name]] = f"{score:g}"
                total += score
            row[f"Total ({sum(maxima.values()):g})"] = f"{total:g}"
            rows.append(row)
    fields = ["Student", LMS_ID, *heads.values(), f"Total ({sum(maxima.values()):g})"]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return rows


def _rel(sub: Submission) -> str:
    if sub.path is None:
        return ""
    return str(Path(*sub.path.parts[-2:])) if sub.folder else sub.path.name


def summary(subs: list[Submission], maxima: dict) -> str:
    """The students × chapters table, then every file that was not simply graded."""
    primary, others = _primary(subs)
    students = sorted({s.student for s in subs if s.student != "(none)"})
    chapters = sorted({a for (_, a) in primary if a in maxima})
    width = max([len(x) for x in students] + [7])
    head = f"{'student':<{width}}  " + "  ".join(f"{c[:16]:>16}" for c in chapters) + f"  {'total':>11}"
    lines = [head, "-" * len(head)]
    marks = {"graded": "", "rejected": " ✗", "failed": " !", "stopped": " ⧗", "missing": " -"}
    for st in students:
        got = top = 0.0
        row = []
        for c in chapters:
            s = primary.get((st, c))
            top += maxima[c]
            if s is None:
                row.append(f"{'-':>16}")
                continue
            got += s.score
            mark = marks.get(s.status, "") or (" ~" if s.flags else "")
            row.append(f"{f'{s.score:g}/{maxima[c]:g}{mark}':>16}")
        lines.append(f"{st:<{width}}  " + "  ".join(row) + f"  {f'{got:g}/{top:g}':>11}")
    lines.append("")
    lines.append(
        "✗ rejected  ! grader failed  ⧗ stopped (time limit)  - missing  ~ flagged code (see report.csv)"
    )
    odd = [s for s in subs if s.status != "graded"]
    if odd:
        lines.append("")
        for s in sorted(odd, key=lambda s: (s.student, s.assignment or "", _rel(s))):
            lines.append(
                f"{s.student} {s.assignment or '(unknown)'} [{_rel(s)}]: {s.status} — {s.reason[:200]}"
            )
    return "\n".join(lines)
