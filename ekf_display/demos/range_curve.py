"""Chapter 0's demo: the range curve against a line fixed at x = 0 and the tangent where you stand
(the range curve's helpers are chapter 3's too).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ekf_ref.models import range_to

from .. import plotting as pl
from .base import Demo
from .controls import _finite, _slider_controls, _values
from .drawing import _axis_fonts, _one_axes
from .forms import ONE_PANEL_BOOK, ONE_PANEL_LIVE, ONE_PANEL_PHONE, Form

# --- chapters 0 and 3: the range curve and its tangent ----------------------------------------------

#: The beacon sits at the origin and the robot walks along the line y = RANGE_Y (metres).
RANGE_Y = 3.0
RANGE_X_LIM = (0.0, 12.0)
RANGE_R_LIM = (0.0, 14.0)
#: Chapter 0's naive straight line is the tangent at x = 0, drawn once and never moved:
#: as you walk away from it, it is anchored ever farther from where you are.
FAR_ANCHOR_X = 0.0
#: Slider (min, max, step) of "your x" in chapter 0 and of the anchor in chapter 3, metres.
POSITION_SLIDER = (0.0, 10.0, 0.5)
#: Half-width of "near you" (metres) for the tangent's worst error there.
NEIGHBOURHOOD = 1.0
#: Chapter 3 reports the tangent's error this far beyond the anchor (the lesson's x0=3 → x=8).
FAR_OFFSET = 5.0
#: Chapter 3 draws red error bars at these x.
ERROR_BAR_X = np.arange(0.0, 12.01, 1.0)
CURVE_POINTS = 241


def true_range(x, y0: float = RANGE_Y):
    """Range from ``(x, y0)`` to the beacon at the origin: ``√(x² + y0²)``."""
    return range_to(x, y0)


def range_slope(x0, y0: float = RANGE_Y):
    """Slope ``dr/dx = x0 / r(x0)`` of the range curve at ``x0``."""
    return np.asarray(x0, dtype=float) / true_range(x0, y0)


def range_tangent(x, x0, y0: float = RANGE_Y):
    """The tangent line at ``x0`` evaluated at ``x``: ``r(x0) + r'(x0) (x - x0)``."""
    return true_range(x0, y0) + range_slope(x0, y0) * (np.asarray(x, dtype=float) - x0)


class RangeCurveFrame(NamedTuple):
    """Chapter 0 at one position: the curve, both lines on the grid ``x``, and their errors.

    far_error: |far line − curve| at ``x_you``; tangent_error: the tangent's worst |error| within
    ±NEIGHBOURHOOD of ``x_you``.
    """

    x: np.ndarray
    r: np.ndarray
    far_line: np.ndarray
    tangent: np.ndarray
    x_you: float
    r_you: float
    far_you: float
    far_error: float
    tangent_error: float


def range_curve_frame(x_you: float, far_anchor: float = FAR_ANCHOR_X) -> RangeCurveFrame:
    """What chapter 0 draws when you stand at ``x_you``."""
    x_you = _finite("x_you", x_you)
    far_anchor = _finite("far_anchor", far_anchor)
    x = np.linspace(*RANGE_X_LIM, CURVE_POINTS)
    near = np.linspace(x_you - NEIGHBOURHOOD, x_you + NEIGHBOURHOOD, 81)
    r_you = float(true_range(x_you))
    far_you = float(range_tangent(x_you, far_anchor))
    return RangeCurveFrame(
        x=x,
        r=true_range(x),
        far_line=range_tangent(x, far_anchor),
        tangent=range_tangent(x, x_you),
        x_you=x_you,
        r_you=r_you,
        far_you=far_you,
        far_error=abs(far_you - r_you),
        tangent_error=float(np.max(np.abs(range_tangent(near, x_you) - true_range(near)))),
    )


def draw_range_curve(ax, x_you: float = 3.0, form: Form = ONE_PANEL_LIVE):
    """Draw chapter 0's frame: the true range curve, the fixed (far-anchored) line and your tangent."""
    fr = range_curve_frame(x_you)
    ax.plot(fr.x, fr.r, color=pl.CURVE_COLOR, lw=2.5, label=f"true range r(x) = √(x² + {RANGE_Y**2:g})")
    ax.plot(
        fr.x,
        fr.far_line,
        color=pl.BAD_LINE_COLOR,
        ls="--",
        lw=1.5,
        label=f"line fixed at x = {FAR_ANCHOR_X:g}",
    )
    ax.plot(fr.x, fr.tangent, color=pl.TANGENT_COLOR, ls="--", lw=1.8, label="tangent where you stand")
    ax.vlines(fr.x_you, fr.r_you, fr.far_you, color=pl.ERROR_COLOR, lw=3, label="fixed line's error at you")
    ax.plot(fr.x_you, fr.r_you, "o", color="black", ms=7, zorder=5, label="you")
    _range_axes(
        ax,
        "your x position [m]  (beacon at the origin, you at y = 3 m)",
        f"At x = {fr.x_you:.1f} m the line fixed at x = {FAR_ANCHOR_X:g} is off by {fr.far_error:.2f} m;\n"
        f"your tangent is off by at most {fr.tangent_error:.2f} m within ±{NEIGHBOURHOOD:g} m",
        form,
    )


def _range_axes(ax, xlabel: str, title: str, form: Form = ONE_PANEL_LIVE) -> None:
    """Limits, labels, title, legend and grid shared by the range-curve figures of chapters 0 and 3."""
    ax.set_xlim(*RANGE_X_LIM)
    ax.set_ylim(*RANGE_R_LIM)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("range to beacon [m]")
    ax.set_title(title, fontsize=form.title)
    ax.legend(loc="upper left", fontsize=form.legend)
    ax.grid(alpha=0.3)
    _axis_fonts(ax, form)


def _render_range_curve(fig, form=ONE_PANEL_LIVE, x_you=3.0):
    draw_range_curve(_one_axes(fig, form), x_you=x_you, form=form)


def range_curve_demo() -> Demo:
    """Chapter 0: the true range curve vs a line fixed at x = 0 vs the tangent where you stand.

    Live: a slider for your x. Static: one frame per slider value.
    """
    return Demo(
        "range curve vs straight lines",
        _render_range_curve,
        [{"x_you": v} for v in _values(*POSITION_SLIDER)],
        lambda show: _slider_controls(show, "x_you", "your x [m]", POSITION_SLIDER, 3.0),
        book=ONE_PANEL_BOOK,
        phone=ONE_PANEL_PHONE,
    )
