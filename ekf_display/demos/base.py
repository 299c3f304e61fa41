"""A demo (:class:`Demo`), shown live (widgets) in Jupyter or static (an animation) in the book,
and the display mode that picks between them (``EKF_DEMO_MODE``).

Its frames are drawn in the forms of :mod:`.forms` and made images by :mod:`.render`; the chapters'
demos draw with the helpers of :mod:`.drawing` and build their rows of :mod:`.controls`.
"""

from __future__ import annotations

import base64
import html
import json
import os
from collections.abc import Callable, Sequence

import ipywidgets as widgets
import matplotlib as mpl
from IPython.display import HTML
from matplotlib.animation import FuncAnimation
from matplotlib.figure import Figure

from .forms import ONE_PANEL_LIVE, STATIC_STYLE, Form, _wrap_texts
from .render import _RENDER_RC, LIVE_DPI, MAX_FRAMES, STATIC_DPI, _CompactFigure, _png, _thin

DEMO_MODE_ENV = "EKF_DEMO_MODE"
LIVE = "live"
STATIC = "static"

SLIDER_INTERVAL_MS = 400
BUTTON_INTERVAL_MS = 900


def demo_mode() -> str:
    """``"static"`` or ``"live"``, from ``EKF_DEMO_MODE`` (unset or empty means live)."""
    raw = os.environ.get(DEMO_MODE_ENV, "").strip().lower()
    if raw in ("", LIVE):
        return LIVE
    if raw == STATIC:
        return STATIC
    raise ValueError(f"{DEMO_MODE_ENV}: expected 'live' or 'static' (or unset), got {raw!r}")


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
