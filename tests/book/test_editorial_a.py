"""Issue 23, chapters 0 to 4 and the front page: each sentence a learner read as contradicting the
numbers or the figure beside it, held to those numbers.

Each test recomputes the claim's number independently (from ``ekf_ref`` or a closed form) and reads
what the chapter says: the static markdown of the solutions notebook, or the text a computed-prose
cell renders. The computed cells run here in-process, with the chapter's own code before them (the
checks' imports and the demos' widgets left out), so no book build is needed.
"""

from __future__ import annotations

import ast
import colorsys
import functools
import re

import matplotlib
import numpy as np
import pytest

matplotlib.use("agg")

import matplotlib.pyplot as plt  # noqa: E402
import nbformat  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402

import ekf_ref  # noqa: E402
from autograder.course_files import REPO  # noqa: E402
from ekf_display import plotting  # noqa: E402
from ekf_display.demos import range_curve, tangent  # noqa: E402

MINUS = "\u2212"


def r(x, y=3.0):
    """Chapter 0's range, by Pythagoras (not through the code under test)."""
    return float(np.sqrt(x**2 + y**2))


def notebook(name: str):
    return nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)


def markdown(name: str, cell_id: str) -> str:
    (cell,) = [c for c in notebook(name).cells if c.get("id") == cell_id]
    assert cell.cell_type == "markdown"
    return cell.source


class _Md:
    def __init__(self, text):
        self.text = text


def _skipped(cell) -> bool:
    """Cells that do not feed the prose: graded tests, the checks' imports, the live demos."""
    return bool(cell.metadata.get("nbgrader", {}).get("grade")) or any(
        word in cell.source for word in ("autograder", "demos.", "from ekf_display import demos")
    )


@functools.cache
def rendered(name: str) -> dict[str, str]:
    """The text every computed-prose cell of chapter ``name`` renders, by cell id."""
    ns = {"np": np, "ekf_ref": ekf_ref, "plotting": plotting, "plt": plt, "Markdown": _Md}
    out = {}
    for cell in notebook(name).cells:
        if cell.cell_type != "code" or _skipped(cell):
            continue
        tree = ast.parse(cell.source)
        last = tree.body.pop() if tree.body and isinstance(tree.body[-1], ast.Expr) else None
        exec(compile(tree, cell.id, "exec"), ns)  # noqa: S102 - the chapter's own code
        if last is not None:
            value = eval(compile(ast.Expression(last.value), cell.id, "eval"), ns)  # noqa: S307
            if isinstance(value, _Md):
                out[cell.id] = value.text
    plt.close("all")
    return out


@pytest.fixture(scope="module")
def ch00():
    return rendered("ch00_why_kf_breaks")


def numbers(text: str) -> list[float]:
    return [float(t.replace(MINUS, "-")) for t in re.findall(r"[-−+]?\d+\.\d+", text)]


# --- chapter 0 ----------------------------------------------------------------------------------------


def test_ch00_last_row_applies_the_column_rule(ch00):
    """'The row at x = 10 has no neighbour': it has (3, 3), and by the column's rule gives 0.89."""
    table = ch00["976d4f78"]
    (row,) = [line for line in table.splitlines() if line.startswith("| $(10, 3)$")]
    rule = (round(r(10), 2) - round(r(3), 2)) / 7
    assert row.rstrip(" |").endswith(f"{rule:+.2f}"), row
    assert f"{10 / r(10):+.2f}" not in row  # the local slope at x = 10 is not the column's rule
    assert "no neighbour" not in ch00["09fe6b71"]


def test_ch00_far_out_metre_is_the_one_from_9_to_10(ch00):
    """'changes it … by 0.96 m at x = 10' against 'the whole metre from x = 9 gives 0.953'."""
    step = r(10) - r(9)
    below_table = ch00["09fe6b71"]
    assert f"from $x = 9$, adds {step:.3f} m" in below_table
    summary = ch00["65799481"]
    far = re.search(r"by (\d\.\d+) m far out \(from \$x = 9\$", summary)
    assert far and float(far.group(1)) == round(step, 2), summary
    assert f"{10 / r(10):.2f}" not in summary  # the tangent's slope at 10 (0.96) is not a metre's change


def test_ch00_beside_the_beacon_is_a_sixth_of_a_metre_not_centimetres(ch00):
    """'by a few centimetres when the robot is right beside the beacon' against the table's +0.16."""
    beside = r(1) - r(0)
    for text, said in (
        (ch00["09fe6b71"], r"[Bb]eside the beacon a one-metre step changes the range by only (\d\.\d+) m"),
        (ch00["65799481"], r"by (\d\.\d+) m beside the beacon"),
    ):
        found = re.search(said, text)
        assert found and float(found.group(1)) == round(beside, 2), text
        assert "centimetre" not in text[max(0, found.start() - 80) : found.end() + 80]
    assert beside > 0.1  # more than ten centimetres: "a few centimetres" would be false
    static = "\n".join(c.source for c in notebook("ch00_why_kf_breaks").cells if c.cell_type == "markdown")
    assert "few centimetres" not in static


