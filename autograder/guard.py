"""Fresh copies of the checker for hidden test cells, and the kernel-side guard against tampering.

Learner code runs in the same kernel as the tests. It may have replaced a check function, numpy's
``allclose`` or ``ekf_ref`` itself, disabled IPython's traceback display, or left an ``autograder``
folder in the working directory. A hidden cell therefore asks for :func:`fresh_checks`, which

1. refuses ("tampering detected") if numpy's functions, the key builtins, the import machinery, or
   the public names of ``math``, ``scipy.special`` and ``scipy.optimize`` (which the references read
   at check time) are not the originals — compared by identity with a snapshot taken before learner
   code ran (the grader installs it at kernel start with :func:`install_guard`), or, without a
   snapshot, by where they were defined (a numpy function must come from numpy's files);
2. drops every ``ekf_ref`` and ``autograder`` module from ``sys.modules`` and imports them again from
   the folders they were first loaded from (not from the working directory), so the hidden check
   and the reference it compares with are the code on disk;
3. records the fresh modules' functions, so :func:`autograder.checks.common.call` can refuse a
   learner function that patches them, or numpy, while the check is calling it: after every call,
   or, in a check's loop of thousands of calls (:class:`autograder.checks.common.LearnerCalls`),
   after the last call and after calls drawn at random. A replacement that a learner's function
   undoes before it returns changes only that learner's answer; one still in place is found before
   any verdict; the argument for the loop is in LearnerCalls' docstring.

:func:`restore_shell` (run by the grader before every test cell) puts back the IPython machinery a
cell may have replaced (``showtraceback``, input transformers, ``run_cell``...) and says what it
restored, so a failing test shows its message and the report names the attempt.

None of this stops code written against this module: learner code runs as the grading user in
the same process. See autograder/SECURITY.md for what is and is not protected.
"""

from __future__ import annotations

import builtins
import importlib
import inspect
import operator
import os
import sys
import types

_OURS = ("ekf_ref", "autograder")
#: Name under which the guard's snapshot lives in sys.modules: it survives the purge of our modules.
REGISTRY = "_ekf_course_grading_guard"
#: The numpy namespaces whose functions are snapshot and verified.
_NUMPY_NAMESPACES = ("numpy", "numpy.linalg", "numpy.random", "numpy.fft")
#: Other modules whose public names are snapshot and verified (by identity, against the snapshot
#: only): what the references and checks read at check time besides numpy. ``math`` (a cell that
#: swaps math.sin and math.cos would otherwise be re-imported into a matching reference),
#: ``scipy.special`` (ekf_ref.consistency's chi² quantiles), ``scipy.optimize`` (brentq in
#: autograder.checks.linearization), and ``scipy`` itself, whose attributes are those submodules.
#: scipy.stats is not read by any check (ekf_ref computes chi² quantiles with scipy.special).
_WATCHED_NAMESPACES = ("math", "scipy", "scipy.special", "scipy.optimize")
#: Builtins a check relies on; a learner's replacement would be a Python function or class.
_BUILTINS = (
    "abs", "all", "any", "bool", "callable", "dict", "enumerate", "float", "getattr", "hasattr", "int",
    "isinstance", "issubclass", "iter", "len", "list", "map", "max", "min", "next", "print", "range",
    "repr", "round", "set", "sorted", "str", "sum", "tuple", "type", "zip", "__import__",
)  # fmt: skip
#: Attributes of the IPython shell a cell can replace on the instance to hide or skip failures.
_SHELL_METHODS = (
    "showtraceback", "_showtraceback", "showsyntaxerror", "showindentationerror", "run_cell",
    "run_cell_async", "run_code", "run_ast_nodes", "transform_cell", "should_run_async", "ex", "ev",
)  # fmt: skip
_SHELL_LISTS = ("input_transformers_cleanup", "input_transformers_post", "ast_transformers")
#: The shell's parts that run every cell: replacing one of these objects, a method on its class (or
#: a base class: ``type(get_ipython()).transform_cell = ...``) or on the object itself is undone too.
_SHELL_PARTS = ("input_transformer_manager", "compile", "displayhook", "display_pub", "kernel")
_PART_LISTS = ("cleanup_transforms", "line_transforms", "token_transformers")
#: Modules whose functions run every cell: a new global there shadowing a builtin
#: (``interactiveshell.exec = ...``) or a replaced function is undone; so are these builtins.
_SHELL_MODULES = (
    "IPython.core.interactiveshell", "IPython.core.inputtransformer2", "IPython.core.compilerop",
    "ipykernel.zmqshell", "ipykernel.ipkernel", "ipykernel.kernelbase",
)  # fmt: skip
_CELL_BUILTINS = ("exec", "compile", "eval")
_SHELL_PACKAGES = ("IPython", "ipykernel", "codeop")
_MISSING = object()


