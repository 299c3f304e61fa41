"""The learner's self-check: ``ekf-course check ch05_ekf_update.ipynb`` (or ``python -m autograder.selfcheck PATH``).

It runs a notebook in a fresh kernel, with a timeout per cell, and prints one row per exercise:
points earned / possible, pass or fail, and the checker's diagnosis. The learner's file is never
written: the notebook is read, its locked test cells are restored from the course's release
(``lessons/``) when that is found, and the copy in memory is executed with
:class:`autograder.executor.GuardedExecute` (no sandbox: this is the learner's own machine, and the
self-check is a learning aid, not a security boundary). Exit status 0 when every exercise passes, 1
when one fails, 2 when the notebook could not be checked at all (missing file, not a notebook,
another chapter's notebook). Inside a notebook, one line does the same::

    from autograder.selfcheck import check_me; check_me()

It finds the running notebook (Jupyter tells the kernel its path), runs the check in a separate
process and prints the table; when the notebook is itself being checked or graded, the call does
nothing (environment variable ``EKF_UNDER_CHECKER``), so a check never recurses.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .executor import UNDER_CHECKER_ENV, GuardedExecute, run_problems
from .notebooks import (
    CHAPTER_RE,
    REPO,
    Exercise,
    NotebookProblem,
    flags,
    grade_ids,
    identify,
    outcomes,
    read_notebook,
    releases,
    restore_locked,
)

__all__ = ["Result", "check", "check_me", "format_result", "main"]


@dataclass
class Result:
    path: Path
    assignment: str | None
    exercises: list[Exercise] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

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


def check(path, timeout: int = 60, root: Path = REPO, env: dict | None = None) -> Result:
    """Run the notebook at ``path`` in a fresh kernel and collect the outcome of every exercise.
    Raises :class:`NotebookProblem` when it cannot be run at all."""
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
    executor = GuardedExecute(timeout=timeout, interrupt_on_timeout=True, raise_on_iopub_timeout=False)
    executor.kernel_env = dict(env or {})
    executor.kernel_name = "python3"  # the interpreter running this check, which has the course installed
    nb, _ = executor.preprocess(nb, {"metadata": {"path": str(path.parent)}})
    result.exercises = outcomes(nb)
    result.problems = run_problems(nb)
    return result


def _wrap(text: str, width: int, indent: str) -> list[str]:
    import textwrap

    lines = []
    for raw in text.splitlines() or [""]:
        lead = re.match(r"\s*", raw).group(0)
        lines += textwrap.wrap(raw, width, subsequent_indent=lead + "  ", drop_whitespace=True) or [""]
    return [indent + line for line in lines]


def format_result(result: Result, width: int = 100, max_lines: int = 8) -> str:
    saved = time.strftime("%Y-%m-%d %H:%M", time.localtime(result.path.stat().st_mtime))
    out = [f"Self-check of {result.path.name} (as saved at {saved})", ""]
    for note in result.notes:
        out.append(f"  note: {note}")
    for problem in result.problems:
        out.append(f"  problem: {problem}")
    if result.notes or result.problems:
        out.append("")
    w = max([len(e.label) for e in result.exercises] + [8])
    out.append(f"  {'exercise':<{w}}  {'points':>9}  result")
    for e in result.exercises:
        pts = f"{e.points:g} / {e.max_points:g}"
        out.append(f"  {e.label:<{w}}  {pts:>9}  {'pass' if e.passed else 'FAIL'}")
        if not e.passed and e.message:
            body = _wrap(e.message, width - 6, "      ")
            if len(body) > max_lines:
                body = body[:max_lines] + ["      …"]
            out += body
    out.append(f"  {'total':<{w}}  {f'{result.score:g} / {result.max_score:g}':>9}")
    failed = sum(not e.passed for e in result.exercises)
    out.append("")
    if failed:
        out.append(f"{failed} of {len(result.exercises)} exercises need{'s' if failed == 1 else ''} work.")
    else:
        out.append("Every exercise passes. Grading runs the same tests at fresh random inputs too.")
    return "\n".join(out)


def main(notebook, timeout: int = 60) -> int:
    """``ekf-course check``: print the table; 0 if everything passes, 1 if not, 2 if unusable."""
    try:
        result = check(notebook, timeout=timeout)
    except NotebookProblem as exc:
        print(f"cannot check {notebook}: {exc}\n(your file was not changed)", flush=True)
        return 2
    print(format_result(result), flush=True)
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


def check_me(path=None, timeout: int = 60) -> None:
    """Self-check the running notebook (save it first: the file on disk is what is checked)."""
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
    proc = subprocess.run(
        [sys.executable, "-m", "autograder.selfcheck", str(target), "--timeout", str(timeout)],
        capture_output=True,
        text=True,
        env=env,
    )
    print(proc.stdout.rstrip())


def _cli(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m autograder.selfcheck", description="Self-check a notebook."
    )
    parser.add_argument("notebook")
    parser.add_argument("--timeout", type=int, default=60, help="seconds per cell (default 60)")
    args = parser.parse_args(argv)
    return main(args.notebook, timeout=args.timeout)


if __name__ == "__main__":
    sys.exit(_cli())
