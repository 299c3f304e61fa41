"""The wire between the judge and a learner's kernel: Python values as JSON, never pickle, never eval.

The judge (in the trusted grading process) sends a request, data it made itself; the kernel answers
with what the learner's functions returned. Both directions use one encoding of values as
JSON-ready objects:

==========================  ==============================================================
value                       encoded as
==========================  ==============================================================
None, bool, int, str        themselves (an int beyond 64 bits: ``{"i": "digits"}``)
float                       a JSON number; NaN and ±inf as ``{"f": "nan" | "inf" | "-inf"}``
complex                     ``{"c": [re, im]}``
tuple, list, dict           ``{"t": [...]}``, ``{"l": [...]}``, ``{"d": [[key, value], ...]}``
numpy array (numbers)       ``{"a": [dtype, shape, base64 of the bytes]}``
numpy scalar                ``{"s": [dtype, base64]}``
named tuple                 ``{"n": [type name, [field names], [values]]}``
a model function            ``{"cb": [kind, {param: value}]}`` (judge to kernel only: :class:`Callback`)
anything else               ``{"o": [type name, a short text]}`` (kernel to judge only)
==========================  ==============================================================

Reading what a kernel sent (:func:`decode`) trusts nothing: every node must be one of the above,
arrays must have a numeric dtype and exactly the bytes their shape says, and the depth, the number of
items and the bytes of the whole answer are capped (:class:`Limits`); anything else is a
:class:`~autograder.errors.ProtocolError` that fails that exercise only. A named tuple comes back as
a plain tuple, an object as :class:`Foreign` (its type's name): the judge never builds a type the
kernel names. Writing (:func:`encode`, in the kernel) never raises on a learner's object: what it
cannot represent it describes.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from typing import Any, NamedTuple

import numpy as np

from .errors import ProtocolError

#: The numpy dtypes that may cross (little-endian or single-byte): booleans, integers, floats, complex.
DTYPES = frozenset(
    ("|b1", "|i1", "<i2", "<i4", "<i8", "|u1", "<u2", "<u4", "<u8", "<f2", "<f4", "<f8", "<c8", "<c16")
)
_INT_DIGITS = 400
_TEXT_CHARS = 200


class Limits(NamedTuple):
    """Caps on what one answer from a kernel may hold."""

    #: Bytes of the whole answer, as it arrives (base64 of the JSON).
    bytes: int = 64 * 2**20
    #: Nesting of containers (a tuple of arrays is depth 2).
    depth: int = 12
    #: Numbers and items in all (array elements count one each).
    items: int = 8_000_000
    #: Characters of one string.
    chars: int = 100_000


LIMITS = Limits()


class Callback:
    """A function the judge hands to a learner's function (``h``, ``H_jac``, ``f``...), as data: its
    ``kind`` (a name in :data:`autograder.kernel.callbacks.KINDS`) and its parameters. The kernel
    builds the function from it (:func:`autograder.kernel.callbacks.build`), so nothing but numbers
    travels, and a patched callback only changes what the learner's function returns."""

    __slots__ = ("kind", "params")

    def __init__(self, kind: str, **params):
        self.kind = kind
        self.params = params

    def __repr__(self) -> str:
        return f"Callback({self.kind!r})"


class Foreign(NamedTuple):
    """A value the kernel could only describe: its type's name and a short text (never built)."""

    type_name: str
    text: str


# --- writing ---------------------------------------------------------------------------------------------


def _short(obj) -> str:
    try:
        text = str(obj)
    except Exception:  # noqa: BLE001 - a learner's __str__ may raise
        text = ""
    return text[:_TEXT_CHARS]


def _type_name(obj) -> str:
    try:
        return str(type(obj).__qualname__)[:_TEXT_CHARS]
    except Exception:  # noqa: BLE001
        return "object"


def _b64(raw: bytes) -> str:
    return base64.b64encode(raw).decode("ascii")


def _array(value: np.ndarray):
    dtype = value.dtype.newbyteorder("<") if value.dtype.byteorder == ">" else value.dtype
    if dtype.str not in DTYPES:
        return {"o": [f"ndarray of {value.dtype}", ""]}
    # (ascontiguousarray makes a 0-d array 1-d: the shape is the value's own)
    data = np.ascontiguousarray(value, dtype=dtype)
    return {"a": [dtype.str, list(value.shape), _b64(data.tobytes())]}


def encode(value, depth: int = 0, limits: Limits = LIMITS):
    """``value`` as a JSON-ready object (see the module's docstring); never raises."""
    try:
        return _encode(value, depth, limits)
    except Exception as exc:  # noqa: BLE001 - a learner's object that breaks while it is read
        return {"o": [_type_name(value), f"could not be read: {type(exc).__name__}"]}