def test_ch00_the_33_entry_is_set_against_the_half_metre_band(ch00):
    """The (3, 3) row shows +0.63 but 'within half a metre of x = 3 … only runs from 0.65 to 0.75'."""
    entry = round(r(3), 2) - round(r(2), 2)
    xs = np.linspace(2.5, 3.5, 11)
    band = np.diff(np.hypot(xs, 3.0)) / np.diff(xs)
    text = ch00["c335e286"]
    low, high = re.search(r"only runs from (\d\.\d+) to (\d\.\d+)", text).groups()
    assert (float(low), float(high)) == (round(band.min(), 2), round(band.max(), 2))
    assert f"+{entry:.2f}" in text
    # the entry is outside the band, so the prose must say so (and why), not count it in
    assert entry < band.min()
    assert "just outside that band" in text and "*before* $(3, 3)$" in text
    assert "belongs to" not in text
    gap = re.search(r"comes out (\d\.\d+) below the band", text)
    assert gap and float(gap.group(1)) == round(band.min() - entry, 2), text


def test_ch00_unrounded_entries_are_told_apart_from_the_table(ch00):
    """The table's 0.63 is not the unrounded 0.637 rounded: the prose says which is which."""
    unrounded = r(3) - r(2)
    printed = round(r(3), 2) - round(r(2), 2)
    assert round(unrounded, 2) != round(printed, 2)
    text = ch00["09fe6b71"]
    assert "From the unrounded ranges" in text
    assert f"its {printed:.2f} for $(3, 3)$ is not {unrounded:.3f} rounded" in text


# --- colour words against what the demos draw ----------------------------------------------------------

#: Hue ranges (degrees) of the plain colour names the prose may use.
HUES = {"red": (345, 15), "orange": (18, 50), "blue": (190, 250), "green": (90, 180), "purple": (270, 340)}
COLOUR = re.compile(r"\b(" + "|".join(HUES) + r")\s+(?:dashed\s+)?(\w+)")


def _hue(color) -> float:
    return colorsys.rgb_to_hls(*to_rgb(color))[0] * 360


def _in(word: str, hue: float) -> bool:
    lo, hi = HUES[word]
    return lo <= hue <= hi if lo < hi else hue >= lo or hue <= hi


def _drawn(draw, **kw) -> dict[str, float]:
    """The hue of every labelled artist a demo frame draws, by label."""
    fig, ax = plt.subplots()
    draw(ax, **kw)
    hues = {}
    for artist in ax.lines + ax.collections:
        label = artist.get_label()
        if label.startswith("_"):
            continue
        color = artist.get_color() if hasattr(artist, "get_xdata") else artist.get_colors()[0]
        hues[label] = _hue(color)
    plt.close(fig)
    return hues


def colour_mismatches(text: str, hues: dict[str, float], nouns: dict[str, str]) -> list[str]:
    """The "<colour> <thing>" phrases of ``text`` whose thing is not drawn in that colour."""
    wrong = []
    for word, noun in COLOUR.findall(text):
        assert noun in nouns, f"{word} {noun}: a colour word for something the test does not know"
        (label,) = [lab for lab in hues if lab.startswith(nouns[noun])]
        if not _in(word, hues[label]):
            wrong.append(f"'{word} {noun}', drawn at hue {hues[label]:.0f}°")
    return wrong


CH00_NOUNS = {
    "line": "line fixed at x = 0",
    "tangent": "tangent where you stand",
    "bar": "fixed line's error at you",
}
CH03_NOUNS = {"tangent": "tangent:", "curve": "true range", "bars": "error (line − curve)"}


@pytest.mark.parametrize(
    "name, cell_id, draw, nouns",
    [
        ("ch00_why_kf_breaks", "3c9d7b16", range_curve.draw_range_curve, CH00_NOUNS),
        ("ch03_linearization", "207272c0", tangent.draw_tangent, CH03_NOUNS),
    ],
)
def test_colour_words_of_the_try_it_match_the_drawn_colours(name, cell_id, draw, nouns):
    """'the orange tangent … The red bar': the bar is drawn orange-red, next to an orange tangent."""
    text = markdown(name, cell_id)
    assert COLOUR.findall(text), "the paragraph names the lines by colour"
    assert not colour_mismatches(text, _drawn(draw), nouns)


def test_the_colour_check_flags_the_issues_red_bar_unless_the_bar_is_drawn_red():
    old = (
        "The dashed purple line stays anchored at x = 0; the orange tangent is re-drawn wherever you are. "
        "The red bar is the error the fixed line makes at your position."
    )
    hues = _drawn(range_curve.draw_range_curve)
    flagged = [w for w in colour_mismatches(old, hues, CH00_NOUNS) if w.startswith("'red bar'")]
    assert bool(flagged) == (not _in("red", hues[CH00_NOUNS["bar"]]))


