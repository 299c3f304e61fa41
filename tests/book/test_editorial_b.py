"""Issue 23, chapters 5 to 7: each sentence that contradicted its own numbers, the lesson's outline or
the code beside it, held to the fixed form.

Each test computes the claim's number on its own (a closed form, or ``ekf_ref`` with its own
arithmetic around it) and compares it with what the page or the notebook states, so that the old
sentence, or a change that made the new one false, fails here even if the notebook's own
``assert`` were removed. The tests that read the built book are ``slow`` (they build it if needed).
"""

from __future__ import annotations

import builtins
import re
import symtable

import nbformat
import numpy as np
import pytest

from autograder.course_files import REPO
from ekf_course.book_chapters import HIDDEN_BLOCK

MINE = ["ch05_ekf_update", "ch06_localizer", "ch07_use_cases"]
#: Cells the book shows no code of (their code may still run, and define names).
HIDDEN_TAGS = {"remove-input", "remove-cell"}


def notebook(name: str):
    return nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)


# --- visible code is self-contained ------------------------------------------------------------------


def defined_and_used(source: str) -> tuple[set[str], set[str]]:
    """The names a cell binds at module level, and the global names it reads (at module level or in
    the functions it defines)."""
    top = symtable.symtable(source, "<cell>", "exec")
    defined = {
        s.get_name() for s in top.get_symbols() if s.is_assigned() or s.is_imported() or s.is_namespace()
    }
    used = {s.get_name() for s in top.get_symbols() if s.is_referenced()}
    scopes = list(top.get_children())
    while scopes:
        scope = scopes.pop()
        used |= {s.get_name() for s in scope.get_symbols() if s.is_referenced() and s.is_global()}
        scopes.extend(scope.get_children())
    return defined, used


def names_from_hidden_cells(nb) -> list[str]:
    """``"cell N uses NAME"`` for each name a cell the book shows reads, that no shown cell above it
    (nor the cell itself) defines."""
    shown, problems = set(dir(builtins)), []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        defined, used = defined_and_used(HIDDEN_BLOCK.sub("", cell.source))
        if HIDDEN_TAGS & set(cell.metadata.get("tags", [])):
            continue
        problems += [f"cell {i} ({cell.get('id')}) uses {name}" for name in sorted(used - defined - shown)]
        shown |= defined
    return problems


@pytest.mark.parametrize("name", MINE)
def test_code_the_book_shows_uses_no_name_defined_only_in_a_hidden_cell(name):
    """Chapter 5's visible cells used ``x_pred`` and ``landmark``, chapter 7's ``rho`` and
    ``with_fixes``, all defined only in ``remove-input`` cells: a learner reading the page could not
    see where they came from."""
    assert names_from_hidden_cells(notebook(name)) == []


def test_the_hidden_name_check_sees_a_name_from_a_hidden_cell():
    from nbformat.v4 import new_code_cell, new_notebook

    hidden = new_code_cell("x_pred = 1\nlandmark = 2\nMarkdown('...')")
    hidden.metadata["tags"] = ["remove-input"]
    nb = new_notebook(
        cells=[
            new_code_cell("import numpy as np"),
            hidden,
            new_code_cell("def f(landmark):\n    return landmark + x_pred\n\nf(np.pi)"),
            new_code_cell("rho = 3\n[rho * k for k in range(2)]"),
        ]
    )
    assert names_from_hidden_cells(nb) == [f"cell 2 ({nb.cells[2].id}) uses x_pred"]


# --- reading the built pages ---------------------------------------------------------------------------


def page_text(html: str, code: bool = True) -> str:
    """A page's article as one line of text: its prose, math as TeX, and (unless ``code=False``)
    its code and printouts."""
    from bs4 import BeautifulSoup

    soup = BeautifulSoup(html, "html.parser")
    article = soup.find("article") or soup
    for node in article.find_all(["script", "style"]):
        node.decompose()
    if not code:
        for node in article.find_all("pre"):
            node.decompose()
    return re.sub(r"\s+", " ", article.get_text("")).replace("−", "-")


