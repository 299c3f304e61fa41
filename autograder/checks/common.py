"""What the checks share: seeds, random inputs, formatting for messages, the dtype an answer came
back in, the message of a linear filter step's shape error, and the NIS summary. The gate an answer
passes (type, shape, finiteness) is :mod:`autograder.kernel.gate`: the kernel's loop programs read
their answers through it too.
"""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np

from ..errors import CheckFailed, diagnosis_of, failure, sentence
from ..kernel.calls import quiet

#: Seed of the visible random checks: the same for every learner, so the notebook is reproducible.
VISIBLE_SEED = 20261214


__all__ = ["VISIBLE_SEED", "CheckFailed", "diagnosis_of", "failure", "sentence", "quiet"]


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


def fmt(v: float) -> str:
    """A signed number with 3 decimals, the way the feedback quotes entries."""
    return f"{v:+.3f}"


def fmt_array(a) -> str:
    """A number or an array with 4 decimals."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:
        return f"{float(a):.4f}"
    return np.array2string(a, precision=4, separator=", ", suppress_small=True)


def fmt_matrix(M) -> str:
    rows = np.asarray(M, dtype=float)
    return "[" + "; ".join(" ".join(f"{v:+.4f}" for v in r) for r in rows) + "]"


def worst_entry(got, want) -> tuple:
    """The index of the entry where ``got`` is furthest from ``want`` (arrays of one shape)."""
    err = np.abs(np.asarray(got, dtype=float) - np.asarray(want, dtype=float))
    return tuple(int(i) for i in np.unravel_index(np.argmax(err), err.shape))


# --- inputs and returned states ----------------------------------------------------------------------

#: Largest |P − Pᵀ| a returned covariance may have, relative to its largest entry (and at least 1).
SYMMETRY_TOL = 1e-9


#: An answer computed in single (or half) precision is symmetric to this many of its type's rounding
#: steps: a float32 ``F @ P @ F.T + Q`` or Joseph form is off its transpose by a few of them.
SYMMETRY_ULPS = 64


def is_symmetric(P, tol: float = SYMMETRY_TOL, dtype=None) -> bool:
    """Whether ``P`` equals its transpose to ``tol`` of its largest entry (at least 1), or, for an
    answer that came back in a coarser float type ``dtype``, to :data:`SYMMETRY_ULPS` of that type's
    rounding steps (the tolerance policy: a right answer in single precision passes)."""
    if dtype is not None and np.dtype(dtype).kind == "f":
        tol = max(tol, SYMMETRY_ULPS * float(np.finfo(dtype).eps))
    return bool(np.max(np.abs(P - P.T)) <= tol * max(1.0, float(np.max(np.abs(P)))))


def first_not_spd(Ps, tol: float = SYMMETRY_TOL):
    """The first of the finite covariances in ``Ps`` (one (n, n) matrix or a stack (..., n, n)) that
    is not symmetric (to ``tol`` of its largest entry), else the first that is not positive definite:
    ``(index, "symmetric" or "positive definite", its smallest eigenvalue)``; None if all are both."""
    Ps = np.asarray(Ps, dtype=float)
    finite = np.all(np.isfinite(Ps), axis=(-1, -2))
    scale = np.max(np.abs(np.where(finite[..., None, None], Ps, 0.0)), axis=(-1, -2)) + 1e-300
    asymmetric = finite & (np.max(np.abs(Ps - np.swapaxes(Ps, -1, -2)), axis=(-1, -2)) > tol * scale)
    if asymmetric.any():
        return tuple(np.argwhere(asymmetric)[0]), "symmetric", np.nan
    with quiet():
        eig = np.linalg.eigvalsh(np.where(finite[..., None, None], Ps, np.eye(Ps.shape[-1])))
    indefinite = finite & (eig[..., 0] <= 0)
    if indefinite.any():
        k = tuple(np.argwhere(indefinite)[0])
        return k, "positive definite", float(eig[k][0])
    return None


def random_spd(rng: np.random.Generator, n: int, scale=1.0, ridge: float = 0.1) -> np.ndarray:
    """A random well-conditioned symmetric positive definite (n, n) matrix ``A Aᵀ + ridge·diag(s²)``,
    the columns of ``A ~ N(0, 1)`` scaled by ``scale`` (one number, or n of them)."""
    scales = np.broadcast_to(np.asarray(scale, dtype=float), (n,))
    A = rng.normal(size=(n, n)) * scales
    return A @ A.T + np.diag(scales**2) * ridge


def filter_shape_hint(name: str, msg: str, case=None) -> CheckFailed | None:
    """A better message for a linear filter step (kf_predict, kf_update) that raised a shape error
    (the shapes are read from the error's own text, after the call's description)."""
    said = msg.split(" raised ", 1)[-1]
    shapes = [tuple(map(int, m.split(","))) for m in re.findall(r"\((\d+,\d+)\)", said.replace(" ", ""))]
    squares = [sh for sh in shapes if sh[0] == sh[1]]
    hint = ""
    if "broadcast" in said and len(squares) >= 2 and squares[0] != squares[1]:
        hint = (
            f"a {squares[0][0]} × {squares[0][0]} and a {squares[1][0]} × {squares[1][0]} matrix meet: "
            "an identity or zeros of a fixed size (np.eye(2))? Size it from the inputs, np.eye(len(x))"
        )
    elif "broadcast" in said:
        hint = (
            "`*` and `/` work entry by entry and need matching shapes: products of matrices are `@`, "
            "and dividing by a matrix S means multiplying by its inverse (np.linalg.inv or "
            "np.linalg.solve)"
        )
    elif any(s in said for s in ("matmul", "shapes", "aligned", "dimension")):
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
