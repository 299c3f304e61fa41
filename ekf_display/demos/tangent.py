"""Chapter 3's demo: the tangent line at a movable anchor, with its error bars."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import plotting as pl
from .base import Demo
from .controls import _finite, _slider_controls, _values
from .drawing import _one_axes
from .forms import ONE_PANEL_BOOK, ONE_PANEL_LIVE, ONE_PANEL_PHONE, Form
from .range_curve import (
    CURVE_POINTS,
    ERROR_BAR_X,
    FAR_OFFSET,
    NEIGHBOURHOOD,
    POSITION_SLIDER,
    RANGE_X_LIM,
    RANGE_Y,
    _range_axes,
    range_slope,
    range_tangent,
    true_range,
)


class TangentFrame(NamedTuple):
    """Chapter 3 at one anchor: curve and tangent on ``x``, error bars, and two computed errors."""

    x: np.ndarray
    r: np.ndarray
    tangent: np.ndarray
    anchor: float
    r_anchor: float
    slope: float
    bar_x: np.ndarray
    bar_curve: np.ndarray
    bar_tangent: np.ndarray
    error_near: float
    error_far: float


def tangent_frame(anchor: float) -> TangentFrame:
    """What chapter 3 draws for the tangent at ``anchor``; errors at anchor+1 m and anchor+FAR_OFFSET."""
    anchor = _finite("anchor", anchor)
    x = np.linspace(*RANGE_X_LIM, CURVE_POINTS)

    def err(at):
        return float(abs(range_tangent(at, anchor) - true_range(at)))

    return TangentFrame(
        x=x,
        r=true_range(x),
        tangent=range_tangent(x, anchor),
        anchor=anchor,
        r_anchor=float(true_range(anchor)),
        slope=float(range_slope(anchor)),
        bar_x=ERROR_BAR_X,
        bar_curve=true_range(ERROR_BAR_X),
        bar_tangent=range_tangent(ERROR_BAR_X, anchor),
        error_near=err(anchor + NEIGHBOURHOOD),
        error_far=err(anchor + FAR_OFFSET),
    )


def draw_tangent(ax, anchor: float = 3.0, form: Form = ONE_PANEL_LIVE):
    """Draw chapter 3's frame: the curve, its tangent at ``anchor``, red error bars."""
    fr = tangent_frame(anchor)
    ax.plot(fr.x, fr.r, color=pl.CURVE_COLOR, lw=2.5, label=f"true range r(x) = √(x² + {RANGE_Y**2:g})")
    ax.plot(
        fr.x,
        fr.tangent,
        color=pl.TANGENT_COLOR,
        lw=1.8,
        label=f"tangent: {fr.r_anchor:.3f} + {fr.slope:.3f}·(x − {fr.anchor:g})",
    )
    ax.vlines(
        fr.bar_x, fr.bar_curve, fr.bar_tangent, color=pl.ERROR_COLOR, lw=2.5, label="error (line − curve)"
    )
    ax.plot(fr.anchor, fr.r_anchor, "o", color="black", ms=7, zorder=5, label="anchor")
    _range_axes(
        ax,
        "x position [m]",
        f"Tangent at x0 = {fr.anchor:.1f} m: error {fr.error_near:.2f} m at x0 + {NEIGHBOURHOOD:g} m,\n"
        f"{fr.error_far:.2f} m at x0 + {FAR_OFFSET:g} m",
        form,
    )


def _render_tangent(fig, form=ONE_PANEL_LIVE, anchor=3.0):
    draw_tangent(_one_axes(fig, form), anchor=anchor, form=form)


def tangent_demo() -> Demo:
    """Chapter 3: the tangent line at a movable anchor, with red error bars.

    Live: an anchor slider. Static: one frame per anchor value.
    """
    return Demo(
        "tangent line and its error",
        _render_tangent,
        [{"anchor": v} for v in _values(*POSITION_SLIDER)],
        lambda show: _slider_controls(show, "anchor", "anchor x0 [m]", POSITION_SLIDER, 3.0),
        book=ONE_PANEL_BOOK,
        phone=ONE_PANEL_PHONE,
    )
