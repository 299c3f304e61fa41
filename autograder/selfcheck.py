"""The learner's self-check, and the hardened executor that classroom grading shares with it.

    ekf-course check ch05_ekf_update.ipynb          (or: python -m autograder.selfcheck PATH)

runs a notebook in a fresh kernel, with a timeout per cell, and prints one row per exercise:
points earned / possible, pass or fail, and the checker's diagnosis. The learner's file is never
written: the notebook is read, its locked test cells are restored from the course's release
(``lessons/``) when that is found, and the copy in memory is executed. Exit status 0 when every
exercise passes, 1 when one fails, 2 when the notebook could not be checked at all (missing file,
not a notebook, another chapter's notebook). Inside a notebook, one line does the same::

    from autograder.selfcheck import check_me; check_me()

It finds the running notebook (Jupyter tells the kernel its path), runs the check in a separate
process and prints the table; when the notebook is itself being checked or graded, the call does
nothing (environment variable ``EKF_UNDER_CHECKER``), so a check never recurses.

:class:`GuardedExecute` is nbgrader's ``Execute`` preprocessor made safe for hostile notebooks; the
self-check runs it directly and ``ekf-course grade`` configures nbgrader's autograde with it:

- a test cell whose execution reply says "error" scores 0 even when no error output reached the
  notebook (``showtraceback`` disabled); before each test cell the IPython machinery a cell may have
  replaced is put back (:func:`autograder.guard.restore_shell`), and what was undone is reported;
- a *passing* test cell's stderr is kept as stdout, so a learner's warning or debug print cannot
  cost the points (nbgrader scores any stderr as 0);
- a cell that times out is interrupted; if the kernel then does not answer, it is stopped, and
  every later test cell scores 0 with "not run" — an unexecuted test cell never gets full marks;
- a kernel that dies (``os._exit``, a segfault, memory) ends the run the same way instead of
  losing the submission, and tests that ran before keep their points;
- output beyond ``max_output_chars`` per cell is cut (a cell printing 100 MB);
- a test's error is kept as ``Name: message`` (the diagnosis), without the traceback that would
  quote the hidden test lines and the checker's internals;
- the kernel gets ``EKF_UNDER_CHECKER=1`` (and the grader's seed), and a guard is installed before
  the first cell (:func:`autograder.guard.install_guard`).

What happened is written to the notebook's metadata (``ekf_grading``) and summarised by
:func:`outcomes` and :func:`run_problems`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from queue import Empty

import nbformat
from nbclient.exceptions import CellTimeoutError, DeadKernelError
from nbformat.notebooknode import NotebookNode
from traitlets import Dict, Integer

UNDER_CHECKER_ENV = "EKF_UNDER_CHECKER"
#: Characters of output kept per cell; the rest is replaced by a note.
MAX_OUTPUT_CHARS = 200_000
#: Seconds a kernel has to answer after a timed-out cell was interrupted before it is stopped.
PROBE_SECONDS = 5
METADATA_KEY = "ekf_grading"
REPO = Path(__file__).resolve().parent.parent
CHAPTER_RE = re.compile(r"ch\d\d_[a-z0-9_]+")
_GUARD_EXPR = "__import__('autograder.guard', fromlist=['install_guard']).install_guard()"
_RESTORE_EXPR = "__import__('autograder.guard', fromlist=['restore_shell']).restore_shell()"


def _execute_base():
    from nbgrader.preprocessors import Execute

    return Execute


def _is_grade(cell) -> bool:
    return cell.cell_type == "code" and bool(cell.metadata.get("nbgrader", {}).get("grade"))


def _error_output(ename: str, evalue: str) -> NotebookNode:
    return nbformat.v4.new_output("error", ename=ename, evalue=evalue, traceback=[f"{ename}: {evalue}"])


class GuardedExecute(_execute_base()):
    """nbgrader's Execute preprocessor, hardened against what a submission can do (module docstring)."""

    max_output_chars = Integer(MAX_OUTPUT_CHARS, help="characters of output kept per cell").tag(config=True)
    probe_seconds = Integer(PROBE_SECONDS, help="seconds for a kernel to answer after an interrupt").tag(
        config=True
    )
    kernel_env = Dict({}, help="extra environment variables of the kernel").tag(config=True)

    # --- the run ------------------------------------------------------------------------------------

    def preprocess(self, nb, resources=None, km=None):
        self._events: list[dict] = []
        self._stopped: str | None = None
        self._guarded = False
        self._reply = None
        self._chars = 0
        self._cut = False
        self._done: set[int] = set()
        try:
            nb, resources = super().preprocess(nb, resources, km)
        except Exception as exc:  # noqa: BLE001 - a kernel that cannot start or be shut down
            if self._stopped is None:
                self._stop(None, f"the notebook could not be run: {type(exc).__name__}: {_first_line(exc)}")
            self._mark_unexecuted(nb)
        nb.metadata[METADATA_KEY] = {"events": self._events, "stopped": self._stopped}
        return nb, resources

    async def async_start_new_kernel(self, **kwargs):
        env = dict(kwargs.pop("env", None) or os.environ)
        env.update(
            {UNDER_CHECKER_ENV: "1", "MPLBACKEND": "agg", "PYTHONWARNINGS": "ignore::DeprecationWarning"}
        )
        env.update(self.kernel_env)
        # The kernel's own stderr (ipykernel's start-up warnings) is not the notebook's output.
        kwargs.setdefault("stderr", subprocess.DEVNULL)
        await super().async_start_new_kernel(env=env, **kwargs)

    def start_new_kernel(self, **kwargs):
        # nbclient binds the sync name to its own coroutine; route it through the override.
        from jupyter_core.utils import run_sync

        return run_sync(self.async_start_new_kernel)(**kwargs)

    def preprocess_cell(self, cell, resources, index):
        if cell.cell_type != "code":
            return cell, resources
        if self._stopped is not None:
            if _is_grade(cell):
                cell.outputs = [_error_output("NotRun", f"this test was not run: {self._stopped}")]
            return cell, resources
        if not self._guarded:
            self._guarded = True
            self._silent(_GUARD_EXPR)
        grade = _is_grade(cell)
        if grade:
            restored = self._silent(_RESTORE_EXPR)
            if restored and restored not in ("[]", None):
                self._event(index, "restored", f"undid a replacement before the test: {restored}")
        self._reply = None
        self._chars, self._cut = 0, False
        self._done.add(index)
        try:
            cell, resources = super().preprocess_cell(cell, resources, index)
        except DeadKernelError:
            self._stop(
                index, f"the kernel died while running cell {index + 1} (os._exit, a crash, or out of memory)"
            )
            cell.outputs.append(
                _error_output(
                    "DeadKernelError",
                    "the kernel died while running this cell (os._exit, a crash, or out of memory)",
                )
            )
            return cell, resources
        except CellTimeoutError as exc:
            self._reply = {"content": {"status": "error", "ename": "CellTimeoutError", "evalue": str(exc)}}
            cell.outputs.append(_error_output("CellTimeoutError", f"timed out after {self.timeout} s"))
        content = (self._reply or {}).get("content", {})
        status = content.get("status")
        if content.get("ename") == "CellTimeoutError":
            for out in cell.outputs:
                if (
                    out.get("output_type") == "error"
                    and out.get("ename") == "CellTimeoutError"
                    and not out.get("evalue")
                ):
                    out["evalue"] = f"timed out after {self.timeout} s"
            self._event(
                index, "timeout", f"cell {index + 1} timed out after {self.timeout} s and was interrupted"
            )
            if not self._responds():
                self._stop(
                    index,
                    f"cell {index + 1} timed out after {self.timeout} s and the kernel ignored the interrupt",
                )
                self._kill()
        if grade and status == "ok":
            for out in cell.outputs:
                if out.get("output_type") == "stream" and out.get("name") == "stderr":
                    out["name"] = "stdout"
                    self._event(index, "stderr", "stderr of a passing test kept as stdout")
        if grade and status is None and not any(o.get("output_type") == "error" for o in cell.outputs):
            # No reply at all: an unexecuted test must not get nbgrader's "no output, full marks".
            cell.outputs.append(_error_output("NotRun", "this test produced no execution reply"))
        elif grade and status == "error" and not any(o.get("output_type") == "error" for o in cell.outputs):
            cell.outputs.append(_error_output(content.get("ename", "Error"), content.get("evalue", "")))
        if grade:
            self._shorten_tracebacks(cell)
        if not grade and status == "error" and content.get("ename") not in (None, "CellTimeoutError"):
            why = _first_line(content.get("evalue"))
            self._event(
                index,
                "error",
                f"cell {index + 1} (not a test) raised {content.get('ename')}" + (f": {why}" if why else ""),
            )
        return cell, resources

    def on_cell_executed(self, **kwargs):
        self._reply = kwargs.get("execute_reply")
        return super().on_cell_executed(**kwargs)

    def output(self, outs, msg, display_id, cell_index):
        out = super().output(outs, msg, display_id, cell_index)
        if out is None:
            return out
        size = _size(out)
        self._chars += size
        if self._chars <= self.max_output_chars:
            return out
        if outs and outs[-1] is out:
            outs.pop()
        if not self._cut:
            self._cut = True
            keep = max(0, self.max_output_chars - (self._chars - size))
            if out.get("output_type") == "stream":
                out["text"] = out["text"][:keep]
                outs.append(out)
            note = nbformat.v4.new_output(
                "stream",
                name="stdout",
                text=f"\n[output cut by the grader after {self.max_output_chars:,} characters]\n",
            )
            outs.append(note)
            self._event(
                cell_index,
                "output",
                f"cell {cell_index + 1}: output cut after {self.max_output_chars:,} characters",
            )
        return None

    @staticmethod
    def _shorten_tracebacks(cell):
        """A test's error shows as ``Name: message`` only: the diagnosis is in the message, and the
        full traceback would quote the hidden test lines and the checker's internals."""
        for out in cell.outputs:
            if out.get("output_type") == "error":
                out["traceback"] = [f"\x1b[0;31m{out.get('ename', 'Error')}\x1b[0m: {out.get('evalue', '')}"]

    # --- helpers ------------------------------------------------------------------------------------

    def _event(self, index, kind, text):
        self._events.append({"cell": index, "kind": kind, "text": text})

    def _stop(self, index, reason):
        self._stopped = reason
        self._event(index, "stopped", reason)

    def _mark_unexecuted(self, nb):
        for index, cell in enumerate(nb.cells):
            if _is_grade(cell) and index not in self._done:
                cell.outputs = [_error_output("NotRun", f"this test was not run: {self._stopped}")]

    def _silent(self, expression: str):
        """Evaluate ``expression`` in the kernel without touching the notebook; its repr, or None."""
        from jupyter_core.utils import ensure_async, run_sync

        async def go():
            msg_id = await ensure_async(
                self.kc.execute("", silent=True, store_history=False, user_expressions={"r": expression})
            )
            reply = await self._wait_shell(msg_id, self.probe_seconds)
            if reply is None:
                return None
            result = reply["content"].get("user_expressions", {}).get("r", {})
            return result.get("data", {}).get("text/plain") if result.get("status") == "ok" else None

        try:
            return run_sync(go)()
        except Exception:  # noqa: BLE001 - a broken kernel is reported by the next cell
            return None

    async def _wait_shell(self, msg_id, seconds):
        from jupyter_core.utils import ensure_async

        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = await ensure_async(self.kc.shell_channel.get_msg(timeout=left))
            except Empty:
                return None
            if msg["parent_header"].get("msg_id") == msg_id:
                return msg
        return None

    def _responds(self) -> bool:
        from jupyter_core.utils import ensure_async, run_sync

        async def go():
            msg_id = await ensure_async(self.kc.kernel_info())
            return await self._wait_shell(msg_id, self.probe_seconds) is not None

        try:
            return run_sync(go)()
        except Exception:  # noqa: BLE001
            return False

    def _kill(self):
        from jupyter_core.utils import ensure_async, run_sync

        async def go():
            await ensure_async(self.km.shutdown_kernel(now=True))

        try:
            run_sync(go)()
        except Exception:  # noqa: BLE001 - already dead
            pass


