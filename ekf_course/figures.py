"""How the book's kernels render matplotlib figures (the book only: a notebook in Jupyter is untouched).

``ekf-course build`` runs the chapters' kernels with an IPython startup file that calls
:func:`install` (see ``book.KERNEL_STARTUP``). From then on every figure a cell displays:

- has no text smaller than :data:`MIN_TEXT_PT` (smaller text, such as ``legend(fontsize=8)``, is
  raised to it), and no text under :data:`LEGIBLE_PX` (11 CSS px) when it is scaled to the
  desktop's text column: a two-panel figure 11 inches wide is shown at about 0.63 of its size at
  1280 px, so its smallest text is raised to about 12.7 pt;
- is a PNG that carries three facts in ``iTXt`` chunks, which the book's Sphinx extension
  (``book/_ext/ekf_book/images.py``) and the browser tests read:

  ``ekf:alt``
      a text alternative in the figure's own words: its title, and for each panel its title,
      what is plotted against what (and which axis is logarithmic) and its legend entries;
  ``ekf:min-text-px``
      the height of its smallest text in image pixels (font size in pt × dpi / 72). On screen
      that text is ``min-text-px × displayed width / natural width`` pixels tall: how the tests
      decide that figure text is legible, without reading the pixels;
  ``ekf:colors``
      JSON, the colours its lines, markers and edges are drawn in, by the name the prose gives
      them, with their contrast against the axes' background (``ekf_display.plotting.drawn_colors``):
      the browser tests hold them to 3:1 and the prose's colour words to them;
  ``ekf:narrow``
      when the figure would be illegible in a phone's text column (:data:`PHONE_COLUMN_PX`), the
      same figure laid out for a phone, as a base64 PNG: the panels of a one-row grid stacked in
      a column, :data:`NARROW_WIDTH_IN` wide (narrower, or with larger text, until its text is
      :data:`LEGIBLE_PX` in the column of a 360 px phone). The extension shows it instead below 720 px, with a
      note that the left panel is now on top when it stacked panels (``ekf:stacked`` in its PNG).

A matplotlib JavaScript animation (the demos' book form) gets the same text alternative, of its
first frame, as the ``alt`` of its frame, that frame's smallest text as ``data-ekf-min-text-px``
and its colours as ``data-ekf-colors``; its text sizes are left as the demo drew them.

Everything happens in IPython's PNG formatter for figures and in ``Animation.to_jshtml``, so
nothing is printed and a figure that cannot be re-laid out is still shown as it was drawn.
"""

from __future__ import annotations

import base64
import re
import struct
import warnings
import zlib

from ekf_display.geometry import DESKTOP_COLUMN_PX, LEGIBLE_PX, PHONE_COLUMN_PX  # noqa: F401

#: The smallest text in a book figure, in points, before it is raised further to stay legible where
#: the figure is shown scaled down (:data:`LEGIBLE_PX` in :data:`DESKTOP_COLUMN_PX`).
MIN_TEXT_PT = 10.5
#: Width of a figure re-laid out for a phone, in inches.
NARROW_WIDTH_IN = 5.0

ALT_KEY = "ekf:alt"
#: JSON: the colours the figure's graphics use, with their contrast (``ekf_display.plotting.drawn_colors``).
COLORS_KEY = "ekf:colors"
MIN_TEXT_KEY = "ekf:min-text-px"
NARROW_KEY = "ekf:narrow"
#: In the phone layout's PNG: how many panels of one row it stacked (absent when none were).
STACKED_KEY = "ekf:stacked"

_INSTALLED = False


# --- PNG text chunks ------------------------------------------------------------------------------


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def add_text_chunks(png: bytes, texts: dict[str, str]) -> bytes:
    """``png`` with one uncompressed UTF-8 ``iTXt`` chunk per entry of ``texts``, after the header."""
    if png[:8] != b"\x89PNG\r\n\x1a\n" or png[12:16] != b"IHDR":
        raise ValueError("not a PNG")
    end_of_header = 8 + 12 + struct.unpack(">I", png[8:12])[0]
    extra = b"".join(
        _chunk(b"iTXt", key.encode("latin-1") + b"\0\0\0\0\0" + value.encode("utf-8"))
        for key, value in texts.items()
    )
    return png[:end_of_header] + extra + png[end_of_header:]


