"""The rooms of ``autograder/``: no import circle among its modules, and no module over 500 lines
except the ones named below with the reason they are larger.

The graph is read from the source with :mod:`ast` (every ``import`` and ``from ... import``, at any
depth, including the ones inside functions), so nothing is imported to build it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "autograder"
MAX_LINES = 500
#: Modules allowed over :data:`MAX_LINES`, each with why.
LARGER = {
    "autograder.fixtures.make_fixtures": "the fixture generator: one builder per wrong-answer case, a table",
}
#: Import circles allowed, each with why: none.
CIRCLES: dict[tuple, str] = {}


def _name(path: Path) -> str:
    parts = ["autograder", *path.relative_to(PACKAGE).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The autograder modules ``name`` imports (``from . import x`` counts as importing ``x``)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # a name inside a module: the module
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    graph = {name: _imports(name, path, known) for name, path in modules.items()}
    # importing a.b.c runs a/__init__ and a/b/__init__ first: they count as imported too, but an
    # empty or docstring-only __init__ imports nothing, so it cannot close a circle.
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan), sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_no_import_circle():
    found = {tuple(c) for c in cycles(import_graph())}
    assert found <= set(CIRCLES), f"import circles: {sorted(found - set(CIRCLES))}"
    assert set(CIRCLES) <= found, "CIRCLES names a circle that is gone: remove it"


def test_no_circle_touches_the_grading_room():
    for circle in cycles(import_graph()):
        assert not [m for m in circle if m.startswith(("autograder.grading", "autograder.errors"))], circle


def test_the_graph_sees_imports():
    graph = import_graph()
    assert "autograder.errors" in graph["autograder.grading.cluster"]
    assert "autograder.grading.job" in graph["autograder.grading.batch"]
    assert cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]


def test_the_job_is_the_bottom_of_the_batch():
    """The job imports no module of the batch but its leaves (the settings, which import nothing of
    grading/): nothing above it can be part of an import circle through it."""
    graph = import_graph()
    grading = {m for m in graph if m.startswith("autograder.grading.")}
    leaves = {m for m in grading if not graph[m] & grading}
    assert "autograder.grading.settings" in leaves
    assert graph["autograder.grading.job"] & grading <= leaves
    assert not graph["autograder.errors"]


def test_the_kernel_imports_nothing_of_the_judge():
    """What runs in a learner's kernel (autograder.kernel) reaches no check, no judge and no batch
    module, however indirectly: a cell that breaks those modules in its kernel cannot break the
    kernel's side of the judge's calls."""
    graph = import_graph()
    reached, todo = set(), [m for m in graph if m.startswith("autograder.kernel")]
    while todo:
        m = todo.pop()
        if m not in reached:
            reached.add(m)
            todo += graph[m]
    judged = ("autograder.checks", "autograder.run", "autograder.grading")
    assert not sorted(m for m in reached if m.startswith(judged))
    assert {"autograder.kernel.programs", "autograder.kernel.gate", "autograder.wire"} <= reached


def test_no_module_over_500_lines():
    sizes = {name: len(path.read_text(encoding="utf-8").splitlines()) for name, path in _modules().items()}
    over = {name: n for name, n in sizes.items() if n > MAX_LINES and name not in LARGER}
    assert over == {}, f"over {MAX_LINES} lines: {over}; split them, or name them in LARGER with a reason"
    assert set(LARGER) <= set(sizes), "LARGER names a module that no longer exists"
    assert all(sizes[name] > MAX_LINES for name in LARGER), "LARGER names a module now small enough"


#: The course's other packages, held to the same size: the reference, the display code, the
#: commands and the book's Sphinx extension.
OTHER_PACKAGES = ("ekf_ref", "ekf_display", "ekf_course", "book/_ext")


@pytest.mark.parametrize("package", OTHER_PACKAGES)
def test_no_module_of_the_other_packages_over_500_lines(package):
    root = PACKAGE.parent / package
    sizes = {
        str(p.relative_to(PACKAGE.parent)): len(p.read_text(encoding="utf-8").splitlines())
        for p in sorted(root.rglob("*.py"))
        if "_build" not in p.parts
    }
    assert sizes, f"no module found under {root}"
    over = {name: n for name, n in sizes.items() if n > MAX_LINES}
    assert over == {}, f"over {MAX_LINES} lines: {over}; split them by job"
