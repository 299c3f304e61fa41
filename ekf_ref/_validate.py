"""Boundary checks shared by every public function.

Each helper turns its input into a float array and raises a ``ValueError`` that names the argument,
the shape that was expected and what was received, so a learner never sees a traceback from deep
inside numpy.

The common case, a finite float64 ndarray of the right shape, is recognised first and returned as
is: the EKF checks half a dozen 3×3 arrays per step, where numpy's per-call overhead would cost more
than the filter's own arithmetic. Anything else takes the full path, which writes the messages.
"""

from __future__ import annotations

from functools import cache

# Bound at import: a cell that reassigns math's attributes cannot move the references (SECURITY.md).
from math import isfinite

import numpy as np

#: Relative tolerance for "is this covariance symmetric?".
SYMMETRY_RTOL = 1e-8
#: Smallest eigenvalue allowed for a covariance, relative to its largest one.
PSD_RTOL = 1e-10
#: Covariances up to this size get a closed-form Cholesky test (on Python floats, or on arrays of
#: entries for a stack); larger ones numpy's.
SMALL_COV = 3
#: How many distinct (n, n) noise covariances (Q, R) are remembered as already checked.
CHECKED_CACHE_SIZE = 32
#: Arrays up to this size are checked for inf and nan on Python floats, larger ones by numpy.
SMALL_FINITE = 16

_FLOAT = np.dtype(float)
_ALL = np.logical_and.reduce


def _shape_text(shape, batch: bool = False) -> str:
    """``(3,)``; ``(n, n)`` where any size will do; ``(N, 3)`` with the leading run axis."""
    dims = (["N"] if batch else []) + ["n" if s is None else str(s) for s in shape]
    return "(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")"


def as_array(name: str, value, shape: tuple, *, batch: bool = False) -> np.ndarray:
    """Return ``value`` as a finite float array of ``shape`` (``None`` = any length).

    With ``batch=True`` one extra leading axis (the Monte Carlo run) is expected.
    """
    want = ((None,) if batch else ()) + tuple(shape)
    if is_clean(value, want):
        return value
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
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"{name}: contains a non-finite value ({arr[tuple(bad)]}) at index {tuple(int(i) for i in bad)}"
        )
    return arr


def is_clean(value, want: tuple) -> bool:
    """True for a float64 ndarray of shape ``want`` (``None`` = any length) with finite entries only."""
    return _is_float_array(value, want) and _all_finite(value)


def _is_float_array(value, want: tuple) -> bool:
    """True for a float64 ndarray of shape ``want``: one that ``np.asarray(value, float)`` returns as is."""
    if type(value) is not np.ndarray or value.dtype != _FLOAT:
        return False
    shape = value.shape
    if shape == want:
        return True
    if len(shape) != len(want):
        return False
    for w, s in zip(want, shape):
        if w is not None and w != s:
            return False
    return True


def _all_finite(arr: np.ndarray) -> bool:
    if arr.size > SMALL_FINITE:
        # The ufunc's reduce, not ndarray.all(), whose dispatch costs as much as the test. (Not a
        # sum, as below: numpy warns on an overflowing or inf - inf sum, and a warning is stderr.)
        return bool(_ALL(np.isfinite(arr), axis=None))
    # A sum of Python floats is non-finite if any term is inf or nan (and, unlike numpy's, never
    # warns); finite terms whose sum overflows just take the full path, which finds nothing wrong.
    return isfinite(sum(arr.tolist() if arr.ndim == 1 else arr.ravel().tolist()))


def small_floats(value, n: int) -> list | None:
    """The ``n`` floats of a finite float64 ndarray of shape ``(n,)``; None for anything else.

    For the one-pose fast paths of the models: None sends the caller down its full, checking path.
    """
    if type(value) is np.ndarray and value.dtype == _FLOAT and value.shape == (n,):
        floats = value.tolist()
        if isfinite(sum(floats)):  # see _all_finite
            return floats
    return None


def pair_floats(a, n: int, b, m: int) -> tuple | None:
    """:func:`small_floats` of ``a`` (n,) and of ``b`` (m,) at once, as ``(a_floats, b_floats)``.

    The one-pose models take a pose and a control or a landmark; one call instead of two is a
    measurable part of a model that costs a few microseconds.
    """
    if (
        type(a) is np.ndarray
        and type(b) is np.ndarray
        and a.dtype == _FLOAT
        and b.dtype == _FLOAT
        and a.shape == (n,)
        and b.shape == (m,)
    ):
        fa, fb = a.tolist(), b.tolist()
        if isfinite(sum(fa) + sum(fb)):  # see _all_finite
            return fa, fb
    return None


def as_vector(name: str, value, n: int | None = None, *, batch: bool = False) -> np.ndarray:
    """A finite 1-D float vector of length ``n`` (or a stack of them with ``batch=True``)."""
    return as_array(name, value, (n,), batch=batch)


def as_matrix(name: str, value, rows: int | None, cols: int | None, *, batch: bool = False) -> np.ndarray:
    """A finite 2-D float matrix of ``rows`` × ``cols``."""
    return as_array(name, value, (rows, cols), batch=batch)


#: Covariances that passed as_covariance(..., remember=True): (shape, bytes) -> entries as floats.
_checked: dict = {}