def _encode(value, depth: int, limits: Limits):
    kind = type(value)
    if value is None or kind is bool or kind is str:
        return value[: limits.chars] if kind is str else value
    if kind is float:
        return value if math.isfinite(value) else {"f": repr(value)}
    if kind is int:
        return value if abs(value) < 2**63 else {"i": str(value)[:_INT_DIGITS]}
    if kind is np.ndarray or isinstance(value, np.ndarray):
        return _array(np.asarray(value))
    if isinstance(value, np.generic):
        arr = _array(np.asarray(value))
        return {"s": [arr["a"][0], arr["a"][2]]} if "a" in arr else arr
    if kind is complex:
        return {"c": [encode(value.real), encode(value.imag)]}
    if depth >= limits.depth:
        return {"o": [_type_name(value), "nested too deep"]}
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        fields = [str(f) for f in value._fields]
        return {"n": [_type_name(value), fields, [encode(v, depth + 1, limits) for v in tuple(value)]]}
    if kind in (tuple, list):
        if len(value) > limits.items:
            return {"o": [kind.__name__, f"of {len(value)} items"]}
        return {"t" if kind is tuple else "l": [encode(v, depth + 1, limits) for v in value]}
    if kind is dict:
        if len(value) > limits.items:
            return {"o": ["dict", f"of {len(value)} items"]}
        return {"d": [[encode(k, depth + 1, limits), encode(v, depth + 1, limits)] for k, v in value.items()]}
    if isinstance(value, Callback):
        return {"cb": [value.kind, {k: encode(v, depth + 1, limits) for k, v in value.params.items()}]}
    if hasattr(type(value), "__array__"):  # what numpy would make of it is what a check would read
        try:
            return _array(np.asarray(value))
        except Exception as exc:  # noqa: BLE001 - the learner's own __array__
            return {
                "o": [_type_name(value), f"cannot be read as numbers ({type(exc).__name__}: {_short(exc)})"]
            }
    return {"o": [_type_name(value), _short(value)]}


def dumps(obj) -> str:
    """JSON text of an encoded object, then base64: the form that crosses (a Python ``repr`` of it is
    the same text in quotes, so nothing needs to be unescaped on the other side)."""
    return _b64(json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("utf-8"))


# --- reading ---------------------------------------------------------------------------------------------


def loads(text: str, limits: Limits = LIMITS):
    """The JSON object in a :func:`dumps` text, checked for size first; ProtocolError otherwise."""
    if not isinstance(text, str):
        raise ProtocolError(f"the answer is a {type(text).__name__}, not text")
    if len(text) > limits.bytes:
        raise ProtocolError(f"the answer is {len(text):,} bytes, more than the {limits.bytes:,} allowed")
    try:
        raw = base64.b64decode(text.encode("ascii"), validate=True)
        return json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeError, binascii.Error, ValueError) as exc:
        raise ProtocolError(f"the answer is not readable ({type(exc).__name__})") from None
    except RecursionError:
        raise ProtocolError("the answer is nested too deep to read") from None


def _no_constant(name):
    raise ValueError(f"{name} is not JSON")


class _Budget:
    __slots__ = ("items",)

    def __init__(self, items: int):
        self.items = items

    def take(self, n: int) -> None:
        self.items -= n
        if self.items < 0:
            raise ProtocolError("the answer holds more numbers than the grader reads")