def read_text_chunks(png: bytes) -> dict[str, str]:
    """The ``tEXt`` and uncompressed ``iTXt`` chunks of a PNG, as a dict."""
    out, pos = {}, 8
    while pos + 8 <= len(png):
        (length,) = struct.unpack(">I", png[pos : pos + 4])
        kind, data = png[pos + 4 : pos + 8], png[pos + 8 : pos + 8 + length]
        if kind == b"tEXt":
            key, _, value = data.partition(b"\0")
            out[key.decode("latin-1")] = value.decode("latin-1")
        elif kind == b"iTXt":
            key, _, rest = data.partition(b"\0")
            if rest[:1] == b"\0":  # not compressed
                _lang, _, rest = rest[2:].partition(b"\0")
                _translated, _, value = rest.partition(b"\0")
                out[key.decode("latin-1")] = value.decode("utf-8")
        elif kind == b"IEND":
            break
        pos += 12 + length
    return out


def without_text_chunks(png: bytes, keys) -> bytes:
    """``png`` without the ``iTXt`` chunks named in ``keys`` (the book serves the figure without them)."""
    keys = {k.encode("latin-1") for k in keys}
    parts, pos = [png[:8]], 8
    while pos + 8 <= len(png):
        (length,) = struct.unpack(">I", png[pos : pos + 4])
        chunk = png[pos : pos + 12 + length]
        if not (chunk[4:8] == b"iTXt" and chunk[8:].partition(b"\0")[0] in keys):
            parts.append(chunk)
        pos += 12 + length
    return b"".join(parts)


# --- what a figure says -----------------------------------------------------------------------------

_TEX = re.compile(r"\$([^$]*)\$")
_TEX_COMMAND = re.compile(r"\\([A-Za-z]+)")
_GREEK = {
    "alpha": "α",
    "sigma": "σ",
    "theta": "θ",
    "varphi": "φ",
    "phi": "φ",
    "nu": "ν",
    "chi": "χ",
    "pi": "π",
}


def _math_words(tex: str) -> str:
    text = _TEX_COMMAND.sub(lambda m: _GREEK.get(m.group(1), " "), tex)
    return text.replace("{", "").replace("}", "").replace("\\", " ")


def _plain(text: str) -> str:
    """Label text without mathtext's markup (``$\\hat{x}$`` → ``x``, ``$\\sigma$`` → ``σ``)."""
    return " ".join(_TEX.sub(lambda m: _math_words(m.group(1)), text).split())


def _panels(fig):
    """The figure's visible axes that show something (not an empty spacer)."""
    return [ax for ax in fig.axes if ax.get_visible() and (ax.axison or ax.get_title())]


def _labels(ax) -> list[str]:
    legend = ax.get_legend()
    if legend is not None:
        names = [t.get_text() for t in legend.get_texts()]
    else:
        artists = [*ax.get_lines(), *ax.collections, *ax.patches]
        names = [a.get_label() for a in artists]
    return list(dict.fromkeys(_plain(n) for n in names if n and not n.startswith("_")))


def _describe(ax) -> str:
    title = _plain(" ".join(t for t in (ax.get_title("left"), ax.get_title(), ax.get_title("right")) if t))
    x, y = _plain(ax.get_xlabel()), _plain(ax.get_ylabel())
    words = [f"“{title}”" if title else "untitled"]
    if x and y:
        scale = [
            f"{a} axis logarithmic" for a, s in (("x", ax.get_xscale()), ("y", ax.get_yscale())) if s == "log"
        ]
        words.append(f"{y} against {x}" + (f" ({', '.join(scale)})" if scale else ""))
    elif x or y:
        words.append(f"axis: {x or y}")
    names = _labels(ax)
    if names:
        words.append("showing " + "; ".join(names))
    return ", ".join(words)


_ORDINALS = ("Left", "Right")


def alt_text(fig) -> str:
    """A text alternative for ``fig`` made of the words the figure itself shows."""
    panels = _panels(fig)
    head = _plain(fig._suptitle.get_text()) if getattr(fig, "_suptitle", None) else ""
    if len(panels) == 1:
        body = "Plot " + _describe(panels[0]) + "."
    else:
        names = _ORDINALS if len(panels) == 2 else [f"Panel {i + 1}" for i in range(len(panels))]
        body = f"{len(panels)} panels. " + " ".join(
            f"{name}: {_describe(ax)}." for name, ax in zip(names, panels)
        )
    return f"Figure “{head}”. {body}" if head else f"Figure. {body}"


