"""Plot helpers for the lesson's figures.

Each helper draws on an ``ax`` it is given and returns the artist(s) it made; none calls
``plt.show()``. The colours are the lesson's code: the true function or path blue (a robot's true
pose faint grey), a linearization orange, the filter's estimate green, an error vermillion.

The colours are Okabe and Ito's palette ("Color Universal Design", 2002), chosen to stay distinct
for the common forms of colour blindness; and every role also has its own line style, so that two
lines never differ by colour alone (:data:`LINE_STYLES`, :func:`line_style`).
"""

from __future__ import annotations

import numpy as np
from matplotlib.patches import Ellipse

from ekf_ref._validate import as_array, as_covariance, as_vector
from ekf_ref.consistency import CONFIDENCE, chi2_bounds

#: Okabe–Ito colours by name (the palette's published sRGB values).
OKABE_ITO = {
    "orange": "#E69F00",
    "sky blue": "#56B4E9",
    "bluish green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish purple": "#CC79A7",
    "black": "#000000",
}

#: The true function (a range curve, a true unicycle path, a Monte Carlo cloud).
CURVE_COLOR = OKABE_ITO["blue"]
#: A linearization: tangent lines, frozen linear predictions, the EKF's linearized Gaussian.
TANGENT_COLOR = OKABE_ITO["orange"]
#: The filter's estimate and its covariance ellipses.
ESTIMATE_COLOR = OKABE_ITO["bluish green"]
#: The robot's true path, drawn faint so the estimate reads on top of it.
TRUTH_COLOR = "0.55"
#: Errors: gaps between a curve and its approximation, innovations, acceptance bounds.
ERROR_COLOR = OKABE_ITO["vermillion"]
#: A deliberately bad approximation (the far-anchored line of chapter 0).
BAD_LINE_COLOR = OKABE_ITO["reddish purple"]
LANDMARK_COLOR = "black"
LANDMARK_MARKER = "*"
LANDMARK_SIZE = 140
#: Expected value lines (the dof of a chi² statistic).
REFERENCE_COLOR = "0.3"

#: The line style of each role, so that lines differ by more than their colour.
CURVE_STYLE = "-"
TANGENT_STYLE = "--"
ESTIMATE_STYLE = "-"
TRUTH_STYLE = "-"  # and TRUTH_WIDTH: wider than every other line
ERROR_STYLE = "-."  # dash-dot: orange and vermillion are close for some eyes, their dashes are not
BAD_LINE_STYLE = (0, (5, 1.5, 1, 1.5, 1, 1.5))  # dash-dot-dot
REFERENCE_STYLE = ":"
LINE_STYLES = {
    "curve": (CURVE_COLOR, CURVE_STYLE),
    "tangent": (TANGENT_COLOR, TANGENT_STYLE),
    "estimate": (ESTIMATE_COLOR, ESTIMATE_STYLE),
    "truth": (TRUTH_COLOR, TRUTH_STYLE),
    "error": (ERROR_COLOR, ERROR_STYLE),
    "bad_line": (BAD_LINE_COLOR, BAD_LINE_STYLE),
    "reference": (REFERENCE_COLOR, REFERENCE_STYLE),
}


def line_style(role: str) -> dict:
    """``color`` and ``linestyle`` keywords of a role of :data:`LINE_STYLES` (``ax.plot(x, y, **line_style("error"))``)."""
    try:
        color, style = LINE_STYLES[role]
    except KeyError:
        raise ValueError(f"role: expected one of {sorted(LINE_STYLES)}, got {role!r}") from None
    return {"color": color, "linestyle": style}


TRUTH_ALPHA = 0.8
TRUTH_WIDTH = 2.5
ESTIMATE_WIDTH = 1.8
ELLIPSE_WIDTH = 1.2
ELLIPSE_ALPHA = 0.7
DEFAULT_N_SIGMA = 2.0


