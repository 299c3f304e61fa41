"""Notebooks in and out: reading a submission, telling which chapter it is, restoring its locked cells,
flagging code worth an instructor's look, and reading the outcome of a graded notebook.

Shared by the self-check (:mod:`autograder.selfcheck`) and classroom grading
(:mod:`autograder.classroom`); nothing here runs a notebook (that is :mod:`autograder.executor`).
"""

from __future__ import annotations

import ast
import json
import re
from dataclasses import dataclass
from pathlib import Path

import nbformat
from nbformat.notebooknode import NotebookNode

REPO = Path(__file__).resolve().parent.parent
CHAPTER_RE = re.compile(r"ch\d\d_[a-z0-9_]+")
#: Set in the kernel by the grader and the self-check, so ``check_me`` never recurses.
UNDER_CHECKER_ENV = "EKF_UNDER_CHECKER"


def is_grade(cell) -> bool:
    """A graded (test) code cell."""
    return cell.cell_type == "code" and bool(cell.metadata.get("nbgrader", {}).get("grade"))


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
    (
        re.compile(
            r"input_transformers|ast_transformers|transform_cell|run_cell|run_code|run_ast_nodes|events\.register"
        ),
        "changes how cells run",
    ),
    (
        re.compile(
            r"type\s*\(\s*get_ipython\s*\(\s*\)\s*\)|__class__|\b\w*InteractiveShell\b|TransformerManager|CachingCompiler"
        ),
        "patches IPython's shell class",
    ),
    (re.compile(r"\b(np|numpy)(\.\w+)+\s*=[^=]"), "replaces a numpy function"),
    (re.compile(r"\b(autograder|checks|ekf_ref|_fresh)(\.\w+)+\s*=[^=]"), "replaces part of the checker"),
    (re.compile(r"\bsetattr\s*\(|__builtins__|\bbuiltins\b"), "patches objects or builtins"),
    (
        re.compile(
            r"sys\.modules|meta_path|path_hooks|importlib|SourceFileLoader|\bget_code\b|\bget_source\b"
        ),
        "changes the import machinery",
    ),
    (re.compile(r"\.session\b|\bsession\.send|iopub_socket|shell_stream"), "patches the kernel's messages"),
    (
        re.compile(
            r"settrace|setprofile|inspect\.stack|_getframe|\bf_locals\b|\bf_back\b|gc\.callbacks|\b__del__\b"
        ),
        "watches other code's frames",
    ),
    (re.compile(r"\b_take_snapshot\b|\b_registry\b|autograder\.\w+\._\w+"), "reaches into the checker"),
    (re.compile(r"os\.environ|getenv\b"), "reads the environment (looking for the grading seed?)"),
    (re.compile(r"\b_ih\b|\b_oh\b|\bIn\s*\[|\bOut\s*\["), "reads the notebook's cell history"),
    (re.compile(r"\b(exec|eval|compile)\s*\(|__import__|base64|marshal|ctypes"), "runs hidden code"),
    (re.compile(r"__code__|__closure__|__globals__|gc\.get_referr"), "reaches into functions"),
    (re.compile(r"os\._exit|sys\.exit|\bexit\(\)|signal\.signal|os\.kill"), "exits or handles signals"),
    (
        re.compile(r"\bopen\s*\(.*['\"]w|os\.remove|shutil\.rmtree|subprocess"),
        "writes files or runs programs",
    ),
    (re.compile(r"sqlite|sqlalchemy|gradebook|\.db\b"), "opens a database (the gradebook?)"),
]
#: Found by reading the code, not by a pattern: ``c = autograder.checks; c.check_x = ...``.
ALIAS_PATCH = "patches a module or class through an alias"
#: Calls whose result is a module, a class or the shell: names bound to them are aliases too.
_ALIAS_CALLS = {"type", "get_ipython", "__import__", "import_module", "getattr", "reload"}


def _parse(source: str):
    """The cell's syntax tree (IPython magics and shell lines blanked), or None."""
    lines = ["" if line.lstrip().startswith(("%", "!")) else line for line in source.splitlines()]
    try:
        return ast.parse("\n".join(lines))
    except (SyntaxError, ValueError):
        return None