def _texts(fig):
    from matplotlib.text import Text

    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


def raise_small_text(fig, min_pt: float = MIN_TEXT_PT) -> None:
    """Raise every text of ``fig`` smaller than ``min_pt`` to it (tick labels included)."""
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for which, ticks in (("major", axis.get_major_ticks()), ("minor", axis.get_minor_ticks())):
                if ticks and ticks[0].label1.get_fontsize() < min_pt:
                    axis.set_tick_params(which=which, labelsize=min_pt)
    for text in _texts(fig):
        if text.get_fontsize() < min_pt:
            text.set_fontsize(min_pt)


def smallest_text_px(fig) -> float:
    """Height of the smallest text of a drawn ``fig`` in image pixels."""
    sizes = [t.get_fontsize() for t in _texts(fig)]
    return min(sizes, default=MIN_TEXT_PT) * fig.dpi / 72.0


# --- the phone layout ---------------------------------------------------------------------------------


def _row_grid(fig):
    """(axes, gridspec) if every axes of ``fig`` sits in its own column of one one-row grid, else None."""
    specs = [(ax, ax.get_subplotspec()) for ax in fig.axes]
    if not specs or any(s is None for _, s in specs):
        return None
    grids = {id(s.get_gridspec()) for _, s in specs}
    gs = specs[0][1].get_gridspec()
    if len(grids) != 1 or gs.nrows != 1:
        return None
    return [(ax, s.colspan.start, s.colspan.stop) for ax, s in specs], gs


def _wrap_long_texts(fig, width_in: float):
    """Wrap titles and axis labels longer than ``width_in`` over several lines; returns their old texts."""
    import textwrap

    texts = [getattr(fig, "_suptitle", None)]
    for ax in fig.axes:
        texts += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label]
    saved = []
    for text in texts:
        if text is None or not text.get_text() or "\n" in text.get_text() or "$" in text.get_text():
            continue
        # An average character of the default font is about 0.55 of its size wide.
        chars = max(12, int(width_in * 72 / (0.55 * text.get_fontsize())))
        if len(text.get_text()) > chars:
            saved.append((text, text.get_text()))
            text.set_text(textwrap.fill(text.get_text(), chars))
    return saved