# --- chapter 1 -------------------------------------------------------------------------------------------


def test_ch01_nis_dimension_is_stated_before_the_average_it_sets():
    """'The honest filter's NIS stays near 2' rests on m = 2: stated where the experiment is set up."""
    m = ekf_ref.cv_H(dims=2).shape[0]
    text = markdown("ch01_kf_recap", "fb9a3778")
    assert f"$m = {m}$" in text and f"averages {m}" in text
    assert "2 m in each position" in text and "1 m/s in each velocity" in text
    (sim,) = [c.source for c in notebook("ch01_kf_recap").cells if c.get("id") == "7b9960f4"]
    assert "P0 = np.diag([2.0, 2.0, 1.0, 1.0]) ** 2" in sim and "x, P = np.zeros(4), P0" in sim


# --- chapter 2 -------------------------------------------------------------------------------------------


def _frozen_gap(rate, ticks=20, speed=0.5):
    """Distance after ``ticks`` between the unicycle from the origin facing x and the frozen straight line."""
    x = y = th = 0.0
    for _ in range(ticks):
        x, y, th = x + speed * np.cos(th), y + speed * np.sin(th), th + rate
    return float(np.hypot(x - ticks * speed, y))


def test_ch02_frozen_drive_states_its_start_and_its_turn_rates():
    """The frozen model's gaps depend on the start (θ0 = 0) and on the rates, now stated in the prose."""
    text = markdown("ch02_nonlinear_models", "840fc4de")
    assert r"\theta_0 = 0" in text and "by 0.06 and by 0.12 rad" in text
    out = rendered("ch02_nonlinear_models")["6bb53120"]
    for rate in (0.06, 0.12):
        assert f"{_frozen_gap(rate):.2f} m" in out


def test_ch02_frozen_models_grow_only_once_the_robot_turns():
    """'errors that grow with every tick' against the straight drive's gap of 0.00 m."""
    assert _frozen_gap(0.0) < 1e-12 < _frozen_gap(0.06)
    (summary,) = [
        c.source for c in notebook("ch02_nonlinear_models").cells if c.source.startswith("## Check yourself")
    ]
    bullet = re.search(r"- Both models are nonlinear\.[^-]*", summary).group(0)
    assert "never turns" in bullet and "as soon as it turns" in bullet


# --- chapter 3 -------------------------------------------------------------------------------------------


def _reach(x0, tol=0.05, y=3.0):
    """The tangent's reach to the right of x0, by bisection on the closed-form gap."""
    r0 = np.hypot(x0, y)

    def gap(d):
        return np.hypot(x0 + d, y) - (r0 + x0 / r0 * d)

    lo, hi = 0.0, 1.0
    while gap(hi) <= tol:
        hi *= 2
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if gap(mid) <= tol else (lo, mid)
    return lo


def test_ch03_reach_to_the_left_is_shorter_than_a_metre():
    """'0.997 m to the right and 0.856 m to the left — about a metre either way'."""
    right, left = _reach(3.0), _reach(-3.0)
    assert left < 0.9 < right
    text = rendered("ch03_linearization")["c48d74e1"]
    assert f"{right:.3f} m to the right" in text and f"only {left:.3f} m to the left" in text
    assert "about a metre either way" not in text


# --- front page ------------------------------------------------------------------------------------------


def test_front_page_names_the_motion_sensors_chapter_0_uses():
    intro = (REPO / "book" / "intro.md").read_text()
    assert "IMU" in markdown("ch00_why_kf_breaks", "58913843")
    assert "IMU" in intro


# --- chapter 4 (the previous editor's fixes, held) -------------------------------------------------------


def test_ch04_states_the_q_its_covariance_numbers_rest_on():
    """P⁻ = F P Fᵀ + Q is worked out with the scenario's Q, which the prose now states beside it."""
    q_std = np.asarray(ekf_ref.scenario.DEFAULT_Q_STD)
    text = rendered("ch04_ekf_predict")["ee4c3319"]
    assert f"{100 * q_std[0]:.0f} cm of doubt" in text and f"{np.degrees(q_std[2]):.2f}° in heading" in text
    p_xx = 0.1**2 + (np.sin(np.deg2rad(30)) ** 2) * np.deg2rad(5) ** 2 + q_std[0] ** 2
    assert f"= {p_xx:.5f}$" in text


def test_ch04_the_sampled_cloud_is_compared_with_f_p_ft_without_q():
    """'the ellipse of F P Fᵀ + Q' against samples moved without noise: the comparison has no Q."""
    (fig,) = [c.source for c in notebook("ch04_ekf_predict").cells if c.get("id") == "b6916b58"]
    assert "np.zeros((3, 3))" in fig and "F P Fᵀ" in fig
    assert "There is no $Q$ in this comparison" in markdown("ch04_ekf_predict", "6596c139")
