"""What the self-check prints: the result of a check, its table, and its rows as they come.

A failure's message is never cut: by the checks' convention its first paragraph (the text before
the first blank line) says what is wrong and the likely cause, and is always shown whole; the
paragraphs after it (numbers, a table) are shown while the message stays within ``--max-lines``
(:data:`MAX_LINES`), and one that does not fit is folded into a line that says how many lines it
holds and that ``--verbose`` shows them (:func:`message_lines`). A message without a blank line is
all diagnosis: it is shown whole, however long.

While the learner waits, :class:`Streamer` prints each exercise's row as soon as its test cell has
run, and a "still running" line while a cell runs longer than :data:`PROGRESS_AFTER` seconds: on a
terminal one line rewritten in place and erased before the next row, elsewhere (a pipe, a log,
``check_me``) a plain line every :data:`PROGRESS_AFTER` seconds, because ``\\r`` in a log file is
noise.
"""

from __future__ import annotations

import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..console import ERASE_LINE, Heartbeat, printable, wrap
from ..run.notebooks import Exercise, exercise_cells, outcome


@dataclass
class Result:
    path: Path
    assignment: str | None
    exercises: list[Exercise] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    #: What grading fails the whole notebook for (a test cell the lesson does not have).
    blocking: list[str] = field(default_factory=list)
    #: Seconds by part (``prepare``, and :attr:`autograder.run.executor.SelfCheckExecute.timings`).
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


# --- the table -----------------------------------------------------------------------------------------

#: Lines of a failure's message shown in full without ``--verbose``: the diagnosis (the first
#: paragraph) always, whatever its length, then the other paragraphs as long as they fit.
MAX_LINES = 12
WIDTH = 100
VERBOSE_HINT = "`ekf-course check --verbose NOTEBOOK` shows"


def _wrap(text: str, width: int, indent: str) -> list[str]:
    return [indent + line for line in wrap(text, width)]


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
        if result.problems or result.blocking:
            out.append("")
        out += [f"  problem: {problem}" for problem in [*result.blocking, *result.problems]]
        failed = sum(not e.passed for e in result.exercises)
        out.append("")
        if failed:
            out.append(
                f"{failed} of {len(result.exercises)} exercises need{'s' if failed == 1 else ''} work."
            )
        elif result.blocking:
            out.append("Every exercise passes here, but grading fails this notebook: see the problem above.")
        else:
            out.append("Every exercise passes. Grading runs the same tests at fresh random inputs too.")
        return out


def format_result(
    result: Result, width: int = WIDTH, max_lines: int = MAX_LINES, verbose: bool = False
) -> str:
    """The whole report of a finished check, as :func:`autograder.selfcheck.main` streams it."""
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
    cell runs longer than :data:`PROGRESS_AFTER` seconds (a :class:`autograder.console.Heartbeat`).

    On a terminal the progress line is one line rewritten in place (``\\r``) and erased before the
    next row; anywhere else (a pipe, a file, ``check_me``'s notebook output) it is a plain line
    every :data:`PROGRESS_AFTER` seconds, which a log keeps readable. Both name the cell and how
    long it may still run before the timeout interrupts it. (An
    :class:`autograder.run.executor.Listener`.)"""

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
        self.rows = {index: gid for index, gid, _ in exercise_cells(nb)}
        self.printed: set[str] = set()
        self.heartbeat = Heartbeat(self._still_running, after, PROGRESS_EVERY_TTY if self.tty else after)
        self._lock = self.heartbeat.lock
        self._cell = ""  # the name of the cell running
        self._shown = False  # a progress line is on the terminal

    def __enter__(self):
        self.heartbeat.__enter__()
        return self

    def __exit__(self, *exc):
        self.heartbeat.__exit__(*exc)
        with self._lock:
            self._erase()

    def write(self, lines: list[str]) -> None:
        with self._lock:
            self._erase()
            self.stream.write("".join(printable(line) + "\n" for line in lines))
            self.stream.flush()

    # Listener
    def cell_started(self, index, cell):
        with self._lock:
            self._cell = _cell_name(index, cell)
            self.heartbeat.restart()

    def cell_done(self, index, cell):
        with self._lock:
            self.heartbeat.stop()
            self._erase()  # a finished cell is no longer "still running"
            self.stream.flush()
        if index in self.rows:
            exercise = outcome(self.nb, index)
            self.printed.add(exercise.grade_id)
            self.write(self.report.row(exercise))

    def _still_running(self, elapsed: float) -> None:
        text = printable(
            f"  … still running {self._cell} ({elapsed:.0f} s; the timeout stops it at {self.timeout} s)"
        )
        if self.tty:
            self.stream.write("\r" + text + ERASE_LINE)
            self._shown = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def _erase(self):
        if self._shown:
            self.stream.write("\r" + ERASE_LINE)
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
