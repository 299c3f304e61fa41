"""The forms a demo's frames are drawn in (:class:`Form`), the sizes of each, and the style that
shows the phone form of a demo instead of its book form on a narrow window.

Forms, and why the book has two for some demos
----------------------------------------------
A demo draws the same frames in up to three forms (:class:`Form`: figure size, font sizes, panels
side by side or stacked):

- ``live``: in Jupyter (its sizes are the constants below: :data:`TITLE_SIZE`,
  :data:`LEGEND_SIZE`, :data:`TEXT_SIZE`, matplotlib's 10 pt ticks). A notebook shows its figure
  at its own size, where 7 pt legends at 90 dpi read well enough on a laptop.
- ``book``: the static animation's frames. The book scales every frame to its text column
  (:data:`DESKTOP_COLUMN_PX` at 1280 px, :data:`PHONE_COLUMN_PX` on a 390 px phone) and its text
  must stay at least :data:`LEGIBLE_PX` on screen at both (the browser tests measure it as
  ``data-ekf-min-text-px`` × shown width / natural width).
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

from typing import NamedTuple

from matplotlib.figure import Figure

from ekf_display.geometry import (  # noqa: F401 - the page geometry, named once
    DESKTOP_COLUMN_PX,
    LEGIBLE_PX,
    NARROW_BREAKPOINT_PX,
    PHONE_COLUMN_PX,
    PHONE_SCREEN_PX,
    PHONE_TOP_BAR_PX,
    PLAYER_CONTROLS_PX,
)

FIGSIZE = (6.0, 4.0)
#: Demos with a side panel (numbers, or a second view) are wider.
WIDE_FIGSIZE = (8.5, 4.0)
UPDATE_FIGSIZE = (7.6, 4.2)
#: The live form's font sizes (points); its tick and axis labels are matplotlib's 10 pt.
TITLE_SIZE = 10
LEGEND_SIZE = 8
TEXT_SIZE = 8.5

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
