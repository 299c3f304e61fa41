"""The lesson's demos, each either live (ipywidgets) or static (a scrubbable animation).

Every demo has three layers:

- a *frame* function: pure numerics saying what to draw for given parameter values (testable
  without a display), e.g. :func:`tangent_frame`;
- a ``draw_*`` function drawing one frame on an ``ax``, e.g. :func:`draw_tangent`;
- a :class:`Demo` returned by the chapter's demo function (e.g. :func:`tangent_demo`) with
  :meth:`Demo.live` (widgets that redraw a figure into an ``Output``) and :meth:`Demo.static`
  (an HTML animation over the slider's range or a scripted sequence of button presses).

Displaying a :class:`Demo` picks the form from the environment variable ``EKF_DEMO_MODE``:
``static`` when the book is built (the page has no kernel, so a slider would be dead), ``live`` or
unset for a learner running the notebook.

Figures are :class:`matplotlib.figure.Figure` objects made without pyplot: none is registered with
pyplot, so none leaks and the notebook's inline backend never shows one a second time.
"""

from __future__ import annotations

import base64
import io
import os
from collections.abc import Callable, Sequence
from functools import lru_cache
from typing import NamedTuple

import ipywidgets as widgets
import matplotlib as mpl
import numpy as np
from IPython.display import HTML
from matplotlib.animation import FuncAnimation
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from PIL import Image

from . import plotting as pl
from .angles import wrap_angle
from .filters import ekf_predict, ekf_update
from .localizer import estimation_error, run_localizer
from .models import range_bearing_H, range_bearing_h, range_to, unicycle_F, unicycle_f
from .scenario import DEFAULT_Q_STD, DEFAULT_R_STD, DEFAULT_SEED, simulate

# --- display mode and rendering ---------------------------------------------------------------------

DEMO_MODE_ENV = "EKF_DEMO_MODE"
LIVE = "live"
STATIC = "static"

FIGSIZE = (6.0, 4.0)
#: Demos with a side panel (numbers, or a second view) are wider.
WIDE_FIGSIZE = (8.5, 4.0)
UPDATE_FIGSIZE = (7.6, 4.2)
STATIC_DPI = 90  # as the live figures: at 72 the axis labels of the book's animations were hard to read
LIVE_DPI = 90
#: A static animation has at most this many frames (each is an embedded PNG).
MAX_FRAMES = 30
SLIDER_INTERVAL_MS = 400
BUTTON_INTERVAL_MS = 900
#: The static HTML embeds every frame; this ceiling (MB) is far above what the demos need.
EMBED_LIMIT_MB = 20.0
TITLE_SIZE = 10
LEGEND_SIZE = 8
TEXT_SIZE = 8.5
#: Fixed margins so the axes never move between frames (a tight layout would re-fit each frame).
MARGINS = {"left": 0.11, "right": 0.97, "bottom": 0.13, "top": 0.85}
N_SIGMA = 2.0

_RENDER_RC = {
    "animation.embed_limit": EMBED_LIMIT_MB,
    "savefig.bbox": "standard",
    "savefig.facecolor": "white",
}


#: Colours kept when a PNG is palette-quantized: line art has few colours, and a palette PNG is
#: about a third of the size of the RGBA one matplotlib writes.
PNG_COLORS = 128


def _compact_png(data: bytes) -> bytes:
    """Re-encode PNG bytes with a palette of :data:`PNG_COLORS` colours."""
    # Maximum coverage keeps small, rare colours (a thin red innovation) that median cut merges away.
    with Image.open(io.BytesIO(data)) as im:
        pal = im.convert("RGB").quantize(colors=PNG_COLORS, method=Image.Quantize.MAXCOVERAGE)
    out = io.BytesIO()
    pal.save(out, format="png", optimize=True)
    return out.getvalue()


class _CompactFigure(Figure):
    """A figure whose PNGs written to a file object are palette-quantized.

    The static animation's writer saves each frame with ``savefig(buffer, format="png")``; this is
    the one place to shrink every embedded frame without touching the writer.
    """

    def savefig(self, fname, *args, **kwargs):
        if kwargs.get("format") != "png" or not hasattr(fname, "write"):
            return super().savefig(fname, *args, **kwargs)
        buf = io.BytesIO()
        super().savefig(buf, *args, **kwargs)
        fname.write(_compact_png(buf.getvalue()))


def demo_mode() -> str:
    """``"static"`` or ``"live"``, from ``EKF_DEMO_MODE`` (unset or empty means live)."""
    raw = os.environ.get(DEMO_MODE_ENV, "").strip().lower()
    if raw in ("", LIVE):
        return LIVE
    if raw == STATIC:
        return STATIC
    raise ValueError(f"{DEMO_MODE_ENV}: expected 'live' or 'static' (or unset), got {raw!r}")


def _thin(frames: Sequence, max_frames: int) -> list:
    """At most ``max_frames`` of ``frames``, evenly spaced, always keeping the first and the last."""
    if max_frames < 1:
        raise ValueError(f"max_frames: expected >= 1, got {max_frames}")
    frames = list(frames)
    if len(frames) <= max_frames:
        return frames
    idx = np.unique(np.round(np.linspace(0, len(frames) - 1, max_frames)).astype(int))
    return [frames[i] for i in idx]


class Demo:
    """One demo, shown live (widgets) or static (an animation) depending on ``EKF_DEMO_MODE``.

    render: ``render(fig, **params)`` draws one frame on a cleared figure; frames: the parameter
    dicts of the static animation, in order; controls: ``controls(show)`` builds the widget rows
    and calls ``show(**params)`` whenever a control changes (and once at the start).
    """

    def __init__(
        self,
        title: str,
        render: Callable,
        frames: Sequence[dict],
        controls: Callable,
        *,
        figsize=FIGSIZE,
        static_figsize=None,
        interval: float = SLIDER_INTERVAL_MS,
    ):
        self.title = title
        self.frames = tuple(dict(f) for f in frames)
        self.figsize = tuple(figsize)
        self.static_figsize = tuple(static_figsize or figsize)
        self.interval = interval
        self._render = render
        self._controls = controls

    def __repr__(self) -> str:
        return f"<Demo {self.title!r}: {len(self.frames)} static frames>"

    def figure(self, dpi: float = LIVE_DPI, figsize=None, **params) -> Figure:
        """A new figure with one frame drawn for ``params`` (not registered with pyplot)."""
        fig = _CompactFigure(figsize=figsize or self.figsize, dpi=dpi)
        self._render(fig, **params)
        return fig

    def png(self, dpi: float = LIVE_DPI, figsize=None, **params) -> bytes:
        """One frame as PNG bytes."""
        fig = self.figure(dpi=dpi, figsize=figsize, **params)
        buf = io.BytesIO()
        with mpl.rc_context(_RENDER_RC):
            fig.savefig(buf, format="png", dpi=dpi)
        fig.clear()
        return buf.getvalue()

    def live(self) -> widgets.Widget:
        """The interactive form: control rows above an ``Output`` holding the current figure."""
        out = widgets.Output()

        def show(**params):
            data = base64.b64encode(self.png(**params)).decode("ascii")
            out.outputs = (
                {
                    "output_type": "display_data",
                    "data": {"image/png": data, "text/plain": f"<figure: {self.title}>"},
                    "metadata": {},
                },
            )

        rows = self._controls(show)
        return widgets.VBox([*rows, out])

    def static(self, max_frames: int = MAX_FRAMES) -> HTML:
        """The kernel-free form: a scrubbable JavaScript animation with every frame embedded."""
        frames = _thin(self.frames, max_frames)
        fig = _CompactFigure(figsize=self.static_figsize, dpi=STATIC_DPI)

        def update(i):
            self._render(fig, **frames[i])
            return []

        with mpl.rc_context({**_RENDER_RC, "savefig.dpi": STATIC_DPI}):
            anim = FuncAnimation(
                fig, update, frames=len(frames), interval=self.interval, repeat=False, cache_frame_data=False
            )
            html = anim.to_jshtml(embed_frames=True, default_mode="once")
        fig.clear()
        return HTML(html)

    def _repr_mimebundle_(self, include=None, exclude=None):
        if demo_mode() == STATIC:
            return {"text/html": self.static().data, "text/plain": repr(self)}
        return self.live()._repr_mimebundle_(include=include, exclude=exclude)