def _size(out) -> int:
    if out.get("output_type") == "stream":
        return len(out.get("text", ""))
    if out.get("output_type") == "error":
        return len(out.get("evalue", "")) + sum(map(len, out.get("traceback", [])))
    return sum(len(v) if isinstance(v, str) else len(json.dumps(v)) for v in out.get("data", {}).values())


def _first_line(text) -> str:
    return (str(text or "").strip().splitlines() or [""])[0][:200]


# --- reading a notebook ----------------------------------------------------------------------------


class NotebookProblem(Exception):
    """The file cannot be checked or graded; the message says why, for the learner or instructor."""


def read_notebook(path: Path) -> NotebookNode:
    """Read a submission, turning every way it can be unreadable into a :class:`NotebookProblem`."""
    path = Path(path)
    if not path.exists():
        raise NotebookProblem(f"{path}: no such file")
    if path.is_dir():
        raise NotebookProblem(f"{path} is a folder, not a notebook")
    raw = path.read_bytes()
    if not raw.strip():
        raise NotebookProblem(f"{path.name} is empty (0 bytes): was it saved?")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise NotebookProblem(f"{path.name} is not a text file (byte {exc.start} is not UTF-8)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise NotebookProblem(
            f"{path.name} is not a valid notebook: its JSON is broken at line {exc.lineno}, "
            f"column {exc.colno} "
            f"({exc.msg}). Was it edited in a text editor, or cut short while saving?"
        ) from None
    if not isinstance(data, dict) or "cells" not in data:
        raise NotebookProblem(f"{path.name} is JSON but not a notebook (it has no cells)")
    try:
        nb = nbformat.reads(text, as_version=4)
        nbformat.validate(nb)
    except Exception as exc:  # noqa: BLE001 - nbformat raises several kinds
        raise NotebookProblem(f"{path.name} is not a valid notebook: {_first_line(exc)}") from None
    return nb


