"""The instructor's commands over :mod:`autograder.grading`: ``ekf-course grade`` (a class's
submissions through nbgrader, each kernel sandboxed) and ``ekf-course export`` (a gradebook as the
CSV an LMS imports), with their options."""

from __future__ import annotations

import argparse
from pathlib import Path

from autograder.console import say
from autograder.grading.settings import JobSettings
from autograder.run.limits import Limits, NotebookCaps, format_size, parse_size

#: The defaults of the flags: the settings' own (these modules are leaves, importable without the
#: ``grade`` extra, so ``--help`` works on a learner's install).
JOB, LIMITS, CAPS = JobSettings(), Limits(), NotebookCaps()


def cmd_grade(args) -> int:
    from autograder.course_files import course_root
    from autograder.errors import GradeError
    from autograder.grading import batch

    settings = JobSettings(
        timeout=args.timeout,
        job_timeout=args.job_timeout,
        max_output=args.max_output,
        sandbox=not args.no_sandbox,
        limits=Limits(
            memory=args.memory,
            procs=args.max_procs,
            file_size=args.max_file_size,
            cpu_time=args.cpu_time,
            scratch=args.scratch,
        ),
    )
    caps = NotebookCaps(file_size=args.max_notebook_size, cells=args.max_cells, metadata=args.max_metadata)
    out = args.out or "grading"  # where a crash log goes if the course directory is not known yet
    try:
        course = course_root(args.course)
    except GradeError as exc:
        say(f"ekf-course grade: {exc}")
        return 2
    try:
        submissions, out = batch.course_input(args.submissions, args.out, log=say)
        batch.grade(
            submissions,
            out,
            runner=_runner(args),
            settings=settings,
            caps=caps,
            seed=args.seed,
            force=args.force,
            root=course,
        )
    except GradeError as exc:
        say(str(exc))
        return 1
    except KeyboardInterrupt:
        say("ekf-course grade: interrupted; the course directory is incomplete (grade again with --force)")
        return 130
    except Exception as exc:  # noqa: BLE001 - a grader bug: one sentence here, the traceback in a file
        say(f"ekf-course grade failed: {type(exc).__name__}: {exc}. {_crash_log(out)}")
        return 1
    return 0


def _runner(args):
    """The Dask cluster at ``--scheduler`` (dask is imported only then), else ``--jobs`` local jobs."""
    from autograder.grading.pool import LocalPool

    if not args.scheduler:
        return LocalPool(args.jobs)
    from autograder.grading import cluster

    runner = cluster.connect(args.scheduler, timeout=args.connect_timeout, log=say)
    if args.jobs != 1:
        say(f"note: --jobs {args.jobs} is for local grading; on the cluster each worker thread grades one")
    return runner


def _crash_log(out: str) -> str:
    """Write the traceback being handled next to the course directory; say where (or that it could not)."""
    import tempfile
    import traceback

    text = traceback.format_exc()
    for folder in (Path(out), Path(tempfile.gettempdir())):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / "ekf-course-grade-error.log"
            path.write_text(text, encoding="utf-8")
            return f"This is a bug of the grader; the details are in {path}"
        except OSError:
            continue
    return "This is a bug of the grader."


def cmd_export(args) -> int:
    from autograder.grading import report

    course = Path(args.course).expanduser()
    db = course / "gradebook.db" if course.is_dir() else course
    if not db.is_file():
        say(f"no nbgrader gradebook at {db}")
        return 1
    out = Path(args.out) if args.out else db.parent / report.LMS_CSV
    rows = report.export_lms(db, out)
    say(f"{out}: {len(rows)} students (columns: student, {report.LMS_ID}, one per chapter, total)")
    return 0


def _bytes(n: int) -> str:
    """A size as the flags take it: 2GiB, 256MiB (binary units)."""
    return format_size(n).replace(" ", "")


def _size(text: str) -> int:
    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive whole number")
    return value


