"""The machinery every demo shares: the display mode, :class:`Demo` with its live (widgets) and
static (animation) forms, the :class:`Form` each is drawn in, the compact figure, the drawing
helpers and the slider rows.

Forms, and why the book has two for some demos
----------------------------------------------
A demo draws the same frames in up to three forms (:class:`Form`: figure size, font sizes, panels
side by side or stacked):

- ``live``: in Jupyter, as it always was (its sizes are the constants below: :data:`TITLE_SIZE`,
  :data:`LEGEND_SIZE`, :data:`TEXT_SIZE`, matplotlib's 10 pt ticks). A notebook shows its figure
  at its own size, where 7 pt legends at 90 dpi read well enough on a laptop.
- ``book``: the static animation's frames. The book scales every frame to its text column
  (:data:`DESKTOP_COLUMN_PX` at 1280 px, :data:`PHONE_COLUMN_PX` on a 390 px phone) and its text
  must stay at least :data:`LEGIBLE_PX` on screen at both (issue 12; the browser tests measure it
  as ``data-ekf-min-text-px`` × shown width / natural width).
- ``phone``: only where the book form cannot be legible across a phone's column.

A demo with **one panel** (chapters 0, 2, 3, 4) has a single book form, 6 in wide with no text under
11.5 pt: 14.4 px in its 540 px frame, so 9.5 px when a phone scales it to 358 px and 14.4 px on a
desktop. It is the same figure at both widths, so it costs nothing extra.

A demo with **two panels** (chapter 5's plot and numbers, chapter 6's two starts, also on chapter
9's page, chapter 10's two spaces) cannot do that: legible side by side at 358 px it would need
17 px type in a 684 px frame, and its numbers would no longer fit beside the plot. It gets two
forms, as ``ekf_course/figures.py`` gives a two-panel figure a phone layout. The book form keeps
the panels side by side, 8 in = 720 px, with no text under 8.5 pt: 10.6 px, 10.2 px in the desktop
column. The phone form stacks them, the left one on top, in one column 4 in = 360 px wide with no
text under 7.5 pt (9.4 px, 9.3 px in the column), and says above the frame that it did. The static
HTML carries both and a media query that shows one by the window's width
(:data:`NARROW_BREAKPOINT_PX`, the book's own breakpoint), so it is right wherever the HTML is
shown, not only in the book; the book's cited-number check reads the wide one only.

Why not stack the panels for every screen: on a desktop that would cost what the localizer demo is
for, its two starts side by side, and two maps stacked are taller than a desktop window, so the
slider under them would be out of view while one watches them. The price of two forms is a second
set of frames with about as many pixels as the first (half as wide, about twice as tall): measured
by ``ekf-course build``, the HTML of those pages grows by 0.2 to 0.35 MB (chapter 10's from 0.44 to
0.79 MB) and what a page loads in all by 6 to 9 %; no page doubles.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
from collections.abc import Callable, Sequence
from typing import NamedTuple

import ipywidgets as widgets
import matplotlib as mpl
import numpy as np
from IPython.display import HTML
from matplotlib.animation import FuncAnimation
from matplotlib.figure import Figure
from PIL import Image

from ekf_display.geometry import (  # noqa: F401 - the page geometry, named once
    DESKTOP_COLUMN_PX,
    LEGIBLE_PX,
    NARROW_BREAKPOINT_PX,
    PHONE_COLUMN_PX,
    PHONE_SCREEN_PX,
    PHONE_TOP_BAR_PX,
    PLAYER_CONTROLS_PX,
)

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
#: The live form's font sizes (points); its tick and axis labels are matplotlib's 10 pt.
TITLE_SIZE = 10
LEGEND_SIZE = 8
TEXT_SIZE = 8.5
#: Fixed margins so the axes never move between frames (a tight layout would re-fit each frame).
MARGINS = {"left": 0.11, "right": 0.97, "bottom": 0.13, "top": 0.85}
N_SIGMA = 2.0

# --- where the book shows a frame (the numbers ekf_course/figures.py and the browser tests use) -----

#: The page's sizes (text column, legible text, breakpoint) are :mod:`ekf_display.geometry`'s.


class Form(NamedTuple):
    """How one form of a demo draws its frames.

    figsize: inches; title, legend, text: font sizes (pt) of the panel titles, the legends and a
    panel of numbers; ticks: of the tick and axis labels (None: matplotlib's default, 10 pt);
    stacked: two panels one above the other instead of side by side; margins: overrides of the
    demo's figure margins (``subplots_adjust`` keywords); wrap: titles and axis labels too long for
    the figure's width are wrapped over more lines (a phone form: the same words, narrower).
    """

    figsize: tuple[float, float]
    title: float = TITLE_SIZE
    legend: float = LEGEND_SIZE
    text: float = TEXT_SIZE
    ticks: float | None = None
    stacked: bool = False
    margins: dict | None = None
    wrap: bool = False

    @property
    def smallest_pt(self) -> float:
        """The smallest font size this form draws, in points."""
        return min(self.title, self.legend, self.text, 10.0 if self.ticks is None else self.ticks)


#: The live form of a one-panel demo, and its book form: the same frame with text large enough to
#: stay legible when a phone scales the 540 px frame to its 358 px column (see the module's docstring).
ONE_PANEL_LIVE = Form(FIGSIZE)
ONE_PANEL_BOOK = Form(
    (6.0, 4.6),
    title=12.0,
    legend=11.5,
    text=11.5,
    ticks=11.5,
    margins={"left": 0.12, "right": 0.97, "bottom": 0.14, "top": 0.85},
)
#: A one-panel demo's phone form: 4 in = 360 px, scaled to 328 px in a 360 px phone's column, with
#: no text under 10 pt (12.5 px, 11.4 px on screen); long titles and labels wrapped.
ONE_PANEL_PHONE = Form(
    (4.0, 4.6),
    title=10.0,
    legend=10.0,
    text=10.0,
    ticks=10.0,
    wrap=True,
    margins={"left": 0.16, "right": 0.96, "bottom": 0.17, "top": 0.8},
)


def _wrap_texts(fig: Figure, form: Form) -> None:
    """Wrap each title and axis label of ``fig`` that is too long for the figure's width."""
    import textwrap

    width, height = form.figsize
    for ax in fig.axes:
        box = ax.get_position()
        for text in (ax.title, ax.xaxis.label, ax.yaxis.label):
            words = text.get_text()
            if not words or "$" in words:
                continue
            # An average character is about 0.6 of the font size wide. A panel alone in its row
            # (a phone form) may use 0.8 of the figure's width, a panel beside another a little
            # more than its own.
            if text is ax.yaxis.label:
                span = 1.1 * box.height * height
            elif form.stacked or len(fig.axes) == 1:
                span = 0.8 * width
            else:
                span = 1.1 * box.width * width
            chars = max(12, int(span * 72 / (0.6 * text.get_fontsize())))
            if any(len(line) > chars for line in words.split("\n")):
                text.set_text(textwrap.fill(" ".join(words.split()), chars))


def shown_text_px(min_text_px: float, natural_px: float, column_px: float) -> float:
    """Height on screen of text ``min_text_px`` tall in a frame ``natural_px`` wide, in a column
    ``column_px`` wide (a frame is scaled down to the column, never up)."""
    return min_text_px * min(1.0, column_px / natural_px)


#: Shows the phone form of a demo (``.ekf-narrow``) instead of its book form (``.ekf-wide``) on a
#: narrow window, and scales a frame to its column. Scoped to ``.ekf-demo``: it styles nothing else.
STATIC_STYLE = f"""<style>
.ekf-demo > .ekf-narrow {{ display: none; }}
@media (max-width: {NARROW_BREAKPOINT_PX}px) {{
  .ekf-demo > .ekf-wide {{ display: none; }}
  .ekf-demo > .ekf-narrow {{ display: block; }}
}}
.ekf-demo .animation img {{ max-width: 100%; height: auto; }}
.ekf-demo p.ekf-narrow-note {{ display: block; margin: 0.2rem 0 0; font-size: 0.85rem; }}
</style>"""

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


def _png(fig: Figure, dpi: float) -> bytes:
    """A drawn figure as PNG bytes (the figure is cleared: it is not drawn again)."""
    buf = io.BytesIO()
    with mpl.rc_context(_RENDER_RC):
        fig.savefig(buf, format="png", dpi=dpi)
    fig.clear()
    return buf.getvalue()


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

    render: ``render(fig, form, **params)`` draws one frame on a cleared figure in a :class:`Form`;
    frames: the parameter dicts of the static animation, in order; controls: ``controls(show)``
    builds the widget rows and calls ``show(**params)`` whenever a control changes (and once at the
    start). live, book, phone: the forms of Jupyter, of the book's animation (default: the live
    form) and of the book on a phone (default: none, the book form is shown on every screen).
    """

    def __init__(
        self,
        title: str,
        render: Callable,
        frames: Sequence[dict],
        controls: Callable,
        *,
        live: Form = ONE_PANEL_LIVE,
        book: Form | None = None,
        phone: Form | None = None,
        interval: float = SLIDER_INTERVAL_MS,
    ):
        self.title = title
        self.frames = tuple(dict(f) for f in frames)
        self.forms = {"live": live, "book": book or live}
        if phone is not None:
            self.forms["phone"] = phone
        self.interval = interval
        self._render = render
        self._controls = controls

    def __repr__(self) -> str:
        return f"<Demo {self.title!r}: {len(self.frames)} static frames>"

    def figure(self, dpi: float = LIVE_DPI, form: str = "live", **params) -> Figure:
        """A new figure with one frame drawn for ``params`` in form ``form`` (not registered with pyplot)."""
        spec = self.forms[form]
        fig = _CompactFigure(figsize=spec.figsize, dpi=dpi)
        self._render(fig, spec, **params)
        if spec.wrap:
            _wrap_texts(fig, spec)
        return fig

    def png(self, dpi: float = LIVE_DPI, form: str = "live", **params) -> bytes:
        """One frame as PNG bytes."""
        return _png(self.figure(dpi=dpi, form=form, **params), dpi)

    def alt_text(self, fig: Figure) -> str:
        """What a drawn frame shows, in its own words: the demo's title and the panels' titles."""
        titles = [" ".join(ax.get_title().split()) for ax in fig.axes if ax.get_title().strip()]
        return f"Figure of the demo “{self.title}”: " + "; ".join(titles) if titles else self.title

    def frame_text(self, fig: Figure) -> str:
        """What one drawn frame says, for a screen reader: its panels' titles, one line each."""
        titles = [" ".join(ax.get_title().split()) for ax in fig.axes if ax.get_title().strip()]
        return "; ".join(titles) or self.title

    def live(self) -> widgets.Widget:
        """The interactive form: control rows above an ``Output`` holding the current figure.

        The figure is an HTML ``<img>`` with the frame's titles as its ``alt`` (JupyterLab shows an
        ``image/png`` output with no alt text at all), the PNG beside it for a front end without HTML.
        """
        out = widgets.Output()

        def show(**params):
            fig = self.figure(**params)
            alt = self.alt_text(fig)
            data = base64.b64encode(_png(fig, LIVE_DPI)).decode("ascii")
            out.outputs = (
                {
                    "output_type": "display_data",
                    "data": {
                        "text/html": f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">',
                        "image/png": data,
                        "text/plain": f"<figure: {self.title}>",
                    },
                    "metadata": {},
                },
            )

        rows = self._controls(show)
        return widgets.VBox([*rows, out])

    def animation(self, form: str = "book", max_frames: int = MAX_FRAMES) -> str:
        """One form's frames as matplotlib's scrubbable JavaScript animation (HTML), every frame embedded."""
        frames = _thin(self.frames, max_frames)
        spec = self.forms[form]
        fig = _CompactFigure(figsize=spec.figsize, dpi=STATIC_DPI)
        said = {}

        def update(i):
            self._render(fig, spec, **frames[i])
            if spec.wrap:
                _wrap_texts(fig, spec)
            said[i] = self.frame_text(fig)
            return []

        with mpl.rc_context({**_RENDER_RC, "savefig.dpi": STATIC_DPI}):
            anim = FuncAnimation(
                fig, update, frames=len(frames), interval=self.interval, repeat=False, cache_frame_data=False
            )
            player = anim.to_jshtml(embed_frames=True, default_mode="once")
        fig.clear()
        # What each frame shows, in its own words: the book's player says it as the slider moves.
        texts = json.dumps([said.get(i, "") for i in range(len(frames))], ensure_ascii=False)
        return player.replace(
            '<div class="animation">', f'<div class="animation" data-ekf-frames="{html.escape(texts)}">', 1
        )

    def static(self, max_frames: int = MAX_FRAMES) -> HTML:
        """The kernel-free form: the book form's animation and, if the demo has one, the phone
        form's, of which the page shows one by its width (:data:`STATIC_STYLE`)."""
        wide = self.animation("book", max_frames)
        if "phone" not in self.forms:
            return HTML(f'<div class="ekf-demo">{STATIC_STYLE}{wide}</div>')
        narrow = self.animation("phone", max_frames)
        note = ""
        if self.forms["phone"].stacked and not self.forms["book"].stacked:
            # The prose says "on the left": on a phone the left panel is the top one.
            note = (
                '<p class="ekf-narrow-note">On a narrow screen the 2 panels of this animation are '
                "stacked: the left one on top, the right one below.</p>"
            )
        return HTML(
            f'<div class="ekf-demo">{STATIC_STYLE}<div class="ekf-wide">{wide}</div>'
            f'<div class="ekf-narrow">{note}{narrow}</div></div>'
        )

    def _repr_mimebundle_(self, include=None, exclude=None):
        if demo_mode() == STATIC:
            return {"text/html": self.static().data, "text/plain": repr(self)}
        return self.live()._repr_mimebundle_(include=include, exclude=exclude)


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
    """A "Run" toggle that plays a step slider; returns (row, step slider).

    The playing is ipywidgets' ``Play``, linked to the slider in the browser, so the steps come at
    the browser's pace. Its own buttons are icons with no name (a screen reader hears "button"
    three times), so it is hidden and driven by a toggle that says Run: Tab reaches it, Space or
    Enter starts it and pauses it, and it springs back when the last step is reached.
    """
    step = widgets.IntSlider(value=value, min=0, max=n_steps, description="step", continuous_update=True)
    play = widgets.Play(
        value=value,
        min=0,
        max=n_steps,
        step=1,
        interval=interval_ms,
        description="Run",
        layout=widgets.Layout(display="none"),
    )
    run = widgets.ToggleButton(
        value=False, description="Run", icon="play", tooltip="Play the steps one by one; press again to pause"
    )
    widgets.jslink((play, "value"), (step, "value"))
    widgets.jslink((run, "value"), (play, "playing"))
    step.observe(lambda change: show_step(), names="value")
    return widgets.HBox([run, step, play]), step