def decode(node, limits: Limits = LIMITS, *, build=None, _budget=None, _depth=0):
    """The value a :func:`encode` node stands for, checked as the module's docstring says.

    ``build(kind, params)``: how to make a :class:`Callback` node into a function, for a request that
    the judge made (the kernel side); None (reading a kernel's answer): a callback is refused. Named
    tuples come back as tuples unless ``build`` knows their type (``build("tuple:" + name, fields)``).
    """
    budget = _budget or _Budget(limits.items)
    budget.take(1)
    if node is None or isinstance(node, (bool, str)):
        if isinstance(node, str) and len(node) > limits.chars:
            raise ProtocolError(f"a string of {len(node):,} characters (at most {limits.chars:,})")
        return node
    if isinstance(node, int):
        return node
    if isinstance(node, float):
        return node
    if _depth >= limits.depth:
        raise ProtocolError(f"the answer is nested deeper than {limits.depth} levels")
    if isinstance(node, list) or not isinstance(node, dict) or len(node) != 1:
        raise ProtocolError("the answer has a part the grader does not know")
    ((tag, body),) = node.items()
    sub = dict(limits=limits, build=build, _budget=budget, _depth=_depth + 1)
    if tag in ("t", "l") and isinstance(body, list):
        items = [decode(v, **sub) for v in body]
        return tuple(items) if tag == "t" else items
    if tag == "d" and isinstance(body, list):
        out = {}
        for pair in body:
            if not (isinstance(pair, list) and len(pair) == 2):
                raise ProtocolError("a dict entry is not a key and a value")
            key = decode(pair[0], **sub)
            try:
                out[key] = decode(pair[1], **sub)
            except TypeError:
                raise ProtocolError("a dict key that cannot be a key") from None
        return out
    if tag == "a":
        return _decode_array(body, budget)
    if tag == "s" and isinstance(body, list) and len(body) == 2:
        return _decode_array([body[0], [], body[1]], budget)[()]
    if tag == "f" and body in ("nan", "inf", "-inf"):
        return float(body)
    if tag == "i" and isinstance(body, str) and len(body) <= _INT_DIGITS and body.lstrip("-").isdigit():
        return int(body)
    if tag == "c" and isinstance(body, list) and len(body) == 2:
        re_, im = (decode(v, **sub) for v in body)
        if not all(isinstance(v, float) for v in (re_, im)):
            raise ProtocolError("a complex number that is not two floats")
        return complex(re_, im)
    if tag == "n" and isinstance(body, list) and len(body) == 3:
        name, fields, values = body
        if not (isinstance(name, str) and isinstance(fields, list) and isinstance(values, list)):
            raise ProtocolError("a named tuple that is not a name, fields and values")
        items = tuple(decode(v, **sub) for v in values)
        if build is not None:
            return build("tuple:" + name, dict(zip(fields, items, strict=True)))
        return items
    if tag == "o" and isinstance(body, list) and len(body) == 2 and all(isinstance(v, str) for v in body):
        return Foreign(body[0][:_TEXT_CHARS], body[1][:_TEXT_CHARS])
    if tag == "cb" and build is not None and isinstance(body, list) and len(body) == 2:
        kind, params = body
        return build(kind, {k: decode(v, **sub) for k, v in params.items()})
    raise ProtocolError(f"the answer has a part the grader does not know ({str(tag)[:20]!r})")


def _decode_array(body, budget: _Budget) -> np.ndarray:
    if not (isinstance(body, list) and len(body) == 3):
        raise ProtocolError("an array that is not a dtype, a shape and data")
    dtype, shape, data = body
    if dtype not in DTYPES:
        raise ProtocolError(f"an array of dtype {str(dtype)[:20]!r}, which the grader does not read")
    if not (
        isinstance(shape, list)
        and len(shape) <= 8
        and all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n < 2**40 for n in shape)
    ):
        raise ProtocolError("an array whose shape is not a list of sizes")
    size = math.prod(shape)
    budget.take(size)
    if not isinstance(data, str):
        raise ProtocolError("an array whose data is not text")
    try:
        raw = base64.b64decode(data.encode("ascii"), validate=True)
    except (UnicodeError, binascii.Error):
        raise ProtocolError("an array whose data is not base64") from None
    dt = np.dtype(dtype)
    if len(raw) != size * dt.itemsize:
        raise ProtocolError(f"an array of shape {tuple(shape)} with {len(raw)} bytes of data")
    arr = np.frombuffer(raw, dtype=dt).reshape(shape).astype(dt.newbyteorder("="), copy=True)
    return arr


# --- outcomes: what one call of a learner's function gave ----------------------------------------------


class Raised(NamedTuple):
    """What a learner's function raised: ``kind`` ("error", "not_implemented", "exit", or what the
    kernel says kept it from calling: "undefined", "not_callable"), the exception's type name and
    its message (cut to :data:`MESSAGE_CHARS`); ``line``: the line of the learner's own notebook
    cell it was raised at, as text for the message (empty if none; wording only, never judged)."""

    kind: str
    type_name: str
    message: str
    line: str = ""


#: Characters of an exception's message that cross.
MESSAGE_CHARS = 2000

#: Characters of the learner's line an exception was raised at that cross.
LINE_CHARS = 300


class Outcome(NamedTuple):
    """One call of a learner's function: what it returned (``value``) or ``raised``; the names of the
    arguments it changed in place; and what the reference-use watch saw (``hit``: the forbidden
    function's dotted name, the reference function the learner's code called, whether the function
    *is* it; ``watch_off``: the watch was switched off)."""

    value: Any = None
    raised: Raised | None = None
    changed: tuple = ()
    hit: tuple | None = None
    watch_off: bool = False


#: A run of at least this many plain outcomes of one shape is sent as stacked arrays.
PACK_MIN = 8


def _signature(out: Outcome):
    """The packing key of a plain outcome (no error, nothing changed, nothing seen): a float64 array's
    shape, or a tuple or list of them; None for anything else."""
    if out.raised is not None or out.changed or out.hit is not None or out.watch_off:
        return None
    v = out.value
    if type(v) is np.ndarray and v.dtype == np.float64:
        return ("a", v.shape)
    if type(v) in (tuple, list) and 0 < len(v) <= 8:
        if all(type(a) is np.ndarray and a.dtype == np.float64 for a in v):
            return ("t" if type(v) is tuple else "l", tuple(a.shape for a in v))
    return None