def _one_axes(fig: Figure):
    fig.clear()
    ax = fig.add_subplot()
    fig.subplots_adjust(**MARGINS)
    return ax


def _two_axes(fig: Figure, width_ratios=(1.0, 1.0), wspace=0.3, margins=None):
    fig.clear()
    axes = fig.subplots(1, 2, gridspec_kw={"width_ratios": width_ratios})
    fig.subplots_adjust(**{**MARGINS, "left": 0.08, **(margins or {})}, wspace=wspace)
    return axes


def _slider(kind, description, lo, hi, step, value, **kw):
    return kind(
        value=value,
        min=lo,
        max=hi,
        step=step,
        description=description,
        style={"description_width": "initial"},
        **kw,
    )


def _values(lo, hi, step) -> list[float]:
    """The values a slider ``(lo, hi, step)`` can take, rounded against float drift."""
    n = int(round((hi - lo) / step))
    return [round(lo + i * step, 10) for i in range(n + 1)]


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


def _finite(name, value) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return v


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


def draw_range_curve(ax, x_you: float = 3.0):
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
    )


def _range_axes(ax, xlabel: str, title: str) -> None:
    """Limits, labels, title, legend and grid shared by the range-curve figures of chapters 0 and 3."""
    ax.set_xlim(*RANGE_X_LIM)
    ax.set_ylim(*RANGE_R_LIM)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("range to beacon [m]")
    ax.set_title(title, fontsize=TITLE_SIZE)
    ax.legend(loc="upper left", fontsize=LEGEND_SIZE)
    ax.grid(alpha=0.3)


def _render_range_curve(fig, x_you=3.0):
    draw_range_curve(_one_axes(fig), x_you=x_you)


def _slider_controls(show, param: str, description: str, spec, value):
    lo, hi, step = spec
    s = _slider(widgets.FloatSlider, description, lo, hi, step, value, readout_format=".1f")
    s.observe(lambda change: show(**{param: change["new"]}), names="value")
    show(**{param: s.value})
    return [s]


def range_curve_demo() -> Demo:
    """Chapter 0: the true range curve vs a line fixed at x = 0 vs the tangent where you stand.

    Live: a slider for your x. Static: one frame per slider value.
    """
    return Demo(
        "range curve vs straight lines",
        _render_range_curve,
        [{"x_you": v} for v in _values(*POSITION_SLIDER)],
        lambda show: _slider_controls(show, "x_you", "your x [m]", POSITION_SLIDER, 3.0),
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


def draw_tangent(ax, anchor: float = 3.0):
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
    )


def _render_tangent(fig, anchor=3.0):
    draw_tangent(_one_axes(fig), anchor=anchor)


def tangent_demo() -> Demo:
    """Chapter 3: the tangent line at a movable anchor, with red error bars.

    Live: an anchor slider. Static: one frame per anchor value.
    """
    return Demo(
        "tangent line and its error",
        _render_tangent,
        [{"anchor": v} for v in _values(*POSITION_SLIDER)],
        lambda show: _slider_controls(show, "anchor", "anchor x0 [m]", POSITION_SLIDER, 3.0),
    )


# --- chapter 2: the unicycle vs a frozen linear model -------------------------------------------------

UNICYCLE_START = (0.0, 0.0, 0.0)
#: Forward distance per step (metres).
UNICYCLE_SPEED = 0.5
UNICYCLE_STEPS = 20
#: Slider (min, max, step) of the turn rate, radians per step.
TURN_RATE_SLIDER = (0.0, 0.2, 0.01)
UNICYCLE_TURN = 0.12


class UnicycleFrame(NamedTuple):
    """True unicycle poses and the frozen linear prediction, (n+1, 3) each; gap: (n+1,) metres."""

    true: np.ndarray
    linear: np.ndarray
    gap: np.ndarray
    turn_rate: float


def frozen_linear_path(x0, u, n_steps: int) -> np.ndarray:
    """Poses of the linear model ``x_{k+1} = x_k + B0 u`` with B0 frozen at the start heading: (n+1, 3).

    ``B0 = [[cos θ0, 0], [sin θ0, 0], [0, 1]]``: the heading still counts up, but it never changes
    the direction of travel, so the path is a straight line.
    """
    x0 = np.asarray(x0, dtype=float)
    th = x0[2]
    B0 = np.array([[np.cos(th), 0.0], [np.sin(th), 0.0], [0.0, 1.0]])
    k = np.arange(n_steps + 1)[:, None]
    return x0 + k * (B0 @ np.asarray(u, dtype=float))


def unicycle_frame(turn_rate: float, n_steps: int = UNICYCLE_STEPS) -> UnicycleFrame:
    """True path (``unicycle_f`` iterated) and the frozen linear path for one turn rate."""
    turn_rate = _finite("turn_rate", turn_rate)
    if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 0):
        raise ValueError(f"n_steps: expected an integer >= 0, got {n_steps!r}")
    u = np.array([UNICYCLE_SPEED, turn_rate])
    true = np.empty((n_steps + 1, 3))
    true[0] = UNICYCLE_START
    for k in range(n_steps):
        true[k + 1] = unicycle_f(true[k], u)
    linear = frozen_linear_path(UNICYCLE_START, u, n_steps)
    gap = np.linalg.norm(true[:, :2] - linear[:, :2], axis=1)
    return UnicycleFrame(true, linear, gap, turn_rate)


