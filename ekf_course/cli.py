"""The ``ekf-course`` command.

ekf-course setup            install the book's offline assets (npm) and check for Chromium
ekf-course build            release every chapter, execute every notebook, build the book
ekf-course release [--check] regenerate lessons/ from solutions/ (or only check it is in sync)
ekf-course check NOTEBOOK   grade one notebook locally and print per-exercise feedback
ekf-course grade DIR        grade a folder of submissions through nbgrader
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import book, release, vendor


def _print(msg: str = "") -> None:
    print(msg, flush=True)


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
    _print("1/2 vendor the book's offline assets (MathJax, require.js, the widget manager) with npm")
    try:
        vendor.install(log=_print)
    except vendor.VendorError as exc:
        _print(str(exc))
        return 1
    _print("2/2 the browser the browser tests drive")
    found = vendor.ensure_chromium(log=_print)
    if found:
        _print(f"    chromium: {found}")
    else:
        _print("    chromium not found: the browser tests will be skipped. Install it with")
        _print("    `sudo apt-get install chromium` (Debian/Ubuntu), or set EKF_CHROMIUM to its path.")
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
    _print("3/3 execute every notebook and build the book (warnings are errors)")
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


def cmd_check(args) -> int:
    from autograder import selfcheck

    return selfcheck.main(args.notebook, timeout=args.timeout)


def cmd_grade(args) -> int:
    from autograder import classroom

    return classroom.main(
        args.submissions, jobs=args.jobs, out=args.out, timeout=args.timeout, seed=args.seed, force=args.force
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="ekf-course", description="Build, release and grade the EKF course."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("setup", help="install the book's offline assets (npm) and check for Chromium")
    p.set_defaults(func=cmd_setup)

    p = sub.add_parser("build", help="release every chapter, execute every notebook, build the book")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("release", help="regenerate lessons/ from solutions/")
    p.add_argument("chapters", nargs="*", help="chapter folders (default: all)")
    p.add_argument("--check", action="store_true", help="only check that lessons/ is in sync; exit 1 if not")
    p.set_defaults(func=cmd_release)

    p = sub.add_parser("check", help="grade one notebook locally, with per-exercise feedback")
    p.add_argument("notebook")
    p.add_argument("--timeout", type=int, default=60, help="seconds per cell (default 60)")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("grade", help="grade a folder of submissions through nbgrader")
    p.add_argument(
        "submissions", help="folder with one sub-folder per student, holding chNN_slug.ipynb files"
    )
    p.add_argument("--jobs", type=int, default=1, help="submissions graded in parallel (default 1)")
    p.add_argument("--out", default="grading", help="course directory to create (default ./grading)")
    p.add_argument("--timeout", type=int, default=60, help="seconds per cell (default 60)")
    p.add_argument("--seed", type=int, help="batch seed of the hidden inputs (default: random, printed)")
    p.add_argument("--force", action="store_true", help="replace the gradebook already in --out")
    p.set_defaults(func=cmd_grade)

    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
