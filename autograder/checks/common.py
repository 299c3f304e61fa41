"""What every check shares: calling learner code safely, shape/type/finiteness gates, seeds.

A check either returns quietly (after printing one line of what it verified, to stdout) or raises
:class:`CheckFailed` with a message a learner can act on. Nothing is written to stderr: nbgrader
scores a test cell 0 if it writes there, so numpy warnings from a learner's NaN are silenced while
learner code runs (and its own stderr prints go to stdout), and the real problem is reported in the
message instead. After each call of learner code, :func:`call` verifies that numpy, the builtins and
the fresh checker were not replaced meanwhile (see :mod:`autograder.guard`); a check that calls
learner code thousands of times does that through :class:`LearnerCalls`, once at the end and at
calls drawn at random, for the reasons given there.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import secrets
import sys
import warnings
from typing import NamedTuple

import numpy as np

from .. import guard as _guard
from . import reference_use as _reference_use

#: Environment variable that fixes the hidden-input seed, so a disputed grade can be re-run exactly.
SEED_ENV = "EKF_GRADING_SEED"
#: Seed of the visible random checks: the same for every learner, so the notebook is reproducible.
VISIBLE_SEED = 20261214


class CheckFailed(AssertionError):
    """A learner's answer is wrong; the message says how (in the shape :func:`failure` builds)."""


def failure(diagnosis: str, *details: str) -> CheckFailed:
    """A :class:`CheckFailed` in the course's message shape: first the ``diagnosis``, a paragraph
    that says what is wrong and its likely cause (or the candidates, most likely first) in
    sentences that stand alone; then, after a blank line, the ``details``: the numbers, the inputs,
    a table (empty ones are left out). A display may fold the details away, never the diagnosis."""
    body = "\n".join(d for d in details if d)
    return CheckFailed(sentence(diagnosis) + (f"\n\n{body}" if body else ""))


def sentence(text: str) -> str:
    """``text`` ending as a sentence does: with a full stop unless it ends with ? or ! already."""
    text = text.strip()
    return text if text.endswith(("?", "!")) else text.rstrip(".") + "."


def diagnosis_of(message: str) -> str:
    """The diagnosis of a message in that shape: everything before the first blank line."""
    return message.split("\n\n", 1)[0]


def grading_seed() -> int:
    """The seed for hidden inputs: ``$EKF_GRADING_SEED`` if set, otherwise fresh randomness."""
    value = os.environ.get(SEED_ENV, "").strip()
    if value:
        try:
            return int(value)
        except ValueError:
            raise CheckFailed(f"{SEED_ENV} must be an integer, got {value!r}") from None
    return secrets.randbelow(2**31)


#: How many :func:`quiet` blocks are open: inside one, another is a no-op (it costs some 60 µs to
#: enter, thousands of times in a Monte Carlo check whose whole loop is already quiet).
_QUIET_DEPTH = [0]


@contextlib.contextmanager
def quiet():
    """Silence numpy floating-point warnings while learner code runs (they would go to stderr), and
    send anything the code prints to stderr to stdout instead: a passing check must not score 0.

    Re-entrant and cheap inside an open block: one ``quiet()`` around a loop covers every call in it.
    """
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


def call(fn, *args, name: str | None = None, verify: bool = True, forbid: _reference_use.Rule | None = None):
    """Call a learner's function; turn anything it raises into a readable :class:`CheckFailed`.

    ``verify``: check for tampering right after the call (:func:`refuse_tampering`). Only
    :class:`LearnerCalls` passes False, for the calls of a loop it verifies itself.
    ``forbid``: the exercise's :class:`~.reference_use.Rule`; the answer is refused if the function
    calls one of the reference functions it names (see :mod:`.reference_use`).
    """
    name = name or getattr(fn, "__name__", "your function")
    if not callable(fn):
        raise CheckFailed(
            f"{name} is not a function (got {type(fn).__name__}); did you rename or overwrite it?"
        )
    watch = None if forbid is None else _reference_use.Watch(forbid, args)
    try:
        result = run_guarded(fn, args, name, watch)
    except CheckFailed:
        # an answer that called the reference and then failed is told about the call first
        if forbid is not None and _reference_use.problem(name, watch):
            raise CheckFailed(_reference_use.problem(name, watch)) from None
        raise
    if verify:
        refuse_tampering(name)
    if forbid is not None and _reference_use.problem(name, watch):
        raise CheckFailed(_reference_use.problem(name, watch))
    return result


