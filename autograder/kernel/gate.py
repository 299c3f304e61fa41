"""The gate every answer passes: what a call of a learner's function raised, or what it returned read
as float arrays of the shapes asked for, else :class:`~autograder.errors.CheckFailed` with what a
learner needs ("returned None: did you forget `return`?", "returned shape (3, 1), expected (3,)",
"returned NaN: a division by zero?", "must return the pair (x, P), got a tuple of 3 items").

The kernel's loop programs (:mod:`.programs`) read each step's answer through it before the next
call, and every check reads its answers through it, so a slip gets the same message wherever it is
made. A value is whatever the learner's code returned, as it came back from the kernel:
:class:`~autograder.wire.Foreign` stands for an object that only its type name describes.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import CheckFailed, failure
from ..wire import Callback, Foreign, Outcome, Raised
from .calls import quiet

# --- what a call raised --------------------------------------------------------------------------------------

#: Longest quote of one argument in a message: a whole scenario would bury the error itself.
ARG_TEXT_MAX = 40

#: Multiples of π a number is written as (π, −π/2, 3π/4...): the denominators and the largest numerator.
_PI_DENOMINATORS = (1, 2, 3, 4, 6)
_PI_NUMERATOR_MAX = 12


def number_text(v: float) -> str:
    """A number as a message writes it: a multiple of π as such (``π``, ``−π/2``, ``3π``), else with
    4 decimals at most (``3.1416``, ``0.3``), a very small or large one in 3 significant digits."""
    v = float(v)
    if not np.isfinite(v):
        return str(v).replace("-", "−")
    for d in _PI_DENOMINATORS:
        k = round(v * d / np.pi)
        if k and abs(k) <= _PI_NUMERATOR_MAX and abs(v - k * np.pi / d) <= 1e-12 * abs(v):
            num = "π" if abs(k) == 1 else f"{abs(k)}π"
            return ("−" if k < 0 else "") + num + (f"/{d}" if d > 1 else "")
    if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e6):
        return f"{v:.3g}"
    text = f"{v:.4f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def _arg_text(a, param: str = "") -> str:
    """One argument of a call, short: an array by its name and shape (``P (3, 3)``), a function by
    its name, a number by :func:`number_text`."""
    if isinstance(a, Callback):
        return param or a.kind
    if callable(a):
        return param or str(getattr(a, "__name__", type(a).__name__))
    if isinstance(a, np.ndarray) and a.ndim == 0:
        a = a[()]
    if isinstance(a, np.ndarray):
        return f"{param or 'array'} {a.shape}"
    if isinstance(a, (float, np.floating)) and not isinstance(a, bool):
        return number_text(a)
    if isinstance(a, (int, np.integer)) and not isinstance(a, bool):
        return str(int(a))
    if hasattr(a, "_fields"):  # a named tuple (a Scenario, say): its type's name
        return f"{param} {type(a).__name__}".strip()
    if isinstance(a, (list, tuple)):
        return f"{param} (a {type(a).__name__} of {len(a)})" if param else f"a {type(a).__name__} of {len(a)}"
    text = repr(a)
    return text if len(text) <= ARG_TEXT_MAX else text[: ARG_TEXT_MAX - 1] + "…"


def args_text(args, params=()) -> str:
    """The arguments of a call, one short line for a message (``params``: their names):
    ``(x (3,), P (3, 3), z (2,), R (2, 2), h, H_jac)``, ``(π)``."""
    names = tuple(params) + ("",) * max(0, len(args) - len(params))
    return "(" + ", ".join(_arg_text(a, p) for a, p in zip(args, names)) + ")"


_MATMUL = re.compile(
    r"matmul: Input operand 1 has a mismatch in its core dimension 0.*\(size (\d+) is different from (\d+)\)"
)
_DOT = re.compile(r"shapes \((\d+(?:, ?\d+)*),?\) and \((\d+(?:, ?\d+)*),?\) not aligned")


def _shape(text: str) -> str:
    sizes = [s.strip() for s in text.split(",")]
    return f"({sizes[0]},)" if len(sizes) == 1 else f"({', '.join(sizes)})"


def product_hint(message: str) -> str:
    """numpy's message of a matrix product with mismatched sizes, in plain words (or empty)."""
    m = _MATMUL.search(message)
    if m:
        rows, cols = m.groups()
        return (
            f"a matrix product A @ B where A has {cols} columns and B has {rows} rows (they must be equal): "
            "is a transpose missing?"
        )
    m = _DOT.search(message)
    if m:
        return f"a matrix product of a {_shape(m[1])} and a {_shape(m[2])}: is a transpose missing?"
    return ""


