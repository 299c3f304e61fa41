"""The ``ekf-course`` command (the grading commands' options and runs are in :mod:`ekf_course.cli_grade`).

ekf-course setup            install the book's offline assets (npm), Chromium and bubblewrap (as root)
ekf-course build            release every chapter, execute every notebook, build the book
ekf-course serve            serve the built book on http://127.0.0.1:8000/ (Ctrl-C stops)
ekf-course release [--check] regenerate lessons/ from solutions/ (or only check it is in sync)
ekf-course check NOTEBOOK   grade one notebook locally and print per-exercise feedback
ekf-course grade DIR        grade a folder of submissions (or a course directory's submitted/) through
                            nbgrader, each kernel sandboxed
ekf-course export COURSE    write a gradebook as the CSV Canvas or Moodle imports
ekf-course hub              JupyterHub with nbgrader on loopback, real Linux accounts (as root; Ctrl-C stops)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from autograder.console import say
from autograder.course_files import chapters
from autograder.optional_imports import skip_slow_optional_imports

from . import book, book_chapters, book_html, cli_grade, release, vendor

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
        stale = release.out_of_date(names, log=say)
        if stale:
            say(f"lessons/ is out of date with solutions/ for: {', '.join(stale)}")
            say("Run `ekf-course release` and commit the result.")
            return 1
        say("lessons/ is in sync with solutions/")
        return 0
    changed = release.release(names, log=say)
    say(f"released {len(names or chapters())} chapters; changed: {', '.join(changed) or 'none'}")
    return 0


def cmd_setup(args) -> int:
    say("1/4 vendor the book's offline assets (MathJax, require.js, the widget manager) with npm")
    try:
        vendor.install(log=say)
    except vendor.VendorError as exc:
        say(str(exc))
        return 1
    say("2/4 JupyterHub's proxy (configurable-http-proxy, npm) and nbgrader's Validate hook")
    try:
        version = vendor.install_proxy(log=say)
    except vendor.VendorError as exc:
        say(str(exc))
        return 1
    say(f"    configurable-http-proxy {version} in {vendor.HUB / 'node_modules'}")
    say(f"    Validate shows every exercise's points: enabled in {vendor.enable_validate_hook()}")
    say("3/4 the browser the browser tests drive")
    found = vendor.ensure_chromium(log=say, install=not args.no_browser)
    if found:
        say(f"    chromium: {found}")
    elif args.no_browser:
        say("    skipped (--no-browser): the browser tests will be skipped until Chromium is installed.")
    else:
        say("    chromium not found: the browser tests will be skipped. Install it with")
        say("    `sudo apt-get install chromium` (Debian/Ubuntu), or set EKF_CHROMIUM to its path.")
    say("4/4 bubblewrap, the sandbox `ekf-course grade` runs every submission's kernel in")
    found = vendor.ensure_bwrap(log=say)
    if found:
        say(f"    bwrap: {found}")
    else:
        say("    bwrap not found: `ekf-course grade` will refuse to grade. Install it with")
        say("    `sudo apt-get install bubblewrap` (Debian/Ubuntu; other Linux: the bubblewrap package),")
        say("    or grade in the container of autograder/SECURITY.md (macOS, Windows).")
    return 0


def cmd_build(args) -> int:
    start = time.perf_counter()
    missing = vendor.missing()
    if missing:
        say(f"the book's offline assets are missing ({', '.join(missing)}): {vendor.SETUP_HINT}")
        return 1
    say("1/3 release: lessons/ from solutions/")
    stale = book.stale_releases()
    if stale:
        try:
            changed = release.release(stale, log=say)
        except release.ReleaseError as exc:
            say(str(exc))
            return 1
        book.record_releases(names=stale)
        say(f"    changed: {', '.join(changed) or 'none'}")
    else:
        say("    every release is up to date with its source (nbgrader not run)")
    say("2/3 prepare the book's chapters")
    written = book_chapters.prepare(log=say)
    say(f"    {len(written)} chapters")
    say("3/3 execute the notebooks that changed and build the book (warnings are errors)")
    try:
        html = book.build(log=say)
    except book_chapters.BuildError as exc:
        say(str(exc))
        return 1
    weights = {Path(name).stem: (own, total) for name, own, total in book_html.page_weights(html)}
    say("\nexecution report (seconds per notebook, - if not cached; page weight: HTML, and all it loads)")
    for name, seconds in book.execution_report():
        own, total = weights.get(Path(name).stem, (0, 0))
        took = "     -" if seconds is None else f"{seconds:6.1f}"
        say(f"  {name:40s} {took} s   {own / 1e6:5.2f} MB  {total / 1e6:5.2f} MB")
    say(f"\nbook: {html / 'index.html'}")
    say(f"done in {time.perf_counter() - start:.0f} s")
    return 0


def cmd_serve(args) -> int:
    from . import serve

    html = book.html_dir()
    if not (html / "index.html").is_file():
        say(f"there is no built book in {html}: run `ekf-course build` first")
        return 1
    try:
        server = serve.make_server(html, args.port)
    except OSError as exc:
        say(f"cannot listen on 127.0.0.1:{args.port} ({exc.strerror}): try another --port, or --port 0")
        return 1
    say(f"serving {html}")
    say(f"open {serve.url_of(server)}  (this computer only; Ctrl-C stops)")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        say("stopped")
    finally:
        server.server_close()
    return 0


def cmd_hub(args) -> int:
    from . import hub

    return hub.run(args, log=say)


def cmd_check(args) -> int:
    from autograder import selfcheck

    return selfcheck.run_cli(args)


def add_setup(sub) -> None:
    """``ekf-course setup``: the book's assets, Chromium, bubblewrap (:func:`cmd_setup`)."""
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