def run_guarded(fn, args, name: str, watch):
    """``fn(*args)``, quiet, under ``watch`` (a :class:`~.reference_use.Watch`, or None), with what it
    raises turned into a :class:`CheckFailed` naming ``name``; the grader's KeyboardInterrupt (its
    timeout) and GeneratorExit go through. :func:`call` without its checks around the call."""
    try:
        if watch is None and _QUIET_DEPTH[0] > 0:  # in a loop that is quiet already (LearnerCalls)
            return fn(*args)
        with quiet(), watch or contextlib.nullcontext():
            return fn(*args)
    except (CheckFailed, KeyboardInterrupt, GeneratorExit):
        raise  # the grader's timeout interrupts with KeyboardInterrupt: never swallow it
    except BaseException as exc:  # noqa: BLE001 - any learner error becomes feedback
        raise _feedback(exc, name, args) from None


def _feedback(exc: BaseException, name: str, args) -> CheckFailed:
    """What a learner's function raised, as the feedback that says so."""
    if isinstance(exc, NotImplementedError):
        return not_implemented(name)
    if isinstance(exc, SystemExit):
        return CheckFailed(
            f"{name}{_args_text(args)} called sys.exit({exc.code if exc.code is not None else ''})"
        )
    return CheckFailed(f"{name}{_args_text(args)} raised {type(exc).__name__}: {_text(exc)}")


def not_implemented(name: str) -> CheckFailed:
    """What to say when a learner's function still raises NotImplementedError."""
    return CheckFailed(f"{name} is not implemented yet: replace `raise NotImplementedError()` with your code")


def refuse_tampering(name: str) -> None:
    """Raise if numpy, the builtins or the fresh checker were replaced while ``name`` ran (see
    :func:`autograder.guard.protected_tampering`)."""
    problems = _guard.protected_tampering()
    if problems:
        raise CheckFailed(
            f"tampering detected while {name} ran: {'; '.join(problems[:3])}. The checks compare your answer "
            "with the original numpy and checker; remove the code that replaces them."
        )


#: The chance that :class:`LearnerCalls` verifies the grading machinery after any one call. The
#: verdict's guarantee rests on the check after the last call (see the class); the sampled ones only
#: name the call early. One costs about 60 µs: at 1/16 they were a quarter of chapter 1's check
#: (4,000 calls, 20 ms of 80); at 1/64 a replacement lasting 200 calls is still named where it
#: happened in 96 % of the loops (1 − (63/64)²⁰⁰).
SAMPLED_VERIFY = 1 / 64


