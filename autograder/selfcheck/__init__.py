"""The learner's self-check: ``ekf-course check ch05_ekf_update.ipynb`` (or ``python -m autograder.selfcheck PATH``).

It runs a notebook in a fresh kernel, with a timeout per cell, and prints one row per exercise:
points earned / possible, pass or fail, and the checker's diagnosis. The learner's file is never
written: the notebook is read, its locked test cells are restored from the course's release
(``lessons/``) when that is found, and the copy in memory is executed with
:class:`autograder.run.executor.SelfCheckExecute` (no sandbox: this is the learner's own machine, and the
self-check is a learning aid, not a security boundary). Exit status 0 when every exercise passes, 1
when one fails, 2 when the notebook could not be checked at all (missing file, not a notebook,
another chapter's notebook).

The header and notes are printed before the kernel starts, then each exercise's row as soon as
its test cell has run and a "still running" line while a cell runs long
(:class:`autograder.selfcheck.report.Streamer`, told by the executor); a failure's diagnosis is never
cut (:func:`autograder.selfcheck.report.message_lines`).

Inside a notebook, one line does the same::

    from autograder.selfcheck import check_me; check_me()

It finds the running notebook (Jupyter tells the kernel its path), runs the check in a separate
process and relays its rows under the cell as they come; when the notebook is itself being checked
or graded, the call does nothing (environment variable ``EKF_UNDER_CHECKER``), so a check never
recurses.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from ..console import printable
from ..course_files import CHAPTER_RE, REPO
from ..run.flags import flags
from ..run.notebooks import (
    UNDER_CHECKER_ENV,
    NotebookProblem,
    exercise_cells,
    grade_ids,
    identify,
    is_grade,
    outcomes,
    read_notebook,
    releases,
    restore_locked,
)
from .report import MAX_LINES, VERBOSE_HINT, WIDTH, Report, Result, Streamer

__all__ = ["check", "check_me", "main"]


# --- the self-check ---------------------------------------------------------------------------------


def prepare(path, root: Path = REPO) -> tuple:
    """Read the notebook at ``path``, restore its test cells from the release; ``(nb, Result)``
    with the notes filled in. Raises :class:`NotebookProblem` when it cannot be checked at all."""
    path = Path(path).expanduser().resolve()
    nb = read_notebook(path)
    known = releases(root)
    stem = CHAPTER_RE.search(path.stem)
    assignment = identify(nb, known) or (stem.group(0) if stem else None)
    result = Result(path, assignment)
    if stem and assignment and stem.group(0) != assignment and stem.group(0) in known:
        raise NotebookProblem(
            f"{path.name} is named after {stem.group(0)} but holds the exercises of {assignment}: "
            "is it the right file?"
        )
    if assignment in known:
        result.notes += restore_locked(nb, known[assignment])
        result.blocking += foreign_tests(nb, known[assignment])
        result.notes += [
            f"{flag} — grading does not let that change a grade" for flag in flags(nb, known[assignment])
        ]
    else:
        result.notes.append(
            "the course's release was not found: test cells are checked as they are in the file"
        )
    if not grade_ids(nb):
        raise NotebookProblem(
            f"{path.name} has no exercises to check (no nbgrader cells): is it a lesson notebook?"
        )
    return nb, result


def foreign_tests(nb, release) -> list[str]:
    """Take out of the check every test cell of ``nb`` that the lesson (``release``) does not have
    (a cell whose nbgrader metadata was edited to be graded): it is not an exercise, and grading
    fails the whole notebook for it; one problem each, naming the cell."""
    theirs = {c.metadata["nbgrader"]["grade_id"] for c in release.cells if is_grade(c)}
    problems = []
    for index, cell in enumerate(nb.cells, start=1):
        if not is_grade(cell) or cell.metadata["nbgrader"].get("grade_id") in theirs:
            continue
        gid = str(cell.metadata["nbgrader"].get("grade_id", ""))
        gid = gid if len(gid) <= 40 else gid[:39] + "…"
        cell.metadata["nbgrader"]["grade"] = False
        cell.metadata["nbgrader"].pop("points", None)
        problems.append(
            f"cell {index} ({gid}) is marked as a test cell the lesson does not have: grading fails the "
            "notebook for it. Copy your answers into a fresh download of the lesson"
        )
    return problems


def run(nb, result: Result, timeout: int = 60, env: dict | None = None, listener=None) -> Result:
    """Execute ``nb`` (from :func:`prepare`) in a fresh kernel; fill in the exercises and problems."""
    from ..run.executor import SelfCheckExecute, run_problems  # nbconvert: only when a notebook runs

    executor = SelfCheckExecute(timeout=timeout)
    executor.kernel_env = dict(env or {})
    executor.listener = listener
    nb, _ = executor.preprocess(nb, {"metadata": {"path": str(result.path.parent)}})
    result.exercises = outcomes(nb)
    result.problems = run_problems(nb)
    result.timings.update(executor.timings)
    return result


def check(path, timeout: int = 60, root: Path = REPO, env: dict | None = None, listener=None) -> Result:
    """Run the notebook at ``path`` in a fresh kernel and collect the outcome of every exercise.
    Raises :class:`NotebookProblem` when it cannot be run at all."""
    started = time.perf_counter()
    nb, result = prepare(path, root)
    result.timings["prepare"] = time.perf_counter() - started
    return run(nb, result, timeout=timeout, env=env, listener=listener)


def main(
    notebook,
    timeout: int = 60,
    verbose: bool = False,
    max_lines: int = MAX_LINES,
    timings: bool = False,
    hint: str = VERBOSE_HINT,
    stream=None,
    tty: bool | None = None,
    seed: int | None = None,
) -> int:
    """``ekf-course check``: print the table, each row as soon as its test has run; 0 if everything
    passes, 1 if not, 2 if the notebook cannot be checked."""
    stream = stream or sys.stdout
    started = time.perf_counter()
    try:
        nb, result = prepare(notebook)
    except NotebookProblem as exc:
        stream.write(printable(f"cannot check {notebook}: {exc}") + "\n(your file was not changed)\n")
        stream.flush()
        return 2
    result.timings["prepare"] = time.perf_counter() - started
    labels = [label for _, _, label in exercise_cells(nb)]
    report = Report(max([len(label) for label in labels] + [8]), WIDTH, max_lines, verbose, hint)
    streamer = Streamer(nb, report, timeout, stream=stream, tty=tty)
    header, env = report.header(result), {}
    if seed is not None:
        from ..checks.kit import CHECK_SEED_ENV

        env[CHECK_SEED_ENV] = str(seed)
        note = f"  random inputs from seed {seed}, not the notebook's own (grading draws its own hidden ones)"
        header[-1:-1] = [note, ""]
    streamer.write(header)
    with streamer:
        run(nb, result, timeout=timeout, env=env, listener=streamer)
        for e in result.exercises:  # rows the run could not stream (the kernel never started)
            if e.grade_id not in streamer.printed:
                streamer.write(report.row(e))
        lines = report.footer(result)
        if timings:
            lines += [""] + [f"  timing {part}: {seconds:.2f} s" for part, seconds in result.timings.items()]
        streamer.write(lines)
    return 0 if result.passed and result.exercises and not result.blocking else 1


def _running_notebook() -> Path | None:
    """The path of the notebook this kernel runs, if the front end said it."""
    for candidate in (os.environ.get("JPY_SESSION_NAME"), _user_ns().get("__vsc_ipynb_file__")):
        if candidate and candidate.endswith(".ipynb") and Path(candidate).exists():
            return Path(candidate)
    here = sorted(p for p in Path.cwd().glob("*.ipynb") if CHAPTER_RE.match(p.stem))
    return here[0] if len(here) == 1 else None


def _user_ns() -> dict:
    try:
        from IPython import get_ipython

        shell = get_ipython()
        return shell.user_ns if shell is not None else {}
    except ImportError:  # pragma: no cover
        return {}


def check_me(path=None, timeout: int = 60, verbose: bool = False) -> None:
    """Self-check the running notebook (save it first: the file on disk is what is checked). Each
    exercise's row appears under the cell as soon as its test has run, as in a terminal."""
    if os.environ.get(UNDER_CHECKER_ENV):
        print("(check_me skipped: this notebook is being checked or graded right now)")
        return
    target = Path(path) if path else _running_notebook()
    if target is None:
        print(
            "check_me could not tell which notebook this is: pass its path, "
            "e.g. check_me('ch05_ekf_update.ipynb')"
        )
        return
    print(f"Checking {target} as last saved — save first (Ctrl+S) if you changed it since.", flush=True)
    env = {k: v for k, v in os.environ.items() if k != "JPY_SESSION_NAME"}
    env["PYTHONUNBUFFERED"] = "1"
    command = [sys.executable, "-m", "autograder.selfcheck", str(target), "--timeout", str(timeout)]
    command += ["--verbose-hint", "check_me(verbose=True) shows"] + (["--verbose"] if verbose else [])
    # Nothing may reach the notebook's stderr; the check's own output is all on stdout.
    with subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, bufsize=1
    ) as proc:
        for line in proc.stdout:
            print(line, end="", flush=True)
    if proc.returncode not in (0, 1, 2):
        print(
            f"(the check itself stopped with exit status {proc.returncode}: try `ekf-course check {target}`)"
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ekf-course check`` (and ``python -m autograder.selfcheck``)."""
    parser.add_argument("notebook")
    parser.add_argument("--timeout", type=int, default=60, help="seconds per cell (default 60)")
    parser.add_argument(
        "--verbose",
        action="store_true",
        help="show every failure's whole message (by default the diagnosis is always shown in "
        "full, and a long block of numbers after it is folded)",
    )
    parser.add_argument(
        "--max-lines",
        type=int,
        default=MAX_LINES,
        metavar="N",
        help=f"lines of a message shown before the blocks after its diagnosis fold (default {MAX_LINES})",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="N",
        help="draw the checks' random inputs from seed N instead of the notebook's own, to see that a "
        "pass is not luck (grading draws its own hidden inputs)",
    )
    parser.add_argument("--timings", action="store_true", help="also print where the check's time went")
    parser.add_argument("--verbose-hint", default=VERBOSE_HINT, help=argparse.SUPPRESS)


def run_cli(args) -> int:
    return main(
        args.notebook,
        timeout=args.timeout,
        verbose=args.verbose,
        max_lines=args.max_lines,
        timings=args.timings,
        hint=args.verbose_hint,
        seed=args.seed,
    )


def _cli(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m autograder.selfcheck", description="Self-check a notebook."
    )
    add_arguments(parser)
    return run_cli(parser.parse_args(argv))