@lru_cache(maxsize=1)
def _unicycle_limits():
    pts = [unicycle_frame(w).true[:, :2] for w in _values(*TURN_RATE_SLIDER)]
    pts.append(unicycle_frame(0.0).linear[:, :2])
    return _limits(np.concatenate(pts), pad=0.8)


def draw_unicycle(ax, turn_rate: float = UNICYCLE_TURN, step: int | None = None):
    """Draw chapter 2's frame: the true path and the frozen linear path up to ``step`` (default: all)."""
    fr = unicycle_frame(turn_rate)
    k = UNICYCLE_STEPS if step is None else int(np.clip(step, 0, UNICYCLE_STEPS))
    t, lin = fr.true[: k + 1], fr.linear[: k + 1]
    ax.plot(
        t[:, 0],
        t[:, 1],
        color=pl.CURVE_COLOR,
        lw=2.2,
        marker=".",
        label="true path (cos/sin model)",
        zorder=3,
    )
    ax.plot(
        lin[:, 0],
        lin[:, 1],
        color=pl.TANGENT_COLOR,
        ls="--",
        lw=1.8,
        marker=".",
        label="frozen linear model",
        zorder=3,
    )
    # Thin red links join the poses of the same step; the thick one is the gap now.
    ax.plot(
        np.stack([t[:, 0], lin[:, 0]]),
        np.stack([t[:, 1], lin[:, 1]]),
        color=pl.ERROR_COLOR,
        lw=0.7,
        alpha=0.6,
    )
    ax.plot(
        [t[-1, 0], lin[-1, 0]],
        [t[-1, 1], lin[-1, 1]],
        color=pl.ERROR_COLOR,
        lw=2.5,
        label="gap (linearization error)",
        zorder=1,
    )
    _robot(ax, t[-1], pl.CURVE_COLOR, 0.6)
    _robot(ax, lin[-1], pl.TANGENT_COLOR, 0.6)
    _fill_equal(ax, *_unicycle_limits())
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"Turn rate {fr.turn_rate:.2f} rad/step, {UNICYCLE_SPEED:g} m/step:\n"
        f"after {k} steps the frozen linear guess is {fr.gap[k]:.2f} m off",
        fontsize=TITLE_SIZE,
    )
    ax.legend(loc="upper left", fontsize=LEGEND_SIZE)
    ax.grid(alpha=0.3)


def _render_unicycle(fig, turn_rate=UNICYCLE_TURN, step=None):
    draw_unicycle(_one_axes(fig), turn_rate=turn_rate, step=step)


def _run_row(show_step, n_steps: int, interval_ms: int, value: int):
    """A Play button ("Run") linked to a step slider; returns (row, step slider)."""
    step = widgets.IntSlider(value=value, min=0, max=n_steps, description="step", continuous_update=True)
    play = widgets.Play(value=value, min=0, max=n_steps, step=1, interval=interval_ms, description="Run")
    widgets.jslink((play, "value"), (step, "value"))
    step.observe(lambda change: show_step(), names="value")
    return widgets.HBox([widgets.Label("Run"), play, step]), step


def _unicycle_controls(show):
    lo, hi, st = TURN_RATE_SLIDER
    turn = _slider(
        widgets.FloatSlider, "turn rate [rad/step]", lo, hi, st, UNICYCLE_TURN, readout_format=".2f"
    )

    def redraw():
        show(turn_rate=turn.value, step=step.value)

    row, step = _run_row(redraw, UNICYCLE_STEPS, 250, UNICYCLE_STEPS)
    turn.observe(lambda change: redraw(), names="value")
    redraw()
    return [turn, row]


def unicycle_demo() -> Demo:
    """Chapter 2: the true unicycle path vs a linear model frozen at the start heading.

    Live: a turn-rate slider and Run (plays the drive step by step). Static: one full drive per
    turn-rate value.
    """
    return Demo(
        "unicycle vs frozen linear model",
        _render_unicycle,
        [{"turn_rate": v} for v in _values(*TURN_RATE_SLIDER)],
        _unicycle_controls,
    )


# --- chapter 4: the EKF predict step ------------------------------------------------------------------

#: The lesson's worked example: at (2, 1) facing 30°, drive 1 m per step (and turn right a little).
PREDICT_START = (2.0, 1.0, np.deg2rad(30.0))
PREDICT_CONTROL = (1.0, -0.08)
PREDICT_P0_STD = (0.1, 0.1, 0.02)
#: Process noise per step in the robot's own frame: along-track [m], cross-track [m], heading [rad].
#: Odometry is worse at "how far" than at "which way", so the ellipse stretches along the travel.
PREDICT_NOISE_STD = (0.2, 0.03, 0.005)
PREDICT_MAX_STEPS = 20


def along_track_Q(theta: float, std=PREDICT_NOISE_STD) -> np.ndarray:
    """Process noise (3, 3) for a step taken along heading ``theta``, from robot-frame stds.

    The position block is ``Rot(θ) diag(σ_along², σ_cross²) Rot(θ)ᵀ``; the heading variance is σ_θ².
    """
    a, c, h = (float(s) for s in std)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    Q = np.zeros((3, 3))
    Q[:2, :2] = rot @ np.diag([a * a, c * c]) @ rot.T
    Q[2, 2] = h * h
    return Q


class PredictFrame(NamedTuple):
    """Means (k+1, 3) and covariances (k+1, 3, 3) after k predicts; F and Q of each step: (k, 3, 3)."""

    x: np.ndarray
    P: np.ndarray
    F: np.ndarray
    Q: np.ndarray


def predict_frame(n_steps: int) -> PredictFrame:
    """Dead reckoning: ``n_steps`` EKF predicts from :data:`PREDICT_START`, no measurements."""
    if not (isinstance(n_steps, (int, np.integer)) and 0 <= n_steps):
        raise ValueError(f"n_steps: expected an integer >= 0, got {n_steps!r}")
    u = np.asarray(PREDICT_CONTROL)
    xs, Ps = [np.asarray(PREDICT_START, dtype=float)], [np.diag(np.square(PREDICT_P0_STD))]
    Fs, Qs = [], []
    for _ in range(n_steps):
        Q = along_track_Q(xs[-1][2])
        Fs.append(unicycle_F(xs[-1], u))
        Qs.append(Q)
        pred = ekf_predict(xs[-1], Ps[-1], u, Q, unicycle_f, unicycle_F)
        xs.append(pred.x)
        Ps.append(pred.P)
    return PredictFrame(
        np.array(xs), np.array(Ps), np.array(Fs).reshape(-1, 3, 3), np.array(Qs).reshape(-1, 3, 3)
    )


@lru_cache(maxsize=1)
def _predict_limits():
    fr = predict_frame(PREDICT_MAX_STEPS)
    pts = np.concatenate([_ellipse_extent(x, P) for x, P in zip(fr.x, fr.P, strict=True)])
    return _limits(pts, pad=0.5)