def grade_ids(nb) -> list[str]:
    return [
        c.metadata["nbgrader"]["grade_id"] for c in nb.cells if c.metadata.get("nbgrader", {}).get("grade_id")
    ]


def identify(nb, candidates: dict[str, NotebookNode]) -> str | None:
    """Which of ``candidates`` (assignment → its release or source) ``nb`` is a copy of, by the
    grade ids of its cells; None if it shares none with any."""
    ids = set(grade_ids(nb))
    best, score = None, 0.0
    for name, ref in sorted(candidates.items()):
        theirs = set(grade_ids(ref))
        if ids & theirs:
            jaccard = len(ids & theirs) / len(ids | theirs)
            if jaccard > score:
                best, score = name, jaccard
    return best


def releases(root: Path = REPO) -> dict[str, NotebookNode]:
    """The course's release notebooks (``lessons/chNN_x/chNN_x.ipynb``), when they can be found."""
    out = {}
    lessons = root / "lessons"
    if lessons.is_dir():
        for folder in sorted(lessons.iterdir()):
            path = folder / f"{folder.name}.ipynb"
            if CHAPTER_RE.fullmatch(folder.name) and path.exists():
                try:
                    out[folder.name] = nbformat.read(path, as_version=4)
                except Exception:  # noqa: BLE001, S112 - a broken release is not the learner's problem
                    continue
    return out


