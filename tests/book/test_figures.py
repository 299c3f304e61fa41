"""How the book's kernels render figures (ekf_course/figures.py), without building the book."""

from __future__ import annotations

import base64
import io
import struct

import matplotlib
import numpy as np
import pytest

matplotlib.use("agg")

import matplotlib.pyplot as plt  # noqa: E402
from IPython.core import pylabtools  # noqa: E402
from PIL import Image  # noqa: E402

from ekf_course import figures  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _two_panels(legend_size=8, sharey=False):
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharey=sharey)
    for ax, title in zip(axes, ("NEES of one run", "NEES averaged over 30 runs")):
        ax.semilogy(np.arange(1, 11), label="NEES")
        ax.axhline(3, ls=":", label="expected = 3")
        ax.set(title=title, xlabel="time step", ylabel="NEES")
        ax.legend(fontsize=legend_size)
    return fig, axes


def _png(fig) -> bytes:
    return figures.render_png(fig, pylabtools.print_figure)


def _width(png: bytes) -> int:
    return struct.unpack(">I", png[16:20])[0]


def test_text_chunks_round_trip_and_pillow_reads_them():
    fig, _ = _two_panels()
    png = pylabtools.print_figure(fig, fmt="png")
    tagged = figures.add_text_chunks(png, {"ekf:alt": "σ → ∞, “quoted”", "k": "v"})
    assert figures.read_text_chunks(tagged)["ekf:alt"] == "σ → ∞, “quoted”"
    assert Image.open(io.BytesIO(tagged)).text["ekf:alt"] == "σ → ∞, “quoted”"
    assert "k" not in figures.read_text_chunks(figures.without_text_chunks(tagged, ["k"]))
    with pytest.raises(ValueError, match="not a PNG"):
        figures.add_text_chunks(b"GIF89a....", {})


def test_alt_text_says_what_each_panel_shows():
    fig, _ = _two_panels()
    fig.suptitle("Honest or lucky?")
    alt = figures.alt_text(fig)
    assert alt.startswith("Figure “Honest or lucky?”. 2 panels. Left: “NEES of one run”")
    assert "NEES against time step (y axis logarithmic)" in alt
    assert "showing NEES; expected = 3" in alt and "Right: “NEES averaged over 30 runs”" in alt


def test_alt_text_of_an_unlabelled_plot_still_describes_it():
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label="$\\hat{x}$ estimate")
    ax.plot([0, 1], [1, 0])  # unlabelled: not listed
    assert figures.alt_text(fig) == "Figure. Plot untitled, showing x estimate."


def test_small_text_is_raised_and_the_smallest_recorded():
    fig, axes = _two_panels(legend_size=8)
    png = _png(fig)
    facts = figures.read_text_chunks(png)
    sizes = [t.get_fontsize() for t in figures._texts(fig)]
    assert min(sizes) == figures.MIN_TEXT_PT, "the 8 pt legend was not raised"
    assert float(facts[figures.MIN_TEXT_KEY]) == pytest.approx(figures.MIN_TEXT_PT * fig.dpi / 72, abs=0.01)
    assert (
        axes[0].get_title() and fig.axes[0].get_legend().get_texts()[0].get_fontsize() == figures.MIN_TEXT_PT
    )


def test_a_wide_two_panel_figure_gets_a_stacked_phone_layout_and_is_restored():
    fig, axes = _two_panels(sharey=True)
    size, positions = fig.get_size_inches().copy(), np.array([ax.get_position().bounds for ax in axes])
    png = _png(fig)
    facts = figures.read_text_chunks(png)
    narrow = base64.b64decode(facts[figures.NARROW_KEY])
    wide_px, narrow_px = _width(png), _width(narrow)
    assert narrow_px < wide_px and Image.open(io.BytesIO(narrow)).height > Image.open(io.BytesIO(png)).height
    min_px = float(figures.read_text_chunks(narrow)[figures.MIN_TEXT_KEY])
    assert min_px * min(1, figures.PHONE_COLUMN_PX / narrow_px) >= figures.LEGIBLE_PX
    assert figures.read_text_chunks(narrow)[figures.STACKED_KEY] == "2"
    assert figures.needs_phone_layout(wide_px, min_px)
    # The figure is as it was (a cell may show it again).
    assert fig.get_size_inches() == pytest.approx(size)
    assert np.array([ax.get_position().bounds for ax in axes]) == pytest.approx(positions)


def test_a_figure_legend_in_one_long_row_is_folded_for_the_phone():
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax in axes:
        for name in ("samples through f", "2σ before", "f(mean)", "mean of the samples", "2σ of F P Fᵀ"):
            ax.plot([0, 1], [0, 1], label=name)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=5, fontsize=9)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    narrow = base64.b64decode(figures.read_text_chunks(_png(fig))[figures.NARROW_KEY])
    min_px = float(figures.read_text_chunks(narrow)[figures.MIN_TEXT_KEY])
    assert min_px * figures.PHONE_COLUMN_PX / _width(narrow) >= figures.LEGIBLE_PX, _width(narrow)
    assert fig.legends[0]._ncols == 5, "the wide figure keeps its legend"


def test_a_single_panel_phone_layout_is_not_said_to_stack():
    fig, ax = plt.subplots(figsize=(9, 3))
    ax.plot([0, 1], label="a line")
    ax.legend(fontsize=8)
    narrow = base64.b64decode(figures.read_text_chunks(_png(fig))[figures.NARROW_KEY])
    assert figures.STACKED_KEY not in figures.read_text_chunks(narrow)