@pytest.fixture(scope="module")
def pages(built_book):
    return {name: (built_book / "chapters" / f"{name}.html").read_text() for name in MINE}


def agrees(value: float, shown: str) -> bool:
    """``shown`` is ``value`` rounded to the digits ``shown`` has (a scientific ``6.4e-05`` too)."""
    mantissa, _, exponent = shown.partition("e")
    digits = len(mantissa.partition(".")[2])
    unit = 10.0 ** (-digits + (int(exponent) if exponent else 0))
    return abs(value - float(shown)) <= 0.5 * unit * (1 + 1e-9) + 1e-15


def test_agrees_reads_the_precision_off_the_printed_number():
    assert agrees(-0.599936, "-0.599936") and agrees(-0.6000, "-0.6000") and not agrees(-0.6000, "-0.5999")
    assert agrees(6.3993e-5, "6.4e-05") and not agrees(6.3993e-5, "6.5e-05")


# --- chapter 5 ---------------------------------------------------------------------------------------

POSE, LANDMARK, EPS = np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0]), 1e-3


def jacobian_closed_form(pose, landmark):
    dx, dy = landmark - pose[:2]
    r2 = dx**2 + dy**2
    r = np.sqrt(r2)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / r2, -dx / r2, -1.0]])


def fd_arithmetic_problems(text: str) -> list[str]:
    """The hand computation of ∂r/∂x: each number it prints, and the division it shows, are true."""
    root = re.search(r"\\sqrt\{([\d.]+) \+ 16\} = ([\d.]+)", text)
    division = re.search(r"\(([\d.]+) - ([\d.]+)\) / ([\d.]+) = (-[\d.]+)", text)
    if not (root and division):
        return ["the page does not show the hand computation of ∂r/∂x"]
    dx = LANDMARK[0] - (POSE[0] + EPS)
    r_nudged = np.hypot(dx, LANDMARK[1] - POSE[1])
    shown_r, shown_r0, shown_eps, shown_slope = division.groups()
    problems = []
    for value, shown, what in (
        (dx**2, root.group(1), "d_x²"),
        (r_nudged, root.group(2), "r at x = 2.001"),
        (r_nudged, shown_r, "r at x = 2.001 in the division"),
        (5.0, shown_r0, "r at x = 2"),
        (EPS, shown_eps, "ε"),
        ((r_nudged - 5.0) / EPS, shown_slope, "the slope"),
    ):
        if not agrees(value, shown):
            problems.append(f"{what}: the page says {shown}, it is {value:.9f}")
    quotient = (float(shown_r) - float(shown_r0)) / float(shown_eps)
    if not agrees(quotient, shown_slope):
        problems.append(f"({shown_r} - {shown_r0}) / {shown_eps} is {quotient:.9f}, not {shown_slope}")
    return problems


def test_the_old_hand_computation_is_caught():
    old = r"\(r = \sqrt{8.994001 + 16} = 4.999400\). The measured slope is \((4.999400 - 5.000000) / 0.001 = -0.5999\)"
    assert fd_arithmetic_problems(old) == ["(4.999400 - 5.000000) / 0.001 is -0.600000000, not -0.5999"]


@pytest.mark.slow
def test_ch05_the_division_shown_gives_the_slope_shown(pages):
    assert fd_arithmetic_problems(page_text(pages["ch05_ekf_update"], code=False)) == []


