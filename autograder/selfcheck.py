"""The learner's self-check: ``ekf-course check ch05_ekf_update.ipynb`` (or ``python -m autograder.selfcheck PATH``).

It runs a notebook in a fresh kernel, with a timeout per cell, and prints one row per exercise:
points earned / possible, pass or fail, and the checker's diagnosis. The learner's file is never
written: the notebook is read, its locked test cells are restored from the course's release
(``lessons/``) when that is found, and the copy in memory is executed with
:class:`autograder.executor.SelfCheckExecute` (no sandbox: this is the learner's own machine, and the
self-check is a learning aid, not a security boundary). Exit status 0 when every exercise passes, 1
when one fails, 2 when the notebook could not be checked at all (missing file, not a notebook,
another chapter's notebook).

While the learner waits (issue 13 §6): the header and notes are printed before the kernel starts,
each exercise's row as soon as its test cell has run (:class:`Streamer`, told by the executor), and
a "still running" line while a cell runs longer than :data:`PROGRESS_AFTER` seconds — on a terminal
one line rewritten in place and erased before the next row, elsewhere (a pipe, a log, ``check_me``)
a plain line every :data:`PROGRESS_AFTER` seconds, because ``\r`` in a log file is noise.

A failure's message is never cut (issue 13 §2): by the checks' convention its first paragraph (the
text before the first blank line) says what is wrong and the likely cause, and is always shown
whole; the paragraphs after it (numbers, a table) are shown while the message stays within
``--max-lines`` (:data:`MAX_LINES`), and one that does not fit is folded into a line that says how
many lines it holds and that ``--verbose`` shows them (:func:`message_lines`). A message without a
blank line is all diagnosis: it is shown whole, however long.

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
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .notebooks import (
    CHAPTER_RE,
    REPO,
    UNDER_CHECKER_ENV,
    Exercise,
    NotebookProblem,
    exercise_cells,
    flags,
    grade_ids,
    identify,
    outcome,
    outcomes,
    read_notebook,
    releases,
    restore_locked,
)

__all__ = ["Result", "check", "check_me", "format_result", "main", "message_lines"]


@dataclass
class Result:
    path: Path
    assignment: str | None
    exercises: list[Exercise] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    #: Seconds by part (``prepare``, and :attr:`autograder.executor.SelfCheckExecute.timings`).
    timings: dict = field(default_factory=dict)

    @property
    def score(self) -> float:
        return sum(e.points for e in self.exercises)

    @property
    def max_score(self) -> float:
        return sum(e.max_points for e in self.exercises)

    @property
    def passed(self) -> bool:
        return all(e.passed for e in self.exercises)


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


def run(nb, result: Result, timeout: int = 60, env: dict | None = None, listener=None) -> Result:
    """Execute ``nb`` (from :func:`prepare`) in a fresh kernel; fill in the exercises and problems."""
    from .executor import SelfCheckExecute, run_problems  # nbconvert: only when a notebook runs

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


# --- the report ---------------------------------------------------------------------------------------

#: Lines of a failure's message shown in full without ``--verbose``: the diagnosis (the first
#: paragraph) always, whatever its length, then the other paragraphs as long as they fit.
MAX_LINES = 12
WIDTH = 100
VERBOSE_HINT = "`ekf-course check --verbose NOTEBOOK` shows"


def _wrap(text: str, width: int, indent: str) -> list[str]:
    import textwrap

    lines = []
    for raw in text.splitlines() or [""]:
        lead = re.match(r"\s*", raw).group(0)
        lines += textwrap.wrap(raw, width, subsequent_indent=lead + "  ", drop_whitespace=True) or [""]
    return [indent + line for line in lines]


def message_lines(
    message: str,
    width: int = WIDTH - 6,
    indent: str = "      ",
    max_lines: int = MAX_LINES,
    verbose: bool = False,
    hint: str = VERBOSE_HINT,
) -> list[str]:
    """A failure's message, wrapped, for the report. By the checks' convention the first paragraph
    (the text before the first blank line) says what is wrong and the likely cause: it is always
    shown in full. The paragraphs after it (numbers, inputs, a table) are shown whole while the
    message stays within ``max_lines``; one that does not fit is folded into a line that says how
    many lines it has and how to see them. ``verbose`` shows everything."""
    paragraphs = [p for p in re.split(r"\n[ \t]*\n", message.strip("\n")) if p.strip()] or [""]
    out = _wrap(paragraphs[0], width, indent)
    for paragraph in paragraphs[1:]:
        body = _wrap(paragraph, width, indent)
        if verbose or len(out) + 1 + len(body) <= max_lines:
            out += [""] + body
        else:
            what = "line" if len(body) == 1 else "lines"
            out.append(f"{indent}[{len(body)} more {what} of detail folded: {hint} them]")
    return out


@dataclass
class Report:
    """How the report is laid out (the same for the whole table and a streamed row)."""

    label_width: int = 8
    width: int = WIDTH
    max_lines: int = MAX_LINES
    verbose: bool = False
    hint: str = VERBOSE_HINT

    def header(self, result: Result) -> list[str]:
        saved = time.strftime("%Y-%m-%d %H:%M", time.localtime(result.path.stat().st_mtime))
        out = [f"Self-check of {result.path.name} (as saved at {saved})", ""]
        out += [f"  note: {note}" for note in result.notes]
        if result.notes:
            out.append("")
        out.append(f"  {'exercise':<{self.label_width}}  {'points':>9}  result")
        return out

    def row(self, e: Exercise) -> list[str]:
        pts = f"{e.points:g} / {e.max_points:g}"
        out = [f"  {e.label:<{self.label_width}}  {pts:>9}  {'pass' if e.passed else 'FAIL'}"]
        if not e.passed and e.message:
            out += message_lines(e.message, self.width - 6, "      ", self.max_lines, self.verbose, self.hint)
        return out

    def footer(self, result: Result) -> list[str]:
        out = [f"  {'total':<{self.label_width}}  {f'{result.score:g} / {result.max_score:g}':>9}"]
        if result.problems:
            out.append("")
        out += [f"  problem: {problem}" for problem in result.problems]
        failed = sum(not e.passed for e in result.exercises)
        out.append("")
        if failed:
            out.append(
                f"{failed} of {len(result.exercises)} exercises need{'s' if failed == 1 else ''} work."
            )
        else:
            out.append("Every exercise passes. Grading runs the same tests at fresh random inputs too.")
        return out


def format_result(
    result: Result, width: int = WIDTH, max_lines: int = MAX_LINES, verbose: bool = False
) -> str:
    """The whole report of a finished check, as :func:`main` streams it."""
    w = max([len(e.label) for e in result.exercises] + [8])
    report = Report(w, width, max_lines, verbose)
    out = report.header(result)
    for e in result.exercises:
        out += report.row(e)
    return "\n".join(out + report.footer(result))


# --- while the learner waits ---------------------------------------------------------------------------

#: Seconds a cell runs before the first "still running" line, and between two such lines on a
#: pipe (a log, ``check_me`` in a notebook). On a terminal the line is rewritten in place every
#: second instead.
PROGRESS_AFTER = 5
PROGRESS_EVERY_TTY = 1


class Streamer:
    """Prints each exercise's row as soon as its test cell has run, and a progress line while a
    cell runs longer than :data:`PROGRESS_AFTER` seconds.

    On a terminal the progress line is one line rewritten in place (``\r``) and erased before the
    next row; anywhere else (a pipe, a file, ``check_me``'s notebook output) it is a plain line
    every :data:`PROGRESS_AFTER` seconds, which a log keeps readable. Both name the cell and how
    long it may still run before the timeout interrupts it. (An
    :class:`autograder.executor.Listener`.)"""

    def __init__(
        self,
        nb,
        report: Report,
        timeout: int,
        stream=None,
        tty: bool | None = None,
        after: float = PROGRESS_AFTER,
    ):
        self.nb, self.report, self.timeout = nb, report, timeout
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty() if tty is None else tty
        self.after = after
        self.rows = {index: gid for index, gid, _ in exercise_cells(nb)}
        self.printed: set[str] = set()
        self._lock = threading.Lock()
        self._current: tuple[str, float] | None = None
        self._shown = False  # a progress line is on the terminal
        self._last = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, name="selfcheck-progress", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        with self._lock:
            self._erase()

    def write(self, lines: list[str]) -> None:
        with self._lock:
            self._erase()
            self.stream.write("".join(line + "\n" for line in lines))
            self.stream.flush()

    # Listener
    def cell_started(self, index, cell):
        with self._lock:
            self._current = (_cell_name(index, cell), time.monotonic())
            self._last = 0.0

    def cell_done(self, index, cell):
        with self._lock:
            self._current = None
            self._erase()  # a finished cell is no longer "still running"
            self.stream.flush()
        if index in self.rows:
            exercise = outcome(self.nb, index)
            self.printed.add(exercise.grade_id)
            self.write(self.report.row(exercise))

    # the progress line
    def _tick(self):
        every = PROGRESS_EVERY_TTY if self.tty else self.after
        while not self._stop.wait(min(every, 0.5)):
            with self._lock:
                if self._current is None:
                    continue
                name, since = self._current
                elapsed = time.monotonic() - since
                if elapsed < self.after or elapsed - self._last < every:
                    continue
                self._last = elapsed
                text = f"  … still running {name} ({elapsed:.0f} s; the timeout stops it at {self.timeout} s)"
                if self.tty:
                    self.stream.write("\r" + text + "\x1b[K")
                    self._shown = True
                else:
                    self.stream.write(text + "\n")
                self.stream.flush()

    def _erase(self):
        if self._shown:
            self.stream.write("\r\x1b[K")
            self._shown = False


def _cell_name(index: int, cell) -> str:
    gid = cell.metadata.get("nbgrader", {}).get("grade_id")
    if gid:
        return gid
    code = next(
        (
            line.strip()
            for line in cell.source.splitlines()
            if line.strip() and not line.strip().startswith("#")
        ),
        "",
    )
    return f"cell {index + 1}" + (f" ({code[:40]}{'…' if len(code) > 40 else ''})" if code else "")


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
        stream.write(f"cannot check {notebook}: {exc}\n(your file was not changed)\n")
        stream.flush()
        return 2
    result.timings["prepare"] = time.perf_counter() - started
    labels = [label for _, _, label in exercise_cells(nb)]
    report = Report(max([len(label) for label in labels] + [8]), WIDTH, max_lines, verbose, hint)
    streamer = Streamer(nb, report, timeout, stream=stream, tty=tty)
    header, env = report.header(result), {}
    if seed is not None:
        from .checks.kit import CHECK_SEED_ENV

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
    return 0 if result.passed and result.exercises else 1


def _running_notebook() -> Path | None:
    """The path of the notebook this kernel runs, if the front end said it."""
    for candidate in (os.environ.get("JPY_SESSION_NAME"), _user_ns().get("__vsc_ipynb_file__")):
        if candidate and candidate.endswith(".ipynb") and Path(candidate).exists():
            return Path(candidate)
    here = sorted(p for p in Path.cwd().glob("ch[0-9][0-9]_*.ipynb"))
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


if __name__ == "__main__":
    sys.exit(_cli())