def draw_predict(ax, n_steps: int = 0):
    """Draw chapter 4's frame: the predicted path and covariance ellipses after ``n_steps`` predicts."""
    fr = predict_frame(n_steps)
    ax.plot(
        fr.x[:, 0], fr.x[:, 1], color=pl.ESTIMATE_COLOR, lw=1.5, marker=".", label="predicted mean f(x, u)"
    )
    for x, P in zip(fr.x[:-1], fr.P[:-1], strict=True):
        pl.cov_ellipse(ax, x, P, N_SIGMA, alpha=0.3, lw=0.8)
    pl.cov_ellipse(ax, fr.x[-1], fr.P[-1], N_SIGMA, lw=2.2, label="2σ ellipse of P now")
    _robot(ax, fr.x[-1], pl.ESTIMATE_COLOR, 1.0)
    width, height, angle = pl.ellipse_axes(fr.P[-1][:2, :2], N_SIGMA)
    heading = np.degrees(fr.x[-1][2])
    ax.plot([], [], color=pl.ESTIMATE_COLOR, alpha=0.3, lw=0.8, label="earlier ellipses")
    _fill_equal(ax, *_predict_limits())
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"Predict only, step {n_steps}: P⁻ = F P Fᵀ + Q\n"
        f"2σ ellipse {width:.2f} m × {height:.2f} m, long axis at {angle:.0f}° (heading {heading:.0f}°)",
        fontsize=TITLE_SIZE,
    )
    ax.legend(loc="lower left", fontsize=LEGEND_SIZE)
    ax.grid(alpha=0.3)


def _render_predict(fig, n_steps=0):
    draw_predict(_one_axes(fig), n_steps=n_steps)


def _predict_controls(show):
    state = {"n": 0}
    step = widgets.Button(description="Step (predict)", button_style="success")
    reset = widgets.Button(description="Reset")
    status = widgets.Label()

    def redraw():
        step.disabled = state["n"] >= PREDICT_MAX_STEPS
        status.value = f"{state['n']} / {PREDICT_MAX_STEPS} steps" + (
            " (the end: press Reset)" if step.disabled else ""
        )
        show(n_steps=state["n"])

    def on_step(_):
        state["n"] = min(state["n"] + 1, PREDICT_MAX_STEPS)
        redraw()

    def on_reset(_):
        state["n"] = 0
        redraw()

    step.on_click(on_step)
    reset.on_click(on_reset)
    redraw()
    return [widgets.HBox([step, reset, status])]


def predict_demo() -> Demo:
    """Chapter 4: EKF predicts with no measurement; the ellipse grows and tilts with the heading.

    Live: Step and Reset buttons. Static: steps 0 … PREDICT_MAX_STEPS.
    """
    return Demo(
        "EKF predict",
        _render_predict,
        [{"n_steps": k} for k in range(PREDICT_MAX_STEPS + 1)],
        _predict_controls,
        interval=BUTTON_INTERVAL_MS,
    )


# --- chapter 5: the EKF update step -------------------------------------------------------------------

#: The lesson's worked example: predicted pose (2, 1, 0.3 rad), landmark at (5, 5).
UPDATE_PRIOR = (2.0, 1.0, 0.3)
UPDATE_P0_STD = (0.8, 0.8, 0.2)
#: Where the robot really is (it holds still during this demo).
UPDATE_TRUTH = (2.3, 0.75, 0.22)
#: Sensor noise std: range [m], bearing [rad] (the lesson's R = 0.01 rad² for the bearing).
UPDATE_R_STD = (0.15, 0.1)
#: Process noise std of one Predict while holding still: x, y [m], θ [rad].
UPDATE_Q_STD = (0.2, 0.2, 0.05)
UPDATE_LANDMARK = (5.0, 5.0)
#: Slider (min, max, step) for both landmark coordinates, metres.
LANDMARK_SLIDER = (-3.0, 8.0, 0.5)
UPDATE_LIMITS = ((-3.8, 8.8), (-3.8, 8.8))
#: No sighting when the landmark is closer than this to the robot or its estimate (metres).
MIN_SENSE_RANGE = 0.5
UPDATE_SEED = 5
START, PREDICT, UPDATE, SKIPPED = "start", "predict", "update", "skipped"
ACTION_LABELS = {START: "Start", PREDICT: "Predict", UPDATE: "Sense + Update", SKIPPED: "Sense (too close)"}


class UpdateFrame(NamedTuple):
    """The state after one event: the prior and posterior, and for an update its pieces.

    action: start / predict / update / skipped; landmark: (2,) for a sensing event; x_prior, P_prior:
    before the event; x, P: after; z_pred = h(x⁻), z, y, S, K: None unless the action is an update.
    """

    action: str
    landmark: np.ndarray | None
    x_prior: np.ndarray
    P_prior: np.ndarray
    x: np.ndarray
    P: np.ndarray
    z_pred: np.ndarray | None = None
    z: np.ndarray | None = None
    y: np.ndarray | None = None
    S: np.ndarray | None = None
    K: np.ndarray | None = None


def sensor_reading(index: int, landmark) -> np.ndarray:
    """The ``index``-th noisy range-bearing reading of ``landmark`` from :data:`UPDATE_TRUTH`: (2,).

    Each reading has its own seeded noise, so replaying the same presses gives the same numbers.
    """
    noise = np.random.default_rng([UPDATE_SEED, int(index)]).standard_normal(2) * np.asarray(UPDATE_R_STD)
    z = range_bearing_h(UPDATE_TRUTH, landmark) + noise
    z[1] = wrap_angle(z[1])
    return z


def _check_events(events):
    out = []
    for i, ev in enumerate(events):
        if not (isinstance(ev, (tuple, list)) and len(ev) == 2 and ev[0] in (PREDICT, UPDATE)):
            raise ValueError(
                f"events[{i}]: expected ('{PREDICT}', None) or ('{UPDATE}', (xL, yL)), got {ev!r}"
            )
        lm = None if ev[0] == PREDICT else np.asarray(ev[1], dtype=float)
        if lm is not None and (lm.shape != (2,) or not np.all(np.isfinite(lm))):
            raise ValueError(f"events[{i}]: the landmark must be two finite numbers, got {ev[1]!r}")
        out.append((ev[0], lm))
    return out