def fd_error_problems(text: str) -> list[str]:
    """The largest forward-difference disagreement is explained by ε·f″/2, computed beside it."""
    m = re.search(
        r"The largest disagreement, ([\d.]+e-\d+), is in (.{0,40}?), and it is about (\d+) times smaller than "
        r".{0,900}?error should be about .{0,60}?= ([\d.]+e-\d+)",
        text,
    )
    if not m:
        return ["the largest disagreement is not compared with the forward difference's error ε·f″/2"]
    shown_gap, where, shown_ratio, shown_estimate = m.groups()
    # The measured disagreement of every entry, and the estimate ε·|f″|/2 from the closed-form f″.
    import ekf_ref

    f0 = ekf_ref.range_bearing_h(POSE, LANDMARK)
    fd = np.column_stack([(ekf_ref.range_bearing_h(POSE + EPS * e, LANDMARK) - f0) / EPS for e in np.eye(3)])
    gap = np.abs(fd - jacobian_closed_form(POSE, LANDMARK))
    dx, dy = LANDMARK - POSE[:2]
    r = np.hypot(dx, dy)
    estimate = (
        EPS / 2 * np.abs([[dy**2 / r**3, dx**2 / r**3, 0], [2 * dx * dy / r**4, 2 * dx * dy / r**4, 0]])
    )
    problems = []
    if np.unravel_index(np.argmax(gap), gap.shape) != (0, 0) or "partial r/\\partial x" not in where:
        problems.append(f"the largest disagreement is said to be in {where!r}")
    if not agrees(gap.max(), shown_gap):
        problems.append(f"the largest disagreement is {gap.max():.2e}, the page says {shown_gap}")
    if int(shown_ratio) != round(EPS / gap.max()):
        problems.append(f"ε is {EPS / gap.max():.1f} times the disagreement, the page says {shown_ratio}")
    if not agrees(estimate.max(), shown_estimate):
        problems.append(f"ε·f″/2 is {estimate.max():.2e}, the page says {shown_estimate}")
    return problems


def test_the_old_order_of_epsilon_sentence_is_caught():
    old = "The largest disagreement, 6.4e-05, is of the order of \\(\\varepsilon = 0.001\\): what a forward difference promises."
    assert fd_error_problems(old) == [
        "the largest disagreement is not compared with the forward difference's error ε·f″/2"
    ]


@pytest.mark.slow
def test_ch05_the_largest_disagreement_is_the_step_times_half_the_curvature(pages):
    assert fd_error_problems(page_text(pages["ch05_ekf_update"], code=False)) == []


def joseph_problems(prose: str, code: str) -> list[str]:
    """The page says truly what the Joseph form guarantees, why the solution symmetrizes anyway, and
    its numbers follow from the parameters it states."""
    problems = []
    symmetrizes = "0.5 * (P_new + P_new.T)" in code
    if re.search(r"rounding can never make it lose symmetry", prose):
        problems.append("the prose says rounding can never break the Joseph form's symmetry")
    if symmetrizes and "0.5 * (P_new + P_new.T)" not in prose:
        problems.append("the solution symmetrizes P and the prose never says why")
    m = re.search(
        r"prior of ([\d.]+) m in \\\(x\\\) and \\\(y\\\) and ([\d.]+) rad of heading, and a sensor with ([\d.]+) m "
        r"of range noise and section 5[’']s ([\d.]+) rad of bearing noise.{0,200}?Make the gain (\d+)% too large and "
        r".{0,40}? has an eigenvalue of (-[\d.]+),.{0,120}?smallest eigenvalue is still (\d+\.\d+)",
        prose,
    )
    if not m:
        return problems + ["the page does not show the two covariance forms with a gain that is off"]
    sd_xy, sd_theta, sd_r, sd_phi, percent, shown_short, shown_joseph = m.groups()
    P = np.diag(np.square([float(sd_xy), float(sd_xy), float(sd_theta)]))
    R = np.diag(np.square([float(sd_r), float(sd_phi)]))
    H = jacobian_closed_form(POSE, LANDMARK)
    K = (1 + int(percent) / 100) * P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    A = np.eye(3) - K @ H
    lowest_short = np.linalg.eigvals(A @ P).real.min()
    lowest_joseph = np.linalg.eigvalsh(A @ P @ A.T + K @ R @ K.T).min()
    for value, shown, what in (
        (lowest_short, shown_short, "(I-KH)P"),
        (lowest_joseph, shown_joseph, "Joseph"),
    ):
        if not agrees(value, shown):
            problems.append(f"the {what} form's smallest eigenvalue is {value:.5f}, the page says {shown}")
    if not lowest_short < 0 < lowest_joseph:
        problems.append("the example does not show (I-KH)P losing positive semi-definiteness")
    return problems