def add_build(sub) -> None:
    """``ekf-course build`` (:func:`cmd_build`)."""
    p = sub.add_parser(
        "build",
        help="release every chapter, execute every notebook, build the book",
        description="Regenerate lessons/ from solutions/ where a source changed, execute the chapters "
        "whose code changed (printing each one and its time as it runs), build the HTML book into "
        "book/_build/html and check its links. About a minute from scratch, a few seconds when "
        "nothing changed.",
    )
    p.set_defaults(func=cmd_build)


def add_serve(sub) -> None:
    """``ekf-course serve`` (:func:`cmd_serve`)."""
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


def add_release(sub) -> None:
    """``ekf-course release`` (:func:`cmd_release`)."""
    p = sub.add_parser(
        "release",
        help="regenerate lessons/ from solutions/",
        description="Generate the student notebooks in lessons/ from the nbgrader sources in "
        "solutions/ (solutions and hidden tests removed). CI runs it with --check.",
    )
    p.add_argument("chapters", nargs="*", help="chapter folders (default: all)")
    p.add_argument("--check", action="store_true", help="only check that lessons/ is in sync; exit 1 if not")
    p.set_defaults(func=cmd_release)


def add_check(sub) -> None:
    """``ekf-course check``: the self-check's own arguments (:func:`cmd_check`)."""
    from autograder.selfcheck import add_arguments

    p = sub.add_parser(
        "check",
        help="grade one notebook locally, with per-exercise feedback",
        description="Run a chapter notebook in a fresh kernel, top to bottom, and print points, "
        "pass/fail and the diagnosis of each exercise, each as soon as its test has run (and a "
        "progress line while a cell runs long). The diagnosis is never cut; a long block of "
        "numbers after it folds behind --verbose. Exit status 0 when every exercise passes, 1 when "
        "one fails, 2 when the notebook cannot be checked. No network, no course directory.",
    )
    add_arguments(p)
    p.set_defaults(func=cmd_check)


def add_hub(sub) -> None:
    """``ekf-course hub``: its arguments (:func:`cmd_hub`)."""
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


#: The subcommands in the order ``ekf-course --help`` lists them, each adding its parser.
COMMANDS = (
    add_setup,
    add_build,
    add_serve,
    add_release,
    add_check,
    cli_grade.add_grade,
    cli_grade.add_export,
    add_hub,
)


def main(argv=None) -> int:
    skip_slow_optional_imports()
    parser = argparse.ArgumentParser(
        prog="ekf-course", description="Build, release and grade the EKF course."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    args = parser.parse_args(argv)
    problem = missing_extra(args.command)
    if problem:
        say(problem)
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