def _lay_out(fig, width_in: float, height_in: float) -> None:
    """Size ``fig`` and fit its layout, leaving room at the bottom for figure-level legends."""
    from matplotlib.layout_engine import ConstrainedLayoutEngine, TightLayoutEngine

    fig.set_size_inches(width_in, height_in)
    if isinstance(fig.get_layout_engine(), (ConstrainedLayoutEngine, TightLayoutEngine)):
        return  # laid out again at every draw
    bottom = 0.0
    if fig.legends:
        renderer = fig.canvas.get_renderer()
        tallest = max(legend.get_window_extent(renderer).height for legend in fig.legends)
        bottom = min(0.4, tallest / (fig.dpi * height_in) + 0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fig.tight_layout(rect=(0, bottom, 1, 1))


def _in_columns(fig, legend, ncols: int):
    """A copy of the figure legend ``legend`` with at most ``ncols`` columns (not added to ``fig``)."""
    from matplotlib.legend import Legend

    if legend._ncols <= ncols:
        return legend
    labels = [t.get_text() for t in legend.get_texts()]
    copy = Legend(fig, legend.legend_handles, labels, loc=legend._loc, ncols=ncols, prop=legend.prop)
    copy.set_figure(fig)
    return copy


def _relayout_for_phone(fig):
    """Lay ``fig`` out for a phone (:data:`NARROW_WIDTH_IN` wide, the panels of a one-row grid
    stacked, long titles wrapped, figure legends in at most two columns); returns a function that
    restores it, or None if its layout is not one this knows."""
    from matplotlib.gridspec import GridSpec

    grid = _row_grid(fig)
    if grid is None and len(fig.axes) != 1:
        return None
    width, height = fig.get_size_inches()
    saved = [(ax, ax.get_subplotspec(), ax.get_position(original=True)) for ax in fig.axes]
    tick_state = [(ax, ax.yaxis.get_tick_params(which="major").get("labelleft", True)) for ax in fig.axes]
    wide_legends = list(fig.legends)
    texts = _wrap_long_texts(fig, NARROW_WIDTH_IN)

    def restore():
        for text, old in texts:
            text.set_text(old)
        fig.legends[:] = wide_legends
        fig.set_size_inches(width, height)
        for ax, spec, pos in saved:
            if spec is not None:
                ax.set_subplotspec(spec)
            ax.set_position(pos)
        for ax, left in tick_state:
            ax.tick_params(axis="y", labelleft=left)

    try:
        # A figure legend in one long row (ncols=5 under two panels) is redrawn in two columns.
        fig.legends[:] = [_in_columns(fig, legend, 2) for legend in wide_legends]
        if grid is not None and grid[1].ncols > 1:
            cells, gs = grid
            ratios = gs.get_width_ratios() or [1.0] * gs.ncols
            widths = [sum(ratios[a:b]) / sum(ratios) * width for _, a, b in cells]
            heights = [height * NARROW_WIDTH_IN / w for w in widths]  # each panel keeps its shape
            column = GridSpec(len(cells), 1, figure=fig, height_ratios=heights)
            for i, (ax, _, _) in enumerate(cells):
                ax.set_subplotspec(column[i])
                ax.tick_params(axis="y", labelleft=True)  # a shared y axis hid the inner panels' labels
            new_height = sum(heights) + 0.6 + 0.3 * len(fig.legends)
        else:
            new_height = max(height * NARROW_WIDTH_IN / width, 0.6 * NARROW_WIDTH_IN)
        _lay_out(fig, NARROW_WIDTH_IN, new_height)
    except Exception:
        restore()
        raise
    return restore


def needs_phone_layout(natural_width_px: float, min_text_px: float) -> bool:
    """True if a figure this wide, shown across a phone's column, would have text under :data:`LEGIBLE_PX`."""
    return shown_px(min_text_px, natural_width_px, PHONE_COLUMN_PX) < LEGIBLE_PX


# --- animations ---------------------------------------------------------------------------------------

_ANIM_IMG = re.compile(r'<img id="(_anim_img\w+)">')


def _show_first_frame(anim) -> None:
    """Draw an animation's first frame on its figure (the page shows it until the slider moves)."""
    anim._draw_frame(next(iter(anim.new_frame_seq())))


def describe_animation(html: str, anim) -> str:
    """matplotlib's JavaScript animation ``html`` with an ``alt`` for its frame, describing the
    first frame (the one a page shows), and that frame's smallest text as ``data-ekf-min-text-px``."""
    fig = anim._fig
    try:
        _show_first_frame(anim)
        which = "First frame"
    except Exception:  # a frame sequence that cannot restart: describe the last frame drawn
        which = "Last frame"
    alt = f"Animation (the slider and buttons below step through its frames). {which}: {alt_text(fig)}"
    import json

    from ekf_display.plotting import drawn_colors

    colors = _attr(json.dumps(drawn_colors(fig), ensure_ascii=False))
    facts = (
        f' alt="{_attr(alt)}" data-ekf-min-text-px="{smallest_text_px(fig):.2f}" data-ekf-colors="{colors}"'
    )
    return _ANIM_IMG.sub(lambda m: f'<img id="{m.group(1)}"{facts}>', html, count=1)


def _attr(text: str) -> str:
    return text.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;").replace(">", "&gt;")


# --- the formatter ------------------------------------------------------------------------------------


#: The narrowest a phone layout is made (inches): narrower, its text is raised instead.
NARROWEST_IN = 3.2


def _narrow_png(fig, print_figure, tries: int = 4, **kwargs) -> bytes:
    """The phone layout's PNG; made narrower (down to :data:`NARROWEST_IN`), then its text larger,
    while what sticks out of the axes (a legend beside them, long tick labels) keeps its text under
    :data:`LEGIBLE_PX` in the phone's column."""
    raise_small_text(fig)  # a legend redrawn in columns has the size it was created with
    stacked = _row_grid(fig) is None and len(fig.axes) > 1 and all(ax.get_subplotspec() for ax in fig.axes)
    facts = {STACKED_KEY: str(len(fig.axes))} if stacked else {}
    for _ in range(tries):
        png = print_figure(fig, fmt="png", base64=False, **kwargs)
        min_px = smallest_text_px(fig)
        natural = struct.unpack(">I", png[16:20])[0]
        on_screen = shown_px(min_px, natural, PHONE_COLUMN_PX)
        if on_screen >= LEGIBLE_PX:
            break
        width, height = fig.get_size_inches()
        target = PHONE_COLUMN_PX * min_px / LEGIBLE_PX * 0.98
        narrower = width - (natural - target) / fig.dpi
        if narrower >= NARROWEST_IN:
            _lay_out(fig, narrower, height)
        else:
            raise_small_text(fig, min_px * 72.0 / fig.dpi * LEGIBLE_PX / on_screen * 1.02)
            _lay_out(fig, max(NARROWEST_IN, width), height)
    return add_text_chunks(png, {MIN_TEXT_KEY: f"{smallest_text_px(fig):.2f}", **facts})


def shown_px(min_text_px: float, natural_px: float, column_px: float) -> float:
    """Height on screen of text ``min_text_px`` tall in an image ``natural_px`` wide, shown in a
    column ``column_px`` wide (an image is scaled down to its column, never up)."""
    return min_text_px * min(1.0, column_px / natural_px)


def _legible_png(fig, print_figure, column_px: float, tries: int = 3, **kwargs) -> bytes:
    """``fig`` as PNG, its small text raised until it is :data:`LEGIBLE_PX` on screen when the
    image is scaled to ``column_px`` (raising text widens a tight bounding box: a few tries)."""
    raise_small_text(fig)
    for _ in range(tries):
        png = print_figure(fig, fmt="png", base64=False, **kwargs)
        natural = struct.unpack(">I", png[16:20])[0]
        min_px = smallest_text_px(fig)
        on_screen = shown_px(min_px, natural, column_px)
        if on_screen >= LEGIBLE_PX:
            break
        wanted_pt = min_px * 72.0 / fig.dpi * LEGIBLE_PX / on_screen * 1.02
        raise_small_text(fig, wanted_pt)
    return png


def render_png(fig, print_figure, **kwargs) -> bytes:
    """``fig`` as the book's PNG: small text raised, its facts and (if needed) its phone layout inside."""
    import json

    from ekf_display.plotting import drawn_colors

    png = _legible_png(fig, print_figure, DESKTOP_COLUMN_PX, **kwargs)
    facts = {
        ALT_KEY: alt_text(fig),
        MIN_TEXT_KEY: f"{smallest_text_px(fig):.2f}",
        COLORS_KEY: json.dumps(drawn_colors(fig), ensure_ascii=False),
    }
    natural_width = struct.unpack(">I", png[16:20])[0]
    if needs_phone_layout(natural_width, float(facts[MIN_TEXT_KEY])):
        try:
            restore = _relayout_for_phone(fig)
        except Exception:  # a layout this module does not know: show the figure as drawn
            restore = None
        if restore is not None:
            try:
                narrow = add_text_chunks(
                    _narrow_png(fig, print_figure, **kwargs), {COLORS_KEY: facts[COLORS_KEY]}
                )
                facts[NARROW_KEY] = base64.b64encode(narrow).decode("ascii")
            finally:
                restore()
    return add_text_chunks(png, facts)


def install(shell=None) -> None:
    """Make IPython's PNG formatter for figures :func:`render_png` (idempotent)."""
    global _INSTALLED
    if _INSTALLED:
        return
    from IPython.core import pylabtools

    original = pylabtools.print_figure

    def print_figure(fig, fmt="png", bbox_inches="tight", base64=False, **kwargs):
        if fmt != "png":
            return original(fig, fmt, bbox_inches, base64, **kwargs)
        try:
            data = render_png(fig, original, bbox_inches=bbox_inches, **kwargs)
        except Exception:  # never lose a figure: the browser tests flag one without its facts
            data = original(fig, fmt, bbox_inches, False, **kwargs)
        if not base64:
            return data
        from base64 import b64encode

        return b64encode(data).decode("ascii")

    # select_figure_formats, which the inline backend calls when it is first used, binds the
    # module's print_figure into the formatter: replacing it here, before any figure, is enough.
    pylabtools.print_figure = print_figure

    from matplotlib import animation

    to_jshtml = animation.Animation.to_jshtml

    def to_jshtml_described(self, *args, **kwargs):
        return describe_animation(to_jshtml(self, *args, **kwargs), self)

    animation.Animation.to_jshtml = to_jshtml_described
    _INSTALLED = True
