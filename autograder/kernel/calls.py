"""Calling a learner's function: on copies of its arguments, quietly, with what it raised, which
arguments it changed in place and which reference function it called recorded as an
:class:`~autograder.wire.Outcome`.

The same :class:`Recorder` runs in a graded kernel (answering the judge, :mod:`.serve`) and in the
learner's own Python (a test cell, ``ekf-course check``): a check sees outcomes only, never the
function, so both ways give the same verdict and the same message.
"""

from __future__ import annotations

import contextlib
import linecache
import re
import sys
import warnings

import numpy as np

from ..wire import MESSAGE_CHARS, Outcome, Raised
from .watch import Watch

#: How many :func:`quiet` blocks are open: inside one, another is a no-op.
_QUIET_DEPTH = [0]


@contextlib.contextmanager
def quiet():
    """Silence numpy floating-point warnings while learner code runs, and send what it prints to
    stderr to stdout instead: nothing a check runs may write to stderr (nbgrader scores a test cell
    that does as 0). Re-entrant and cheap inside an open block."""
    if _QUIET_DEPTH[0] > 0:
        yield
        return
    with warnings.catch_warnings(), np.errstate(all="ignore"), contextlib.redirect_stderr(sys.stdout):
        warnings.simplefilter("ignore")
        _QUIET_DEPTH[0] += 1
        try:
            yield
        finally:
            _QUIET_DEPTH[0] -= 1


def text_of(obj) -> str:
    """``str(obj)``, or a stand-in when a learner's object cannot even say what it is."""
    try:
        return str(obj)[:MESSAGE_CHARS]
    except Exception:  # noqa: BLE001 - a __str__ that raises
        return f"<{type(obj).__name__} whose str() fails>"


def _copy(value):
    """A copy of an argument the learner's function may write into: arrays (in their own dtype),
    and the array fields of a named tuple (a scenario)."""
    if isinstance(value, np.ndarray):
        return np.array(value)
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*(np.array(v) if isinstance(v, np.ndarray) else v for v in value))
    return value


def _changed(name: str, before, after) -> list[str]:
    if isinstance(before, np.ndarray):
        return [] if _same(after, before) else [name]
    if isinstance(before, tuple) and hasattr(before, "_fields"):
        return [
            f"{name}.{field}"
            for field, b, a in zip(before._fields, before, after, strict=True)
            if isinstance(b, np.ndarray) and not _same(a, b)
        ]
    return []


def _same(a, b) -> bool:
    """Whether ``a`` (the copy the learner's function was given, afterwards) still holds the values of
    ``b`` (the argument). The same bytes are the same values, the common case and a loop's hot
    path (4,000 calls a check), tested without numpy's comparison machinery; otherwise the values
    are compared (``-0.0`` written over ``0.0`` is no change), NaN equal to NaN."""
    try:
        if a.shape != b.shape:
            return False
        if a.dtype == b.dtype and a.tobytes() == b.tobytes():
            return True
        return bool(np.array_equal(a, b, equal_nan=True))
    except Exception:  # noqa: BLE001 - the learner replaced the array by something odd
        return False


#: The file names IPython gives a notebook cell's code (its source is in :mod:`linecache`):
#: ``<ipython-input-3-…>``, or ipykernel's ``…/ipykernel_1234/567.py``.
_CELL_FILE = re.compile(r"^<ipython-input-\d+-[0-9a-f]+>$|ipykernel_\d+[/\\]\d+\.py$")


