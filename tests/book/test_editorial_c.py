"""Issue 23, chapters 8 to 10: each sentence that contradicted its own numbers, the lesson's outline or
the code beside it, held to its fixed form.

Each test computes the claim's number on its own (``ekf_ref``, a closed form, or the notebook's own
traces with independent arithmetic around them) and compares it with what the chapter's computed
prose says, so that the old sentence, or a change that makes the new one false, fails here even if
the notebook's own ``assert`` were removed.

The prose is read by running the chapter's code cells (not its graded test cells, nor its demos) with
``Markdown`` captured: a few seconds per chapter, no book build. A check module the notebook imports
that does not import (a port in progress) is left out; a test whose cells need it is skipped with the
reason, never passed.
"""

from __future__ import annotations

import ast
import functools
import re
from typing import NamedTuple

import matplotlib
import nbformat
import numpy as np
import pytest
from scipy import stats

import ekf_ref
from autograder.course_files import REPO

matplotlib.use("Agg")

#: Numbers as the prose writes them: a true minus, thousands separators.
NUMBER = r"[-−+]?\d[\d,]*(?:\.\d+)?"


class Chapter(NamedTuple):
    ns: dict  # the names the chapter's code defined
    prose: dict  # cell id -> the Markdown it rendered, tags stripped, minus signs plain
    failed: dict  # cell id -> the error it raised
    missing: set  # names an import cell could not import


def notebook(name: str):
    return nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)


def _plain(text: str) -> str:
    return re.sub(r"<[^>]+>", "", text).replace("−", "-")


@functools.cache
def executed(name: str) -> Chapter:
    """Run the chapter's code cells in order, graded test cells and demos left out."""
    import IPython.display
    import matplotlib.pyplot as plt

    current = {"id": None}
    prose, failed, missing = {}, {}, set()

    class Capture:
        def __init__(self, text):
            prose[current["id"]] = prose.get(current["id"], "") + _plain(text)

    real, IPython.display.Markdown = IPython.display.Markdown, Capture
    ns: dict = {}
    try:
        for cell in notebook(name).cells:
            if cell.cell_type != "code" or cell.metadata.get("nbgrader", {}).get("grade"):
                continue
            if re.search(r"demos\.\w+_demo\(\)", cell.source):
                continue
            current["id"] = cell.id
            for stmt in ast.parse(cell.source).body:
                code = compile(ast.Module([stmt], []), cell.id, "exec")
                try:
                    exec(code, ns)  # noqa: S102 - the chapter's own code
                except ImportError as exc:
                    if not isinstance(stmt, ast.ImportFrom | ast.Import):
                        raise
                    missing |= {a.asname or a.name for a in stmt.names}
                    failed.setdefault(cell.id, f"import: {exc}")
                except Exception as exc:  # noqa: BLE001 - reported per cell, judged by the test
                    failed[cell.id] = f"{type(exc).__name__}: {exc}"
                    break
            plt.close("all")
    finally:
        IPython.display.Markdown = real
    return Chapter(ns, prose, failed, missing)


def said(name: str, cell_id: str) -> str:
    """The prose one cell rendered; skips when the cell could not run for a missing import."""
    ch = executed(name)
    if cell_id in ch.failed and cell_id not in ch.prose:
        err = ch.failed[cell_id]
        if ch.missing and any(m in err for m in ch.missing):
            pytest.skip(f"{name}: cell {cell_id} needs {sorted(ch.missing)}, which do not import here: {err}")
        pytest.fail(f"{name}: cell {cell_id} failed: {err}")
    return ch.prose[cell_id]


def markdown(name: str, cell_id: str) -> str:
    [cell] = [c for c in notebook(name).cells if c.get("id") == cell_id]
    return re.sub(r"\s+", " ", cell.source)


def numbers_after(text: str, words: str, count: int = 1) -> list[float]:
    """The ``count`` numbers that follow ``words`` in ``text`` (as floats)."""
    start = text.index(words) + len(words)
    found = re.findall(NUMBER, text[start:])[:count]
    assert len(found) == count, (words, text[start : start + 200])
    return [float(f.replace(",", "").replace("−", "-")) for f in found]