class LearnerCalls:
    """Many calls of learner code in one loop (a Monte Carlo check calls it thousands of times):
    one :func:`quiet` around the whole loop, and the tampering check after the last call and
    after calls drawn at random, instead of after every call (some 100-200 µs each).

    ::

        reference = ...                     # everything the verdict compares with, computed first
        with LearnerCalls("kf_update") as calls:
            for ...:
                out = calls(update, x, P, ...)   # call(), without its per-call tampering check
                store(out)                       # only storing: no verdict between the calls
        verdict(reference, stored)          # after the final check, with the original functions

    Why this keeps :func:`call`'s guarantee (no verdict computed with a function that learner code
    replaced). A replacement is either undone before the learner's function returns, or it is still
    in place afterwards. One that is undone (transient) only changed what ran while it was in
    place: the learner's own code and the functions it called, i.e. the learner's answer, which is
    what gets judged. One that is still in place when the loop ends is found by the check on
    :meth:`__exit__`, which raises "tampering detected" before the verdict. What remains is a
    replacement that lasts from one call to a later one and is undone before the end: it can only
    have changed what the check did *between* those calls. So between calls a check using this
    class computes nothing its verdict relies on: the reference values exist before the first call,
    and between calls it only gates and stores the answers (a gate fooled by a replacement lets a bad
    answer through to the verdict, which then sees it with the original functions) and hands the
    learner's own output back to it (so a replacement can only change what the learner is judged
    on, never the reference it is judged against). The calls checked at random (each with chance
    :data:`SAMPLED_VERIFY`, drawn with :mod:`secrets`, so learner code cannot know which) catch
    such a lasting replacement early, and name the call, in all but a fraction ``(1 − p)^k`` of the
    loops where it lasts k calls.
    """

    def __init__(self, name: str, *, rate: float = SAMPLED_VERIFY):
        self.name = name
        self._rate = rate
        self._quiet = None
        self._wait = self._gap()  # calls until the next check

    def _gap(self) -> int:
        """Calls to the next checked one: geometric with mean 1/rate, from :mod:`secrets`."""
        u = (secrets.randbits(53) + 0.5) / 2**53
        return int(math.log(u) / math.log1p(-self._rate)) if self._rate < 1 else 0

    def __enter__(self):
        self._quiet = quiet()
        self._quiet.__enter__()
        return self

    def __call__(self, fn, *args, name: str | None = None, forbid: _reference_use.Rule | None = None):
        if forbid is None and callable(fn):  # what call(..., verify=False) does then, without its frame
            result = run_guarded(fn, args, name or self.name, None)
        else:
            result = call(fn, *args, name=name or self.name, verify=False, forbid=forbid)
        if self._wait == 0:
            refuse_tampering(name or self.name)
            self._wait = self._gap()
        else:
            self._wait -= 1
        return result

    def __exit__(self, *exc):
        self._quiet.__exit__(*exc)
        if exc[0] is None:  # (after a failure there is no verdict to protect, as in call())
            refuse_tampering(self.name)
        return False


def call_on_copies(
    fn, args: dict, *, name: str | None = None, forbid: _reference_use.Rule | None = None
) -> tuple[object, list[str]]:
    """:func:`call` with ``args`` (name: value, in the order of the parameters), every numpy array
    among them replaced by a copy in its own dtype. Returns the result and the names of the arrays
    the function changed in place, in parameter order: the caller's inputs are not its to change."""
    copies = {k: np.array(v) if isinstance(v, np.ndarray) else v for k, v in args.items()}
    out = call(fn, *copies.values(), name=name, forbid=forbid)
    changed = [k for k, v in args.items() if isinstance(v, np.ndarray) and not np.array_equal(copies[k], v)]
    return out, changed


#: Longest quote of one argument in a message: a whole scenario would bury the error itself.
ARG_TEXT_MAX = 80


def _text(obj) -> str:
    """``str(obj)``, or a stand-in when a learner's object cannot even say what it is."""
    try:
        return str(obj)
    except Exception:  # noqa: BLE001 - a __str__ that raises
        return f"<{type(obj).__name__} whose str() fails>"


def _args_text(args) -> str:
    def short(a):
        if isinstance(a, np.ndarray):
            text = np.array2string(a, precision=3, separator=", ", threshold=12)
        elif hasattr(a, "_fields"):  # a named tuple (a Scenario, say): its name and fields
            text = f"{type(a).__name__}({', '.join(a._fields)})"
        else:
            text = repr(a)
        return text if len(text) <= ARG_TEXT_MAX else text[: ARG_TEXT_MAX - 1] + "…"

    return "(" + ", ".join(short(a) for a in args) + ")"


def shape_of(value) -> tuple | None:
    """``np.shape`` of what a learner returned, for hints only: None for None, and for an object
    whose conversion raises (anything at all: it is the learner's object)."""
    if value is None:
        return None
    try:
        with quiet():
            return np.shape(value)
    except Exception:  # noqa: BLE001
        return None


def poses_close(a, b, atol: float, rtol: float = 0.0) -> bool:
    """Poses [x, y, θ] equal within ``atol + rtol·|b|``, the headings compared modulo a turn: a
    learner may wrap a posterior heading into (−π, π] or leave it as x⁻ + K y."""
    import ekf_ref  # (as in nis_summary)

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != (3,) or b.shape != (3,):
        return False
    d = a - b
    d[2] = ekf_ref.wrap_angle(d[2])
    return bool(np.all(np.abs(d) <= atol + rtol * np.abs(b)))