def encode_outcomes(outcomes, limits: Limits = LIMITS) -> list:
    """A list of outcomes, runs of equal plain ones stacked into arrays (thousands of calls of a
    filter step cost a few numpy calls, not thousands of JSON nodes)."""
    out, k, n = [], 0, len(outcomes)
    while k < n:
        sig = _signature(outcomes[k])
        end = k + 1
        if sig is not None:
            while end < n and _signature(outcomes[end]) == sig:
                end += 1
        if sig is not None and end - k >= PACK_MIN:
            values = [o.value for o in outcomes[k:end]]
            if sig[0] == "a":
                stacks = [np.stack(values)]
            else:
                stacks = [np.stack([v[i] for v in values]) for i in range(len(sig[1]))]
            out.append({"k": [sig[0], end - k, [_array(s) for s in stacks]]})
            k = end
            continue
        o = outcomes[k]
        node = {"v": encode(o.value, 1, limits)}
        if o.raised is not None:
            node = {
                "e": [
                    str(o.raised.kind),
                    str(o.raised.type_name)[:200],
                    str(o.raised.message)[:MESSAGE_CHARS],
                    *([str(o.raised.line)[:LINE_CHARS]] if o.raised.line else []),
                ]
            }
        if o.changed:
            node["c"] = [str(c)[:100] for c in o.changed[:20]]
        if o.hit is not None:
            node["h"] = [str(o.hit[0])[:200], str(o.hit[1])[:200], bool(o.hit[2])]
        if o.watch_off:
            node["w"] = True
        out.append(node)
        k += 1
    return out


def decode_outcomes(nodes, limits: Limits = LIMITS) -> list[Outcome]:
    """The outcomes a kernel sent, checked as :func:`decode` checks values."""
    if not isinstance(nodes, list):
        raise ProtocolError("the outcomes are not a list")
    budget = _Budget(limits.items)
    out: list[Outcome] = []
    for node in nodes:
        if not isinstance(node, dict):
            raise ProtocolError("an outcome that is not a record")
        if "k" in node:
            out.extend(_unpack(node["k"], budget))
            continue
        extra = set(node) - {"v", "e", "c", "h", "w"}
        if extra or ("v" in node) == ("e" in node):
            raise ProtocolError("an outcome with parts the grader does not know")
        raised = None
        value = None
        if "e" in node:
            e = node["e"]
            if not (isinstance(e, list) and len(e) in (3, 4) and all(isinstance(s, str) for s in e)):
                raise ProtocolError("an error that is not a kind, a type and a message")
            raised = Raised(
                e[0][:40], e[1][:200], e[2][:MESSAGE_CHARS], e[3][:LINE_CHARS] if len(e) == 4 else ""
            )
        else:
            value = decode(node["v"], limits, _budget=budget)
        changed = node.get("c", [])
        if not (isinstance(changed, list) and all(isinstance(c, str) for c in changed)):
            raise ProtocolError("the changed arguments are not names")
        hit = node.get("h")
        if hit is not None and not (
            isinstance(hit, list) and len(hit) == 3 and isinstance(hit[0], str) and isinstance(hit[1], str)
        ):
            raise ProtocolError("a reference call that is not a name")
        watch_off = node.get("w", False)
        if not isinstance(watch_off, bool):
            raise ProtocolError("the watch flag is not a boolean")
        out.append(
            Outcome(
                value,
                raised,
                tuple(c[:100] for c in changed[:20]),
                None if hit is None else (hit[0][:200], hit[1][:200], bool(hit[2])),
                watch_off,
            )
        )
    return out


def _unpack(body, budget: _Budget) -> list[Outcome]:
    if not (isinstance(body, list) and len(body) == 3 and body[0] in ("a", "t", "l")):
        raise ProtocolError("a packed run that is not a kind, a count and arrays")
    kind, count, stacks = body
    if not (isinstance(count, int) and count >= 1 and isinstance(stacks, list) and 1 <= len(stacks) <= 8):
        raise ProtocolError("a packed run with a bad count")
    arrays = [_decode_array(s.get("a") if isinstance(s, dict) else None, budget) for s in stacks]
    if any(a.dtype != np.float64 or a.ndim < 1 or a.shape[0] != count for a in arrays):
        raise ProtocolError("a packed run whose arrays do not hold its count")
    if kind == "a":
        if len(arrays) != 1:
            raise ProtocolError("a packed run of arrays with more than one stack")
        return [Outcome(v) for v in arrays[0]]
    make = tuple if kind == "t" else list
    return [Outcome(make(parts)) for parts in zip(*arrays, strict=True)]