def update_history(events=()) -> list[UpdateFrame]:
    """Replay ``events`` (``("predict", None)`` or ``("update", (xL, yL))``) from the prior.

    Returns one :class:`UpdateFrame` per event, after a first ``start`` frame. Predict holds the
    robot still (``u = 0``), so it only adds Q; each update uses a fresh seeded reading.
    """
    Q = np.diag(np.square(UPDATE_Q_STD))
    R = np.diag(np.square(UPDATE_R_STD))
    x = np.asarray(UPDATE_PRIOR, dtype=float)
    P = np.diag(np.square(UPDATE_P0_STD))
    frames = [UpdateFrame(START, None, x, P, x, P)]
    n_readings = 0
    for action, lm in _check_events(events):
        if action == PREDICT:
            pred = ekf_predict(x, P, np.zeros(2), Q, unicycle_f, unicycle_F)
            frames.append(UpdateFrame(PREDICT, None, x, P, pred.x, pred.P))
            x, P = pred.x, pred.P
            continue
        too_close = (
            min(np.hypot(*(lm - x[:2])), np.hypot(*(lm - np.asarray(UPDATE_TRUTH[:2])))) < MIN_SENSE_RANGE
        )
        if too_close:
            frames.append(UpdateFrame(SKIPPED, lm, x, P, x, P))
            continue
        z = sensor_reading(n_readings, lm)
        n_readings += 1
        up = ekf_update(
            x, P, z, R, lambda s, lm=lm: range_bearing_h(s, lm), lambda s, lm=lm: range_bearing_H(s, lm)
        )
        frames.append(UpdateFrame(UPDATE, lm, x, P, up.x, up.P, range_bearing_h(x, lm), z, up.y, up.S, up.K))
        x, P = up.x, up.P
    return frames


def directional_std(P, x, landmark) -> tuple[float, float]:
    """Position std (m) of covariance ``P`` along the line from ``x`` to ``landmark`` and across it."""
    d = np.asarray(landmark, dtype=float) - np.asarray(x, dtype=float)[:2]
    along = d / np.linalg.norm(d)
    across = np.array([-along[1], along[0]])
    B = np.asarray(P)[:2, :2]
    return float(np.sqrt(along @ B @ along)), float(np.sqrt(across @ B @ across))


def _ray_end(pose, r, bearing):
    ang = pose[2] + bearing
    return pose[0] + r * np.cos(ang), pose[1] + r * np.sin(ang)


def _vec(v, fmt=".2f") -> str:
    return "[" + ", ".join(f"{float(a):{fmt}}" for a in v) + "]"


def _update_text(fr: UpdateFrame, n_updates: int) -> str:
    """The numbers of one event, for the side panel."""
    if fr.action == START:
        return (
            f"Prior  x̂⁻ = {_vec(fr.x)}\n"
            f"std    σ  = {_vec(np.sqrt(np.diag(fr.P)))}\n"
            f"sensor σ  = {_vec(UPDATE_R_STD)}\n\n"
            "Press Sense + Update."
        )
    if fr.action == PREDICT:
        sx0, sy0 = np.sqrt(np.diag(fr.P_prior)[:2])
        sx1, sy1 = np.sqrt(np.diag(fr.P)[:2])
        return (
            "Predict, robot holding still:\n"
            "mean unchanged, P⁻ = P + Q\n\n"
            f"σx  {sx0:.2f} → {sx1:.2f} m\n"
            f"σy  {sy0:.2f} → {sy1:.2f} m"
        )
    if fr.action == SKIPPED:
        return f"Landmark within {MIN_SENSE_RANGE:g} m:\nits bearing is unreliable,\nno update."
    rows = "\n".join("  " + _vec(row, "+.2f") for row in fr.K)
    a0, c0 = directional_std(fr.P_prior, fr.x_prior, fr.landmark)
    a1, c1 = directional_std(fr.P, fr.x_prior, fr.landmark)
    return (
        f"Sense + Update #{n_updates}    [m, rad]\n"
        f"expected ẑ = h(x̂⁻)  {_vec(fr.z_pred)}\n"
        f"measured z          {_vec(fr.z)}\n"
        f"innovation y = z − ẑ {_vec(fr.y, '+.2f')}\n"
        f"gain K (rows x, y, θ):\n{rows}\n"
        f"σ toward landmark {a0:.2f} → {a1:.2f} m\n"
        f"σ across it       {c0:.2f} → {c1:.2f} m"
    )


def _update_legend_handles():
    """Always the same entries, so the legend never changes size between frames."""
    est, truth = pl.ESTIMATE_COLOR, pl.TRUTH_COLOR
    return [
        Line2D([], [], color=truth, marker="o", ls="none", label="true pose"),
        Line2D([], [], color=est, marker="o", ls="none", label="estimate x̂"),
        Line2D([], [], color=est, ls="--", alpha=0.6, label="2σ before"),
        Line2D([], [], color=est, lw=2.2, label="2σ after"),
        Line2D(
            [], [], color=pl.LANDMARK_COLOR, marker=pl.LANDMARK_MARKER, ms=11, ls="none", label="landmark"
        ),
        Line2D([], [], color=est, ls=":", lw=1.5, label="expected ẑ = h(x̂⁻)"),
        Line2D([], [], color=pl.CURVE_COLOR, lw=1.2, label="measured z, drawn from x̂⁻"),
        Line2D([], [], color=pl.ERROR_COLOR, lw=2.5, label="innovation y"),
    ]


