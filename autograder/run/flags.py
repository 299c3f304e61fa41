"""Code in a learner's cells worth an instructor's look: each line of their own (not of the release)
that matches :data:`FLAG_PATTERNS`, and each attribute of a module or class assigned through a name
bound to it (:data:`ALIAS_PATCH`). A flag is reported beside the grade (``report.csv``, the
self-check's notes), never scored."""

from __future__ import annotations

import ast
import re


class _DottedAssignment:
    """A pattern for assignments to an attribute of one of ``roots``: ``np.linalg.solve = f``, also
    through a longer chain (``m.np.x = f``). One pass over the line: a dotted name is matched only
    where it starts, and never re-tried from inside (a regular expression like
    ``\\b(np|numpy)(\\.\\w+)+\\s*=`` takes time quadratic in a line of ``np.np.np...``)."""

    _ASSIGNED = re.compile(r"(?<!\w)(?<!\w\.)(?>(?:\w+\.)+\w+)\s*=(?!=)")

    def __init__(self, roots: set[str]):
        self.roots = frozenset(roots)

    def search(self, line: str) -> bool:
        return any(
            self.roots.intersection(m.group(0).rstrip("= \t").split(".")[:-1])
            for m in self._ASSIGNED.finditer(line)
        )


#: Code in a learner's cells worth an instructor's look (reported as flags, never scored). Each
#: pattern takes time linear in the line it reads (a learner's line can be megabytes long, and
#: flags are found in the grading process, before any job's time limit applies).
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
    (_DottedAssignment({"np", "numpy"}), "replaces a numpy function"),
    (_DottedAssignment({"autograder", "checks", "ekf_ref", "_fresh"}), "replaces part of the checker"),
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
            r"settrace|setprofile|gettrace|getprofile|sys\.monitoring|inspect\.stack|_getframe|\bf_locals\b"
            r"|\bf_back\b|gc\.callbacks|\b__del__\b"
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
        # the first open( of the line, then a quote and w anywhere after it: one pass over the line
        re.compile(r"^(?>.*?\bopen\s*\()[^\n]*['\"]w|os\.remove|shutil\.rmtree|subprocess"),
        "writes files or runs programs",
    ),
    (re.compile(r"sqlite|sqlalchemy|gradebook|\.db\b"), "opens a database (the gradebook?)"),
]
#: Found by reading the code, not by a pattern: ``c = autograder.checks; c.check_x = ...``.
ALIAS_PATCH = "patches a module or class through an alias"
#: Calls whose result is a module, a class or the shell: names bound to them are aliases too.
_ALIAS_CALLS = {"type", "get_ipython", "__import__", "import_module", "getattr", "reload"}


#: Characters of code read as syntax trees for :data:`ALIAS_PATCH`, in one cell and in a whole
#: notebook. A chapter's longest cell is under 3,000 and its code under 32,000 in all; a tree takes
#: about 200-600 bytes of memory and 6-9 µs per character of source (measured on 1 MB cells of one
#: statement per line and of one long list), so these bound it to about 0.3 GB and 4 s at the worst. A
#: cell past either limit is flagged as such, and its lines are still searched for
#: :data:`FLAG_PATTERNS`.
MAX_PARSED_CELL = 100_000
MAX_PARSED_NOTEBOOK = 400_000
TOO_LONG_TO_PARSE = "is too long to read for patched aliases"
#: Flags reported for one notebook; past them, how many more there are.
MAX_FLAGS = 50


def _parse(source: str):
    """The cell's syntax tree (IPython magics and shell lines blanked), or None when it has none: a
    syntax error, or nesting deeper than the parser's own limits (``1+1+...+1`` ten thousand times
    raises RecursionError in CPython's parser; a memory error is possible too)."""
    # split at newlines only, as Python does: str.splitlines also breaks at \x0c, \x1c or \u2028,
    # which a string literal may hold, and would cut the cell's code there
    lines = ["" if line.lstrip().startswith(("%", "!")) else line for line in source.split("\n")]
    try:
        return ast.parse("\n".join(lines))
    except (SyntaxError, ValueError, RecursionError, MemoryError):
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
    assignments from an attribute chain of one, ``sys.modules[...]``, ``type(...)``, ``get_ipython()``.

    An alias of an alias counts, whatever the order of the cells: each assignment ``a = b.c`` is an
    edge from ``b`` to ``a``, and the names reached from the imports and the alias calls are the
    aliases (one walk over the trees, then over the edges)."""
    seeds: set[str] = set()
    edges: dict[str, list[str]] = {}
    for tree in trees:
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                seeds.update((a.asname or a.name).split(".")[0] for a in node.names)
            elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.NamedExpr)) and node.value is not None:
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                names = [t.id for t in targets if isinstance(t, ast.Name)]
                value, root = node.value, _root(node.value)
                if _call_name(value) in _ALIAS_CALLS:
                    seeds.update(names)
                elif not isinstance(value, ast.Call) and isinstance(root, ast.Name):
                    edges.setdefault(root.id, []).extend(names)
    aliases, todo = set(seeds), list(seeds)
    while todo:
        for name in edges.get(todo.pop(), ()):
            if name not in aliases:
                aliases.add(name)
                todo.append(name)
    return aliases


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
    trees, unread, budget = {}, set(), MAX_PARSED_NOTEBOOK
    for i, c in code:
        if len(c.source) > min(MAX_PARSED_CELL, budget):
            trees[i] = None
            unread.add(i)
        else:
            budget -= len(c.source)
            trees[i] = _parse(c.source)
    aliases = _aliases([t for t in trees.values() if t is not None])
    found = []
    for index, cell in code:
        if cell.metadata.get("nbgrader", {}).get("locked"):
            continue
        if index in unread:
            found.append(f"cell {index + 1} {TOO_LONG_TO_PARSE}: {len(cell.source):,} characters")
        lines = cell.source.split("\n")  # as Python numbers them (see _parse)
        patched = set(_alias_patch_lines(trees[index], aliases)) if trees[index] is not None else set()
        for number, line in enumerate(lines, start=1):
            text = line.strip()
            if text in given or text.startswith("#"):
                continue
            hits = [what for pattern, what in FLAG_PATTERNS if pattern.search(line)]
            if number in patched and not hits:
                hits.append(ALIAS_PATCH)
            found += [f"cell {index + 1} {what}: {text[:80]}" for what in hits]
    unique = list(dict.fromkeys(found))
    if len(unique) > MAX_FLAGS:
        return [*unique[:MAX_FLAGS], f"... and {len(unique) - MAX_FLAGS:,} more flagged lines"]
    return unique