def test_the_old_joseph_claim_is_caught():
    old = (
        "The last line is the same covariance as \\((I-KH)P^-\\) when \\(K\\) is optimal, written so that "
        "rounding can never make it lose symmetry or go negative."
    )
    assert joseph_problems(old, "return x + K @ y, 0.5 * (P_new + P_new.T)") == [
        "the prose says rounding can never break the Joseph form's symmetry",
        "the solution symmetrizes P and the prose never says why",
        "the page does not show the two covariance forms with a gain that is off",
    ]


@pytest.mark.slow
def test_ch05_the_joseph_form_is_described_by_what_it_does(pages):
    html = pages["ch05_ekf_update"]
    assert joseph_problems(page_text(html, code=False), page_text(html)) == []


def _diag(text: str, name: str) -> np.ndarray:
    """The diagonal of ``name = np.diag([...])`` in the page's code, entries like ``0.15**2`` or ``0.01``."""
    m = re.search(rf"{name} = np\.diag\(\[([^\]]*)\]\)", text)
    assert m, f"no {name} = np.diag([...]) on the page"
    entries = [e.strip() for e in m.group(1).split(",")]
    assert all(re.fullmatch(r"[\d.]+(\*\*2)?", e) for e in entries), entries
    return np.array([float(e[:-3]) ** 2 if e.endswith("**2") else float(e) for e in entries])


def ellipse_problems(text: str, prose: str) -> list[str]:
    """§7: the prose states the sensor noise its result rests on, and the result follows from it."""
    section = prose[prose.index("7. What the update does to the ellipse#") : prose.index("8. Try it")]
    R = _diag(text, "R_sensor")
    P = np.diag(_diag(text, "P_prior"))
    sd_r, sd_phi = np.sqrt(R)
    problems = []
    if f"{sd_r:g} m" not in section:
        problems.append(f"the range noise the result rests on, {sd_r:g} m, is not stated")
    if f"{sd_phi:g} rad" not in section and f"R = {R[1]:g} rad²" not in section:
        problems.append(f"the bearing noise the result rests on, {sd_phi:g} rad, is not stated")
    # The posterior from the information form, P⁺ = (P⁻¹ + Hᵀ R⁻¹ H)⁻¹: another route than the update's.
    H = jacobian_closed_form(POSE, LANDMARK)
    post = np.linalg.inv(np.linalg.inv(P) + H.T @ np.diag(1 / R) @ H)
    towards = (LANDMARK - POSE[:2]) / np.linalg.norm(LANDMARK - POSE[:2])
    across = np.array([-towards[1], towards[0]])
    want = {
        "along": (np.sqrt(towards @ P[:2, :2] @ towards), np.sqrt(towards @ post[:2, :2] @ towards)),
        "across": (np.sqrt(across @ P[:2, :2] @ across), np.sqrt(across @ post[:2, :2] @ across)),
        "heading": (np.sqrt(P[2, 2]), np.sqrt(post[2, 2])),
    }
    for what, pattern in (
        ("along", r"position spread falls from ([\d.]+) m to ([\d.]+) m"),
        ("across", r"hardly moves, ([\d.]+) m to ([\d.]+) m"),
        ("heading", r"its spread falls from ([\d.]+) rad to ([\d.]+) rad"),
    ):
        m = re.search(pattern, section)
        if not m:
            problems.append(f"no {what} spread in the result")
        elif not all(agrees(v, s) for v, s in zip(want[what], m.groups())):
            problems.append(f"{what}: the page says {m.groups()}, the stated noise gives {want[what]}")
    return problems