def _position_part(mean, cov):
    """The (2,) position mean and its (2, 2) covariance out of a 2-D point or a 3-D pose."""
    cov = as_covariance("cov", cov)
    if cov.shape[0] not in (2, 3):
        raise ValueError(f"cov: expected a (2, 2) position or (3, 3) pose covariance, got {cov.shape}")
    mean = as_vector("mean", mean)
    if mean.shape[0] not in (2, 3):
        raise ValueError(f"mean: expected a (2,) position or (3,) pose, got shape {mean.shape}")
    return mean[:2], cov[:2, :2]


def ellipse_axes(cov, n_sigma: float = DEFAULT_N_SIGMA):
    """Full width, full height and angle (degrees) of the ``n_sigma`` ellipse of a (2, 2) covariance.

    The width lies along the eigenvector of the largest eigenvalue; the angle is that vector's
    direction from the x axis, in (-90°, 90°].
    """
    if not (np.isscalar(n_sigma) and np.isfinite(n_sigma) and n_sigma > 0):
        raise ValueError(f"n_sigma: expected a finite number > 0, got {n_sigma!r}")
    cov = as_covariance("cov", cov, 2)
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0.0, None)  # a PSD matrix can have eigenvalues of -1e-17
    major = vecs[:, 1]
    angle = float(np.degrees(np.arctan2(major[1], major[0])))
    if angle <= -90.0:
        angle += 180.0
    elif angle > 90.0:
        angle -= 180.0
    width, height = 2.0 * n_sigma * np.sqrt(vals[::-1])
    return float(width), float(height), angle


def cov_ellipse(ax, mean, cov, n_sigma: float = DEFAULT_N_SIGMA, **kw):
    """Draw the ``n_sigma`` ellipse of a position covariance and return the ``Ellipse``.

    mean: (2,) or a (3,) pose; cov: (2, 2) or a (3, 3) pose covariance, of which the position block
    (top-left 2 × 2) is drawn. Keyword arguments go to :class:`matplotlib.patches.Ellipse`.
    """
    centre, block = _position_part(mean, cov)
    width, height, angle = ellipse_axes(block, n_sigma)
    style = {"fill": False, "edgecolor": ESTIMATE_COLOR, "linewidth": ELLIPSE_WIDTH}
    style.update(kw)
    patch = Ellipse(xy=tuple(centre), width=width, height=height, angle=angle, **style)
    ax.add_patch(patch)
    return patch


def _path(name, value, length=None):
    arr = np.asarray(value, dtype=float) if value is not None else None
    cols = arr.shape[-1] if arr is not None and arr.ndim == 2 else 3
    if cols not in (2, 3):
        raise ValueError(f"{name}: expected shape (T, 2) positions or (T, 3) poses, got {arr.shape}")
    arr = as_array(name, arr, (length, cols))
    return arr