def test_a_figure_legible_on_a_phone_as_it_is_gets_no_phone_layout():
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1])
    assert figures.NARROW_KEY not in figures.read_text_chunks(_png(fig))


def test_an_animation_gets_alt_text_of_its_first_frame_and_its_text_size():
    from matplotlib.animation import FuncAnimation

    fig, ax = plt.subplots(figsize=(4, 3))

    def draw(i):
        ax.clear()
        ax.plot([0, i])
        ax.set_title(f"step {i}")

    anim = FuncAnimation(fig, draw, frames=3)
    anim.to_jshtml()  # rendered, as the demos' static form does (and the last frame drawn)
    html = figures.describe_animation('<div><img id="_anim_img42"></div>', anim)
    assert 'alt="Animation (the slider and buttons below step through its frames). First frame: ' in html
    assert "“step 0”" in html and 'data-ekf-min-text-px="' in html
    plt.close(fig)


# --- colours (ekf_display.plotting's palette; issue 23) ---------------------------------------------------

import itertools  # noqa: E402
import json  # noqa: E402

from colour_vision import CVD, seen_lab  # noqa: E402

from ekf_display import plotting  # noqa: E402

ROLE_COLORS = ("blue", "orange", "green", "red", "purple", "grey")
#: CIE ΔE*ab under which two role colours count as one for some reader.
MIN_DELTA_E = 15.0


def test_contrast_is_wcag_s_ratio():
    assert plotting.contrast("black") == pytest.approx(21.0)
    assert plotting.contrast("#767676") == pytest.approx(4.54, abs=0.01)  # WCAG's grey of 4.5:1
    assert plotting.contrast("#E69F00") == pytest.approx(2.25, abs=0.01)  # Okabe-Ito orange: too light
    # Translucent is drawn over the background: half-transparent black on white is mid grey.
    assert plotting.contrast((0, 0, 0, 0.5)) == pytest.approx(plotting.contrast("#808080"), abs=0.05)


def test_every_palette_colour_has_3_to_1_against_white():
    low = {n: round(plotting.contrast(c), 2) for n, c in plotting.PALETTE.items() if plotting.contrast(c) < 3}
    assert not low, low
    for role in ("curve", "tangent", "estimate", "truth", "error", "bad_line", "reference"):
        assert plotting.contrast(plotting.line_style(role)["color"]) >= plotting.MIN_GRAPHIC_CONTRAST, role


@pytest.mark.parametrize("vision", [None, *CVD])
def test_role_colours_stay_apart_for_each_dichromacy(vision):
    close = []
    for a, b in itertools.combinations(ROLE_COLORS, 2):
        d = float(
            np.linalg.norm(seen_lab(plotting.PALETTE[a], vision) - seen_lab(plotting.PALETTE[b], vision))
        )
        if d < MIN_DELTA_E:
            close.append(f"{a}/{b}: ΔE {d:.1f}")
    assert not close, f"{vision or 'normal vision'}: {close}"


def test_the_palette_names_are_the_prose_s_colour_words():
    # The names are the words a chapter uses ("the orange tangent"): the hue must be that word.
    hues = {name: seen_lab(value) for name, value in plotting.PALETTE.items()}
    hue = {n: float(np.degrees(np.arctan2(lab[2], lab[1]))) % 360 for n, lab in hues.items()}
    assert 40 <= hue["orange"] <= 75 and (hue["red"] < 40 or hue["red"] > 345)
    assert 120 <= hue["green"] <= 180 and 230 <= hue["blue"] <= 300 and 300 <= hue["purple"] <= 345
    assert plotting.color_name(plotting.TANGENT_COLOR) == "orange"
    assert plotting.color_name("#123456") == "#123456"


def test_drawn_colours_name_each_graphic_and_its_contrast():
    fig, ax = plt.subplots()
    ax.plot([0, 1], **plotting.line_style("tangent"), label="tangent")
    ax.plot([0, 1], color=plotting.ESTIMATE_COLOR, alpha=0.3, label="faded")
    ax.fill_between([0, 1], 0, 1, color=plotting.CURVE_COLOR, alpha=0.15)  # shading, not a line
    ax.scatter(np.zeros(200), np.zeros(200), s=2, color=plotting.CURVE_COLOR, alpha=0.25)  # a cloud
    colors = {(c["name"], c["kind"]): c for c in plotting.drawn_colors(fig)}
    assert colors[("orange", "line")]["contrast"] == pytest.approx(4.15, abs=0.02)
    assert colors[("green", "line")]["contrast"] < 3.0  # faded: caught
    assert {kind for (name, kind) in colors if name == "blue"} == {"fill"}


def test_a_book_figure_records_its_colours():
    fig, ax = plt.subplots()
    ax.plot([0, 1], color=plotting.ERROR_COLOR, label="error")
    facts = figures.read_text_chunks(_png(fig))
    recorded = json.loads(facts[figures.COLORS_KEY])
    assert [(c["name"], c["kind"]) for c in recorded] == [("red", "line")]
    assert recorded[0]["contrast"] >= plotting.MIN_GRAPHIC_CONTRAST


def test_a_wide_figure_s_text_is_11_px_in_the_desktop_column():
    """A two-panel figure 10 in wide is shown at 688/1000 of its size at 1280 px: its smallest text
    is raised (to about 12.5 pt) so that it is LEGIBLE_PX there."""
    fig, _ = _two_panels(legend_size=8)
    png = _png(fig)
    min_px = float(figures.read_text_chunks(png)[figures.MIN_TEXT_KEY])
    assert figures.shown_px(min_px, _width(png), figures.DESKTOP_COLUMN_PX) >= figures.LEGIBLE_PX == 11.0
