"""Notebooks in and out: reading a submission, telling which chapter it is, restoring its locked cells,
and reading the outcome of a graded notebook.

Shared by the self-check (:mod:`autograder.selfcheck`) and classroom grading
(:mod:`autograder.grading`); nothing here runs a notebook (that is :mod:`autograder.run.executor`),
and code worth an instructor's look is found by :mod:`autograder.run.flags`.
"""

from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path

import nbformat
from nbformat.notebooknode import NotebookNode

from ..console import ANSI
from ..course_files import RELEASE, REPO, chapter_notebook, chapters
from ..errors import NotebookProblem
from .limits import NotebookCaps

#: Set in the kernel by the grader and the self-check, so ``check_me`` never recurses.
UNDER_CHECKER_ENV = "EKF_UNDER_CHECKER"


def is_grade(cell) -> bool:
    """A graded (test) code cell."""
    return cell.cell_type == "code" and bool(cell.metadata.get("nbgrader", {}).get("grade"))


def _first_line(text) -> str:
    return (str(text or "").strip().splitlines() or [""])[0][:200]


# --- reading a notebook ----------------------------------------------------------------------------


#: Deepest nesting of JSON arrays and objects a notebook may have. A chapter's notebook, widget state
#: included, nests under 12; Python's json parser (and nbformat's validator after it) recurse once per
#: level, so a file nested 100,000 deep would raise RecursionError out of the grader: the depth is
#: measured before anything parses the file (:func:`json_depth`).
MAX_JSON_DEPTH = 100


_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"', re.S)
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")
_STEP = {ord("["): 1, ord("{"): 1, ord("]"): -1, ord("}"): -1}


def json_depth(raw: bytes) -> int:
    """The deepest nesting of arrays and objects in the JSON text ``raw``, found without parsing it:
    strings are removed (a UTF-8 multi-byte character never holds a quote or a backslash byte), then
    the brackets left are counted; linear time, no recursion. On text that is not JSON the count is
    what a parser would reach before it fails."""
    brackets = _JSON_STRING.sub(b"", raw).translate(None, _NOT_BRACKETS)
    return max(itertools.accumulate(map(_STEP.__getitem__, brackets)), default=0)


def read_notebook(path: Path, caps: NotebookCaps | None = None, data: bytes | None = None) -> NotebookNode:
    """Read a submission, turning every way it can be unreadable into a :class:`NotebookProblem`:
    too large, not UTF-8, nested deeper than :data:`MAX_JSON_DEPTH`, not JSON, not a notebook, more
    cells or metadata than ``caps`` allow. ``data``: the file's bytes, already read (classroom grading
    reads a student's files itself, never through a link); otherwise ``path`` is read."""
    path = Path(path)
    caps = caps or NotebookCaps()
    if data is None:
        if not path.exists():
            raise NotebookProblem(f"{path}: no such file")
        if path.is_dir():
            raise NotebookProblem(f"{path} is a folder, not a notebook")
        caps.check_size(path.name, path.stat().st_size)
        data = path.read_bytes()
    raw = data
    caps.check_size(path.name, len(raw))
    if not raw.strip():
        raise NotebookProblem(f"{path.name} is empty (0 bytes): was it saved?")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise NotebookProblem(f"{path.name} is not a text file (byte {exc.start} is not UTF-8)") from None
    depth = json_depth(raw)
    if depth > MAX_JSON_DEPTH:
        raise NotebookProblem(
            f"{path.name} is nested {depth:,} levels deep, over the limit of {MAX_JSON_DEPTH} "
            "(a notebook nests about 10): not read"
        )
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise NotebookProblem(
            f'file "{path.name}" is not a valid notebook: its JSON is broken at line {exc.lineno}, '
            f"column {exc.colno} "
            f"({exc.msg}). Was it edited in a text editor, or cut short while saving?"
        ) from None
    except (RecursionError, MemoryError, ValueError) as exc:  # a belt to the depth check's braces
        raise NotebookProblem(f"{path.name} cannot be read: {type(exc).__name__}") from None
    if not isinstance(data, dict) or not isinstance(data.get("cells"), list):
        raise NotebookProblem(f"{path.name} is JSON but not a notebook (it has no cells)")
    caps.check_cells(path.name, len(data["cells"]))  # before nbformat builds and validates each
    try:
        nb = nbformat.reads(text, as_version=4)
        nbformat.validate(nb)
    except Exception as exc:  # noqa: BLE001 - nbformat raises several kinds
        raise NotebookProblem(f'file "{path.name}" is not a valid notebook: {_first_line(exc)}') from None
    caps.check(path.name, nb)
    check_nbgrader_metadata(path.name, nb)
    return nb