def agrees(value: float, shown: float, digits: int) -> bool:
    return abs(value - shown) <= 0.5 * 10.0**-digits * (1 + 1e-9)


def mean_error(run, steps=slice(None)) -> np.ndarray:
    """Mean position error over the runs, per step."""
    return np.linalg.norm(run.error[:, steps, :2], axis=-1).mean(axis=0)


# --- chapter 9 ------------------------------------------------------------------------------------------

CH9 = "ch09_debugging"
LOOP = dict(seed=3, runs=20)


@functools.cache
def loop():
    return ekf_ref.simulate(**LOOP)


@pytest.mark.xdist_group("ch09")
def test_ch09_intro_says_the_nis_misses_trap_4_as_its_verdicts_do():
    """Was: "builds the instrument that detects all of them, the NIS", against trap 4's healthy NIS."""
    ns = executed(CH9).ns
    if "trap4" not in ns:
        said(CH9, "581e0510")
    verdicts = [
        ekf_ref.verdict(np.nanmean(t.nis), 2, np.isfinite(t.nis).sum())
        for t in (ns["trap1"], ns["trap2"], ns["trap3"], ns["trap4"])
    ]
    assert verdicts == ["over-confident"] * 3 + ["consistent"]
    nees = ns["trap4"].nees[:, 60:]
    assert nees.mean() > ekf_ref.chi2_bounds(3, nees.size)[1]  # yet trap 4 is over-confident
    intro = markdown(CH9, "19b1bc3c")
    assert "detects all" not in intro and "exposes the first three traps" in intro
    assert "cannot see the fourth" in intro


@pytest.mark.xdist_group("ch09")
def test_ch09_intro_counts_the_repairs_as_the_exercises_are():
    """Was: "with exactly one bug, and has you repair it (exercises 3 to 6)", while trap 4 has no bug."""
    nb = notebook(CH9)
    headings = {
        int(m.group(1)): i
        for i, c in enumerate(nb.cells)
        if c.cell_type == "markdown"
        for m in re.finditer(r"### Exercise (\d+)", c.source)
    }
    trap4 = next(i for i, c in enumerate(nb.cells) if c.source.startswith("## 5. Trap 4"))
    assert "has no bug in it" in nb.cells[trap4].source
    assert [k for k, i in headings.items() if i >= trap4 and k < 7] == [6]  # only exercise 6 is in trap 4
    intro = markdown(CH9, "19b1bc3c")
    assert "(**exercises 3 to 5**)" in intro and "(**exercise 6**)" in intro
    assert "exactly one bug" not in intro


@pytest.mark.xdist_group("ch09")
def test_ch09_trap_2_diverges_where_the_prose_and_checklist_say_it_does():
    """Was: the checklist's "trap 2, divergence" against "The estimate does not run away". Now the
    chapter shows both: on the full map it recovers, with two landmarks and a short reach it diverges."""
    bad = ekf_ref.run_localizer(ekf_ref.simulate(**LOOP, bad_init=True))
    err = mean_error(bad)
    assert err[8] < err[0] / 4  # "does not run away" on the full map
    sparse = dict(**LOOP, landmarks=loop().landmarks[[1, 4]], sensor_range=5.0)
    bad_sparse = ekf_ref.run_localizer(ekf_ref.simulate(**sparse, bad_init=True))
    good_sparse = ekf_ref.run_localizer(ekf_ref.simulate(**sparse))
    e_bad = np.linalg.norm(bad_sparse.error[..., :2], axis=-1)
    assert e_bad[:, 30].mean() > e_bad[:, 0].mean() and e_bad[:, -1].min() > 1.0  # runs away, every run
    assert np.linalg.norm(good_sparse.error[:, -1, :2], axis=-1).max() < 0.5  # not the map's fault
    text = said(CH9, "b0aa4f35")
    start, at30, end = numbers_after(text, "the bad start's error grows, from", 3)
    assert agrees(e_bad[:, 0].mean(), start, 2) and agrees(e_bad[:, 30].mean(), at30, 2)
    assert numbers_after(text, "still", 1)[0] == pytest.approx(e_bad[:, -1].mean(), abs=0.005)
    assert "That is divergence" in text
    checklist = markdown(CH9, "2f62ad14")
    assert "| trap 2, divergence |" not in checklist and "or diverging" in checklist


