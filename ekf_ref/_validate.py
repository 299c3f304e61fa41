"""Boundary checks shared by every public function.

Each helper turns its input into a float array and raises a ``ValueError`` that names the argument,
the shape that was expected and what was received, so a learner never sees a traceback from deep
inside numpy. They run once, at the door of a public function; the algebra behind it trusts them.
"""

from __future__ import annotations

import numpy as np

#: Relative tolerance for "is this covariance symmetric?".
SYMMETRY_RTOL = 1e-8
#: Smallest eigenvalue allowed for a covariance, relative to its largest |entry|.
PSD_RTOL = 1e-10


def _shape_text(shape, batch: bool = False) -> str:
    """``(3,)``; ``(n, n)`` where any size will do; ``(N, 3)`` with the leading run axis."""
    dims = (["N"] if batch else []) + ["n" if s is None else str(s) for s in shape]
    return "(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")"


def as_array(name: str, value, shape: tuple, *, batch: bool = False) -> np.ndarray:
    """Return ``value`` as a finite float array of ``shape`` (``None`` = any length).

    With ``batch=True`` one extra leading axis (the Monte Carlo run) is expected.
    """
    want = ((None,) if batch else ()) + tuple(shape)
    if value is None:
        raise ValueError(f"{name}: expected an array of shape {_shape_text(shape, batch)}, got None")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name}: expected numbers in an array of shape {_shape_text(shape, batch)}, "
            f"got {type(value).__name__} {value!r:.60}"
        ) from None
    if arr.ndim != len(want) or any(w is not None and w != s for w, s in zip(want, arr.shape)):
        hint = ""
        if not batch and arr.ndim == 2 and 1 in arr.shape and len(shape) == 1:
            hint = f" (vectors are 1-D here: use {name}.ravel() instead of a column)"
        raise ValueError(f"{name}: expected shape {_shape_text(shape, batch)}, got {arr.shape}{hint}")
    finite = np.isfinite(arr)
    if not finite.all():
        bad = np.argwhere(~finite)[0]
        raise ValueError(
            f"{name}: contains a non-finite value ({arr[tuple(bad)]}) at index {tuple(int(i) for i in bad)}"
        )
    return arr


def as_vector(name: str, value, n: int | None = None, *, batch: bool = False) -> np.ndarray:
    """A finite 1-D float vector of length ``n`` (or a stack of them with ``batch=True``)."""
    return as_array(name, value, (n,), batch=batch)


def as_matrix(name: str, value, rows: int | None, cols: int | None, *, batch: bool = False) -> np.ndarray:
    """A finite 2-D float matrix of ``rows`` × ``cols``."""
    return as_array(name, value, (rows, cols), batch=batch)


def as_covariance(name: str, value, n: int | None = None, *, batch: bool = False) -> np.ndarray:
    """A finite, symmetric, positive semi-definite ``n`` × ``n`` covariance (or a stack of them).

    Symmetric: ``|C - Cᵀ| <= SYMMETRY_RTOL · scale`` entry by entry, with ``scale`` the largest
    |entry|. Semi-definite: every eigenvalue ``>= -PSD_RTOL · scale``, tested as "``C + PSD_RTOL ·
    scale · I`` has a Cholesky factor" (one factorization, far cheaper than the eigenvalues, which
    are computed only for the message).
    """
    arr = as_array(name, value, (n, n), batch=batch)
    scale = max(float(np.abs(arr).max(initial=0.0)), 1e-300)
    asym = float(np.abs(arr - arr.swapaxes(-1, -2)).max(initial=0.0))
    if asym > SYMMETRY_RTOL * scale:
        raise ValueError(
            f"{name}: covariance is not symmetric (largest |{name} - {name}.T| entry is {asym:.3g})"
        )
    try:
        np.linalg.cholesky(arr + PSD_RTOL * scale * np.eye(arr.shape[-1]))
    except np.linalg.LinAlgError:
        eig_min = float(np.linalg.eigvalsh(arr).min())
        raise ValueError(
            f"{name}: covariance is not positive semi-definite (smallest eigenvalue {eig_min:.3g})"
        ) from None
    return arr


def as_landmark(name: str, value) -> np.ndarray:
    """A landmark position ``(xL, yL)``."""
    return as_vector(name, value, 2)
