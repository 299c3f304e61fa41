"""Plot helpers for the lesson's figures.

Each helper draws on an ``ax`` it is given and returns the artist(s) it made; none calls
``plt.show()``. The colours are the lesson's code, one per role, each with the one name the prose
uses for it (:data:`PALETTE`): the true function or path blue (a robot's true pose grey), a
linearization orange, the filter's estimate green, an error red, a deliberately bad line purple.

The palette (book/README.md, "Palette and contrast", says how it was chosen):

- every colour has a contrast of at least 3:1 against the white background of every figure
  (WCAG 2.1's minimum for graphics, :func:`contrast`), so a thin line or a small marker stays
  visible; Okabe and Ito's orange (#E69F00, 2.25:1), sky blue (2.31:1) and yellow (1.32:1) do not;
- every pair of role colours stays apart (CIE ΔE*ab of at least 15) for normal vision and as seen
  with each of the three dichromacies (``tests/book/test_figures.py``);
- every role also has its own line style, so that two lines never differ by colour alone
  (:data:`LINE_STYLES`, :func:`line_style`).

:func:`drawn_colors` lists the colours a drawn figure uses, with their names and contrast: the
book records it in each figure (``ekf_course/figures.py``) and its tests check it against the
prose.
"""

from __future__ import annotations

import numpy as np
from matplotlib.patches import Ellipse

from ekf_ref._validate import as_array, as_covariance, as_vector
from ekf_ref.consistency import CONFIDENCE, chi2_bounds

#: The lesson's colours by the name the prose gives them (sRGB), each at least 3:1 against white.
PALETTE = {
    "blue": "#0072B2",
    "orange": "#BE650D",
    "green": "#1B9E60",
    "red": "#B83538",
    "purple": "#951D8B",
    "grey": "#858585",
    "dark grey": "#4D4D4D",
    "black": "#000000",
}
#: The smallest contrast against the background a graphic colour may have (WCAG 2.1, 1.4.11).
MIN_GRAPHIC_CONTRAST = 3.0

#: The true function (a range curve, a true unicycle path, a Monte Carlo cloud).
CURVE_COLOR = PALETTE["blue"]
#: A linearization: tangent lines, frozen linear predictions, the EKF's linearized Gaussian.
TANGENT_COLOR = PALETTE["orange"]
#: The filter's estimate and its covariance ellipses.
ESTIMATE_COLOR = PALETTE["green"]
#: The robot's true path: grey and wide, under the estimate, which reads on top of it.
TRUTH_COLOR = PALETTE["grey"]
#: Errors: gaps between a curve and its approximation, innovations, acceptance bounds.
ERROR_COLOR = PALETTE["red"]
#: A deliberately bad approximation (the far-anchored line of chapter 0).
BAD_LINE_COLOR = PALETTE["purple"]
LANDMARK_COLOR = PALETTE["black"]
LANDMARK_MARKER = "*"
LANDMARK_SIZE = 140
#: Expected value lines (the dof of a chi² statistic).
REFERENCE_COLOR = PALETTE["dark grey"]

#: The line style of each role, so that lines differ by more than their colour.
CURVE_STYLE = "-"
TANGENT_STYLE = "--"
ESTIMATE_STYLE = "-"
TRUTH_STYLE = "-"  # and TRUTH_WIDTH: wider than every other line
ERROR_STYLE = "-."  # dash-dot: orange and red are close for some eyes, their dashes are not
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


#: A translucent fill (a band, a shaded region) or a cloud of at least this many translucent points
#: is shading, not a graphic that must stand out by itself: its edge or its density does.
CLOUD_POINTS = 100


def _luminance(rgb) -> float:
    """WCAG 2.1's relative luminance of an sRGB colour (components in [0, 1])."""
    c = np.asarray(rgb, dtype=float)[:3]
    c = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return float(c @ [0.2126, 0.7152, 0.0722])


def contrast(color, background="white") -> float:
    """WCAG 2.1's contrast ratio of two colours (1 to 21); a translucent ``color`` is composited
    over ``background`` first, as it is drawn."""
    from matplotlib.colors import to_rgb, to_rgba

    back = np.array(to_rgb(background))
    r, g, b, a = to_rgba(color)
    front = a * np.array([r, g, b]) + (1 - a) * back
    hi, lo = sorted((_luminance(front), _luminance(back)), reverse=True)
    return (hi + 0.05) / (lo + 0.05)