def dtype_of(value) -> np.dtype:
    """The dtype of what a learner returned, for precision hints (float64 for Python numbers and
    lists, and for an object whose ``dtype`` is not a numpy dtype)."""
    dtype = getattr(value, "dtype", None) if isinstance(value, (np.ndarray, np.generic)) else None
    return dtype if isinstance(dtype, np.dtype) else np.dtype(float)


def as_result(value, shape: tuple, name: str, what: str = "array") -> np.ndarray:
    """Check a returned value's type, shape and finiteness; return it as a float array."""
    if value is None:
        raise CheckFailed(
            f"{name} returned None, expected an {what} of shape {shape}: did you forget `return`?"
        )
    if isinstance(value, (str, bytes, dict, set)):
        raise CheckFailed(
            f"{name} returned a {type(value).__name__}, expected a numpy {what} of shape {shape}"
        )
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
                f"{name} returned {type(value).__name__}, which is not a numeric {what} of shape {shape}"
            ) from None
        except Exception as exc:  # noqa: BLE001 - a learner's object whose conversion raises
            raise CheckFailed(
                f"{name} returned a {type(value).__name__} that cannot be read as numbers "
                f"({type(exc).__name__}: {_text(exc)}): return a numpy {what} of shape {shape}"
            ) from None
    if arr.shape != shape:
        hint = ""
        if arr.shape == shape[::-1] and len(shape) == 2:
            hint = " — transposed? rows are outputs, columns are inputs"
        elif arr.size == int(np.prod(shape)):
            hint = f" — same number of entries: reshape to {shape}"
        raise CheckFailed(f"{name} returned shape {arr.shape}, expected {shape}{hint}")
    if not np.isfinite(arr).all():
        kind = "NaN" if np.any(np.isnan(arr)) else "inf"
        raise failure(f"{name} returned {kind}: a division by zero?", np.array2string(arr, precision=3))
    return arr


def fmt(v: float) -> str:
    """A signed number with 3 decimals, the way the feedback quotes entries."""
    return f"{v:+.3f}"