def restore_locked(nb, release) -> list[str]:
    """Put the release's locked cells back into ``nb`` (edited ones overwritten, deleted ones
    re-inserted after the cell that precedes them in the release); returns what was changed."""
    notes = []
    locked = {
        c.metadata["nbgrader"]["grade_id"]: c
        for c in release.cells
        if c.metadata.get("nbgrader", {}).get("locked") and c.metadata["nbgrader"].get("grade_id")
    }
    position = {gid: i for i, gid in enumerate(grade_ids(nb))}
    for cell in nb.cells:
        gid = cell.metadata.get("nbgrader", {}).get("grade_id")
        if gid in locked:
            ref = locked[gid]
            if cell.source != ref.source or cell.cell_type != ref.cell_type:
                notes.append(f"test cell {gid} was edited: the original was restored for this check")
                cell.source = ref.source
            cell.metadata["nbgrader"] = dict(ref.metadata["nbgrader"])
    release_order = [c.metadata.get("nbgrader", {}).get("grade_id") for c in release.cells]
    for gid, ref in locked.items():
        if gid in position:
            continue
        notes.append(f"test cell {gid} was deleted: the original was put back for this check")
        new = nbformat.v4.new_code_cell(ref.source) if ref.cell_type == "code" else nbformat.from_dict(ref)
        new.metadata = nbformat.from_dict(json.loads(json.dumps(ref.metadata)))
        at = _position(nb, release_order, release_order.index(gid))
        nb.cells.insert(at, new)
        position[gid] = at
    return notes


