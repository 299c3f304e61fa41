"""The built book as files (no browser): every chapter, in order; nothing hidden leaks; links resolve."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import nbformat
import pytest

from autograder.course_files import REPO, chapters
from ekf_course import book_html

pytestmark = pytest.mark.slow

CHAPTERS = chapters()


def _hidden_lines(name: str) -> list[str]:
    """The distinctive lines of a chapter's hidden tests (the imports they share are not distinctive)."""
    nb = nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)
    lines = []
    for cell in nb.cells:
        for block in re.findall(r"### BEGIN HIDDEN TESTS(.*?)### END HIDDEN TESTS", cell.source, re.S):
            lines += [ln.strip() for ln in block.splitlines() if len(ln.strip()) > 12]
    return lines


def test_every_chapter_is_a_page_in_the_left_hand_toc_in_order(built_book):
    intro = (built_book / "intro.html").read_text()
    nav = intro[intro.index("bd-docs-nav") :]
    order = re.findall(r'href="chapters/(ch\d\d_[a-z0-9_]+)\.html"', nav)
    assert list(dict.fromkeys(order)) == CHAPTERS
    for name in CHAPTERS:
        assert (built_book / "chapters" / f"{name}.html").is_file()


@pytest.mark.parametrize("name", CHAPTERS)
def test_hidden_tests_are_nowhere_in_the_build(built_book, name):
    hidden = _hidden_lines(name)
    assert hidden, "the chapter has no hidden tests to look for"
    texts = {
        "page": (built_book / "chapters" / f"{name}.html").read_text(),
        "search index": (built_book / "searchindex.js").read_text(),
    }
    texts.update(
        {str(p.relative_to(built_book)): p.read_text() for p in (built_book / "_sources").rglob(f"{name}*")}
    )
    for where, text in texts.items():
        leaked = [ln for ln in hidden if ln in text]
        assert not leaked, f"hidden test lines in the {where}: {leaked[:3]}"


@pytest.mark.parametrize("name", CHAPTERS)
def test_each_solution_cell_is_folded_behind_show_solution(built_book, name):
    nb = nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)
    n = sum(1 for c in nb.cells if c.cell_type == "code" and c.metadata.get("nbgrader", {}).get("solution"))
    page = (built_book / "chapters" / f"{name}.html").read_text()
    assert page.count('<p class="collapsed admonition-title">Show solution</p>') == n


def test_internal_links_resolve_and_nothing_is_fetched_from_the_network(built_book):
    assert book_html.check_links(built_book) == []


def test_no_nbgrader_marker_release_code_or_widget_placeholder_on_any_page(built_book):
    assert book_html.check_content(built_book) == []


def test_vendored_assets_are_served_and_cdns_are_not_named(built_book):
    page = (built_book / "chapters" / f"{CHAPTERS[0]}.html").read_text()
    assert '<script defer="defer" src="../_static/mathjax/tex-chtml.js' in page
    assert (built_book / "_static" / "mathjax" / "output" / "chtml" / "fonts" / "woff-v2").is_dir()
    for cdn in ("cdn.jsdelivr.net", "unpkg.com", "cdnjs.cloudflare.com", "THEBE_JS_URL", "font-awesome/4"):
        assert cdn not in page


def test_a_rebuild_with_nothing_changed_executes_and_writes_nothing(built_book):
    pages = sorted((built_book / "chapters").glob("*.html"))
    before = {p: p.stat().st_mtime_ns for p in pages}
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "ekf_course.cli", "build"], cwd=REPO, capture_output=True, text=True
    )
    elapsed = time.perf_counter() - start
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "every release is up to date" in proc.stdout, "nbgrader ran although no source changed"
    assert "    changed:" not in proc.stdout, "a book page was rewritten although nothing changed"
    assert {p: p.stat().st_mtime_ns for p in pages} == before, "Sphinx rewrote pages although nothing changed"
    report = proc.stdout[proc.stdout.index("execution report") :]
    for name in CHAPTERS:
        assert re.search(rf"{name}\.ipynb\s+\d+\.\d s", report), f"{name} is not in the execution cache"
    print(f"no-change rebuild: {elapsed:.1f} s")


#: Words that only TeX source has (not "aligned" or "hat", which are English; not "sqrt", which code has).
TEX_WORDS = {
    "mathbf",
    "frac",
    "varphi",
    "operatorname",
    "varepsilon",
    "overline",
    "mathcal",
    "bmatrix",
}


def _search_index(built_book) -> dict:
    text = (built_book / "searchindex.js").read_text()
    return json.loads(text[text.index("(") + 1 : text.rindex(")")])


def test_the_search_index_holds_no_math_source(built_book):
    index = _search_index(built_book)
    terms = set(index["terms"]) | set(index["titleterms"])
    assert not terms & TEX_WORDS, sorted(terms & TEX_WORDS)
    assert {"jacobian", "innov"} & terms, "the index lost the prose too"


def test_the_search_page_text_is_every_page_without_math_source_or_code(built_book):
    text = (built_book / "_static" / "ekf-search-text.js").read_text(encoding="utf-8")
    pages = json.loads(text[text.index("{") : text.rindex("}") + 1])
    assert set(pages) == set(_search_index(built_book)["docnames"])
    for name, html in pages.items():
        for source in ("\\(", "\\[", "\\begin", "\\mathbf", "$$"):
            assert source not in html, f"{name}: {source!r} in the search text"
    ch05 = pages["chapters/ch05_ekf_update"]
    assert 'id="exercise-1-code-h-4-points"' in ch05, "sections keep their ids (snippets per section)"
    assert "def range_bearing_H" not in ch05, "code cells, solutions included, are not snippets"
