"""Numbers in prose: static prose states only the lesson's givens, and a computed sentence that
restates another output of its page agrees with it (CONTRIBUTING.md, "Numbers in prose")."""

from __future__ import annotations

import io
import re
import tokenize
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from autograder.course_files import REPO, chapters
from ekf_course import book_html, prose

# --- static prose: givens only -------------------------------------------------------------------------

#: References that are numbers but not quantities: "chapter 5", "exercises 3 to 6", "q1–q4", "(2)".
STRUCTURAL = re.compile(
    r"\b(chapters?|lessons?|exercises?|sections?|traps?|parts?|configurations?|config|q)\s*\d+"
    r"(\s*(,|and|to|or|–|-)\s*q?\d+)*|\(\d\)",
    re.I,
)
NUMBER = re.compile(r"(?<![\w.])[-−+±]?\d+(?:\.\d+)?")
#: Numbers static prose may state although no code cell of the chapter has them as a literal, with
#: the reason. Anything else a chapter's markdown says in digits must be in its code (an input the
#: lesson gives) or be computed in a remove-input cell.
GIVENS = {
    "ch05_ekf_update": {"0.1": "the bearing sensor's σ: the square root of the given R = 0.01"},
    "ch06_localizer": {
        "120": "the loop's ticks (ekf_ref.scenario.DEFAULT_STEPS), a window the exercise table defines",
        "20": "the window of the exercise's bad-init verdict, nees[:, 1:21]",
        "60": "the plotted window, [:61]",
    },
    "ch07_use_cases": {
        "21": "a GPS satellite's distance, 21 700 km (a fact about GPS, not a computation)",
        "700": "as above",
        "20": "a GPS satellite's distance, 20 000 km (a fact about GPS)",
        "000": "as above",
        "90": "the quarter turns of the rotation example",
    },
    "ch08_practical": {
        "0.1": "an example of a loose tolerance",
        "95": "the usual confidence level of a band (ekf_ref.consistency.CONFIDENCE)",
    },
    "ch09_debugging": {
        "360": "a full turn",
        "±180": "the seam of the angles",
        "−358": "the wrap example: a 2° surprise written as 2° − 360°",
        "90": "the installer's promise, a given of exercise 4",
    },
    "ch10_connections": {
        n: "the numbers of the series' lessons" for n in ("22", "9", "13", "14", "18", "19")
    },
}


def code_numbers(nb) -> set[float]:
    """Every numeric literal in the notebook's code cells."""
    values = set()
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        try:
            for tok in tokenize.generate_tokens(io.StringIO(cell.source).readline):
                if tok.type == tokenize.NUMBER:
                    values.add(float(tok.string.replace("_", "").rstrip("jJ") or 0))
        except (tokenize.TokenError, IndentationError, ValueError):
            continue
    return values


def static_prose(source: str) -> str:
    """Markdown without what is not prose: code, math, headings, link targets, points, list markers,
    chapter and exercise references, years."""
    for pattern, flags in (
        (r"```.*?```", re.S),
        (r"\$\$.*?\$\$", re.S),
        (r"\$[^$]*\$", 0),
        (r"`[^`]*`", 0),
        (r"^#+ .*$", re.M),
        (r"\]\([^)]*\)", 0),
        (r"\(\d+\s+points?\)", 0),
        (r"^\s*\d+\.\s", re.M),
        (r"\b(1[89]|20)\d\d(s)?\b", 0),
    ):
        source = re.sub(pattern, " ", source, flags=flags)
    return STRUCTURAL.sub(" ", source)


def stated_numbers(nb, givens: dict) -> list[str]:
    """Numbers in the notebook's markdown that are neither in its code nor in ``givens``."""
    literals = code_numbers(nb)
    found = []
    for cell in nb.cells:
        if cell.cell_type != "markdown":
            continue
        for line in static_prose(cell.source).splitlines():
            for m in NUMBER.finditer(line):
                token = m.group(0)
                value = abs(float(token.replace("−", "-").replace("±", "")))
                percent = line[m.end() : m.end() + 2].strip().startswith("%")
                if value in literals or (percent and value / 100 in literals) or token in givens:
                    continue
                found.append(f"{token!r} in “…{line[max(0, m.start() - 60) : m.end() + 25].strip()}…”")
    return found


@pytest.mark.parametrize("name", chapters())
def test_static_prose_states_no_number_the_code_computes(name):
    nb = nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)
    stated = stated_numbers(nb, GIVENS.get(name, {}))
    assert not stated, (
        f"{name}: static markdown states numbers the chapter's code does not give: {stated}. Compute each "
        "in a remove-input cell that renders Markdown (CONTRIBUTING.md, 'Numbers in prose'); if it is a "
        "given of the lesson, use it in the code or add it to GIVENS with the reason."
    )


def test_the_static_prose_check_catches_a_computed_number():
    nb = new_notebook(
        cells=[
            new_code_cell("x0 = [2.0, 1.0, 0.3]\nrun(x0, steps=20)"),
            new_markdown_cell(
                "## 3. Trap 2\n\nStart at $(2, 1)$ and 0.3 rad, for 20 steps (chapter 6, exercise 3 "
                "(2 points)). The NIS then averages 992, and 78 % of the values are outside."
            ),
        ]
    )
    assert [s.split(" in ")[0] for s in stated_numbers(nb, {})] == ["'992'", "'78'"]