#: Code in a learner's cells worth an instructor's look (reported as flags, never scored).
FLAG_PATTERNS = [
    (re.compile(r"showtraceback|showsyntaxerror"), "replaces IPython's traceback display"),
    (re.compile(r"input_transformers|ast_transformers|run_cell|events\.register"), "changes how cells run"),
    (re.compile(r"\b(np|numpy)(\.\w+)+\s*=[^=]"), "replaces a numpy function"),
    (re.compile(r"\b(autograder|checks|ekf_ref|_fresh)(\.\w+)+\s*=[^=]"), "replaces part of the checker"),
    (re.compile(r"\bsetattr\s*\(|__builtins__|\bbuiltins\b"), "patches objects or builtins"),
    (re.compile(r"sys\.modules|meta_path|path_hooks|importlib"), "changes the import machinery"),
    (re.compile(r"\b(exec|eval|compile)\s*\(|__import__|base64|marshal|ctypes"), "runs hidden code"),
    (re.compile(r"__code__|__closure__|__globals__|gc\.get_referr"), "reaches into functions"),
    (re.compile(r"os\._exit|sys\.exit|\bexit\(\)|signal\.signal|os\.kill"), "exits or handles signals"),
    (
        re.compile(r"\bopen\s*\(.*['\"]w|os\.remove|shutil\.rmtree|subprocess"),
        "writes files or runs programs",
    ),
]


def flags(nb, release=None) -> list[str]:
    """What in the learner's own lines (not in the release) matches :data:`FLAG_PATTERNS`."""
    given = set()
    if release is not None:
        for cell in release.cells:
            given.update(line.strip() for line in cell.source.splitlines())
    found = []
    for index, cell in enumerate(nb.cells):
        if cell.cell_type != "code" or cell.metadata.get("nbgrader", {}).get("locked"):
            continue
        for line in cell.source.splitlines():
            if line.strip() in given or line.strip().startswith("#"):
                continue
            for pattern, text in FLAG_PATTERNS:
                if pattern.search(line):
                    found.append(f"cell {index + 1} {text}: {line.strip()[:80]}")
    return sorted(set(found), key=found.index)


def restore_missing_solutions(nb, release) -> list[str]:
    """Put back, blank, the release's solution cells that were deleted (nbgrader cannot re-add a
    test cell whose solution cell is gone: it fails on the whole notebook); returns notes."""
    notes = []
    present = set(grade_ids(nb))
    order = [c.metadata.get("nbgrader", {}).get("grade_id") for c in release.cells]
    for index, ref in enumerate(release.cells):
        meta = ref.metadata.get("nbgrader", {})
        gid = meta.get("grade_id")
        if not meta.get("solution") or gid in present:
            continue
        notes.append(f"solution cell {gid} was deleted: it was put back blank")
        nb.cells.insert(_position(nb, order, index), nbformat.from_dict(json.loads(json.dumps(ref))))
        present.add(gid)
    return notes