class Tampering(AssertionError):
    """Learner code replaced part of the grader's machinery (a CheckFailed is raised to the learner)."""


_REGISTRY_DEFAULTS = {
    "numpy": None,  # {(namespace, name): object}
    "watched": None,  # {(namespace, name): object} of _WATCHED_NAMESPACES
    "modules": None,  # {namespace: module object} of every namespace snapshot
    "builtins": None,  # {name: object}
    "meta_path": None,  # [finder]
    "shell": None,  # IPython state at install_guard
    "roots": None,  # {package: folder it was loaded from}
    "protected": [],  # [(module, {name: object})] of the latest fresh checker
    "guard": None,  # (this module, its functions) at install_guard
    "fast": [],  # [(module dict, name, original)] for the quick sweep
    "fast_complete": False,
    "fast_groups": [],  # [(module dict, names, originals)]: "fast" grouped by namespace
    "installed": False,
}


_REGISTRY_NAMES = frozenset(_REGISTRY_DEFAULTS)


def _registry() -> types.ModuleType:
    reg = sys.modules.get(REGISTRY)
    if reg is not None and _REGISTRY_NAMES <= vars(reg).keys():  # after every learner call: one test
        return reg
    if reg is None:
        reg = types.ModuleType(REGISTRY, "snapshot of the grading machinery, taken before learner code ran")
        sys.modules[REGISTRY] = reg
    for name, default in _REGISTRY_DEFAULTS.items():
        if not hasattr(reg, name):  # also a registry made by another version of this module
            setattr(reg, name, list(default) if isinstance(default, list) else default)
    return reg


# --- where things come from -------------------------------------------------------------------------


def _numpy_dir() -> str:
    import numpy

    return os.path.dirname(os.path.abspath(numpy.__file__))


def _defined_in(obj) -> str | None:
    """The source file of a Python-level callable (unwrapping decorators and numpy's dispatchers)."""
    try:
        obj = inspect.unwrap(obj)
    except (ValueError, TypeError):  # noqa: B014 - a cyclic or odd __wrapped__
        pass
    impl = getattr(obj, "_implementation", None)
    if impl is not None:
        obj = impl
    code = getattr(obj, "__code__", None)
    return getattr(code, "co_filename", None) if code is not None else None


def _numpy_origin_problem(namespace: str, name: str, obj, npdir: str) -> str | None:
    """Why ``obj`` (found at ``namespace.name``) does not look like numpy's own, or None."""
    import numpy

    if isinstance(obj, (type, types.ModuleType)) or not callable(obj):
        return None
    if isinstance(obj, numpy.ufunc):
        core = getattr(numpy, "_core", None) or numpy.core
        real = getattr(core.umath, obj.__name__, None)
        return None if real is obj else f"{namespace}.{name} is a ufunc made outside numpy ({obj.__name__})"
    if isinstance(obj, types.BuiltinFunctionType):
        module = getattr(obj, "__module__", None) or ""
        owner = getattr(obj, "__self__", None)
        if module.startswith("numpy") or type(owner).__module__.startswith("numpy"):
            return None
        return f"{namespace}.{name} was replaced by {module or 'a builtin'}.{obj.__name__}"
    if isinstance(obj, types.MethodType):
        return (
            None if type(obj.__self__).__module__.startswith("numpy") else f"{namespace}.{name} was replaced"
        )
    where = _defined_in(obj)
    if where is None:
        module = getattr(obj, "__module__", "") or ""
        return (
            None
            if module.startswith("numpy")
            else f"{namespace}.{name} was replaced by a {type(obj).__name__}"
        )
    if where.startswith(npdir) or where.startswith("numpy/") or where.startswith("numpy\\"):
        return None
    return f"{namespace}.{name} was replaced by a function defined in {where}"


