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
