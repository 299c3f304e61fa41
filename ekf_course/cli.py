"""The ``ekf-course`` command.

ekf-course setup            install the book's offline assets (npm), Chromium and bubblewrap (as root)
ekf-course build            release every chapter, execute every notebook, build the book
ekf-course serve            serve the built book on http://127.0.0.1:8000/ (Ctrl-C stops)
ekf-course release [--check] regenerate lessons/ from solutions/ (or only check it is in sync)
ekf-course check NOTEBOOK   grade one notebook locally and print per-exercise feedback
ekf-course grade DIR        grade a folder of submissions (or a course directory's submitted/) through
                            nbgrader, each kernel sandboxed
ekf-course hub              JupyterHub with nbgrader on loopback, real Linux accounts (as root; Ctrl-C stops)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import book, release, vendor


def _print(msg: str = "") -> None:
    print(msg, flush=True)


#: What each command needs beyond the base (learner's) install, and the extra that brings it.
NEEDS = {
    "release": (("nbgrader", "grade"),),
    "build": (("nbgrader", "book"), ("jupyter_book", "book")),
    "grade": (("nbgrader", "grade"), ("psutil", "grade")),
}


def missing_extra(command: str) -> str | None:
    """Why ``command`` cannot run in this install (a module of an extra is missing), or None."""
    import importlib.util

    for module, extra in NEEDS.get(command, ()):
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            return (
                f"`ekf-course {command}` needs the {extra!r} extra ({module} is not installed): "
                f"pip install 'ekf-course[{extra}]' (in a clone: pip install -e '.[{extra}]')"
            )
    return None


def cmd_release(args) -> int:
    names = args.chapters or None
    if args.check:
        stale = release.out_of_date(names, log=_print)
        if stale:
            _print(f"lessons/ is out of date with solutions/ for: {', '.join(stale)}")
            _print("Run `ekf-course release` and commit the result.")
            return 1
        _print("lessons/ is in sync with solutions/")
        return 0
    changed = release.release(names, log=_print)
    _print(
        f"released {len(release.chapters()) if names is None else len(names)} chapters; changed: {', '.join(changed) or 'none'}"
    )
    return 0


def cmd_setup(args) -> int:
    _print("1/4 vendor the book's offline assets (MathJax, require.js, the widget manager) with npm")
    try:
        vendor.install(log=_print)
    except vendor.VendorError as exc:
        _print(str(exc))
        return 1
    _print("2/4 JupyterHub's proxy (configurable-http-proxy, npm) and nbgrader's Validate hook")
    try:
        version = vendor.install_proxy(log=_print)
    except vendor.VendorError as exc:
        _print(str(exc))
        return 1
    _print(f"    configurable-http-proxy {version} in {vendor.HUB / 'node_modules'}")
    _print(f"    Validate shows every exercise's points: enabled in {vendor.enable_validate_hook()}")
    _print("3/4 the browser the browser tests drive")
    found = vendor.ensure_chromium(log=_print, install=not args.no_browser)
    if found:
        _print(f"    chromium: {found}")
    elif args.no_browser:
        _print("    skipped (--no-browser): the browser tests will be skipped until Chromium is installed.")
    else:
        _print("    chromium not found: the browser tests will be skipped. Install it with")
        _print("    `sudo apt-get install chromium` (Debian/Ubuntu), or set EKF_CHROMIUM to its path.")
    _print("4/4 bubblewrap, the sandbox `ekf-course grade` runs every submission's kernel in")
    found = vendor.ensure_bwrap(log=_print)
    if found:
        _print(f"    bwrap: {found}")
    else:
        _print("    bwrap not found: `ekf-course grade` will refuse to grade. Install it with")
        _print("    `sudo apt-get install bubblewrap` (Debian/Ubuntu; other Linux: the bubblewrap package),")
        _print("    or grade in the container of autograder/SECURITY.md (macOS, Windows).")
    return 0


def cmd_build(args) -> int:
    start = time.perf_counter()
    book.skip_slow_optional_imports()
    missing = vendor.missing()
    if missing:
        _print(f"the book's offline assets are missing ({', '.join(missing)}): {vendor.SETUP_HINT}")
        return 1
    _print("1/3 release: lessons/ from solutions/")
    stale = book.stale_releases()
    if stale:
        try:
            changed = release.release(stale, log=_print)
        except release.ReleaseError as exc:
            _print(str(exc))
            return 1
        book.record_releases(names=stale)
        _print(f"    changed: {', '.join(changed) or 'none'}")
    else:
        _print("    every release is up to date with its source (nbgrader not run)")
    _print("2/3 prepare the book's chapters")
    written = book.prepare(log=_print)
    _print(f"    {len(written)} chapters")
    _print("3/3 execute the notebooks that changed and build the book (warnings are errors)")
    try:
        html = book.build(log=_print)
    except book.BuildError as exc:
        _print(str(exc))
        return 1
    weights = {Path(name).stem: (own, total) for name, own, total in book.page_weights(html)}
    _print("\nexecution report (seconds per notebook, - if not cached; page weight: HTML, and all it loads)")
    for name, seconds in book.execution_report():
        own, total = weights.get(Path(name).stem, (0, 0))
        took = "     -" if seconds is None else f"{seconds:6.1f}"
        _print(f"  {name:40s} {took} s   {own / 1e6:5.2f} MB  {total / 1e6:5.2f} MB")
    _print(f"\nbook: {html / 'index.html'}")
    _print(f"done in {time.perf_counter() - start:.0f} s")
    return 0


def cmd_serve(args) -> int:
    from . import serve

    html = book.html_dir()
    if not (html / "index.html").is_file():
        _print(f"there is no built book in {html}: run `ekf-course build` first")
        return 1
    try:
        server = serve.make_server(html, args.port)
    except OSError as exc:
        _print(f"cannot listen on 127.0.0.1:{args.port} ({exc.strerror}): try another --port, or --port 0")
        return 1
    _print(f"serving {html}")
    _print(f"open {serve.url_of(server)}  (this computer only; Ctrl-C stops)")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        _print("stopped")
    finally:
        server.server_close()
    return 0


def cmd_export(args) -> int:
    from autograder.grading import report

    course = Path(args.course).expanduser()
    db = course / "gradebook.db" if course.is_dir() else course
    if not db.is_file():
        _print(f"no nbgrader gradebook at {db}")
        return 1
    out = Path(args.out) if args.out else db.parent / report.LMS_CSV
    rows = report.export_lms(db, out)
    _print(f"{out}: {len(rows)} students (columns: student, {report.LMS_ID}, one per chapter, total)")
    return 0


def cmd_hub(args) -> int:
    from . import hub

    return hub.run(args, log=_print)


def cmd_check(args) -> int:
    from autograder import selfcheck

    return selfcheck.run_cli(args)


def cmd_grade(args) -> int:
    from autograder.errors import GradeError
    from autograder.grading import batch
    from autograder.run.limits import Limits
    from autograder.run.notebooks import NotebookCaps

    limits = Limits(
        memory=args.memory,
        procs=args.max_procs,
        file_size=args.max_file_size,
        cpu_time=args.cpu_time,
        scratch=args.scratch,
    )
    out = args.out or "grading"  # where a crash log goes if the course directory is not known yet
    course = course_root(args.course)
    if course is None:
        return 2
    try:
        submissions, out = batch.course_input(args.submissions, args.out, log=_print)
        batch.grade(
            submissions,
            jobs=args.jobs,
            out=out,
            timeout=args.timeout,
            seed=args.seed,
            force=args.force,
            sandbox=not args.no_sandbox,
            limits=limits,
            scheduler=args.scheduler,
            connect_timeout=args.connect_timeout,
            caps=NotebookCaps(
                file_size=args.max_notebook_size, cells=args.max_cells, metadata=args.max_metadata
            ),
            job_timeout=args.job_timeout,
            max_output=args.max_output,
            root=course,
        )
    except GradeError as exc:
        _print(str(exc))
        return 1
    except KeyboardInterrupt:
        _print("ekf-course grade: interrupted; the course directory is incomplete (grade again with --force)")
        return 130
    except Exception as exc:  # noqa: BLE001 - a grader bug: one sentence here, the traceback in a file
        _print(f"ekf-course grade failed: {type(exc).__name__}: {exc}. {_crash_log(out)}")
        return 1
    return 0


def course_root(given: str | None) -> Path | None:
    """The course's clone (it holds ``solutions/``): ``given``, or the one this package was installed
    from in editable mode; None, after saying what to pass, when there is none (a regular install)."""
    from autograder.grading.course import REPO

    root = Path(given).expanduser().resolve() if given else REPO
    if (root / "solutions").is_dir():
        return root
    if given:
        _print(f"ekf-course grade: {root} is not the course's clone: it has no solutions/ folder")
    else:
        _print(
            "ekf-course grade: this install has no course notebooks (solutions/): it is a regular "
            "install, not the clone. Pass the clone with --course PATH (git clone the course, then "
            "--course that folder), or install the clone in editable mode (pip install -e .)."
        )
    return None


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


def _check_arguments(parser) -> None:
    from autograder.selfcheck import add_arguments

    add_arguments(parser)


def _size(text: str) -> int:
    from autograder.run.limits import parse_size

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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="ekf-course", description="Build, release and grade the EKF course."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "setup",
        help="install the book's offline assets (npm), Chromium and bubblewrap",
        description="Install, with npm, the files the book serves itself so that it reads offline "
        "(MathJax, require.js, the widget manager) and axe-core for the accessibility tests; then "
        "make sure Chromium is there for the browser tests and bubblewrap for the grading sandbox. "
        "As root on Debian/Ubuntu a missing Chromium or bubblewrap is installed system-wide with "
        "apt-get (it says so first). Needs the network; "
        "rerunning it offline is fine once installed.",
    )
    p.add_argument(
        "--no-browser",
        action="store_true",
        help="do not install Chromium (the browser tests are then skipped)",
    )
    p.set_defaults(func=cmd_setup)

    p = sub.add_parser(
        "build",
        help="release every chapter, execute every notebook, build the book",
        description="Regenerate lessons/ from solutions/ where a source changed, execute the chapters "
        "whose code changed (printing each one and its time as it runs), build the HTML book into "
        "book/_build/html and check its links. About a minute from scratch, a few seconds when "
        "nothing changed.",
    )
    p.set_defaults(func=cmd_build)

    p = sub.add_parser(
        "serve",
        help="serve the built book on http://127.0.0.1:8000/ (Ctrl-C stops)",
        description="Serve book/_build/html on http://127.0.0.1:PORT/ with Python's http.server, "
        "for this computer only, as any web host would serve it. (Opened as a file, "
        "book/_build/html/index.html reads and searches too; browsers only restrict such pages "
        "more.)",
    )
    p.add_argument(
        "--port", type=int, default=8000, help="port on 127.0.0.1 (default 8000; 0: any free port)"
    )
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser(
        "release",
        help="regenerate lessons/ from solutions/",
        description="Generate the student notebooks in lessons/ from the nbgrader sources in "
        "solutions/ (solutions and hidden tests removed). CI runs it with --check.",
    )
    p.add_argument("chapters", nargs="*", help="chapter folders (default: all)")
    p.add_argument("--check", action="store_true", help="only check that lessons/ is in sync; exit 1 if not")
    p.set_defaults(func=cmd_release)

    p = sub.add_parser(
        "check",
        help="grade one notebook locally, with per-exercise feedback",
        description="Run a chapter notebook in a fresh kernel, top to bottom, and print points, "
        "pass/fail and the diagnosis of each exercise, each as soon as its test has run (and a "
        "progress line while a cell runs long). The diagnosis is never cut; a long block of "
        "numbers after it folds behind --verbose. Exit status 0 when every exercise passes, 1 when "
        "one fails, 2 when the notebook cannot be checked. No network, no course directory.",
    )
    _check_arguments(p)
    p.set_defaults(func=cmd_check)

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
    p.add_argument("--timeout", type=_positive, default=60, help="seconds per cell (default 60)")
    p.add_argument(
        "--job-timeout",
        type=_positive,
        default=300,
        help="seconds per notebook, all cells and its feedback: a fixed ceiling (default 300)",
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
    box = p.add_argument_group(
        "sandbox", "each submission's kernel runs in a bubblewrap sandbox with these limits"
    )
    box.add_argument("--memory", type=_size, default="2GiB", help="address space per process (default 2GiB)")
    box.add_argument(
        "--max-procs", type=_positive, default=64, help="processes and threads per kernel (default 64)"
    )
    box.add_argument(
        "--max-file-size", type=_size, default="64MiB", help="largest file a kernel writes (default 64MiB)"
    )
    box.add_argument(
        "--cpu-time", type=_positive, default=600, help="CPU seconds per kernel process (default 600)"
    )
    box.add_argument(
        "--scratch",
        type=_size,
        default="256MiB",
        help="a kernel's writable space, in memory (default 256MiB)",
    )
    caps = p.add_argument_group(
        "notebook caps", "a notebook over one is rejected (or, for output, cut) with the reason in report.csv"
    )
    caps.add_argument(
        "--max-notebook-size",
        type=_size,
        default="20MiB",
        help="size of a submitted notebook (default 20MiB)",
    )
    caps.add_argument("--max-cells", type=_positive, default=1000, help="cells of a notebook (default 1000)")
    caps.add_argument(
        "--max-metadata",
        type=_size,
        default="2MiB",
        help="characters of a submitted notebook's metadata, its own and its cells' (default 2MiB)",
    )
    caps.add_argument(
        "--max-output",
        type=_size,
        default="5000000",
        help="characters of output (data and metadata) kept of a whole graded notebook (default 5000000)",
    )
    box.add_argument(
        "--no-sandbox",
        action="store_true",
        help="grade WITHOUT a sandbox (learner code runs as you); warned on every run and in report.csv",
    )
    p.add_argument(
        "--course",
        metavar="CLONE",
        help="the course's clone, whose solutions/ the grades are computed from (default: the clone this "
        "package was installed from in editable mode)",
    )
    p.set_defaults(func=cmd_grade)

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

    p = sub.add_parser(
        "hub",
        help="JupyterHub with nbgrader on 127.0.0.1 for an instructor and students (as root)",
        description="Start JupyterHub with deploy/jupyterhub/jupyterhub_config.py on 127.0.0.1: each "
        "user's JupyterLab runs as their own Linux account (LocalProcessSpawner, so run this as "
        "root) with this environment's course package; nbgrader's exchange in --exchange; the "
        "instructor gets formgrader on a course directory outside the clone (made from solutions/ "
        "on first start), students the Assignments tab. Login: a shared password (a placeholder, "
        "see deploy/jupyterhub/README.md). Prints what it started; Ctrl-C stops the hub and every "
        "user's server.",
    )
    p.add_argument("--instructor", required=True, help="the instructor's Linux account")
    p.add_argument("--students", required=True, help="the students' Linux accounts, comma-separated")
    p.add_argument(
        "--port",
        type=int,
        default=8000,
        help="port on 127.0.0.1 (default 8000; the hub and the proxy API take the next two)",
    )
    p.add_argument("--password", help="the shared password (default: a random one, printed)")
    p.add_argument(
        "--exchange",
        default="/srv/nbgrader/exchange",
        help="nbgrader's exchange (default /srv/nbgrader/exchange)",
    )
    p.add_argument("--course-dir", help="the instructor's course directory (default ~INSTRUCTOR/ekf-course)")
    p.add_argument(
        "--python",
        help="the Python of the users' servers, where the course is installed; every user must be "
        "able to run it (default: this one)",
    )
    p.add_argument(
        "--state",
        default="~/.local/state/ekf-course-hub",
        help="the hub's database, cookie secret and log (default ~/.local/state/ekf-course-hub)",
    )
    p.add_argument(
        "--create-users", action="store_true", help="create missing Linux accounts (useradd -m) first"
    )
    p.add_argument(
        "--start-timeout", type=float, default=60, help="seconds to wait for the hub to answer (default 60)"
    )
    p.set_defaults(func=cmd_hub)

    args = parser.parse_args(argv)
    problem = missing_extra(args.command)
    if problem:
        _print(problem)
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
