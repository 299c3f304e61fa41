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

from ekf_course.book import HIDDEN_BLOCK
from ekf_course.release import REPO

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
        r"of range noise and section 5's ([\d.]+) rad of bearing noise.{0,200}?Make the gain (\d+)% too large and "
        r".{0,40}? has an eigenvalue of (-[\d.]+),.{0,120}?smallest eigenvalue is still ([\d.]+)",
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
