"""The machinery every demo shares: the display mode, :class:`Demo` with its live (widgets) and
static (animation) forms, the compact figure, the drawing helpers and the slider rows.
"""

from __future__ import annotations

import base64
import io
import os
from collections.abc import Callable, Sequence

import ipywidgets as widgets
import matplotlib as mpl
import numpy as np
from IPython.display import HTML
from matplotlib.animation import FuncAnimation
from matplotlib.figure import Figure
from PIL import Image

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


def _slider_controls(show, param: str, description: str, spec, value):
    lo, hi, step = spec
    s = _slider(widgets.FloatSlider, description, lo, hi, step, value, readout_format=".1f")
    s.observe(lambda change: show(**{param: change["new"]}), names="value")
    show(**{param: s.value})
    return [s]


def _run_row(show_step, n_steps: int, interval_ms: int, value: int):
    """A Play button ("Run") linked to a step slider; returns (row, step slider)."""
    step = widgets.IntSlider(value=value, min=0, max=n_steps, description="step", continuous_update=True)
    play = widgets.Play(value=value, min=0, max=n_steps, step=1, interval=interval_ms, description="Run")
    widgets.jslink((play, "value"), (step, "value"))
    step.observe(lambda change: show_step(), names="value")
    return widgets.HBox([widgets.Label("Run"), play, step]), step