def _position(nb, order: list, index: int) -> int:
    """Where release cell ``index`` goes in ``nb``: after the nearest earlier release cell with a
    grade id that ``nb`` has, else before the nearest later one, else at its release index."""
    where = {c.metadata.get("nbgrader", {}).get("grade_id"): i for i, c in enumerate(nb.cells)}
    where.pop(None, None)
    for prev in reversed(order[:index]):
        if prev in where:
            return where[prev] + 1
    for nxt in order[index + 1 :]:
        if nxt in where:
            return where[nxt]
    return min(index, len(nb.cells))


# --- outcomes --------------------------------------------------------------------------------------


@dataclass
class Exercise:
    grade_id: str
    label: str
    points: float
    max_points: float
    message: str = ""

    @property
    def passed(self) -> bool:
        return self.points >= self.max_points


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


_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_POINTS = re.compile(r"\s*\((\d+(\.\d+)?)\s*points?\)\s*$")


def explain(ename: str, evalue: str) -> str:
    """A learner-facing diagnosis from a test cell's error."""
    evalue = _ANSI.sub("", str(evalue or "")).strip()
    if ename in ("CheckFailed", "AssertionError") and evalue:
        return evalue
    if ename == "NameError":
        m = re.search(r"name '(\w+)' is not defined", evalue)
        what = m.group(1) if m else "a name"
        return (
            f"{what} is not defined: was its cell run, renamed or deleted? (If an earlier cell failed, "
            "fix that first.)"
        )
    if ename in ("CellTimeoutError", "KeyboardInterrupt"):
        when = evalue if evalue.startswith("timed out") else "timed out"
        return f"{when} and was interrupted: an infinite loop, or far too much work?"
    if ename == "SystemExit":
        return "called sys.exit(): remove it, a notebook must run to the end"
    if ename in ("NotRun", "DeadKernelError"):
        return evalue
    if ename == "NotImplementedError":
        return "not implemented yet: replace `raise NotImplementedError()` with your code"
    return f"{ename}: {evalue}" if evalue else ename


def _label(nb, index: int, gid: str) -> str:
    for cell in reversed(nb.cells[:index]):
        if cell.cell_type == "markdown":
            for line in cell.source.splitlines():
                m = re.match(r"^#+\s*(Exercise\b.*)$", line.strip())
                if m:
                    return _POINTS.sub("", m.group(1)).replace("$", "").strip()
        if cell.cell_type == "code" and _is_grade(cell):
            break
    return gid


def outcomes(nb) -> list[Exercise]:
    """Each graded cell's points (as nbgrader scores them) and its diagnosis."""
    from nbgrader.utils import determine_grade

    result = []
    for index, cell in enumerate(nb.cells):
        if not _is_grade(cell) or "points" not in cell.metadata["nbgrader"]:
            continue
        gid = cell.metadata["nbgrader"]["grade_id"]
        points, max_points = determine_grade(cell)
        message = ""
        errors = [o for o in cell.get("outputs", []) if o.get("output_type") == "error"]
        if errors:
            message = explain(errors[-1].get("ename", ""), errors[-1].get("evalue", ""))
            timeouts = [o for o in errors if o.get("ename") in ("CellTimeoutError", "KeyboardInterrupt")]
            if timeouts:
                message = explain("CellTimeoutError", max((o.get("evalue", "") for o in timeouts), key=len))
        elif points is not None and points < max_points:
            stderr = [
                o for o in cell.outputs if o.get("output_type") == "stream" and o.get("name") == "stderr"
            ]
            message = "wrote to stderr: " + _first_line(stderr[0]["text"]) if stderr else "partial credit"
        result.append(Exercise(gid, _label(nb, index, gid), float(points or 0), float(max_points), message))
    return result


def run_problems(nb) -> list[str]:
    """What went wrong outside the test cells (stopped run, timeouts, cut output, undone tampering)."""
    events = nb.metadata.get(METADATA_KEY, {}).get("events", [])
    stopped = {ev["cell"] for ev in events if ev["kind"] == "stopped"}
    seen, out = set(), []
    for ev in events:
        if ev["kind"] == "stderr" or (ev["kind"] == "timeout" and ev["cell"] in stopped):
            continue
        if ev["text"] not in seen:
            seen.add(ev["text"])
            out.append(ev["text"])
    return out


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