def cell_line(exc: BaseException) -> str:
    """The innermost line of a notebook cell in ``exc``'s traceback, as a message quotes
    it ("`K = P @ H @ inv(S)` (line 4 of the cell that defines ekf_update)"); empty if none of its
    traceback is in a cell. Wording only: the judge decides nothing from it."""
    found = None
    tb = exc.__traceback__
    while tb is not None:
        code = tb.tb_frame.f_code
        if _CELL_FILE.search(code.co_filename):
            found = (code.co_filename, tb.tb_lineno, code.co_name)
        tb = tb.tb_next
    if found is None:
        return ""
    filename, lineno, function = found
    source = linecache.getline(filename, lineno).strip()
    if len(source) > 120:
        source = source[:119] + "…"
    where = f"line {lineno} of the cell that defines {function}"
    if function == "<module>":
        where = f"line {lineno} of a cell"
    return f"`{source}` ({where})" if source else where


def raised(exc: BaseException) -> Raised:
    """What an exception raised by learner code says, as data."""
    if isinstance(exc, NotImplementedError):
        return Raised("not_implemented", "NotImplementedError", text_of(exc))
    if isinstance(exc, SystemExit):
        return Raised("exit", "SystemExit", "" if exc.code is None else text_of(exc.code))
    try:
        line = cell_line(exc)
    except Exception:  # noqa: BLE001 - a traceback it cannot read: no line to show
        line = ""
    return Raised("error", type(exc).__name__[:200], text_of(exc), line)


class Missing:
    """Stands for a name the notebook does not define (its function cell was not run, or renamed)."""

    def __init__(self, name: str):
        self.name = name


class Recorder:
    """A learner's function (``fn``, called ``name`` in the notebook, with parameters ``params``) as a
    check calls it: each call returns and records an :class:`Outcome`.

    ``forbid``: the dotted names of the reference functions it may not call; the first ``watch``
    calls (all, if None) run under a :class:`~.watch.Watch`. ``value``: ``fn`` is an answer that is
    data (a dict, a number): calling the recorder with no arguments gives it."""

    def __init__(self, fn, name: str, params=(), forbid=(), watch: int | None = None, value: bool = False):
        self.fn, self.name, self.params = fn, name, tuple(params)
        self.forbid = tuple(forbid)
        self.watch_left = watch
        self.value = value
        self.outcomes: list[Outcome] = []

    def __call__(self, *args) -> Outcome:
        out = self._call(args)
        self.outcomes.append(out)
        return out

    def _call(self, args) -> Outcome:
        if isinstance(self.fn, Missing):
            return Outcome(raised=Raised("undefined", "NameError", f"name {self.name!r} is not defined"))
        if self.value:
            return Outcome(self.fn)
        if not callable(self.fn):
            return Outcome(raised=Raised("not_callable", type(self.fn).__name__, ""))
        watch = None
        if self.forbid and (self.watch_left is None or self.watch_left > 0):
            watch = Watch(self.forbid, [a for a in args if callable(a)])
            if self.watch_left is not None:
                self.watch_left -= 1
        copies = tuple(_copy(a) for a in args)
        value = error = None
        try:
            with quiet(), watch or contextlib.nullcontext():
                value = self.fn(*copies)
        except (KeyboardInterrupt, GeneratorExit):
            raise  # the grader's timeout interrupts with KeyboardInterrupt: never swallow it
        except BaseException as exc:  # noqa: BLE001 - whatever learner code raises is its answer
            error = raised(exc)
        changed = []
        for k, (before, after) in enumerate(zip(args, copies, strict=True)):
            name = self.params[k] if k < len(self.params) else f"argument {k + 1}"
            changed += _changed(name, before, after)
        hit = None if watch is None or watch.hit is None else tuple(watch.hit)
        return Outcome(value, error, tuple(changed), hit, bool(watch is not None and watch.switched_off))


def recorder_for(namespace: dict, spec: dict) -> Recorder:
    """The recorder of one part of a request: ``spec`` names the function (``name``) and says
    ``params``, ``forbid``, ``watch`` and ``value`` (see :class:`Recorder`)."""
    name = spec["name"]
    return Recorder(
        namespace.get(name, Missing(name)),
        name,
        spec.get("params", ()),
        spec.get("forbid", ()),
        spec.get("watch"),
        bool(spec.get("value", False)),
    )