def test_the_old_unstated_bearing_noise_is_caught():
    code = "P_prior = np.diag([0.2**2, 0.2**2, 0.04]) R_sensor = np.diag([0.15**2, 0.03**2])"
    prose = (
        "7. What the update does to the ellipse# Take the lesson's pose with a round prior (\\(0.2\\) m in each "
        "direction, \\(0.2\\) rad of heading), and a sighting of \\((5.0\\text{ m}, 0.50\\text{ rad})\\). Along the "
        "line to the landmark the position spread falls from 0.200 m to 0.120 m: the range reading pins down the "
        "distance. Across that line it hardly moves, 0.200 m to 0.196 m, because ... its spread falls from "
        "0.200 rad to 0.049 rad. 8. Try it"
    )
    assert ellipse_problems(code, prose) == [
        "the range noise the result rests on, 0.15 m, is not stated",
        "the bearing noise the result rests on, 0.03 rad, is not stated",
    ]


@pytest.mark.slow
def test_ch05_the_ellipse_result_states_the_sensor_it_rests_on(pages):
    html = pages["ch05_ekf_update"]
    assert ellipse_problems(page_text(html), page_text(html, code=False)) == []


# --- chapter 5: the figure's colours ---------------------------------------------------------------------


def off_palette_colours(nb) -> list[str]:
    """Colours a chapter's code names directly instead of taking them from ``ekf_display.plotting``:
    matplotlib's ``tab:`` cycle and hex codes (greys such as ``"0.4"`` are fine)."""
    found = []
    for cell in nb.cells:
        if cell.cell_type == "code":
            found += re.findall(r"[\"'](tab:\w+|#[0-9A-Fa-f]{6})[\"']", cell.source)
    return found


def test_off_palette_colours_are_found():
    from nbformat.v4 import new_code_cell, new_notebook

    nb = new_notebook(
        cells=[new_code_cell('cov_ellipse(ax, x, P, edgecolor="tab:orange")\nax.plot(c="0.4")')]
    )
    assert off_palette_colours(nb) == ["tab:orange"]


@pytest.mark.parametrize("name", MINE)
def test_figures_take_their_colours_from_the_palette(name):
    """Chapter 5's §7 drew its ellipses in tab:orange (2.4:1 on white, under the 3:1 a graphic needs)
    and tab:green, outside the palette whose colours the prose and the contrast fix rely on."""
    assert off_palette_colours(notebook(name)) == []


# --- chapter 6 -----------------------------------------------------------------------------------------


def demo_layout_problems(prose: str) -> list[str]:
    """The book's localizer demo shows its two maps side by side, and on a phone one above the other:
    the prose must not promise left and right alone."""
    from ekf_display.demos.localizer import LOCALIZER_BOOK, LOCALIZER_PHONE

    section = prose[prose.index("## 6. Try it") : prose.index("## 7.")]
    problems = []
    if not LOCALIZER_BOOK.stacked and "left" not in section:
        problems.append("the book's maps are side by side and the prose does not say so")
    if LOCALIZER_PHONE.stacked and not re.search(r"\b(above|below|stacked)\b", section):
        problems.append("on a phone the maps are stacked, and the prose only says left and right")
    return problems


def markdown_of(nb) -> str:
    return "\n\n".join(cell.source for cell in nb.cells if cell.cell_type == "markdown")


def test_the_old_left_and_right_demo_sentence_is_caught():
    old = (
        "## 6. Try it\n\nOn the book page the demo is a recorded animation of the loop from both starts side by "
        "side, the good one on the left and the bad one on the right.\n\n## 7. Try to break it"
    )
    assert demo_layout_problems(old) == [
        "on a phone the maps are stacked, and the prose only says left and right"
    ]


def test_ch06_the_demo_layout_is_said_as_drawn():
    assert demo_layout_problems(markdown_of(notebook("ch06_localizer"))) == []