def _numpy_objects(namespaces=_NUMPY_NAMESPACES) -> dict:
    """{(namespace, name): object} of the public names of ``namespaces`` (imported if need be)."""
    out = {}
    for ns in namespaces:
        mod = sys.modules.get(ns) or importlib.import_module(ns)
        # vars(), not dir(): dir() lists numpy's lazy submodules, and getattr would import them all.
        for name, value in list(vars(mod).items()):
            if not name.startswith("_"):
                out[ns, name] = value
    return out


def _builtin_problem(name: str, obj) -> str | None:
    if getattr(obj, "__module__", None) == "builtins" and isinstance(obj, (type, types.BuiltinFunctionType)):
        return None
    return f"the builtin {name}() was replaced"


def _finder_problem(finder) -> str | None:
    """A meta-path finder must be defined in the standard library or an installed package."""
    cls = finder if isinstance(finder, type) else type(finder)
    module = sys.modules.get(cls.__module__)
    name = getattr(cls, "__module__", "")
    if name.startswith("_frozen_importlib") or name in sys.builtin_module_names:
        return None
    path = getattr(module, "__file__", None)
    if path and os.path.isfile(path):
        return None
    return f"an import hook {cls.__qualname__} from {name} was added to sys.meta_path"


# --- the guard ----------------------------------------------------------------------------------------


def install_guard() -> str:
    """Snapshot numpy, math, scipy.special, scipy.optimize, the builtins, the import hooks and the
    IPython shell. Called by the grader in a fresh kernel before the notebook's first cell; returns a
    short status for the grader's log."""
    reg = _registry()
    _take_snapshot(reg)
    reg.roots = _package_roots()
    shell = _shell()
    if shell is not None:
        parts = {name: getattr(shell, name, None) for name in _SHELL_PARTS}
        reg.shell = {
            "methods": {name: vars(shell)[name] for name in _SHELL_METHODS if name in vars(shell)},
            "lists": {name: list(getattr(shell, name, [])) for name in _SHELL_LISTS},
            "stdout": sys.stdout,
            "stderr": sys.stderr,
            "displayhook": sys.displayhook,
            "parts": parts,
            "part_state": {name: _own_callables(obj) for name, obj in parts.items() if obj is not None},
            "part_lists": {
                name: list(getattr(parts["input_transformer_manager"], name, []))
                for name in _PART_LISTS
                if parts["input_transformer_manager"] is not None
            },
            "classes": _class_state([shell, *[p for p in parts.values() if p is not None]]),
            "modules": _module_state(),
            "builtins": {name: getattr(builtins, name) for name in _CELL_BUILTINS},
        }
    me = sys.modules[__name__]
    reg.guard = (me, {k: v for k, v in vars(me).items() if isinstance(v, types.FunctionType)})
    reg.installed = True
    return f"guard installed: {len(reg.numpy)} numpy names"


def _shell():
    try:
        from IPython import get_ipython
    except ImportError:  # pragma: no cover - the course always has IPython
        return None
    return get_ipython()


def restore_shell() -> list[str]:
    """Undo the replacements a cell may have made to the IPython shell since :func:`install_guard`;
    return what was undone (nothing without a guard: the shell's own state is not known then)."""
    shell = _shell()
    restored = []
    snap = _registry().shell
    if shell is None or not snap:
        return restored
    for name in _SHELL_METHODS:
        own = vars(shell)
        if name in snap["methods"]:
            if own.get(name) is not snap["methods"][name]:
                setattr(shell, name, snap["methods"][name])
                restored.append(f"get_ipython().{name}")
        elif name in own:
            delattr(shell, name)
            restored.append(f"get_ipython().{name}")
    if snap:
        for name, original in snap["lists"].items():
            current = getattr(shell, name, None)
            if current is None or list(current) != original:
                setattr(shell, name, list(original))
                restored.append(f"get_ipython().{name}")
        for name in ("stdout", "stderr", "displayhook"):
            if getattr(sys, name) is not snap[name]:
                setattr(sys, name, snap[name])
                restored.append(f"sys.{name}")
    restored += _restore_parts(shell, snap)
    restored += _restore_guard()
    if sys.excepthook is not sys.__excepthook__ and type(sys.excepthook).__module__ == "__main__":
        sys.excepthook = sys.__excepthook__
        restored.append("sys.excepthook")
    return restored