def color_name(color) -> str:
    """The prose's name of a colour of :data:`PALETTE`, else its hex code (``#rrggbb``)."""
    from matplotlib.colors import to_hex

    code = to_hex(color).upper()
    return next((name for name, value in PALETTE.items() if value.upper() == code), code)


def _artist_colors(artist):
    """(kind, rgba) of each colour an artist draws; kind is ``line``, ``marker``, ``edge`` or ``fill``."""
    from matplotlib.collections import Collection, PathCollection
    from matplotlib.colors import to_rgba, to_rgba_array
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    alpha = artist.get_alpha()
    alpha = 1.0 if alpha is None else alpha

    def faded(c):
        r, g, b, a = to_rgba(c)
        return (r, g, b, a * alpha)

    if isinstance(artist, Line2D):
        if artist.get_linestyle() not in ("None", "none", "", " ") and artist.get_linewidth() > 0:
            yield "line", faded(artist.get_color())
        if artist.get_marker() not in (None, "None", "none", "", " "):
            for c in (artist.get_markeredgecolor(), artist.get_markerfacecolor()):
                if to_rgba(c)[3] > 0:
                    yield "marker", faded(c)
    elif isinstance(artist, Patch):
        if artist.get_linewidth() > 0 and artist.get_edgecolor()[3] > 0:
            yield "edge", artist.get_edgecolor()
        if artist.get_fill() and artist.get_facecolor()[3] > 0:
            yield "fill", artist.get_facecolor()
    elif isinstance(artist, Collection):
        scatter = isinstance(artist, PathCollection)
        # A cloud of translucent points, or a translucent area (fill_between) with its edge.
        shading = len(artist.get_offsets()) >= CLOUD_POINTS if scatter else True
        if np.max(artist.get_linewidths(), initial=0) > 0:
            for c in to_rgba_array(artist.get_edgecolors()):
                if c[3] > 0:
                    yield ("fill" if shading and c[3] < 1 else "marker" if scatter else "edge"), tuple(c)
        for c in to_rgba_array(artist.get_facecolors()):
            if c[3] > 0:
                yield ("marker" if scatter and not (shading and c[3] < 1) else "fill"), tuple(c)


def drawn_colors(fig) -> list[dict]:
    """The colours a drawn figure uses for its graphics, each once: ``name`` (:func:`color_name`),
    ``kind`` (``line``, ``marker``, ``edge``; ``fill`` for shading, see :data:`CLOUD_POINTS`),
    ``contrast`` against its axes' background as drawn (translucency included) and ``label``.

    Text, axes frames, ticks and grid lines are not listed (text has its own, stricter rule).
    A translucent area (``fill_between``) with its edge, and a cloud of at least
    :data:`CLOUD_POINTS` translucent points, are listed as ``fill``: shading, not a line or a mark
    that must stand out by itself.
    """
    from matplotlib.colors import to_hex, to_rgba

    found = {}
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        back = ax.get_facecolor()
        if to_rgba(back)[3] == 0:
            back = fig.get_facecolor()
        # A legend's handles repeat the colours drawn (and a proxy's are drawn elsewhere too).
        for artist in [*ax.lines, *ax.patches, *ax.collections]:
            if not artist.get_visible() or artist is ax.patch:
                continue
            for kind, rgba in _artist_colors(artist):
                key = (to_hex(rgba[:3]).upper(), round(rgba[3], 3), kind)
                if key in found:
                    continue
                label = artist.get_label() if not str(artist.get_label()).startswith("_") else ""
                found[key] = {
                    "name": color_name(rgba[:3]),
                    "hex": key[0],
                    "alpha": key[1],
                    "kind": kind,
                    "contrast": round(contrast(rgba, back), 2),
                    "label": label,
                }
    return list(found.values())


#: Opaque: a translucent grey would fall under 3:1 against white.
TRUTH_ALPHA = 1.0
TRUTH_WIDTH = 2.5
ESTIMATE_WIDTH = 1.8
ELLIPSE_WIDTH = 1.2
ELLIPSE_ALPHA = 1.0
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
    "MIN_GRAPHIC_CONTRAST",
    "PALETTE",
    "TANGENT_COLOR",
    "TRUTH_COLOR",
    "CLOUD_POINTS",
    "color_name",
    "contrast",
    "cov_ellipse",
    "drawn_colors",
    "ellipse_axes",
    "line_style",
    "plot_nis",
    "plot_trajectory",
    "run_average",
]