@pytest.fixture(scope="module")
def falsify_runs():
    """Chapter 6's four configurations of §7, 200 runs each with seed 0, from ekf_ref."""
    import ekf_ref

    q3 = 3 * np.asarray(ekf_ref.scenario.DEFAULT_Q_STD)
    r3 = 3 * np.asarray(ekf_ref.scenario.DEFAULT_R_STD)
    bad = ekf_ref.simulate(runs=200, seed=0, bad_init=True)
    return {
        "1 default": ekf_ref.run_localizer(ekf_ref.simulate(runs=200, seed=0)),
        "2 honest 3× noise": ekf_ref.run_localizer(ekf_ref.simulate(runs=200, seed=0, q_std=q3, r_std=r3)),
        "3 bad init, Q": ekf_ref.run_localizer(bad),
        "4 bad init, 10 Q": ekf_ref.run_localizer(bad, Q=10 * bad.Q),
    }


def band_fractions(nees: np.ndarray) -> tuple[float, float]:
    """The fractions of ticks 1… whose NEES averaged over the runs is above and below the 99.9 % band."""
    import ekf_ref

    avg = nees[:, 1:].mean(axis=0)
    low, high = ekf_ref.chi2_bounds(3, nees.shape[0], 0.999)
    return float(np.mean(avg > high)), float(np.mean(avg < low))


def table_rows(html: str, header: str) -> list[list[str]]:
    """The body rows of the page's table whose first header cell is ``header``, as cell texts."""
    from bs4 import BeautifulSoup

    for table in BeautifulSoup(html, "html.parser").find_all("table"):
        heads = [th.get_text(" ", strip=True) for th in table.find_all("th")]
        if heads and heads[0] == header:
            return [
                [td.get_text(" ", strip=True).replace("−", "-") for td in tr.find_all("td")]
                for tr in table.find_all("tr")
                if tr.find("td")
            ]
    return []


def configurations_problems(rows: list[list[str]], text: str, runs) -> list[str]:
    """§7's table: each verdict stands beside the numbers it is decided by, and they are the runs' own.

    The old table put a mean NEES of 8.74 (above the honest 3) beside "under-confident"; the verdict
    counts ticks outside the band (more than a fifth above: over-confident; below: under-confident)."""
    if len(rows) != 4:
        return [f"the table of the four configurations is not on the page ({len(rows)} rows found)"]
    problems = []
    for name, *cells, _final in rows:
        verdict = cells[-1]
        if len(cells) == 2:  # the old form: a mean NEES and the verdict
            mean = float(cells[0])
            if (verdict == "under-confident") == (mean > 3) and verdict != "consistent":
                problems.append(f"{name}: a mean NEES of {mean} beside '{verdict}'")
            continue
        above, below = band_fractions(runs[name].nees)
        for value, shown, what in ((above, cells[0], "above"), (below, cells[1], "below")):
            if round(100 * value) != int(shown.rstrip("%")):
                problems.append(
                    f"{name}: {100 * value:.1f}% of the ticks are {what} the band, the page says {shown}"
                )
        want = "over-confident" if above > 0.2 else "under-confident" if below > 0.2 else "consistent"
        if verdict != want:
            problems.append(f"{name}: the fractions give '{want}', the page says '{verdict}'")
    if any(len(row) == 4 for row in rows):
        return problems
    q10 = runs["4 bad init, 10 Q"].nees
    m = re.search(
        r"mean NEES, ([\d.]+): its first tick alone, at a NEES of (\d+) .{0,80}?the mean is (\d+\.\d+)", text
    )
    if not m:
        return problems + ["the page does not say why the under-confident filter's mean NEES is above 3"]
    for value, shown, what in (
        (q10[:, 1:].mean(), m.group(1), "the mean NEES of ticks 1…"),
        (q10[:, 1].mean(), m.group(2), "the first tick's NEES"),
        (q10[:, 2:].mean(), m.group(3), "the mean without the first tick"),
    ):
        if not agrees(value, shown):
            problems.append(f"{what} is {value:.3f}, the page says {shown}")
    if not q10[:, 2:].mean() < 3 < q10[:, 1:].mean():
        problems.append("the first tick does not decide whether the mean is over 3")
    return problems