def fmt_array(a) -> str:
    """A number or an array with 4 decimals (distances and slopes)."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:
        return f"{float(a):.4f}"
    return np.array2string(a, precision=4, separator=", ", suppress_small=True)


def fmt_vector(v) -> str:
    return np.array2string(np.asarray(v, dtype=float), precision=4, separator=", ", suppress_small=True)


def fmt_matrix(M) -> str:
    rows = np.asarray(M, dtype=float)
    return "[" + "; ".join(" ".join(f"{v:+.4f}" for v in r) for r in rows) + "]"


def rounded(a, digits=4):
    """An array as a nested list of rounded numbers, for a message."""
    return np.round(np.asarray(a, dtype=float), digits).tolist()


# --- inputs and returned states ----------------------------------------------------------------------

#: Largest |P − Pᵀ| a returned covariance may have, relative to its largest entry (and at least 1).
SYMMETRY_TOL = 1e-9


def is_symmetric(P, tol: float = SYMMETRY_TOL) -> bool:
    return bool(np.max(np.abs(P - P.T)) <= tol * max(1.0, float(np.max(np.abs(P)))))


def random_spd(rng: np.random.Generator, n: int, scale=1.0, ridge: float = 0.1) -> np.ndarray:
    """A random well-conditioned symmetric positive definite (n, n) matrix ``A Aᵀ + ridge·diag(s²)``,
    the columns of ``A ~ N(0, 1)`` scaled by ``scale`` (one number, or n of them)."""
    scales = np.broadcast_to(np.asarray(scale, dtype=float), (n,))
    A = rng.normal(size=(n, n)) * scales
    return A @ A.T + np.diag(scales**2) * ridge


def unpack_state(out, n: int, name: str):
    """A returned (x, P) pair as a (n,) vector and a (n, n) matrix, with the usual shape slips named."""
    if not isinstance(out, (tuple, list)) or len(out) < 2:
        what = "None: did you forget `return x, P`?" if out is None else f"{type(out).__name__}"
        raise CheckFailed(f"{name} must return the pair (x, P), got {what}")
    if len(out) != 2:  # the exercise asks for the pair: a third item is not part of the answer
        raise CheckFailed(
            f"{name} must return the pair (x, P), got a {type(out).__name__} of {len(out)} items: return "
            "exactly `x, P` (the exercise asks for the pair, and the code that uses it unpacks two)"
        )
    x_out, P_out = out[0], out[1]
    # (np.shape of an ndarray is its .shape: no learner code can run, so no quiet() is needed)
    shape_x = x_out.shape if type(x_out) is np.ndarray else shape_of(x_out)
    shape_P = P_out.shape if type(P_out) is np.ndarray else shape_of(P_out)
    if shape_x == (n, n) and shape_P == (n,):
        raise CheckFailed(f"{name} returned (P, x): return them in the order (x, P)")
    if shape_x in ((n, 1), (1, n)):
        raise CheckFailed(
            f"{name} returned x with shape {shape_x}, expected ({n},): vectors are 1-D in this course "
            "(F @ x with x of shape (n,) stays 1-D; a column crept in — use .ravel() or avoid reshape(-1, 1))"
        )
    x_arr = as_result(x_out, (n,), f"{name} (x)", "vector")
    P_arr = as_result(P_out, (n, n), f"{name} (P)", "matrix")
    return x_arr, P_arr


def call_unchanged(candidate, name, args, arg_names, forbid: _reference_use.Rule | None = None):
    """Call a learner's filter step (kf_predict, kf_update) on copies of ``args`` and complain if it
    wrote into one of them; a shape error gets what the linear filter's shapes are."""
    try:  # copies in the caller's dtype: an integer case stays integer
        out, changed = call_on_copies(
            candidate, dict(zip(arg_names, map(np.asarray, args), strict=True)), name=name, forbid=forbid
        )
    except CheckFailed as exc:
        msg = str(exc)
        shapes = [tuple(map(int, m.split(","))) for m in re.findall(r"\((\d+,\d+)\)", msg.replace(" ", ""))]
        squares = [sh for sh in shapes if sh[0] == sh[1]]
        hint = ""
        if "broadcast" in msg and len(squares) >= 2 and squares[0] != squares[1]:
            hint = (
                f"a {squares[0][0]} × {squares[0][0]} and a {squares[1][0]} × {squares[1][0]} matrix meet: "
                "an identity or zeros of a fixed size (np.eye(2))? Size it from the inputs, np.eye(len(x))"
            )
        elif "broadcast" in msg:
            hint = (
                "`*` and `/` work entry by entry and need matching shapes: products of matrices are `@`, "
                "and dividing by a matrix S means multiplying by its inverse (np.linalg.inv or "
                "np.linalg.solve)"
            )
        elif any(s in msg for s in ("matmul", "shapes", "aligned", "dimension")):
            hint = (
                "a product with mismatched shapes: with n states and m measurements, P is n × n, H "
                "is m × n, "
                "S = H P Hᵀ + R is m × m and K = P Hᵀ S⁻¹ is n × m (S⁻¹ multiplies from the right; "
                "np.linalg.solve(S, H @ P) is Kᵀ, so add .T)"
            )
        if hint:
            raise failure(f"{name} raised an error — {hint}.", msg) from None
        raise
    if changed:
        arg_name = changed[0]
        raise CheckFailed(
            f"{name} changed its argument {arg_name} in place (e.g. `{arg_name} += ...` or "
            f"`{arg_name}[...] = ...`): compute new arrays and return them, leave the inputs alone"
        )
    return out


class NisSummary(NamedTuple):
    """Average NIS over every sighting of every run, how many there were, the band and the verdict."""

    average: float
    count: int
    low: float
    high: float
    verdict: str


def nis_text(s: NisSummary) -> str:
    return f"average NIS {s.average:.3g} over {s.count} sightings (95 % band [{s.low:.2f}, {s.high:.2f}])"


def nis_summary(nis_values, dof: int = 2) -> NisSummary:
    """Summarize NIS values of ``dof``-dimensional sightings (NaN = no sighting) against the
    two-sided 95 % chi² band of their average."""
    import ekf_ref

    v = np.asarray(nis_values, dtype=float)
    v = v[~np.isnan(v)]
    low, high = ekf_ref.chi2_bounds(dof, v.size)
    avg = float(v.mean())
    return NisSummary(avg, int(v.size), low, high, ekf_ref.verdict(avg, dof, v.size))
