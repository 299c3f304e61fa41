"""The drawing helpers of the chapters' demos: their axes and margins, titles and fonts in a
:class:`~.forms.Form`, limits with an equal aspect, an ellipse's extent, the robot."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .forms import Form

#: Fixed margins so the axes never move between frames (a tight layout would re-fit each frame).
MARGINS = {"left": 0.11, "right": 0.97, "bottom": 0.13, "top": 0.85}
N_SIGMA = 2.0


def _one_axes(fig: Figure, form: Form | None = None):
    fig.clear()
    ax = fig.add_subplot()
    fig.subplots_adjust(**{**MARGINS, **((form and form.margins) or {})})
    return ax


def _two_axes(fig: Figure, width_ratios=(1.0, 1.0), wspace=0.3, margins=None):
    fig.clear()
    axes = fig.subplots(1, 2, gridspec_kw={"width_ratios": width_ratios})
    fig.subplots_adjust(**{**MARGINS, "left": 0.08, **(margins or {})}, wspace=wspace)
    return axes


def _stacked_axes(fig: Figure, height_ratios=(1.0, 1.0), hspace=0.3, margins=None):
    """Two axes one above the other (a phone form's layout of a two-panel demo)."""
    fig.clear()
    axes = fig.subplots(2, 1, gridspec_kw={"height_ratios": height_ratios})
    fig.subplots_adjust(**{**MARGINS, **(margins or {})}, hspace=hspace)
    return axes


def _title(ax, text: str, form: Form) -> None:
    """A panel's title; in a stacked (phone) form, rewrapped to the figure's width (the same words:
    a phone form shows what the book form does)."""
    if form.stacked:
        import textwrap

        # An average character of the default font is about 0.6 of its size wide; a title is
        # centred over its axes, which leave a margin at the left for the tick labels.
        chars = int(0.8 * form.figsize[0] * 72 / (0.6 * form.title))
        if any(len(line) > chars for line in text.split("\n")):
            text = textwrap.fill(" ".join(text.split()), chars)
    ax.set_title(text, fontsize=form.title)


def _axis_fonts(ax, form: Form) -> None:
    """Tick and axis labels at the form's size (the live form leaves matplotlib's)."""
    if form.ticks is None:
        return
    ax.tick_params(labelsize=form.ticks)
    ax.xaxis.label.set_fontsize(form.ticks)
    ax.yaxis.label.set_fontsize(form.ticks)


def _limits(points, pad: float):
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def _fill_equal(ax, xlim, ylim):
    """Set equal aspect by widening ``xlim`` or ``ylim`` to the axes box's shape, so the box stays put.

    (matplotlib's ``adjustable="datalim"`` would do this too, but logs a warning when both limits
    are fixed, and a notebook cell that writes to stderr looks broken.)
    """
    fig_w, fig_h = ax.figure.get_size_inches()
    pos = ax.get_position()
    box = (pos.height * fig_h) / (pos.width * fig_w)
    (x0, x1), (y0, y1) = xlim, ylim
    if (y1 - y0) / (x1 - x0) < box:
        grow = box * (x1 - x0) - (y1 - y0)
        y0, y1 = y0 - grow / 2, y1 + grow / 2
    else:
        grow = (y1 - y0) / box - (x1 - x0)
        x0, x1 = x0 - grow / 2, x1 + grow / 2
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")


def _ellipse_extent(mean, cov, n_sigma=N_SIGMA):
    """Corners of the bounding box of a position ellipse: (2, 2)."""
    half = n_sigma * np.sqrt(np.diag(np.asarray(cov)[:2, :2]))
    return np.array([np.asarray(mean)[:2] - half, np.asarray(mean)[:2] + half])


def _robot(ax, pose, color, length, label=None, alpha=1.0, zorder=5):
    """A dot with a heading arrow."""
    x, y, th = (float(v) for v in pose)
    ax.annotate(
        "",
        xy=(x + length * np.cos(th), y + length * np.sin(th)),
        xytext=(x, y),
        arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.5, "alpha": alpha},
        zorder=zorder,
    )
    return ax.plot(x, y, "o", color=color, markersize=6, alpha=alpha, label=label, zorder=zorder)[0]