@pytest.mark.slow
def test_the_old_configurations_table_is_caught(falsify_runs):
    old = [
        ["1 default", "3.00", "consistent", "6.8 cm"],
        ["2 honest 3× noise", "3.32", "consistent", "21.9 cm"],
        ["3 bad init, Q", "121.91", "over-confident", "6.8 cm"],
        ["4 bad init, 10 Q", "8.74", "under-confident", "9.8 cm"],
    ]
    assert configurations_problems(old, "", falsify_runs) == [
        "4 bad init, 10 Q: a mean NEES of 8.74 beside 'under-confident'"
    ]


@pytest.mark.slow
def test_ch06_each_verdict_stands_beside_what_decides_it(pages, falsify_runs):
    html = pages["ch06_localizer"]
    rows = table_rows(html, "configuration")
    assert configurations_problems(rows, page_text(html, code=False), falsify_runs) == []


# --- chapter 7 -----------------------------------------------------------------------------------------


def _vector(code: str, name: str) -> np.ndarray:
    m = re.search(rf"{name} = np\.array\(\[([^\]]*)\]\)", code)
    assert m, f"no {name} = np.array([...]) in the code"
    return np.array([float(e.replace("_", "")) for e in m.group(1).split(",")])


def gps_problems(prose: str, code: str) -> list[str]:
    """§1: the receiver's step is described as it is (its length, how much of it is along the line of
    sight), and the distance the prose names is the slant range the code computes."""
    satellite, receiver = _vector(code, "satellite"), _vector(code, "receiver")
    rho_km = np.linalg.norm(satellite - receiver) / 1e3
    los = (satellite - receiver) / np.linalg.norm(satellite - receiver)
    step = re.search(r"(\d+) m (?:east|along \S*x\S*) and (\d+) m (?:north|along \S*y\S*)", prose)
    if not step:
        return ["the page does not say how the receiver moves"]
    nudge = np.array([float(step.group(1)), float(step.group(2)), 0.0])
    towards, length = nudge @ los, np.linalg.norm(nudge)
    problems = []
    if "sideways" in prose and abs(towards) > 0.01 * length:
        problems.append(
            f"the step is called sideways, but {towards:.1f} m of its {length:.1f} m is along the line of sight"
        )
    m = re.search(r"([\d.]+) m in all, ([\d.]+) m of it towards the satellite", prose)
    if not m:
        problems.append("the step's length and its part along the line of sight are not stated")
    elif not (agrees(length, m.group(1)) and agrees(towards, m.group(2))):
        problems.append(
            f"the step is {length:.2f} m, {towards:.2f} m of it along the line; the page says {m.groups()}"
        )
    for shown in re.findall(r"(?:slant range is|sphere of radius) ([\d,]+) km", prose):
        if abs(float(shown.replace(",", "")) - rho_km) > 0.5:
            problems.append(f"the slant range is {rho_km:,.0f} km, the page says {shown} km")
    return problems


def test_the_old_sideways_gps_step_is_caught():
    code = "satellite = np.array([0.0, 15_600e3, 21_500e3])\nreceiver = np.array([0.0, 0.0, 6_371e3])"
    old = (
        "Take a satellite about 21 700 km away and a position error of 10 m sideways: The slant range is "
        "21,731 km. Moving the receiver 10 m east and 10 m north changes the true pseudorange by -7.178603 m"
    )
    assert gps_problems(old, code) == [
        "the step is called sideways, but 7.2 m of its 14.1 m is along the line of sight",
        "the step's length and its part along the line of sight are not stated",
    ]