def draw_update(ax, events=(), landmark=UPDATE_LANDMARK, text_ax=None):
    """Draw chapter 5's frame after ``events``; ``landmark`` is where the landmark marker sits now.

    If the last event sensed this landmark, the expected and measured rays and the innovation are
    drawn. With ``text_ax``, the numbers (ẑ, z, y, K) and the legend go there.
    """
    history = update_history(events)
    fr = history[-1]
    n_updates = sum(h.action == UPDATE for h in history)
    lm = np.asarray(landmark, dtype=float)
    _robot(ax, UPDATE_TRUTH, pl.TRUTH_COLOR, 0.8)
    pl.cov_ellipse(ax, fr.x_prior, fr.P_prior, N_SIGMA, ls="--", alpha=0.6, lw=1.2)
    pl.cov_ellipse(ax, fr.x, fr.P, N_SIGMA, lw=2.2)
    _robot(ax, fr.x, pl.ESTIMATE_COLOR, 0.8)
    ax.scatter(*lm, marker=pl.LANDMARK_MARKER, s=pl.LANDMARK_SIZE, color=pl.LANDMARK_COLOR, zorder=6)
    if fr.action == UPDATE and np.allclose(fr.landmark, lm):
        p = fr.x_prior
        ax.plot([p[0], lm[0]], [p[1], lm[1]], color=pl.ESTIMATE_COLOR, ls=":", lw=1.5)
        mx, my = _ray_end(p, fr.z[0], fr.z[1])
        ax.plot([p[0], mx], [p[1], my], color=pl.CURVE_COLOR, lw=1.2)
        ax.plot([lm[0], mx], [lm[1], my], color=pl.ERROR_COLOR, lw=2.5)
    ax.set_xlim(*UPDATE_LIMITS[0])
    ax.set_ylim(*UPDATE_LIMITS[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    where = f" at ({fr.landmark[0]:.1f}, {fr.landmark[1]:.1f})" if fr.landmark is not None else ""
    area = np.pi * N_SIGMA**2 * np.sqrt(max(np.linalg.det(fr.P[:2, :2]), 0.0))
    ax.set_title(
        f"Event {len(history) - 1}: {ACTION_LABELS[fr.action]}{where}\n2σ ellipse area {area:.2f} m²",
        fontsize=TITLE_SIZE,
    )
    ax.grid(alpha=0.3)
    handles = _update_legend_handles()
    if text_ax is None:
        ax.legend(handles=handles, loc="lower left", fontsize=LEGEND_SIZE - 1, ncol=2)
        return
    text_ax.axis("off")
    text_ax.text(
        0.0, 1.0, _update_text(fr, n_updates), va="top", ha="left", family="monospace", fontsize=TEXT_SIZE
    )
    text_ax.legend(handles=handles, loc="lower left", fontsize=LEGEND_SIZE - 1, ncol=2, borderaxespad=0.0)


def _render_update(fig, events=(), landmark=UPDATE_LANDMARK):
    ax, text_ax = _two_axes(fig, width_ratios=(1.0, 1.05), wspace=0.08, margins={"left": 0.07, "right": 0.99})
    draw_update(ax, events=events, landmark=landmark, text_ax=text_ax)


#: The static animation's presses: sense the first landmark, predict, sense again, move the landmark
#: to the perpendicular side and sense it there.
_LM_A, _LM_B = UPDATE_LANDMARK, (-2.0, 4.0)
UPDATE_SCRIPT = (
    (UPDATE, _LM_A),
    (UPDATE, _LM_A),
    (PREDICT, None),
    (PREDICT, None),
    (UPDATE, _LM_A),
    (UPDATE, _LM_A),
    (UPDATE, _LM_B),
    (UPDATE, _LM_B),
    (PREDICT, None),
    (UPDATE, _LM_B),
    (UPDATE, _LM_A),
    (PREDICT, None),
    (PREDICT, None),
    (UPDATE, _LM_A),
)


def _script_frames():
    frames = [{"events": (), "landmark": _LM_A}]
    last_lm = _LM_A
    for i, ev in enumerate(UPDATE_SCRIPT):
        last_lm = ev[1] if ev[1] is not None else last_lm
        frames.append({"events": UPDATE_SCRIPT[: i + 1], "landmark": last_lm})
    return frames


def _update_controls(show):
    events: list = []
    lo, hi, st = LANDMARK_SLIDER
    lx = _slider(widgets.FloatSlider, "landmark x [m]", lo, hi, st, UPDATE_LANDMARK[0], readout_format=".1f")
    ly = _slider(widgets.FloatSlider, "landmark y [m]", lo, hi, st, UPDATE_LANDMARK[1], readout_format=".1f")
    sense = widgets.Button(description="Sense + Update", button_style="primary")
    predict = widgets.Button(description="Predict")
    reset = widgets.Button(description="Reset")

    def redraw():
        show(events=tuple(events), landmark=(lx.value, ly.value))

    def add(ev):
        events.append(ev)
        redraw()

    sense.on_click(lambda _: add((UPDATE, (lx.value, ly.value))))
    predict.on_click(lambda _: add((PREDICT, None)))
    reset.on_click(lambda _: (events.clear(), redraw()))
    lx.observe(lambda change: redraw(), names="value")
    ly.observe(lambda change: redraw(), names="value")
    redraw()
    return [widgets.HBox([sense, predict, reset]), widgets.HBox([lx, ly])]


def update_demo() -> Demo:
    """Chapter 5: one EKF update at a time against a movable landmark.

    Shows the ellipse before and after, the expected and measured readings, the innovation and the
    gain. Live: Sense + Update, Predict and Reset buttons; landmark x and y sliders. Static: the
    presses of :data:`UPDATE_SCRIPT`, the landmark moving once to the perpendicular side.
    """
    return Demo(
        "EKF update",
        _render_update,
        _script_frames(),
        _update_controls,
        figsize=UPDATE_FIGSIZE,
        interval=BUTTON_INTERVAL_MS,
    )


# --- chapter 6: the full localizer --------------------------------------------------------------------

#: Slider (min, max, step) of the noise multipliers applied to the scenario's default stds.
NOISE_SCALE_SLIDER = (0.5, 4.0, 0.5)
#: Steps shown by the static animation: dense at the start, where a bad init plays out.
LOCALIZER_STATIC_STEPS = (
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    8,
    10,
    12,
    15,
    18,
    22,
    26,
    30,
    35,
    40,
    50,
    60,
    70,
    80,
    90,
    100,
    110,
    120,
)
LOCALIZER_ELLIPSE_EVERY = 10
#: The localizer's ellipses (a few cm) would vanish on a 20 m map: they are drawn this many times
#: their size, and the legend says so.
LOCALIZER_ELLIPSE_SCALE = 5.0
LOCALIZER_MAP_PAD = 1.5


class LocalizerFrame(NamedTuple):
    """A simulated scenario and the EKF localizer run over it (the arrays are shared: don't modify)."""

    scenario: object
    run: object


@lru_cache(maxsize=32)
def localizer_frame(q_scale: float = 1.0, r_scale: float = 1.0, bad_init: bool = False) -> LocalizerFrame:
    """Simulate the chapter 6 loop with scaled noise and run the localizer with honest Q and R."""
    q_scale, r_scale = _finite("q_scale", q_scale), _finite("r_scale", r_scale)
    if q_scale <= 0 or r_scale <= 0:
        raise ValueError(f"q_scale, r_scale: expected > 0, got {q_scale}, {r_scale}")
    scn = simulate(
        seed=DEFAULT_SEED,
        q_std=np.asarray(DEFAULT_Q_STD) * q_scale,
        r_std=np.asarray(DEFAULT_R_STD) * r_scale,
        bad_init=bool(bad_init),
    )
    return LocalizerFrame(scn, run_localizer(scn))


@lru_cache(maxsize=1)
def _localizer_limits():
    scn = localizer_frame().scenario
    return _limits(np.concatenate([scn.landmarks, scn.truth[:, :2]]), pad=LOCALIZER_MAP_PAD)


def draw_localizer(
    ax, step: int | None = None, q_scale: float = 1.0, r_scale: float = 1.0, bad_init: bool = False
):
    """Draw chapter 6's frame: truth, estimate and ellipses up to ``step`` (default: the whole loop)."""
    scn, run = localizer_frame(float(q_scale), float(r_scale), bool(bad_init))
    T = scn.controls.shape[0]
    k = T if step is None else int(np.clip(step, 0, T))
    x, P = run.x[0], run.P[0]
    n_sigma = N_SIGMA * LOCALIZER_ELLIPSE_SCALE
    pl.plot_trajectory(
        ax,
        scn.truth[: k + 1],
        x[: k + 1],
        P[: k + 1],
        scn.landmarks,
        every=LOCALIZER_ELLIPSE_EVERY,
        n_sigma=n_sigma,
    )
    pl.cov_ellipse(ax, x[k], P[k], n_sigma, lw=2.2)
    if k > 0:
        for j in np.flatnonzero(scn.visible[k - 1]):
            lm = scn.landmarks[j]
            ax.plot([x[k, 0], lm[0]], [x[k, 1], lm[1]], color=pl.CURVE_COLOR, lw=0.8, alpha=0.7)
    _robot(ax, scn.truth[k], pl.TRUTH_COLOR, 1.2)
    _robot(ax, x[k], pl.ESTIMATE_COLOR, 1.2)
    e = estimation_error(scn.truth[k], x[k])
    err, head_err = float(np.hypot(e[0], e[1])), float(np.degrees(abs(e[2])))
    seen = run.nis[0, :k]
    nis_text = (
        f"mean NIS so far {np.nanmean(seen):.1f} (honest ≈ 2)"
        if np.any(np.isfinite(seen))
        else "no sightings yet"
    )
    xlim, ylim = _localizer_limits()
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    init = "Bad init (confidently wrong)" if bad_init else "Good init"
    ax.set_title(f"{init}, step {k}/{T}\nerror {err:.2f} m, {head_err:.0f}°; {nis_text}", fontsize=TITLE_SIZE)
    handles = [
        Line2D([], [], color=pl.TRUTH_COLOR, lw=pl.TRUTH_WIDTH, label="truth"),
        Line2D([], [], color=pl.ESTIMATE_COLOR, lw=pl.ESTIMATE_WIDTH, label="EKF estimate"),
        Line2D([], [], color=pl.ESTIMATE_COLOR, lw=1.2, label=f"2σ ellipse, ×{LOCALIZER_ELLIPSE_SCALE:g}"),
        Line2D([], [], color=pl.CURVE_COLOR, lw=0.8, label="sightings"),
        Line2D(
            [], [], color=pl.LANDMARK_COLOR, marker=pl.LANDMARK_MARKER, ms=9, ls="none", label="landmarks"
        ),
    ]
    # The lower right corner of the map is empty for the whole loop.
    ax.legend(handles=handles, loc="lower right", fontsize=LEGEND_SIZE - 1, framealpha=0.9)
    ax.grid(alpha=0.3)


def _render_localizer(fig, step=None, q_scale=1.0, r_scale=1.0, inits=(False,)):
    if len(inits) == 1:
        axes = [_one_axes(fig)]
    else:
        axes = _two_axes(fig, wspace=0.2, margins={"left": 0.07, "right": 0.99, "bottom": 0.11, "top": 0.86})
    for ax, bad in zip(axes, inits, strict=True):
        draw_localizer(ax, step=step, q_scale=q_scale, r_scale=r_scale, bad_init=bad)


def _localizer_controls(show):
    lo, hi, st = NOISE_SCALE_SLIDER
    q = _slider(widgets.FloatSlider, "process noise ×", lo, hi, st, 1.0, continuous_update=False)
    r = _slider(widgets.FloatSlider, "sensor noise ×", lo, hi, st, 1.0, continuous_update=False)
    bad = widgets.ToggleButton(
        value=False, description="Bad init", tooltip="start 3 m and 70° off, claiming 5 cm"
    )
    T = localizer_frame().scenario.controls.shape[0]

    def redraw():
        show(step=step.value, q_scale=q.value, r_scale=r.value, inits=(bad.value,))

    row, step = _run_row(redraw, T, 200, T)
    for w in (q, r, bad):
        w.observe(lambda change: redraw(), names="value")
    redraw()
    return [widgets.HBox([q, r, bad]), row]


def localizer_demo() -> Demo:
    """Chapter 6: the full EKF localizer around the loop, good start vs confidently wrong start.

    Live: process- and sensor-noise sliders, a Bad init toggle and Run (plays the loop). Static: good
    and bad init side by side at the steps in :data:`LOCALIZER_STATIC_STEPS`, default noise.
    """
    return Demo(
        "EKF localizer",
        _render_localizer,
        [{"step": k, "inits": (False, True)} for k in LOCALIZER_STATIC_STEPS],
        _localizer_controls,
        figsize=(6.0, 5.0),
        static_figsize=(9.5, 5.0),
        interval=SLIDER_INTERVAL_MS,
    )


# --- chapter 10: linearization error grows with uncertainty -------------------------------------------

LIN_MEAN = (0.0, 0.0, 0.0)
LIN_LANDMARK = (3.0, 0.0)
LIN_HEADING_STD = 0.05
#: Slider (min, max, step) of the prior's position std, metres.
PRIOR_STD_SLIDER = (0.1, 1.5, 0.1)
LIN_SAMPLES = 20000
#: Only this many samples are drawn as dots (the statistics use all of them).
LIN_DOTS = 700
LIN_SEED = 10


class LinearizationFrame(NamedTuple):
    """Monte Carlo vs linearized push of the prior through ``range_bearing_h``.

    prior_cov: (3, 3); samples: (N, 3) poses; z: (N, 2) their [r, φ]; mc_mean, mc_cov: the cloud's
    mean (circular for φ) and covariance; lin_mean = h(μ), lin_cov = H P Hᵀ; range_bias: mc − lin
    range mean (m); range_spread, bearing_spread: linearized / Monte Carlo std of each component.
    """

    prior_std: float
    prior_cov: np.ndarray
    samples: np.ndarray
    z: np.ndarray
    mc_mean: np.ndarray
    mc_cov: np.ndarray
    lin_mean: np.ndarray
    lin_cov: np.ndarray
    range_bias: float
    range_spread: float
    bearing_spread: float


@lru_cache(maxsize=1)
def _standard_draws():
    draws = np.random.default_rng(LIN_SEED).standard_normal((LIN_SAMPLES, 3))
    draws.flags.writeable = False
    return draws


def linearization_frame(prior_std: float) -> LinearizationFrame:
    """Push ``N(LIN_MEAN, diag(σ², σ², LIN_HEADING_STD²))`` through h by sampling and by linearizing.

    The same standard-normal draws are scaled for every σ, so the cloud grows smoothly.
    """
    sigma = _finite("prior_std", prior_std)
    if sigma <= 0:
        raise ValueError(f"prior_std: expected > 0, got {prior_std!r}")
    std = np.array([sigma, sigma, LIN_HEADING_STD])
    mu = np.asarray(LIN_MEAN, dtype=float)
    samples = mu + _standard_draws() * std
    z = range_bearing_h(samples, LIN_LANDMARK)
    bearing = float(np.arctan2(np.sin(z[:, 1]).mean(), np.cos(z[:, 1]).mean()))
    mc_mean = np.array([z[:, 0].mean(), bearing])
    res = z - mc_mean
    res[:, 1] = wrap_angle(res[:, 1])
    mc_cov = res.T @ res / (len(z) - 1)
    P = np.diag(std**2)
    H = range_bearing_H(mu, LIN_LANDMARK)
    lin_mean = range_bearing_h(mu, LIN_LANDMARK)
    lin_cov = H @ P @ H.T
    return LinearizationFrame(
        sigma,
        P,
        samples,
        z,
        mc_mean,
        mc_cov,
        lin_mean,
        lin_cov,
        float(mc_mean[0] - lin_mean[0]),
        float(np.sqrt(lin_cov[0, 0] / mc_cov[0, 0])),
        float(np.sqrt(lin_cov[1, 1] / mc_cov[1, 1])),
    )


def _percent(ratio: float) -> str:
    """A ratio as a signed percentage change: 0.82 → "−18%"."""
    pct = 100.0 * (ratio - 1.0)
    return f"{'+' if round(pct) >= 0 else '−'}{abs(pct):.0f}%"


_DEG = np.diag([1.0, 180.0 / np.pi])


def _meas_points(z):
    """[r, φ] in rad → plotting coordinates (range m, bearing degrees)."""
    return np.asarray(z) @ _DEG


@lru_cache(maxsize=1)
def _linearization_limits():
    fr = linearization_frame(PRIOR_STD_SLIDER[1])
    meas = _meas_points(fr.z)
    lo, hi = np.percentile(meas, 0.5, axis=0), np.percentile(meas, 99.5, axis=0)
    lin = _meas_points(fr.lin_mean)
    half = N_SIGMA * np.sqrt(np.diag(_DEG @ fr.lin_cov @ _DEG))
    lo, hi = np.minimum(lo, lin - half), np.maximum(hi, lin + half)
    pad = 0.05 * (hi - lo)
    meas_lim = ((lo[0] - pad[0], hi[0] + pad[0]), (lo[1] - pad[1], hi[1] + pad[1]))
    r = 2.6 * PRIOR_STD_SLIDER[1]
    state_lim = ((-r, max(r, LIN_LANDMARK[0] + 1.0)), (-r, r))
    return state_lim, meas_lim


def draw_linearization_error(ax, prior_std: float = 0.5, state_ax=None):
    """Draw chapter 10's frame: in measurement space, the Monte Carlo cloud vs the EKF's Gaussian.

    With ``state_ax``, also the prior cloud over the floor with the landmark.
    """
    fr = linearization_frame(prior_std)
    state_lim, meas_lim = _linearization_limits()
    dots = _meas_points(fr.z[:LIN_DOTS])
    ax.scatter(dots[:, 0], dots[:, 1], s=3, color=pl.CURVE_COLOR, alpha=0.25, label="h(samples)")
    mc_m, lin_m = _meas_points(fr.mc_mean), _meas_points(fr.lin_mean)
    pl.cov_ellipse(ax, mc_m, _DEG @ fr.mc_cov @ _DEG, N_SIGMA, edgecolor=pl.CURVE_COLOR, lw=2, label="MC 2σ")
    pl.cov_ellipse(
        ax,
        lin_m,
        _DEG @ fr.lin_cov @ _DEG,
        N_SIGMA,
        edgecolor=pl.TANGENT_COLOR,
        lw=2,
        ls="--",
        label="EKF 2σ, H P Hᵀ",
    )
    ax.plot(*mc_m, "x", color=pl.CURVE_COLOR, ms=9, mew=2, label="MC mean")
    ax.plot(*lin_m, "+", color=pl.TANGENT_COLOR, ms=11, mew=2, label="EKF mean h(μ)")
    ax.set_xlim(*meas_lim[0])
    ax.set_ylim(*meas_lim[1])
    ax.set_xlabel("range r [m]")
    ax.set_ylabel("bearing φ [deg]")
    spreads = f"range {_percent(fr.range_spread)}, bearing {_percent(fr.bearing_spread)}"
    ax.set_title(
        f"Prior std {fr.prior_std:.1f} m: EKF range mean off by {abs(fr.range_bias):.2f} m;\n"
        f"EKF spread vs Monte Carlo: {spreads}",
        fontsize=TITLE_SIZE,
    )
    ax.legend(loc="upper right", fontsize=LEGEND_SIZE - 1)
    ax.grid(alpha=0.3)
    if state_ax is not None:
        pts = fr.samples[:LIN_DOTS]
        state_ax.scatter(pts[:, 0], pts[:, 1], s=3, color=pl.CURVE_COLOR, alpha=0.25, label="prior samples")
        pl.cov_ellipse(state_ax, LIN_MEAN, fr.prior_cov, N_SIGMA, lw=2, label="prior 2σ")
        state_ax.scatter(
            *LIN_LANDMARK,
            marker=pl.LANDMARK_MARKER,
            s=pl.LANDMARK_SIZE,
            color=pl.LANDMARK_COLOR,
            label="landmark",
        )
        state_ax.set_xlim(*state_lim[0])
        state_ax.set_ylim(*state_lim[1])
        state_ax.set_aspect("equal", adjustable="box")
        state_ax.set_xlabel("x [m]")
        state_ax.set_ylabel("y [m]")
        state_ax.set_title(
            f"Prior pose: σ = {fr.prior_std:.1f} m\nheading σ = {LIN_HEADING_STD:g} rad", fontsize=TITLE_SIZE
        )
        state_ax.legend(loc="lower left", fontsize=LEGEND_SIZE - 1)
        state_ax.grid(alpha=0.3)


def _render_linearization(fig, prior_std=0.5):
    state_ax, ax = _two_axes(fig, width_ratios=(1.0, 1.25), wspace=0.3)
    draw_linearization_error(ax, prior_std=prior_std, state_ax=state_ax)


def linearization_error_demo() -> Demo:
    """Chapter 10 (ungraded): the linearized Gaussian drifts from the true one as the prior widens.

    Live: a prior-std slider. Static: one frame per slider value.
    """
    return Demo(
        "linearization error vs uncertainty",
        _render_linearization,
        [{"prior_std": v} for v in _values(*PRIOR_STD_SLIDER)],
        lambda show: _slider_controls(show, "prior_std", "prior std [m]", PRIOR_STD_SLIDER, 0.5),
        figsize=WIDE_FIGSIZE,
    )


#: Every demo of the lesson, by chapter.
DEMOS = {
    0: range_curve_demo,
    2: unicycle_demo,
    3: tangent_demo,
    4: predict_demo,
    5: update_demo,
    6: localizer_demo,
    10: linearization_error_demo,
}

__all__ = [
    "DEMOS",
    "DEMO_MODE_ENV",
    "Demo",
    "demo_mode",
    "draw_linearization_error",
    "draw_localizer",
    "draw_predict",
    "draw_range_curve",
    "draw_tangent",
    "draw_unicycle",
    "draw_update",
    "linearization_error_demo",
    "linearization_frame",
    "localizer_demo",
    "localizer_frame",
    "predict_demo",
    "predict_frame",
    "range_curve_demo",
    "range_curve_frame",
    "tangent_demo",
    "tangent_frame",
    "unicycle_demo",
    "unicycle_frame",
    "update_demo",
    "update_history",
]