def as_covariance(
    name: str, value, n: int | None = None, *, batch: bool = False, remember: bool = False
) -> np.ndarray:
    """A finite, symmetric, positive semi-definite ``n`` × ``n`` covariance.

    ``remember=True`` is for an (n, n) noise covariance passed unchanged every step (Q, R): a
    matrix whose exact contents already passed is not checked again.
    """
    key = None
    if remember and not batch and _is_float_array(value, (n, n)):
        key = (value.shape, value.tobytes())
        if key in _checked:
            return value
    arr = as_array(name, value, (n, n), batch=batch)
    if arr.ndim == 2 and 0 < arr.shape[0] <= SMALL_COV:
        _check_small_covariance(name, arr)
    else:
        _check_covariance(name, arr)
    if key is not None:
        if len(_checked) >= CHECKED_CACHE_SIZE:
            _checked.clear()  # many different matrices: a caller varying them, not a filter loop
        _checked[key] = arr.ravel().tolist()
    return arr


def noise_floats(name: str, value: np.ndarray, n: int) -> list:
    """The entries, row by row, of an (n, n) float64 noise covariance, checked as by
    ``as_covariance(name, value, n, remember=True)``: the first time its contents are seen only.

    For the EKF's float kernel, which needs Q and R as floats every step; callers have checked
    that ``value`` is a float64 ndarray of shape (n, n).
    """
    floats = _checked.get((value.shape, value.tobytes()))
    if floats is None:
        as_covariance(name, value, n, remember=True)  # raises, naming it, or remembers it
        floats = value.ravel().tolist()
    return floats


def _asymmetry_error(name: str, asym: float) -> ValueError:
    return ValueError(
        f"{name}: covariance is not symmetric (largest |{name} - {name}.T| entry is {asym:.3g})"
    )


def _not_psd_error(name: str, arr: np.ndarray) -> ValueError:
    eig_min = float(np.linalg.eigvalsh(arr).min())  # only for the message
    return ValueError(f"{name}: covariance is not positive semi-definite (smallest eigenvalue {eig_min:.3g})")


def _check_covariance(name: str, arr: np.ndarray) -> None:
    """Symmetry and semi-definiteness of an (n, n) or (N, n, n) array, by numpy ufuncs."""
    scale = max(float(np.abs(arr).max()), 1e-300)
    asym = float(np.abs(arr - arr.swapaxes(-1, -2)).max())
    if asym > SYMMETRY_RTOL * scale:
        raise _asymmetry_error(name, asym)
    # Smallest eigenvalue >= -PSD_RTOL·scale  <=>  P + PSD_RTOL·scale·I has a Cholesky factor, which
    # is much cheaper to try than the eigenvalues on a stack; those are computed only for the message.
    shift, n = PSD_RTOL * scale, arr.shape[-1]
    if n <= SMALL_COV:  # the closed form, on (N,) arrays: entry (i, j) of every matrix is row i*n + j
        if not _cholesky_succeeds(list(arr.reshape(-1, n * n).T), n, shift):
            raise _not_psd_error(name, arr)
        return
    try:
        np.linalg.cholesky(arr + shift * identity(n))
    except np.linalg.LinAlgError:
        raise _not_psd_error(name, arr) from None


def _check_small_covariance(name: str, arr: np.ndarray, f: list | None = None) -> None:
    """:func:`_check_covariance` on Python floats, for an (n, n) array with n <= SMALL_COV.

    The same tests with the same tolerances; only the Cholesky factorization is written out (see
    :func:`_cholesky_succeeds`), since numpy's call overhead is most of its cost on a 3×3.
    ``f``: the entries of ``arr`` row by row, if the caller has them already.
    """
    n = arr.shape[0]
    if f is None:
        f = arr.ravel().tolist()  # entry (i, j) is f[i * n + j]
    scale = max(max(f), -min(f), 1e-300)  # the largest |entry|
    if n == 3:  # the EKF's P, every step: the pairs written out
        asym = max(abs(f[1] - f[3]), abs(f[2] - f[6]), abs(f[5] - f[7]))
    else:
        asym = max([abs(f[i] - f[j]) for i, j in _mirror_pairs(n)], default=0.0)
    if asym > SYMMETRY_RTOL * scale:
        raise _asymmetry_error(name, asym)
    if not _cholesky_succeeds(f, n, PSD_RTOL * scale):
        raise _not_psd_error(name, arr)


@cache
def _mirror_pairs(n: int) -> tuple:
    """Flat indices of each entry above the diagonal of an n × n matrix and of its mirror image."""
    return tuple((i * n + j, j * n + i) for i in range(n) for j in range(i + 1, n))


def _cholesky_succeeds(f: list, n: int, shift: float) -> bool:
    """Whether the Cholesky factorization of ``A + shift·I`` exists, for n <= 3 (f: A row by row).

    Entries are floats, or (N,) arrays for a stack (then: whether it exists for every matrix).
    Like LAPACK, it reads the lower triangle. Cholesky fails at the first pivot that is not > 0; the
    pivots are those of the square-root-free form A = L D Lᵀ (D's diagonal, in closed form here).
    """
    d0 = f[0] + shift
    if n == 1 or not _positive(d0):
        return _positive(d0)
    a10 = f[n]
    d1 = f[n + 1] + shift - a10 * a10 / d0
    if n == 2 or not _positive(d1):
        return _positive(d1)
    a20, a21 = f[6], f[7]
    c21 = a21 - a20 * a10 / d0  # entry (2, 1) once column 0 is eliminated
    d2 = f[8] + shift - a20 * a20 / d0 - c21 * c21 / d1
    return _positive(d2)


def _positive(pivot) -> bool:
    """``pivot > 0`` (False for nan), for a float or for every entry of an array."""
    if type(pivot) is float:
        return pivot > 0.0
    return bool(pivot.min() > 0.0)


@cache
def identity(n: int) -> np.ndarray:
    """The read-only n × n identity, built once: ``np.eye`` costs a microsecond per call."""
    eye = np.eye(n)
    eye.setflags(write=False)
    return eye


def as_landmark(name: str, value) -> np.ndarray:
    """A landmark position ``(xL, yL)``."""
    return as_vector(name, value, 2)