def error_text(r: Raised) -> str:
    """What a learner's code raised, as a message says it: ``ValueError: its text`` (or
    ``AssertionError (no message)``), with the line of the learner's cell it was raised at."""
    text = r.message.strip()
    at = f" at {r.line}" if r.line else ""
    return f"{r.type_name}{at}: {text}" if text else f"{r.type_name}{at} (no message)"


def not_implemented(name: str) -> CheckFailed:
    """What to say when a learner's function still raises NotImplementedError."""
    return CheckFailed(f"{name} is not implemented yet: replace `raise NotImplementedError()` with your code")


def raised_message(name: str, out: Outcome, args=(), params=()) -> CheckFailed:
    """What a call that raised (or could not be made) tells the learner; ``params``: the names of
    the call's arguments, to describe them."""
    r = out.raised
    if r.kind == "not_implemented":
        return not_implemented(name)
    if r.kind == "exit":
        return CheckFailed(f"{name}{args_text(args, params)} called sys.exit({r.message})")
    if r.kind == "undefined":
        return CheckFailed(
            f"{name} is not defined: run the cell that defines it (did you rename it, or is there an "
            "error in that cell?)"
        )
    if r.kind == "not_callable":
        return CheckFailed(f"{name} is not a function (got {r.type_name}); did you rename or overwrite it?")
    hint = product_hint(r.message)
    call = f"{name}{args_text(args, params)} raised"
    if hint:
        at = f" at {r.line}" if r.line else ""
        return failure(f"{call} {r.type_name}{at}: {hint}", f"{r.type_name}: {r.message.strip()}")
    return CheckFailed(f"{call} {error_text(r)}")


def returned(name: str, out: Outcome, args=(), *, on_error: Callable | None = None, params=()):
    """The value a call of ``name`` returned, or CheckFailed if it raised. ``on_error(message)``: a
    better CheckFailed for an error's message, or None; ``params``: the names of the arguments."""
    if out.raised is None:
        return out.value
    exc = raised_message(name, out, args, params)
    better = on_error(str(exc)) if on_error is not None and out.raised.kind == "error" else None
    raise better or exc


# --- what it returned -------------------------------------------------------------------------------------------


def type_name(value) -> str:
    """The type of what a learner returned, as the messages name it."""
    return value.type_name if isinstance(value, Foreign) else type(value).__name__


def shape_of(value) -> tuple | None:
    """``np.shape`` of what a learner returned, for hints only: None for None, and for an object
    whose conversion raises (anything at all: it is the learner's object)."""
    if value is None:
        return None
    if type(value) is np.ndarray:
        return value.shape  # no code of the learner's can run
    try:
        with quiet():
            return np.shape(value)
    except Exception:  # noqa: BLE001
        return None


def _shape_hint(got: tuple, shape: tuple) -> str:
    """What a wrong shape usually means."""
    if len(shape) == 2 and got == shape[::-1]:
        return " — transposed? rows are outputs, columns are inputs"
    if len(shape) == 1 and got in ((shape[0], 1), (1, shape[0])):
        return (
            " — vectors are 1-D in this course: a column crept in (F @ x with x of shape (n,) stays 1-D; "
            "build it with np.array([a, b, c]), use .ravel(), or avoid reshape(-1, 1))"
        )
    if int(np.prod(got)) == int(np.prod(shape)):
        return f" — same number of entries: reshape to {shape}"
    return ""