def add_grade(sub) -> None:
    """``ekf-course grade``: its arguments (:func:`cmd_grade`)."""
    p = sub.add_parser(
        "grade",
        help="grade a folder of submissions through nbgrader",
        description="Grade a class: nbgrader's autograde and feedback for every student's notebooks, "
        "a gradebook exported as CSV, and a students x chapters table.",
    )
    p.add_argument(
        "submissions",
        help="folder with one sub-folder per student, holding chNN_slug.ipynb files; or an nbgrader "
        "course directory, whose submitted/ (filled by `nbgrader collect`) is graded",
    )
    p.add_argument("--jobs", type=_positive, default=1, help="submissions graded in parallel (default 1)")
    p.add_argument(
        "--out",
        default=None,
        help="course directory to create (default ./grading; for a course directory COURSE given as "
        "input: COURSE-grading beside it)",
    )
    p.add_argument(
        "--timeout", type=_positive, default=JOB.timeout, help=f"seconds per cell (default {JOB.timeout})"
    )
    p.add_argument(
        "--job-timeout",
        type=_positive,
        default=JOB.job_timeout,
        help=f"seconds per notebook, all cells and its feedback: a fixed ceiling (default {JOB.job_timeout})",
    )
    p.add_argument("--seed", type=int, help="batch seed of the hidden inputs (default: random, printed)")
    p.add_argument("--force", action="store_true", help="replace the gradebook already in --out")
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:8786",
        help="grade on this Dask cluster instead of local jobs (needs the cluster extra: "
        "pip install -e '.[cluster]'); the gradebook and CSVs are still written here",
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="how long to wait for the scheduler and its first worker (default 10)",
    )
    _sandbox_options(p)
    _cap_options(p)
    p.add_argument(
        "--course",
        metavar="CLONE",
        help="the course's clone, whose solutions/ the grades are computed from (default: the clone this "
        "package was installed from in editable mode)",
    )
    p.set_defaults(func=cmd_grade)


def _sandbox_options(p) -> None:
    box = p.add_argument_group(
        "sandbox", "each submission's kernel runs in a bubblewrap sandbox with these limits"
    )
    box.add_argument(
        "--memory",
        type=_size,
        default=LIMITS.memory,
        help=f"address space per process (default {_bytes(LIMITS.memory)})",
    )
    box.add_argument(
        "--max-procs",
        type=_positive,
        default=LIMITS.procs,
        help=f"processes and threads per kernel (default {LIMITS.procs})",
    )
    box.add_argument(
        "--max-file-size",
        type=_size,
        default=LIMITS.file_size,
        help=f"largest file a kernel writes (default {_bytes(LIMITS.file_size)})",
    )
    box.add_argument(
        "--cpu-time",
        type=_positive,
        default=LIMITS.cpu_time,
        help=f"CPU seconds per kernel process (default {LIMITS.cpu_time})",
    )
    box.add_argument(
        "--scratch",
        type=_size,
        default=LIMITS.scratch,
        help=f"a kernel's writable space, in memory (default {_bytes(LIMITS.scratch)})",
    )
    box.add_argument(
        "--no-sandbox",
        action="store_true",
        help="grade WITHOUT a sandbox (learner code runs as you); warned on every run and in report.csv",
    )


def _cap_options(p) -> None:
    caps = p.add_argument_group(
        "notebook caps", "a notebook over one is rejected (or, for output, cut) with the reason in report.csv"
    )
    caps.add_argument(
        "--max-notebook-size",
        type=_size,
        default=CAPS.file_size,
        help=f"size of a submitted notebook (default {_bytes(CAPS.file_size)})",
    )
    caps.add_argument(
        "--max-cells", type=_positive, default=CAPS.cells, help=f"cells of a notebook (default {CAPS.cells})"
    )
    caps.add_argument(
        "--max-metadata",
        type=_size,
        default=CAPS.metadata,
        help=f"characters of a submitted notebook's metadata, its own and its cells' (default {_bytes(CAPS.metadata)})",
    )
    caps.add_argument(
        "--max-output",
        type=_size,
        default=JOB.max_output,
        help=f"characters of output (data and metadata) kept of a whole graded notebook (default {JOB.max_output})",
    )


def add_export(sub) -> None:
    """``ekf-course export``: its arguments (:func:`cmd_export`)."""
    p = sub.add_parser(
        "export",
        help="write a gradebook as the CSV Canvas or Moodle imports",
        description="Read an nbgrader gradebook (a course directory's gradebook.db, formgrader's or "
        "ekf-course grade's) and write the CSV an LMS imports: the student id, one column per "
        "chapter, the total (deploy/jupyterhub/README.md, 'Grades into an LMS').",
    )
    p.add_argument("course", help="an nbgrader course directory, or its gradebook.db")
    p.add_argument("--out", help="the CSV to write (default: lms.csv beside the gradebook)")
    p.set_defaults(func=cmd_export)