@pytest.mark.slow
def test_ch07_the_gps_step_is_the_step_the_code_takes(pages):
    html = pages["ch07_use_cases"]
    prose = page_text(html, code=False)
    section = prose[prose.index("1. GPS/INS") : prose.index("The motion is a rotation")]
    assert gps_problems(section, page_text(html)) == []


def dead_reckoning() -> tuple[np.ndarray, np.ndarray]:
    """The 2σ position uncertainty (twice the root of the position trace) of chapter 6's default loop,
    tick by tick: predicting only, and with the localizer's fixes (ekf_ref, its own loop)."""
    import ekf_ref

    scn = ekf_ref.simulate()
    x, P, trace = scn.x0, scn.P0, [np.trace(scn.P0[:2, :2])]
    for u in scn.controls:
        F = ekf_ref.unicycle_F(x, u)
        x, P = ekf_ref.unicycle_f(x, u), F @ P @ F.T + scn.Q
        trace.append(np.trace(P[:2, :2]))
    fixed = ekf_ref.run_localizer(scn).P[0]
    return 2 * np.sqrt(trace), 2 * np.sqrt(fixed[:, 0, 0] + fixed[:, 1, 1])


def dead_reckoning_problems(prose: str) -> list[str]:
    """§2: what the prose says of the two uncertainties over the loop is what they do."""
    dr, fixed = dead_reckoning()
    problems = []
    if "still growing" in prose and dr[-1] < dr.max():
        problems.append(
            f"dead reckoning is called still growing, but it peaks at {dr.max():.2f} m at tick {dr.argmax()} "
            f"and ends at {dr[-1]:.2f} m"
        )
    if "stays there" in prose:
        problems.append(
            f"the fixed uncertainty is said to stay at one value; it ranges over {fixed[20:].min():.2f}–{fixed[20:].max():.2f} m"
        )
    m = re.search(
        r"grows from ([\d.]+) m at the start to ([\d.]+) m at tick (\d+), and it is ([\d.]+) m when the loop closes",
        prose,
    )
    n = re.search(
        r"stays between ([\d.]+) m and ([\d.]+) m from tick (\d+) on, and ends the loop at ([\d.]+) m", prose
    )
    if not (m and n):
        return problems + ["the page does not give the two uncertainties over the loop"]
    settled = int(n.group(3))
    for value, shown, what in (
        (dr[0], m.group(1), "the start"),
        (dr.max(), m.group(2), "the dead-reckoning peak"),
        (dr[-1], m.group(4), "the dead-reckoning end"),
        (fixed[settled:].min(), n.group(1), "the fixed minimum"),
        (fixed[settled:].max(), n.group(2), "the fixed maximum"),
        (fixed[-1], n.group(4), "the fixed end"),
    ):
        if not agrees(value, shown):
            problems.append(f"{what} is {value:.3f} m, the page says {shown}")
    if int(m.group(3)) != dr.argmax():
        problems.append(f"the peak is at tick {dr.argmax()}, the page says {m.group(3)}")
    return problems


def test_the_old_still_growing_sentence_is_caught():
    old = (
        "After 120 steps of dead reckoning the 2σ position uncertainty is 3.15 m and still growing; with "
        "range-bearing fixes it is 0.20 m and stays there."
    )
    dr, fixed = dead_reckoning()
    assert dead_reckoning_problems(old) == [
        f"dead reckoning is called still growing, but it peaks at {dr.max():.2f} m at tick {dr.argmax()} "
        f"and ends at {dr[-1]:.2f} m",
        f"the fixed uncertainty is said to stay at one value; it ranges over {fixed[20:].min():.2f}–{fixed[20:].max():.2f} m",
        "the page does not give the two uncertainties over the loop",
    ]


@pytest.mark.slow
def test_ch07_the_loop_uncertainties_are_said_as_they_run(pages):
    assert dead_reckoning_problems(page_text(pages["ch07_use_cases"], code=False)) == []