#: The types of the keys of a cell's ``metadata.nbgrader`` that the course reads (nbgrader's own
#: schema, version 3); other keys are left to nbgrader.
NBGRADER_KEYS = {
    "grade_id": (str,),
    "points": (int, float),
    "grade": (bool,),
    "solution": (bool,),
    "locked": (bool,),
    "task": (bool,),
    "schema_version": (int,),
    "cell_type": (str,),
    "checksum": (str,),
}


def _json_kind(value) -> str:
    return {dict: "an object", list: "a list", str: "text", bool: "true/false", type(None): "null"}.get(
        type(value), "a number" if isinstance(value, (int, float)) else type(value).__name__
    )


def check_nbgrader_metadata(name: str, nb) -> None:
    """Raise :class:`NotebookProblem` naming the first cell whose ``metadata.nbgrader`` is not what
    nbgrader writes: not an object, or a key of :data:`NBGRADER_KEYS` of another type (a list as
    ``grade_id``, text as ``points``), or points that are negative or not finite. nbformat does not
    look inside it, and the grader reads it before any job runs."""
    import math

    for index, cell in enumerate(nb.cells, start=1):
        if "nbgrader" not in cell.get("metadata", {}):
            continue
        meta = cell.metadata["nbgrader"]
        broken = f'file "{name}" has broken nbgrader data in cell {index}'
        fix = "was it edited outside Jupyter? Copy your answers into a fresh download of the lesson"
        if not isinstance(meta, dict):
            raise NotebookProblem(f"{broken}: {_json_kind(meta)} where nbgrader writes an object ({fix})")
        for key, types in NBGRADER_KEYS.items():
            if key not in meta:
                continue
            value = meta[key]
            wrong = not isinstance(value, types) or (bool not in types and isinstance(value, bool))
            if not wrong and key == "points":
                wrong = not math.isfinite(value) or value < 0
            if wrong:
                expected = {"grade_id": "text", "points": "a number of points, 0 or more"}.get(
                    key, "text" if str in types else "a whole number" if int in types else "true/false"
                )
                number = isinstance(value, (int, float)) and not isinstance(value, bool)
                raise NotebookProblem(
                    f"{broken}: its {key} is {repr(value) if number else _json_kind(value)}, "
                    f"expected {expected} ({fix})"
                )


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
    """The course's release notebooks (``lessons/chNN_x/chNN_x.ipynb``) that can be read."""
    out = {}
    for name in chapters(root, RELEASE):
        try:
            out[name] = nbformat.read(chapter_notebook(name, root, RELEASE), as_version=4)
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


_POINTS = re.compile(r"\s*\((\d+(\.\d+)?)\s*points?\)\s*$")