def as_result(value, shape: tuple, name: str, what: str = "array", *, finite: bool = True) -> np.ndarray:
    """A returned value as a float array of ``shape``, its type, shape and (unless ``finite`` is
    False) finiteness checked; ``what`` names it in the messages ("vector", "matrix", "number")."""
    if value is None:
        raise CheckFailed(
            f"{name} returned None, expected {_a(what)} of shape {shape}: did you forget `return`?"
        )
    if isinstance(value, Foreign) and value.text.startswith("cannot be read as numbers"):
        raise CheckFailed(
            f"{name} returned a {value.type_name} that {value.text}: return a numpy {what} of shape {shape}"
        )
    if isinstance(value, (str, bytes, dict, set, Foreign)):
        raise CheckFailed(f"{name} returned a {type_name(value)}, expected a numpy {what} of shape {shape}")
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value  # what np.asarray would return, and no code of the learner's can run
    else:
        try:
            with quiet():  # a list of numpy scalars, an object array: conversion can warn
                raw = np.asarray(value)
                if np.iscomplexobj(raw):
                    if np.any(raw.imag != 0):
                        raise failure(
                            f"{name} returned complex numbers: a real {what} is expected — a square root "
                            "or log of a negative number?",
                            np.array2string(raw, precision=3),
                        )
                    raw = raw.real
                arr = np.asarray(raw, dtype=float)
        except CheckFailed:
            raise
        except (TypeError, ValueError):
            raise CheckFailed(
                f"{name} returned {type_name(value)}, which is not a numeric {what} of shape {shape}"
            ) from None
        except Exception as exc:  # noqa: BLE001 - a learner's object whose conversion raises
            raise CheckFailed(
                f"{name} returned a {type_name(value)} that cannot be read as numbers "
                f"({type(exc).__name__}): return a numpy {what} of shape {shape}"
            ) from None
    if arr.shape != shape:
        raise CheckFailed(
            f"{name} returned shape {arr.shape}, expected {shape}{_shape_hint(arr.shape, shape)}"
        )
    if finite and not np.isfinite(arr).all():
        kind = "NaN" if np.any(np.isnan(arr)) else "inf"
        raise failure(f"{name} returned {kind}: a division by zero?", np.array2string(arr, precision=3))
    return arr


def _a(what: str) -> str:
    return f"{'an' if what[:1] in 'aeiou' else 'a'} {what}"


_COUNT = {1: "one", 2: "two", 3: "three", 4: "four"}


def _got(value, names: Sequence[str]) -> str:
    """What came back instead of the items asked for, as a message quotes it."""
    if value is None:
        return f"None: did you forget `return {', '.join(names)}`?"
    if isinstance(value, (tuple, list)) and not isinstance(value, Foreign):
        return f"a {type_name(value)} of {len(value)} item{'' if len(value) == 1 else 's'}"
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    if isinstance(value, Foreign):
        return f"a {value.type_name}"
    return f"{type_name(value)} {value!r:.80}"


def as_items(
    value,
    names: Sequence[str],
    name: str,
    *,
    items: str = "",
    more: bool = False,
    arrays: bool = False,
    where: str = "",
) -> tuple:
    """The items of a returned tuple or list, one per name in ``names`` (``more``: further items are
    allowed and left out; ``arrays``: a 1-D array counts as its entries). ``items`` says what they
    are in the messages ("three numbers"; default for two names: "the pair"), ``where`` which call
    it was (" (on the lesson's tick)")."""
    if arrays and isinstance(value, np.ndarray) and value.ndim == 1:
        value = list(value)
    n = len(names)
    short = not isinstance(value, (tuple, list)) or isinstance(value, Foreign) or len(value) < n
    if short or (not more and len(value) != n):
        listed = f"({', '.join(names)}{', ...' if more else ''})"
        asked = f"{items or ('the pair' if n == 2 and not more else '')} {listed}".strip()
        fix = (
            ""
            if short
            else f": return exactly `{', '.join(names)}` (the code that uses it unpacks {_COUNT.get(n, n)})"
        )
        raise CheckFailed(f"{name} must return {asked}, got {_got(value, names)}{where}{fix}")
    return tuple(value[:n])


def as_state(
    x_out,
    P_out,
    n: int,
    name: str,
    names: Sequence[str] = ("x", "P"),
    where: str = "",
    *,
    finite: bool = True,
):
    """A returned mean and covariance as a (n,) vector and a (n, n) matrix (``names`` in the messages,
    ``where`` after them: " on the lesson's cart"); the two swapped are named."""
    if shape_of(x_out) == (n, n) and shape_of(P_out) == (n,):
        a, b = names
        raise CheckFailed(f"{name} returned ({b}, {a}): return them in the order ({a}, {b})")
    x = as_result(x_out, (n,), f"{name} ({names[0]}){where}", "vector", finite=finite)
    P = as_result(P_out, (n, n), f"{name} ({names[1]}){where}", "matrix", finite=finite)
    return x, P


def unpack_state(out, n: int, name: str, names: Sequence[str] = ("x", "P"), where: str = ""):
    """A returned pair (mean, covariance) of an n-state: :func:`as_items`, then :func:`as_state`."""
    return as_state(*as_items(out, names, name), n, name, names, where)
