"""What the checks share: the gates an answer passes (type, shape, finiteness), formatting for
messages, random inputs, and the NIS summary.

A gate either returns the answer as float arrays or raises :class:`CheckFailed` with what a learner
needs: "returned None: did you forget `return`?", "returned shape (3, 1), expected (3,)", "returned
NaN: a division by zero?". What an answer is may be anything the learner's code returned, as it
came back from the kernel: :class:`~autograder.wire.Foreign` stands for an object that only its type
name describes.
"""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np

from ..errors import CheckFailed, diagnosis_of, failure, sentence
from ..kernel.calls import quiet
from ..wire import Foreign

#: Seed of the visible random checks: the same for every learner, so the notebook is reproducible.
VISIBLE_SEED = 20261214


def type_name(value) -> str:
    """The type of what a learner returned, as the messages name it."""
    return value.type_name if isinstance(value, Foreign) else type(value).__name__


__all__ = [
    "VISIBLE_SEED", "CheckFailed", "diagnosis_of", "failure", "sentence", "quiet", "type_name",
]  # fmt: skip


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


def lowest_dtype(value) -> np.dtype:
    """The least precise float dtype among what a learner returned (an array, or a tuple or list of
    them): float64 unless it came back in single or half precision."""
    items = value if isinstance(value, (tuple, list)) else (value,)
    dtypes = [dtype_of(v) for v in items]
    floats = [d for d in dtypes if d.kind == "f"]
    return min(floats, key=lambda d: d.itemsize) if floats else np.dtype(float)


def as_result(value, shape: tuple, name: str, what: str = "array") -> np.ndarray:
    """Check a returned value's type, shape and finiteness; return it as a float array."""
    if value is None:
        raise CheckFailed(
            f"{name} returned None, expected an {what} of shape {shape}: did you forget `return`?"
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
        what = "None: did you forget `return x, P`?" if out is None else f"{type_name(out)}"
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


def filter_shape_hint(name: str, msg: str, case=None) -> CheckFailed | None:
    """A better message for a linear filter step (kf_predict, kf_update) that raised a shape error."""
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
            "a product with mismatched shapes: with n states and m measurements, P is n × n, H is m × n, "
            "S = H P Hᵀ + R is m × m and K = P Hᵀ S⁻¹ is n × m (S⁻¹ multiplies from the right; "
            "np.linalg.solve(S, H @ P) is Kᵀ, so add .T)"
        )
    return failure(f"{name} raised an error — {hint}.", msg) if hint else None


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
