"""The book's pages that a test changes or opens with a query, each in a visit of its own, in
headless Chromium with the network cut (``book_pages.open_page``): search served and from a file,
its snippets page text without math source, and a code line marked when the column narrows.

Every other test of a page in a browser (network, console, equations, figures, animations,
solutions, the download link, both screen sizes, accessibility) shares one visit per page and
screen in ``test_screens.py``, which also saves the screenshots.
"""

from __future__ import annotations

import re
from urllib.parse import urljoin

import pytest
from book_pages import DESKTOP, OVERFLOW_AUDIT, RAW_TEX, Visit, assert_clean, close, open_page

# Together on one worker (--dist loadgroup): the module's browser starts once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser")]

#: The words searched for; each query's results page is opened once.
QUERIES = ("Jacobian", "innovation")


def _open(browser, url: str) -> Visit:
    return open_page(browser, url, DESKTOP)


#: Words of the theme's navigation and of the table of contents, which a snippet must not be.
NAVIGATION = ("On this page", "Contents", "Previous", "Next", "Skip to main content")


def _snippets(visit) -> list[tuple[str, str]]:
    """(result link, snippet text) of every search result, once the snippets are in."""
    page = visit.page
    page.locator("#search-results ul.search li").first.wait_for(timeout=10_000)
    page.wait_for_function(
        "() => document.querySelector('#search-progress') === null || "
        "document.querySelector('#search-progress').textContent.trim() === '' || "
        "document.querySelectorAll('#search-results ul.search li p.context').length > 0",
        timeout=15_000,
    )
    page.wait_for_timeout(500)  # the snippets come in one by one
    return page.evaluate(
        "() => [...document.querySelectorAll('#search-results ul.search li')].map(li => "
        "[li.querySelector('a').getAttribute('href'), (li.querySelector('p.context') || {}).textContent || ''])"
    )


def _words(text: str) -> list[str]:
    return re.findall(r"[a-z]{3,}", text.lower())


def _assert_page_text(snippets, pages_text: dict[str, str]) -> None:
    with_text = [(href, text) for href, text in snippets if text.strip()]
    assert len(with_text) >= 3, f"too few results with a snippet: {snippets}"
    for href, text in with_text:
        raw = RAW_TEX.findall(text) + re.findall(r"\\(end|begin|mathbf|varphi|hat)\b", text)
        assert not raw, f"{href}: the snippet shows math source {raw}: {text[:120]!r}"
        assert not any(word in text for word in NAVIGATION), (
            f"{href}: the snippet is navigation: {text[:120]!r}"
        )
        page = pages_text.get(href.split("#")[0])
        if page is None:
            continue
        # Page text: a run of six words of the snippet (math stripped on both sides) is on the page.
        words = _words(text)
        runs = [" ".join(words[i : i + 6]) for i in range(max(1, len(words) - 5))]
        assert any(run in page for run in runs), (
            f"{href}: the snippet is not the page's prose: {text[:160]!r}"
        )


def _prose_of(built_book, href: str) -> str:
    html = (built_book / href).read_text(encoding="utf-8")
    article = html[html.find("<article") : html.find("</article>")]
    article = re.sub(
        r'<span class="math[^"]*">.*?</span>|<div class="math[^"]*">.*?</div>', " ", article, flags=re.S
    )
    return " ".join(_words(re.sub(r"<[^>]+>", " ", article)))


@pytest.fixture(scope="module", params=QUERIES)
def searched(request, browser, book_url):
    """The served search page for a query, its results and snippets in."""
    visit = _open(browser, urljoin(book_url, f"search.html?q={request.param}"))
    visit.name = request.param
    visit.snippets = _snippets(visit)
    yield visit
    close(visit)


def test_search_finds_a_chapter_offline(searched):
    hrefs = [href for href, _ in searched.snippets]
    assert any("chapters/" in h for h in hrefs), hrefs


def test_search_snippets_are_page_text_without_math_source(searched, built_book):
    snippets = searched.snippets
    pages_text = {h.split("#")[0]: _prose_of(built_book, h.split("#")[0]) for h, _ in snippets}
    _assert_page_text(snippets, pages_text)


def test_search_page_has_no_console_errors_or_failed_requests(searched):
    assert_clean(searched)


def test_search_works_with_snippets_from_a_file(chromium, browser, built_book):
    """Opened as file://, Sphinx's search cannot download pages (CORS): the snippets come from the
    page text the build wrote (_static/ekf-search-text.js), with no console error."""
    url = (built_book / "search.html").resolve().as_uri() + "?q=Jacobian"
    visit = _open(browser, url)
    try:
        snippets = _snippets(visit)
        assert any(href.startswith("chapters/") for href, _ in snippets), snippets
        pages_text = {h.split("#")[0]: _prose_of(built_book, h.split("#")[0]) for h, _ in snippets}
        _assert_page_text(snippets, pages_text)
        assert_clean(visit)
    finally:
        close(visit)


def test_a_code_line_that_stops_fitting_when_the_column_narrows_is_marked(browser, book_url):
    # The column narrows without a resize of the window when a vertical scroll bar appears (the
    # page grows as its images load). Once, under load, that left a 695 px code line in a 684 px
    # box unmarked; ekf-book.js now marks again whenever the column's size changes.
    visit = _open(browser, urljoin(book_url, "chapters/ch01_kf_recap.html"))
    try:
        page = visit.page
        assert page.evaluate(OVERFLOW_AUDIT) == []
        widest = page.evaluate(
            """() => Math.max(...[...document.querySelectorAll('main div.cell pre')]
                .map(el => el.scrollWidth - el.clientWidth))"""
        )
        page.evaluate(
            """() => { const m = document.querySelector('main');
                       m.style.maxWidth = (m.clientWidth - 120) + 'px'; }"""
        )
        page.wait_for_timeout(300)  # a frame or two for the observer; no window resize happened
        narrowed = page.evaluate(
            """() => [...document.querySelectorAll('main div.cell pre')]
                .filter(el => el.scrollWidth > el.clientWidth + 1).length"""
        )
        assert narrowed > 0, (
            f"nothing overflows after narrowing (widest margin {widest} px): the test tests nothing"
        )
        assert page.evaluate(OVERFLOW_AUDIT) == []
    finally:
        close(visit)
