"""Filter consistency: NIS, NEES and their chi-squared acceptance bounds.

If a filter's covariances are honest, the NIS ``yᵀ S⁻¹ y`` of an m-dimensional innovation is
chi-squared with m degrees of freedom, and the average of ``N`` independent values, times ``N``, is
chi-squared with ``N m`` degrees of freedom. That gives two-sided bounds on the average.
"""

from __future__ import annotations

import numpy as np
from scipy import special

#: Two-sided confidence level of the acceptance interval.
CONFIDENCE = 0.95

CONSISTENT = "consistent"
OVER_CONFIDENT = "over-confident"
UNDER_CONFIDENT = "under-confident"


def _quadratic_form(v, C, v_name, C_name):
    """``vᵀ C⁻¹ v`` over any leading axes, by a solve. v: (..., m); C: (..., m, m)."""
    try:
        v, C = np.asarray(v, dtype=float), np.asarray(C, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{v_name}, {C_name}: expected numeric arrays") from None
    if v.ndim < 1:
        raise ValueError(f"{v_name}: expected a vector (..., m), got a scalar")
    m = v.shape[-1]
    if C.shape != v.shape + (m,):
        raise ValueError(
            f"{C_name}: expected shape {v.shape + (m,)} to match {v_name} {v.shape}, got {C.shape}"
        )
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(C))):
        raise ValueError(f"{v_name}, {C_name}: contain a non-finite value")
    try:
        sol = np.linalg.solve(C, v[..., None])[..., 0]
    except np.linalg.LinAlgError:
        raise ValueError(f"{C_name}: is singular, cannot normalize by it") from None
    return np.einsum("...i,...i->...", v, sol)


def nis(y, S):
    """Normalized innovation squared ``yᵀ S⁻¹ y``. y: (..., m); S: (..., m, m). Returns shape (...)."""
    return _quadratic_form(y, S, "y", "S")


def nees(e, P):
    """Normalized estimation error squared ``eᵀ P⁻¹ e`` with ``e = x_true - x_est`` (angles wrapped)."""
    return _quadratic_form(e, P, "e", "P")


def chi2_bounds(dof: int, n_samples: int = 1, confidence: float = CONFIDENCE):
    """Two-sided acceptance interval for the *average* of ``n_samples`` chi²(dof) values::

        low, high = chi2_ppf(α/2, k) / n,  chi2_ppf(1 - α/2, k) / n,   k = dof · n,  α = 1 - confidence

    Returns ``(low, high)``; for one sample this is the interval of a single NIS value.
    """
    if dof < 1 or n_samples < 1:
        raise ValueError(f"dof and n_samples: expected >= 1, got {dof} and {n_samples}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence: expected a value in (0, 1), got {confidence}")
    alpha = 1.0 - confidence
    k = dof * n_samples
    return (
        float(chi2_ppf(alpha / 2, k) / n_samples),
        float(chi2_ppf(1 - alpha / 2, k) / n_samples),
    )


def chi2_ppf(q, k):
    """The chi²(k) quantile at q, ``2 · P⁻¹(k/2, q)``: what ``scipy.stats.chi2.ppf(q, k)`` computes.

    ``P⁻¹`` inverts the regularized lower incomplete gamma function (chi²(k) is Gamma(k/2, 2)).
    One ufunc call instead of scipy.stats' distribution machinery.
    """
    return 2.0 * special.gammaincinv(k / 2.0, q)


def verdict(average: float, dof: int, n_samples: int, confidence: float = CONFIDENCE) -> str:
    """``consistent``, ``over-confident`` (average above the bound: covariance too small) or
    ``under-confident`` (below: covariance too large)."""
    low, high = chi2_bounds(dof, n_samples, confidence)
    if not np.isfinite(average) or average > high:
        return OVER_CONFIDENT
    if average < low:
        return UNDER_CONFIDENT
    return CONSISTENT