@pytest.mark.xdist_group("ch09")
def test_ch09_bad_start_states_the_offset_and_the_demos_error_apart():
    """Was: "moved 2.5 m east, 2.0 m south and 70° off" (3.20 m) beside the demo's "error 3.32 m, 66°"
    with no word on the difference: the offset adds to the good start's own random error."""
    off = np.asarray(ekf_ref.scenario.BAD_INIT_OFFSET)
    scn = ekf_ref.simulate(seed=ekf_ref.scenario.DEFAULT_SEED, bad_init=True)
    e0 = ekf_ref.estimation_error(scn.truth[0], scn.x0)
    text = said(CH9, "b8ea1cb5")
    assert f"({np.hypot(*off[:2]):.2f} m in all)" in text
    shown_d, shown_deg = numbers_after(text, "the demo's run further down starts", 2)
    assert agrees(np.hypot(*e0[:2]), shown_d, 2) and agrees(np.degrees(abs(e0[2])), shown_deg, 0)
    assert round(np.hypot(*e0[:2]), 2) != round(np.hypot(*off[:2]), 2)  # the two really differ
    assert "good start's own" in text


@pytest.mark.xdist_group("ch09")
def test_ch09_the_jacobian_summary_allows_a_wrong_jacobian_that_stays_close():
    """Was: "A wrong Jacobian runs and drifts", against the Jacobian case file, which ends 0.07 m from
    the truth with an NIS of 2.33."""
    said(CH9, "a028fc9e")
    ns = executed(CH9).ns
    [jac] = [
        k
        for k, v in ns["cases"].items()
        if v.F_jac is not ekf_ref.unicycle_F or v.H_jac is not ekf_ref.range_bearing_H
    ]  # the case file with a wrong Jacobian (F transposed)
    t = ns["traces"][jac]
    assert np.linalg.norm(t.error[:, -1, :2], axis=-1).mean() < 0.5 and np.nanmean(t.nis) < 3
    assert mean_error(ns["trap1"])[-1] > 1.0  # trap 1 did drift
    summary = markdown(CH9, "559d3794")
    assert "runs and drifts" not in summary and "slightly wrong, it can stay close" in summary


@pytest.mark.xdist_group("ch09")
def test_ch09_steps_outside_the_band_are_within_what_chance_allows():
    """Was: "leaves it at 8% of the steps (by chance alone ... one step in twenty)", unexplained."""
    run = ekf_ref.run_localizer(loop())
    seen = np.isfinite(run.nis)
    count = seen.sum(axis=(0, 2))
    avg = np.where(seen, run.nis, 0).sum(axis=(0, 2)) / np.maximum(count, 1)
    band = np.array([ekf_ref.chi2_bounds(2, max(c, 1)) for c in count])
    steps = count > 0
    n_out = int(((avg < band[:, 0]) | (avg > band[:, 1]))[steps].sum())
    chance = stats.binom(int(steps.sum()), 0.05)
    text = said(CH9, "90f7a569")
    assert numbers_after(text, "leaves it at", 1) == [n_out]
    low, high = numbers_after(text, "chance alone puts anywhere from", 2)
    assert (low, high) == (chance.ppf(0.025), chance.ppf(0.975)) and low <= n_out <= high


@pytest.mark.xdist_group("ch09")
def test_ch09_states_the_bearing_noise_early_and_the_phantom_nis_with_s():
    """Was: σ = 0.03 rad first appeared in trap 3, and "NIS of about 43,379" was (358°/σ)², with R
    where the NIS uses S."""
    sigma = np.sqrt(loop().R[1, 1])
    assert f"σ = {sigma:g} rad" in said(CH9, "90f7a569")  # section 1, before any trap
    r_only = (np.deg2rad(358.0) / sigma) ** 2
    seam = said(CH9, "e40bba25")
    assert f"{r_only:,.0f}" not in seam and "S = HP^-H^\\top + R" in seam
    trap3 = executed(CH9).ns["trap3"]
    phantom = np.abs(trap3.innovation[..., 1]) > np.pi
    ph = trap3.nis[phantom]
    assert ph.max() < r_only  # S is wider than R, so every phantom's NIS is below the R-only figure
    shown = numbers_after(said(CH9, "14bdf9cf"), "median", 1)[0]
    assert shown == round(float(np.median(ph)))