def explain(ename: str, evalue: str) -> str:
    """A learner-facing diagnosis from a test cell's error."""
    evalue = ANSI.sub("", str(evalue or "")).strip()
    if ename in ("CheckFailed", "AssertionError") and evalue:
        return evalue
    if ename == "NameError":
        m = re.search(r"name '(\w+)' is not defined", evalue)
        what = m.group(1) if m else "a name"
        return (
            f"{what} is not defined: was its cell run, renamed or deleted? (If an earlier cell failed, "
            "fix that first.)"
        )
    if ename == "CellTimeoutError":
        when = evalue if evalue.startswith("timed out") else "timed out"
        return f"{when} and was interrupted: an infinite loop, or far too much work?"
    if ename == "KeyboardInterrupt":  # without the executor's timeout beside it: the cell's own
        return "raised KeyboardInterrupt itself (the grader did not interrupt it): remove the raise"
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
        if cell.cell_type == "code" and is_grade(cell):
            break
    return gid


def _partial_grade(output, max_points: float) -> float:
    """nbgrader's partial credit: a test cell's result that is one number in [0, max_points]."""
    grade = output["data"]["text/plain"]
    if not grade:
        raise KeyError("output ['data']['text/plain'] does not exist")
    if isinstance(grade, list):
        if len(grade) > 1:
            return max_points
        grade = grade[0]
    try:
        grade = float(grade)
    except ValueError:
        return max_points
    if grade >= 0.0:
        if grade > max_points:
            raise ValueError("partial credit cannot be greater than maximum points for cell")
        return grade
    return max_points


def determine_grade(cell) -> tuple[float | None, float]:
    """The points nbgrader gives a test cell, ``(points, max_points)``: what
    ``nbgrader.utils.determine_grade`` returns (the test suite compares the two on every kind of
    output), without importing nbgrader, whose package loads its server extensions on import
    (most of a second of the self-check). A manually graded answer cell is left to nbgrader."""
    meta = cell.metadata["nbgrader"]
    max_points = float(meta["points"])
    if meta.get("solution"):
        from nbgrader.utils import determine_grade as nbgrader_determine_grade

        return nbgrader_determine_grade(cell)
    if cell.cell_type != "code":
        return None, max_points
    for output in cell.outputs:
        if output.output_type == "error" or (output.output_type == "stream" and output.name == "stderr"):
            return 0, max_points
        if output.output_type == "execute_result":
            return _partial_grade(output, max_points), max_points
    return max_points, max_points


def exercise_cells(nb) -> list[tuple[int, str, str]]:
    """``(cell index, grade id, label)`` of each scored test cell, before anything runs."""
    return [
        (
            index,
            cell.metadata["nbgrader"]["grade_id"],
            _label(nb, index, cell.metadata["nbgrader"]["grade_id"]),
        )
        for index, cell in enumerate(nb.cells)
        if is_grade(cell) and "points" in cell.metadata["nbgrader"]
    ]


def outcome(nb, index: int) -> Exercise:
    """Test cell ``index``'s points (as nbgrader scores them) and its diagnosis, from its outputs."""
    cell = nb.cells[index]
    gid = cell.metadata["nbgrader"]["grade_id"]
    points, max_points = determine_grade(cell)
    message = ""
    errors = [o for o in cell.get("outputs", []) if o.get("output_type") == "error"]
    if errors:
        message = explain(errors[-1].get("ename", ""), errors[-1].get("evalue", ""))
        # a timeout is the executor's CellTimeoutError (the kernel's KeyboardInterrupt comes with it)
        timeouts = [o for o in errors if o.get("ename") == "CellTimeoutError"]
        if timeouts:
            message = explain("CellTimeoutError", max((o.get("evalue", "") for o in timeouts), key=len))
    elif points is not None and points < max_points:
        stderr = [o for o in cell.outputs if o.get("output_type") == "stream" and o.get("name") == "stderr"]
        message = "wrote to stderr: " + _first_line(stderr[0]["text"]) if stderr else "partial credit"
    return Exercise(gid, _label(nb, index, gid), float(points or 0), float(max_points), message)


def outcomes(nb) -> list[Exercise]:
    """Each graded cell's points (as nbgrader scores them) and its diagnosis."""
    return [outcome(nb, index) for index, _, _ in exercise_cells(nb)]