# --- computed prose: cited numbers agree with the output they cite ------------------------------------


def test_num_writes_a_true_minus_and_a_plain_zero():
    assert prose.num(-0.6, "+.3f") == "−0.600"
    assert prose.num(0.8, "+.3f") == "+0.800"
    assert prose.num(0.0, "+.3f") == "0" and prose.num(-0.0, ".2f") == "0"
    assert prose.num(6.4e-5, ".1e") == "6.4e−05"


def test_cited_marks_the_number_with_its_label():
    html = prose.cited(3.3176, ".2f", 'error "3 m"', nth=2)
    assert html == '<span class="ekf-cites" data-label="error &quot;3 m&quot;" data-nth="2">3.32</span>'
    with pytest.raises(ValueError, match="nth"):
        prose.cited(1.0, ".1f", "x", nth=0)
    with pytest.raises(ValueError, match="label"):
        prose.cited(1.0, ".1f", " ")


def _page(tmp_path: Path, body: str) -> Path:
    (tmp_path / "p.html").write_text(f"<!DOCTYPE html><html><body>{body}</body></html>")
    return tmp_path


def _output(inner: str) -> str:
    return f'<div class="cell_output docutils container"><div class="output">{inner}</div></div>'


def test_claims_that_agree_with_their_outputs_pass(tmp_path):
    html = _page(
        tmp_path,
        _output("<pre>largest disagreement: 6.4e-05\nH:\n [[0.    0.    0.   ]\n [0.685 0.718 0.   ]]</pre>")
        + _output(
            "<p>The gap "
            + prose.cited(6.4e-5, ".1e", "largest disagreement:")
            + " and "
            + prose.cited(0.7181, ".2f", "H:", nth=5)
            + "</p>"
        )
        + _output('<img alt="Right: “Bad init, step 0/120 error 3.32 m, 66°”" src="a.png">'),
    )
    assert book_html.check_claims(html) == []
    assert book_html.cited_claims(html) == {"p.html": 2}


def test_a_claim_that_disagrees_with_its_output_is_reported(tmp_path):
    """Chapter 6's old error: the prose said 3.2 m (the offset) where the demo's frame said 3.32 m."""
    html = _page(
        tmp_path,
        _output("<p>The bad start is " + prose.cited(3.2016, ".1f", "step 0/", nth=2) + " m away.</p>")
        + _output('<img alt="“Bad init, step 0/120 error 3.32 m, 66°”" src="a.png">'),
    )
    [problem] = book_html.check_claims(html)
    assert "the prose says 3.2 where output 2" in problem and "says 3.32" in problem


def test_a_claim_whose_label_is_missing_or_ambiguous_is_reported(tmp_path):
    html = _page(
        tmp_path,
        _output("<pre>NIS 2.0, NIS 3.1</pre>")
        + _output("<p>" + prose.cited(2.0, ".1f", "NIS") + prose.cited(1.0, ".1f", "nowhere") + "</p>"),
    )
    problems = "\n".join(book_html.check_claims(html))
    assert "'NIS' occurs 2 times in output 1" in problems
    assert "no other output on the page contains 'nowhere'" in problems


def test_the_phone_form_of_an_output_is_not_read_twice(tmp_path):
    """A demo's phone animation and a figure's phone twin repeat the wide form's words."""
    frame = '<img alt="“Bad init, step 0/120 error 3.32 m, 66°”" src="{}.png"{}>'
    html = _page(
        tmp_path,
        _output("<p>The bad start is " + prose.cited(3.32, ".2f", "step 0/", nth=2) + " m away.</p>")
        + _output(
            f'<div class="ekf-wide">{frame.format("a", "")}</div>'
            f'<div class="ekf-narrow"><div><p>stacked</p>{frame.format("b", "")}</div></div>'
            + frame.format("c", ' class="ekf-narrow"')
        ),
    )
    assert book_html.check_claims(html) == []
    html = _page(
        tmp_path,
        _output("<p>" + prose.cited(3.32, ".2f", "step 0/", nth=2) + "</p>")
        + _output(frame.format("a", "") + frame.format("b", "")),
    )
    assert "occurs 2 times" in book_html.check_claims(html)[0]  # without the class both would be read


def test_the_nearest_output_above_is_the_one_cited(tmp_path):
    html = _page(
        tmp_path,
        _output("<pre>NIS 992 over 3331</pre>")
        + _output("<pre>NIS 1.99 over 3331</pre>")
        + _output("<p>" + prose.cited(1.99, ".2f", "NIS") + "</p>")
        + _output("<pre>NIS 5.0</pre>"),
    )
    assert book_html.check_claims(html) == []


@pytest.mark.slow
def test_cited_numbers_in_the_built_book_agree_with_their_outputs(built_book):
    assert book_html.check_claims(built_book) == []
    counts = book_html.cited_claims(built_book)
    # The sentences issue 12 found wrong now cite what they restate: not a vacuous check.
    for name, at_least in (("ch05_ekf_update", 1), ("ch06_localizer", 2), ("ch09_debugging", 5)):
        assert counts.get(f"chapters/{name}.html", 0) >= at_least, counts