def plot_trajectory(
    ax, truth, est=None, covs=None, landmarks=None, every: int = 10, n_sigma: float = DEFAULT_N_SIGMA
):
    """Draw a true path, optionally an estimate with its covariance ellipses, and landmarks.

    truth: (T, 2) or (T, 3); est: (T, 2) or (T, 3); covs: (T, 2, 2) or (T, 3, 3), one ellipse drawn
    at steps 0, every, 2·every, ...; landmarks: (L, 2). Returns a dict with keys ``truth``,
    ``est``, ``ellipses`` (a list) and ``landmarks``; missing parts are None (or []).
    """
    truth = _path("truth", truth)
    if not (isinstance(every, (int, np.integer)) and every >= 1):
        raise ValueError(f"every: expected an integer >= 1, got {every!r}")
    out = {"truth": None, "est": None, "ellipses": [], "landmarks": None}
    (out["truth"],) = ax.plot(
        truth[:, 0],
        truth[:, 1],
        color=TRUTH_COLOR,
        alpha=TRUTH_ALPHA,
        linewidth=TRUTH_WIDTH,
        label="truth",
        zorder=1,
    )
    if est is not None:
        est = _path("est", est)
        (out["est"],) = ax.plot(
            est[:, 0],
            est[:, 1],
            color=ESTIMATE_COLOR,
            linewidth=ESTIMATE_WIDTH,
            label="EKF estimate",
            zorder=3,
        )
    if covs is not None:
        if est is None:
            raise ValueError("covs: need est too (the ellipses are centred on the estimate)")
        covs = np.asarray(covs, dtype=float)
        if covs.ndim != 3 or covs.shape[0] != est.shape[0]:
            raise ValueError(f"covs: expected shape ({est.shape[0]}, n, n) like est, got {covs.shape}")
        for k in range(0, est.shape[0], every):
            out["ellipses"].append(cov_ellipse(ax, est[k], covs[k], n_sigma, alpha=ELLIPSE_ALPHA, zorder=2))
    if landmarks is not None:
        lms = as_array("landmarks", landmarks, (None, 2))
        out["landmarks"] = ax.scatter(
            lms[:, 0],
            lms[:, 1],
            marker=LANDMARK_MARKER,
            s=LANDMARK_SIZE,
            color=LANDMARK_COLOR,
            label="landmarks",
            zorder=4,
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return out


def run_average(values):
    """Average over the run axis of ``(runs, T)`` values, ignoring NaN; (T,) passes through.

    A step where every run is NaN stays NaN (no warning).
    """
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        return v
    if v.ndim != 2:
        raise ValueError(f"nis_values: expected shape (T,) or (runs, T), got {v.shape}")
    seen = ~np.isnan(v)
    count = seen.sum(axis=0)
    total = np.where(seen, v, 0.0).sum(axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def plot_nis(ax, nis_values, dof: int, n_runs: int | None = None, confidence: float = CONFIDENCE):
    """Plot NIS over time with the chi² acceptance band of its run average.

    nis_values: (T,) or (runs, T); 2-D input is averaged over runs ignoring NaN. ``n_runs`` is the
    number of runs in each average (default: 1 for 1-D input, the number of rows for 2-D); the band
    is ``chi2_bounds(dof, n_runs, confidence)`` and the dotted line the expected value ``dof``.
    Returns a dict with keys ``nis``, ``low``, ``high`` and ``expected`` (Line2D each).
    """
    v = np.asarray(nis_values, dtype=float)
    if v.ndim not in (1, 2) or v.shape[-1] == 0:
        raise ValueError(f"nis_values: expected shape (T,) or (runs, T) with T >= 1, got {v.shape}")
    if np.any(np.isinf(v)) or np.any(v[~np.isnan(v)] < 0):
        raise ValueError(
            "nis_values: NIS is a squared norm: expected finite values >= 0 (NaN = no measurement)"
        )
    if not (isinstance(dof, (int, np.integer)) and dof >= 1):
        raise ValueError(f"dof: expected an integer >= 1, got {dof!r}")
    if n_runs is None:
        n_runs = 1 if v.ndim == 1 else v.shape[0]
    low, high = chi2_bounds(dof, n_runs, confidence)
    avg = run_average(v)
    steps = np.arange(avg.shape[0])
    label = "NIS" if n_runs == 1 else f"NIS, mean of {n_runs} runs"
    (line,) = ax.plot(steps, avg, color=ESTIMATE_COLOR, marker=".", linewidth=1.0, label=label)
    band = f"{confidence * 100:g}% bounds"  # 99.9 %, not a rounded 100 %
    low_line = ax.axhline(low, color=ERROR_COLOR, linestyle=ERROR_STYLE, linewidth=1.2, label=band)
    high_line = ax.axhline(high, color=ERROR_COLOR, linestyle=ERROR_STYLE, linewidth=1.2)
    expected = ax.axhline(
        dof, color=REFERENCE_COLOR, linestyle=REFERENCE_STYLE, linewidth=1.2, label=f"expected = {dof}"
    )
    ax.set_xlabel("time step")
    ax.set_ylabel("NIS  yᵀ S⁻¹ y")
    return {"nis": line, "low": low_line, "high": high_line, "expected": expected}


__all__ = [
    "BAD_LINE_COLOR",
    "CURVE_COLOR",
    "ERROR_COLOR",
    "ESTIMATE_COLOR",
    "LANDMARK_COLOR",
    "LINE_STYLES",
    "OKABE_ITO",
    "TANGENT_COLOR",
    "TRUTH_COLOR",
    "line_style",
    "cov_ellipse",
    "ellipse_axes",
    "plot_nis",
    "plot_trajectory",
    "run_average",
]