@pytest.mark.xdist_group("ch09")
def test_ch09_m_is_the_measurement_dimension_before_it_is_used():
    """Was: m used before it was said to be the measurement dimension."""
    text = " ".join(c.source for c in notebook(CH9).cells if c.cell_type == "markdown")
    first = text.index("$m$")
    assert "the measurement's dimension" in text[first : first + 80]


@pytest.mark.xdist_group("ch09")
def test_ch09_trap_1_goes_wrong_from_the_second_step():
    """Was: "the estimate even looks reasonable for a while", while the NIS average is above its band
    from step 2 and the error grows at every step."""
    t = executed(CH9).ns["trap1"]
    seen = np.isfinite(t.nis)
    count = seen.sum(axis=(0, 2))
    avg = np.where(seen, t.nis, 0).sum(axis=(0, 2)) / np.maximum(count, 1)
    above = avg > np.array([ekf_ref.chi2_bounds(2, max(c, 1))[1] for c in count])
    first = int(np.argmax(above)) + 1
    assert first <= 3
    text = said(CH9, "747648da")
    assert numbers_after(text, "from step", 1) == [first]
    err = mean_error(t)
    assert np.all(np.diff(err[:11]) > 0)
    assert agrees(err[10], numbers_after(text, "at step 5 and", 1)[0], 2)
    assert "reasonable for a while" not in markdown(CH9, "e36a789e")


@pytest.mark.xdist_group("ch09")
def test_ch09_names_the_demos_panels_for_the_phone_layout_too():
    """Was: "the good one on the left and this bad one on the right", while on a phone the demo stacks
    them, good above bad."""
    from ekf_display.demos import localizer

    assert localizer.LOCALIZER_PHONE.stacked
    text = markdown(CH9, "7294fbb1")
    assert "on the left" not in text and "one above the other on a phone" in text


@pytest.mark.xdist_group("ch09")
def test_ch09_trap_3_title_does_not_claim_a_spike_at_every_crossing():
    """Was the title "spikes whenever a bearing crosses ±180°": most sightings near the seam do not
    spike; a spike needs the reading and the prediction on opposite sides."""
    ns = executed(CH9).ns
    said(CH9, "14bdf9cf")
    near, spiky = ns["near_seam"], ns["trap3"].nis > 100
    assert (spiky & near).sum() < near.sum() / 2
    [cell] = [c for c in notebook(CH9).cells if c.get("id") == "766fb03f"]
    assert "whenever" not in cell.source and "straddle" in cell.source


# --- chapter 8 ------------------------------------------------------------------------------------------

CH8 = "ch08_practical"


@pytest.mark.xdist_group("ch08")
def test_ch08_the_central_differences_error_is_stated_as_measured():
    """Was: the exercise 3 hint's "about 10^-9" and the summary's "about 10^-10", while the page
    measures 4e-11."""
    x, lm, u = np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0]), np.array([0.5, 0.05])
    eps = ekf_ref.FD_EPS
    own = max(
        np.abs(
            ekf_ref.fd_jacobian(lambda s: ekf_ref.range_bearing_h(s, lm), x, eps)
            - ekf_ref.range_bearing_H(x, lm)
        ).max(),
        np.abs(
            ekf_ref.fd_jacobian(lambda s: ekf_ref.unicycle_f(s, u), x, eps) - ekf_ref.unicycle_F(x, u)
        ).max(),
    )
    shown = float(re.search(r"the largest such error is (\S+?)\.\s", said(CH8, "a2abe6a6")).group(1))
    assert shown == float(f"{own:.0e}")
    static = markdown(CH8, "d14a6c54") + markdown(CH8, "f83d8726")
    for power in re.findall(r"10\^\{-(\d+)\}", static):
        assert 10.0 ** -int(power) >= 1e-6, f"static prose claims an FD accuracy of 1e-{power}"