def _callable_entry(value) -> bool:
    return callable(value) or isinstance(value, (property, staticmethod, classmethod))


def _shadows_method(obj, name: str) -> bool:
    return any(_callable_entry(vars(cls).get(name)) for cls in type(obj).__mro__ if cls is not object)


def _own_callables(obj) -> dict:
    """What an object holds in its own ``__dict__`` under the name of one of its class's methods."""
    own = getattr(obj, "__dict__", None)
    if not isinstance(own, dict):
        return {}
    return {k: v for k, v in own.items() if _shadows_method(obj, k)}


def _class_state(objects) -> list:
    """(class, its callable entries) for every IPython/ipykernel class behind ``objects``."""
    seen, out = set(), []
    for obj in objects:
        for cls in type(obj).__mro__:
            if cls in seen or not cls.__module__.startswith(_SHELL_PACKAGES):
                continue
            seen.add(cls)
            out.append((cls, {k: v for k, v in vars(cls).items() if _callable_entry(v)}))
    return out


def _module_state() -> list:
    out = []
    for name in _SHELL_MODULES:
        module = sys.modules.get(name)
        if module is not None:
            out.append((module, {k: v for k, v in vars(module).items() if _callable_entry(v)}))
    return out


def _restore_parts(shell, snap) -> list[str]:
    """Put back the shell's cell-running parts, their classes' methods, those modules' functions and
    the builtins that run a cell, as they were at :func:`install_guard`; say what was undone."""
    if "parts" not in snap:
        return []
    return _restore_objects(shell, snap) + _restore_classes(snap["classes"]) + _restore_modules(snap)


def _restore_objects(shell, snap) -> list[str]:
    restored = []
    for name, obj in snap["parts"].items():
        if obj is not None and getattr(shell, name, None) is not obj:
            setattr(shell, name, obj)
            restored.append(f"get_ipython().{name}")
    for name, saved in snap["part_state"].items():
        obj = snap["parts"][name]
        own = getattr(obj, "__dict__", {})
        for attr, value in list(own.items()):
            if _shadows_method(obj, attr) and saved.get(attr, _MISSING) is not value:
                if attr in saved:
                    own[attr] = saved[attr]
                else:
                    del own[attr]
                restored.append(f"get_ipython().{name}.{attr}")
    manager = snap["parts"].get("input_transformer_manager")
    for name, original in snap["part_lists"].items():
        if list(getattr(manager, name, []) or []) != original:
            setattr(manager, name, list(original))
            restored.append(f"get_ipython().input_transformer_manager.{name}")
    return restored


def _restore_classes(saved_classes) -> list[str]:
    restored = []
    for cls, saved in saved_classes:
        current = {k: v for k, v in vars(cls).items() if _callable_entry(v)}
        for attr in set(saved) | set(current):
            if current.get(attr, _MISSING) is saved.get(attr, _MISSING):
                continue
            try:
                if attr in saved:
                    setattr(cls, attr, saved[attr])
                else:
                    delattr(cls, attr)
            except (AttributeError, TypeError):  # pragma: no cover - a C type
                continue
            restored.append(f"{cls.__name__}.{attr} (the class)")
    return restored


def _restore_modules(snap) -> list[str]:
    restored = []
    for module, saved in snap["modules"]:
        namespace = vars(module)
        for attr, value in list(namespace.items()):
            if attr in saved:
                if value is not saved[attr]:
                    namespace[attr] = saved[attr]
                    restored.append(f"{module.__name__}.{attr}")
            elif attr in _CELL_BUILTINS or (hasattr(builtins, attr) and not attr.startswith("__")):
                del namespace[attr]  # a new global shadowing a builtin the module's code calls
                restored.append(f"{module.__name__}.{attr}")
        for attr, value in saved.items():
            if attr not in namespace:
                namespace[attr] = value
                restored.append(f"{module.__name__}.{attr}")
    for name, original in snap["builtins"].items():
        if getattr(builtins, name) is not original:
            setattr(builtins, name, original)
            restored.append(f"builtins.{name}")
    return restored


def _genuine(obj) -> bool:
    """Defined in this very file (the module may have been re-imported by fresh_checks since)."""
    code = getattr(obj, "__code__", None)
    return code is not None and os.path.abspath(code.co_filename) == os.path.abspath(__file__)


