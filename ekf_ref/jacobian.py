"""Numerical Jacobians by central differences."""

from __future__ import annotations

import numpy as np

from ._validate import as_vector
from .angles import wrap_angle

#: Default step of the central difference. Its truncation error is O(ε²) ≈ 1e-10 and its rounding
#: error O(1e-16 / ε) ≈ 1e-11, both far below the 1e-4 tolerance the course checks with.
FD_EPS = 1e-5


def fd_jacobian(fun, x, eps: float = FD_EPS, angle_outputs="auto"):
    """Jacobian of ``fun`` at ``x`` by central differences: ``J[:, j] = (f(x+εe_j) - f(x-εe_j)) / 2ε``.

    fun: callable taking an (n,) vector and returning an (m,) vector (or a scalar, m = 1);
    x: (n,). Returns (m, n).

    ``angle_outputs`` says which output components are angles whose difference must be wrapped
    into (-π, π] before dividing, so that an output that jumps from +π to -π between the two
    evaluations still gives the right slope. ``"auto"`` (the default) wraps every component: for a
    smooth, non-angular output the difference over 2ε is far below π (unless its slope exceeds
    π / 2ε ≈ 1.6e5), so wrapping leaves it alone. Pass a sequence of indices to be explicit, or ``()``
    to wrap nothing.
    """
    x = as_vector("x", x)
    if not (np.isscalar(eps) and np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps: expected a finite step > 0, got {eps!r}")
    f0 = np.atleast_1d(np.asarray(fun(x), dtype=float))
    if f0.ndim != 1:
        raise ValueError(f"fun: expected it to return a vector (m,), got shape {f0.shape}")
    m, n = f0.shape[0], x.shape[0]
    if angle_outputs == "auto":
        wrap_idx = np.arange(m)
    else:
        wrap_idx = np.asarray(list(angle_outputs), dtype=int)
        if wrap_idx.size and (wrap_idx.min() < -m or wrap_idx.max() >= m):
            raise ValueError(f"angle_outputs: indices {wrap_idx.tolist()} out of range for {m} outputs")
    J = np.empty((m, n))
    for j in range(n):
        step = np.zeros(n)
        step[j] = eps
        diff = np.atleast_1d(np.asarray(fun(x + step), dtype=float)) - np.atleast_1d(
            np.asarray(fun(x - step), dtype=float)
        )
        if diff.shape != (m,):
            raise ValueError(f"fun: returned shape {diff.shape} at a nudged input, but {(m,)} at x")
        if wrap_idx.size:
            diff[wrap_idx] = wrap_angle(diff[wrap_idx])
        J[:, j] = diff / (2.0 * eps)
    return J