@pytest.mark.xdist_group("ch08")
def test_ch08_a_slightly_larger_q_is_shown_with_a_doubled_q():
    """Was: "A slightly large Q ... even rescues a bad start", shown only with a tenfold Q."""
    bad = ekf_ref.simulate(**LOOP, bad_init=True)
    err = {}
    for s in (1, 2, 10):
        pos = np.linalg.norm(ekf_ref.run_localizer(bad, Q=s * bad.Q).error[..., :2], axis=-1)
        err[s] = (pos[:, 5:21].mean(), pos[:, 40:].mean())
    assert err[2][0] < 0.6 * err[1][0] and err[2][1] / err[1][1] - 1 < 0.05  # doubling: most of the gain
    text = said(CH8, "be631994")
    before, doubled, tenfold = numbers_after(text, "from", 3)
    assert [before, doubled, tenfold] == [round(err[s][0], 2) for s in (1, 2, 10)]
    assert "doubled $Q$" in markdown(CH8, "11e784b6") and "slightly" in markdown(CH8, "11e784b6")


@pytest.mark.xdist_group("ch08")
def test_ch08_does_not_call_a_healthy_nis_good_enough():
    """Was: "a filter whose NIS is healthy is, by that measure, good enough", while chapter 9's single
    landmark filter has a consistent NIS and a NEES far above its band."""
    one = ekf_ref.simulate(**LOOP, landmarks=[[0.0, 9.5]], sensor_range=1e3, p0_std=(2.0, 2.0, 0.5))
    run = ekf_ref.run_localizer(one)
    assert ekf_ref.verdict(np.nanmean(run.nis), 2, np.isfinite(run.nis).sum()) == "consistent"
    assert run.nees[:, 60:].mean() > ekf_ref.chi2_bounds(3, run.nees[:, 60:].size)[1]
    text = markdown(CH8, "f83d8726")
    assert "good enough" not in text and "not a clean bill" in text


@pytest.mark.xdist_group("ch08")
def test_ch08_the_jacobian_test_cell_states_no_wrong_count():
    """Was: "Your test must pass 5 correct Jacobians", while the check runs 6."""
    [cell] = [c for c in notebook(CH8).cells if c.get("id") == "23f60d21"]
    assert not re.search(r"pass \d+ correct", cell.source)


@pytest.mark.xdist_group("ch08")
def test_ch08_the_tuning_runs_are_counted_by_the_code():
    """Was: "all 8 runs" typed in the exercise, a number the scenario holds."""
    assert not re.search(r"\d+ runs", markdown(CH8, "bc1942a6"))
    [cell] = [c for c in notebook(CH8).cells if c.get("id") == "91db8fb4"]
    assert "{len(scn_tune.truth)} runs" in cell.source


# --- chapter 10 -----------------------------------------------------------------------------------------

CH10 = "ch10_connections"


@pytest.mark.xdist_group("ch10")
def test_ch10_the_preview_explains_its_2n_points_against_the_tables_2n_plus_1():
    """Was: the table's "2n+1 model evaluations" beside a preview of "2n = 6 points", unexplained. The
    symmetric set with its centre weight κ/(n+κ) at κ = 0 is the 2n points with weights 1/2n."""
    n, kappa = 3, 0.0
    P = np.diag([1.0, 1.0, 0.05**2])
    L = np.linalg.cholesky((n + kappa) * P)
    pts = np.vstack([np.zeros(3), L.T, -L.T])
    w = np.r_[kappa / (n + kappa), np.full(2 * n, 1 / (2 * (n + kappa)))]
    assert w[0] == 0 and np.allclose(w @ pts, 0) and np.allclose((pts * w[:, None]).T @ pts, P)
    z = ekf_ref.range_bearing_h(pts, np.array([3.0, 0.0]))[:, 0]
    shown = numbers_after(said(CH10, "a348cda3"), "true range, average", 1)[0]
    assert agrees(w @ z, shown, 3)
    table, preview = markdown(CH10, "932e4487"), markdown(CH10, "a6e3e3a0")
    assert "$2n+1$" in table and "$2n = 6$" in preview and "$2n+1$" in preview