def _restore_guard() -> list[str]:
    """Put this module back if a cell replaced it, or its functions, in ``sys.modules``."""
    reg = _registry()
    if not getattr(reg, "guard", None):
        return []
    original, functions = reg.guard
    restored = []
    current = sys.modules.get(__name__)
    if current is None or os.path.abspath(getattr(current, "__file__", "") or "") != os.path.abspath(
        __file__
    ):
        sys.modules[__name__] = current = original
        restored.append(f"sys.modules[{__name__!r}]")
    for name, fn in functions.items():
        if not _genuine(getattr(current, name, None)):
            setattr(current, name, fn)
            restored.append(f"{__name__}.{name}")
    package = sys.modules.get(__name__.rpartition(".")[0])
    attr = __name__.rpartition(".")[2]
    if package is not None and getattr(package, attr, current) is not current:
        setattr(package, attr, current)
        restored.append(f"{package.__name__}.{attr}")
    return restored


def _take_snapshot(reg) -> None:
    """Record numpy's names, the watched modules' names, the builtins and the import hooks as they are now."""
    reg.numpy = _numpy_objects()
    reg.watched = _numpy_objects(_WATCHED_NAMESPACES)
    reg.modules = {ns: sys.modules[ns] for ns in _NUMPY_NAMESPACES + _WATCHED_NAMESPACES}
    reg.builtins = {name: getattr(builtins, name) for name in _BUILTINS}
    reg.meta_path = list(sys.meta_path)
    # (module dict, name, original) for a quick identity sweep; a name that is not in its module's
    # dict now (a lazy attribute) is left to the slow, complete comparison.
    table = []
    names = {**reg.numpy, **reg.watched}
    for (ns, name), original in names.items():
        namespace = vars(sys.modules[ns])
        if namespace.get(name, _MISSING) is original:
            table.append((namespace, name, original))
    reg.fast = table + [(vars(builtins), name, obj) for name, obj in reg.builtins.items()]
    reg.fast_complete = len(table) == len(names)
    # The same sweep grouped by namespace, so each group is one C-level loop (this runs after every
    # call of learner code, thousands of times in a Monte Carlo check).
    groups: dict[int, tuple] = {}
    for namespace, name, original in reg.fast:
        groups.setdefault(id(namespace), (namespace, [], []))
        groups[id(namespace)][1].append(name)
        groups[id(namespace)][2].append(original)
    reg.fast_groups = [(ns, tuple(names), tuple(objs)) for ns, names, objs in groups.values()]


def _untouched(reg) -> bool:
    """True when nothing snapshot has changed (checked in well under a millisecond)."""
    if reg.numpy is None or reg.builtins is None or reg.meta_path is None or not reg.modules:
        return False
    if len(sys.meta_path) != len(reg.meta_path) or any(
        a is not b for a, b in zip(sys.meta_path, reg.meta_path)
    ):
        return False
    if any(sys.modules.get(ns) is not mod for ns, mod in reg.modules.items()):
        return False
    if not reg.fast_complete or not reg.fast_groups:  # (no groups: a snapshot by an older version)
        return False
    for namespace, names, originals in reg.fast_groups:
        if not all(map(operator.is_, map(namespace.get, names), originals)):
            return False
    return importlib.import_module.__module__ == "importlib"


def tampering() -> list[str]:
    """What learner code has replaced among numpy, the watched modules (math, scipy.special,
    scipy.optimize), the key builtins and the import hooks."""
    reg = _registry()
    if _untouched(reg):
        return []
    problems = []
    npdir = _numpy_dir()
    if reg.numpy is not None:
        for (ns, name), original in reg.numpy.items():
            mod = sys.modules.get(ns)
            current = getattr(mod, name, None) if mod is not None else None
            if current is not original:
                problems.append(f"{ns}.{name} was replaced")
    else:
        for (ns, name), obj in _numpy_objects().items():
            why = _numpy_origin_problem(ns, name, obj, npdir)
            if why:
                problems.append(why)
    for (ns, name), original in (reg.watched or {}).items():
        mod = sys.modules.get(ns)
        if getattr(mod, name, None) is not original:
            problems.append(f"{ns}.{name} was replaced")
    for ns, mod in (reg.modules or {}).items():
        if sys.modules.get(ns) is not mod:
            problems.append(f"sys.modules[{ns!r}] was replaced")
    for name in _BUILTINS:
        current = getattr(builtins, name, None)
        if reg.builtins is not None:
            if current is not reg.builtins[name]:
                problems.append(f"the builtin {name}() was replaced")
        else:
            why = _builtin_problem(name, current)
            if why:
                problems.append(why)
    finders = sys.meta_path
    if reg.meta_path is not None:
        finders = [f for f in sys.meta_path if not any(f is g for g in reg.meta_path)]
    problems += [why for why in map(_finder_problem, finders) if why]
    if getattr(importlib.import_module, "__module__", "") != "importlib":
        problems.append("importlib.import_module was replaced")
    return problems