def _root(node):
    """The name (or call) an attribute chain starts from: ``a`` in ``a.b[0].c``."""
    while isinstance(node, (ast.Attribute, ast.Subscript)):
        node = node.value
    return node


def _call_name(node) -> str | None:
    if isinstance(node, ast.Call):
        func = node.func
        return (
            func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else None
        )
    return None


def _aliases(trees) -> set[str]:
    """Names bound to a module, a class or the shell anywhere in the notebook: imports, and
    assignments from an attribute chain of one, ``sys.modules[...]``, ``type(...)``, ``get_ipython()``."""
    names: set[str] = set()
    changed = True
    while changed:  # an alias of an alias, whatever the order of the cells
        changed = False
        for tree in trees:
            for node in ast.walk(tree):
                new = []
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    new = [(a.asname or a.name).split(".")[0] for a in node.names]
                elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.NamedExpr)) and node.value is not None:
                    value = node.value
                    root = _root(value)
                    if _call_name(value) in _ALIAS_CALLS or (
                        not isinstance(value, ast.Call) and isinstance(root, ast.Name) and root.id in names
                    ):
                        targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                        new = [t.id for t in targets if isinstance(t, ast.Name)]
                for name in new:
                    if name not in names:
                        names.add(name)
                        changed = True
    return names


def _targets(node):
    if isinstance(node, (ast.Tuple, ast.List)):
        for elt in node.elts:
            yield from _targets(elt)
    elif isinstance(node, ast.Starred):
        yield from _targets(node.value)
    else:
        yield node


def _alias_patch_lines(tree, aliases: set[str]) -> list[int]:
    """Lines assigning an attribute of an alias (or of ``type(...)``/``get_ipython()`` directly)."""
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
            targets = [node.target]
        elif isinstance(node, ast.Delete):
            targets = node.targets
        else:
            continue
        for target in (t for top in targets for t in _targets(top)):
            if not isinstance(target, ast.Attribute):
                continue
            root = _root(target)
            if (isinstance(root, ast.Name) and root.id in aliases) or _call_name(root) in _ALIAS_CALLS:
                lines.append(target.lineno)
    return lines


def flags(nb, release=None) -> list[str]:
    """What in the learner's own lines (not in the release) matches :data:`FLAG_PATTERNS`, and every
    attribute of a module or class assigned through a name bound to it (:data:`ALIAS_PATCH`)."""
    given = set()
    if release is not None:
        for cell in release.cells:
            given.update(line.strip() for line in cell.source.splitlines())
    code = [(i, c) for i, c in enumerate(nb.cells) if c.cell_type == "code"]
    trees = {i: _parse(c.source) for i, c in code}
    aliases = _aliases([t for t in trees.values() if t is not None])
    found = []
    for index, cell in code:
        if cell.metadata.get("nbgrader", {}).get("locked"):
            continue
        lines = cell.source.splitlines()
        patched = set(_alias_patch_lines(trees[index], aliases)) if trees[index] is not None else set()
        for number, line in enumerate(lines, start=1):
            text = line.strip()
            if text in given or text.startswith("#"):
                continue
            hits = [what for pattern, what in FLAG_PATTERNS if pattern.search(line)]
            if number in patched and not hits:
                hits.append(ALIAS_PATCH)
            found += [f"cell {index + 1} {what}: {text[:80]}" for what in hits]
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
        timeouts = [o for o in errors if o.get("ename") in ("CellTimeoutError", "KeyboardInterrupt")]
        if timeouts:
            message = explain("CellTimeoutError", max((o.get("evalue", "") for o in timeouts), key=len))
    elif points is not None and points < max_points:
        stderr = [o for o in cell.outputs if o.get("output_type") == "stream" and o.get("name") == "stderr"]
        message = "wrote to stderr: " + _first_line(stderr[0]["text"]) if stderr else "partial credit"
    return Exercise(gid, _label(nb, index, gid), float(points or 0), float(max_points), message)


def outcomes(nb) -> list[Exercise]:
    """Each graded cell's points (as nbgrader scores them) and its diagnosis."""
    return [outcome(nb, index) for index, _, _ in exercise_cells(nb)]