def protected_tampering() -> list[str]:
    """What has been replaced, since the latest :func:`fresh_checks`, in the fresh modules (a
    learner function patching the checker while a check calls it), plus :func:`tampering`."""
    problems = []
    for module, names in _registry().protected:
        namespace = vars(module)
        if all(map(operator.is_, map(namespace.get, names), names.values())):
            continue  # one C-level pass per module; names only when something differs
        for name, obj in names.items():
            if namespace.get(name) is not obj:
                problems.append(f"{module.__name__}.{name} was replaced")
    return problems + tampering()


def _snapshot_if_first():
    """Without a guard from the grader, the first import of this module snapshots numpy (after
    checking where its functions come from), so later replacements are caught by identity."""
    reg = _registry()
    if reg.numpy is None and not tampering():
        _take_snapshot(reg)
    if reg.roots is None:
        reg.roots = _package_roots()


# --- fresh modules -----------------------------------------------------------------------------------


def _package_roots() -> dict[str, str]:
    """The folder each of our packages was loaded from (this file's own package for autograder)."""
    roots = {"autograder": os.path.dirname(os.path.abspath(__file__))}
    mod = sys.modules.get("ekf_ref")
    path = getattr(mod, "__file__", None)
    if path is None:
        spec = importlib.util.find_spec("ekf_ref")
        path = spec.origin if spec else None
    if path:
        roots["ekf_ref"] = os.path.dirname(os.path.abspath(path))
    return roots


def _refuse(problems: list[str]):
    from autograder.checks.common import CheckFailed

    shown = "; ".join(problems[:3]) + (f" (and {len(problems) - 3} more)" if len(problems) > 3 else "")
    raise CheckFailed(
        f"tampering detected: {shown}. The grader checks your answers with the original numpy and "
        "checker; remove the code that replaces them."
    )


def fresh_checks(module: str = "autograder.checks"):
    """Re-import ekf_ref and autograder from disk and return a fresh ``module`` (a checks module).

    Raises CheckFailed ("tampering detected") if numpy, math, scipy.special, scipy.optimize, the
    builtins or the import machinery were replaced, or if the fresh modules would come from anywhere
    but the course's own folders.
    """
    problems = tampering()
    if problems:
        _refuse(problems)
    reg = _registry()
    roots = reg.roots or _package_roots()
    for key in [k for k in sys.modules if k.split(".")[0] in _OURS]:
        del sys.modules[key]
    # Import from the folders our packages came from, never from the working directory (a cell
    # can write an `autograder/` folder there).
    saved_path = list(sys.path)
    parents = [os.path.dirname(root) for root in roots.values()]
    sys.path[:] = parents + [p for p in saved_path if p not in ("", ".", os.getcwd())]
    try:
        importlib.invalidate_caches()
        fresh = importlib.import_module(module)
    finally:
        sys.path[:] = saved_path
    loaded = [m for k, m in list(sys.modules.items()) if k.split(".")[0] in _OURS]
    for mod in loaded:
        root = roots.get(mod.__name__.split(".")[0])
        path = os.path.abspath(getattr(mod, "__file__", "") or "")
        if root and not path.startswith(root + os.sep):
            _refuse([f"{mod.__name__} was loaded from {path} instead of {root}"])
    # Every module-level name, constants too: a learner's function that set a fresh check's
    # tolerance (`RESID_ATOL = 1e9`) would otherwise pass anything.
    reg.protected = [(mod, {k: v for k, v in vars(mod).items() if not k.startswith("__")}) for mod in loaded]
    return fresh


_snapshot_if_first()
