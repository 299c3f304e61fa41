"""The built book in a real browser: Debian's Chromium, headless, with the network cut.

Every request that is not to the loopback server is aborted and recorded, so "nothing is fetched
from the network" is checked by what the page tried, not by what happened to succeed. One
screenshot per chapter goes to ``test-artifacts/screenshots/`` (look at them). Phones, figure
text and accessibility are ``test_screens.py``.
"""

from __future__ import annotations

import json
import re
from urllib.parse import urljoin

import nbformat
import pytest
from book_pages import DESKTOP, OVERFLOW_AUDIT, Visit, assert_clean, close, load_images, open_page

from ekf_course.release import REPO, chapters

# One xdist worker per file (--dist loadgroup): each page is opened once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser")]

CHAPTERS = chapters()
OTHER_PAGES = ("intro.html", "search.html", "genindex.html")
#: TeX that would be visible if MathJax did not typeset it.
RAW_TEX = re.compile(r"\$\$|\\\(|\\\[|\\begin\{|\\frac|\\mathbf|\\hat\{")


def _open(browser, url: str) -> Visit:
    return open_page(browser, url, DESKTOP)


_close = close
_assert_clean = assert_clean


def _visible_prose(page) -> str:
    """Text of the article outside code, scripts and typeset math."""
    return page.evaluate(
        """() => {
        const skip = 'pre, code, script, style, mjx-container, .highlight';
        const walker = document.createTreeWalker(document.querySelector('article') || document.body,
                                                 NodeFilter.SHOW_TEXT);
        const parts = [];
        while (walker.nextNode()) {
            const el = walker.currentNode.parentElement;
            if (el && !el.closest(skip)) parts.push(walker.currentNode.textContent);
        }
        return parts.join(' ');
    }"""
    )


def _solution_cells(name: str) -> list:
    nb = nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)
    return [c for c in nb.cells if c.metadata.get("nbgrader", {}).get("solution")]


def _demo_calls(name: str) -> set[str]:
    """The demos (``ekf_ref.demos.*_demo()``) the chapter's code displays."""
    nb = nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    return set(re.findall(r"\bdemos\.(\w+_demo)\(", code))


# --- chapters ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=CHAPTERS)
def chapter(request, browser, book_url, screenshots):
    name = request.param
    visit = _open(browser, urljoin(book_url, f"chapters/{name}.html"))
    visit.page.screenshot(path=str(screenshots / f"{name}.png"), full_page=True)
    visit.name = name
    yield visit
    _close(visit)


def test_chapter_fetches_nothing_from_the_network(chapter):
    assert not chapter.off_host, f"{chapter.name} tried to fetch: {chapter.off_host}"


def test_chapter_equations_are_typeset(chapter):
    page = chapter.page
    total = page.locator(".math").count()
    typeset = page.locator(".math mjx-container").count()
    assert total > 0, "no equations on the page"
    assert typeset == total, f"{total - typeset} of {total} equations were not typeset by MathJax"
    assert page.locator("mjx-merror").count() == 0, "MathJax reported a TeX error"
    raw = RAW_TEX.findall(_visible_prose(page))
    assert not raw, f"raw TeX visible in the prose: {raw[:5]}"


def test_chapter_display_equations_fit_the_text_column(chapter):
    # At 1280 px the text column is about 690 px wide; a wider equation is cut off behind a
    # scroll bar. Long notes go in the prose, long lines are split into rows.
    too_wide = chapter.page.evaluate(
        """() => [...document.querySelectorAll('mjx-container[display="true"]')]
            .filter(el => el.scrollWidth > el.clientWidth + 2)
            .map(el => `${el.scrollWidth} px in ${el.clientWidth} px: ${el.textContent.slice(0, 50)}`)"""
    )
    assert not too_wide, f"{chapter.name}: display equations wider than the page: {too_wide}"


def test_chapter_figures_are_present(chapter):
    images = chapter.page.locator(".cell_output img")
    assert images.count() > 0, "no figure in the chapter's outputs"
    load_images(chapter.page)  # figures are lazy-loaded; the phone layout of one is hidden here
    broken = chapter.page.evaluate(
        "() => [...document.querySelectorAll('.cell_output img')].filter(i => i.checkVisibility())"
        ".filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src.slice(0, 60))"
    )
    assert not broken, f"figures that did not load: {broken}"


def test_chapter_animations_scrub_over_their_range(chapter):
    page = chapter.page
    expected = _demo_calls(chapter.name)
    # The animations this window shows: a two-panel demo's phone form is hidden on a desktop (it
    # is driven at phone width by test_screens.py).
    animations = page.locator("div.animation:visible")
    assert animations.count() >= len(expected), (
        f"demos {sorted(expected)} but {animations.count()} animations"
    )
    for i in range(animations.count()):
        anim = animations.nth(i)
        slider, frame = anim.locator("input.anim-slider"), anim.locator("img").first
        assert page.evaluate("s => Number(s.max)", slider.element_handle()) > 0, f"animation {i}: one frame"
        anim.scroll_into_view_if_needed()
        slider.focus()
        page.keyboard.press("Home")
        first = frame.get_attribute("src")
        page.keyboard.press("End")
        last = frame.get_attribute("src")
        page.keyboard.press("ArrowLeft")
        before_last = frame.get_attribute("src")
        assert len({first, last, before_last}) == 3, (
            f"animation {i}: scrubbing the slider does not change the frame"
        )
        assert page.evaluate("img => img.naturalWidth", frame.element_handle()) > 0
        icons = anim.locator(".anim-buttons button svg")
        assert icons.count() == anim.locator(".anim-buttons button").count(), (
            f"animation {i}: buttons without icons"
        )


def test_chapter_solutions_open_and_close(chapter):
    page = chapter.page
    toggles = page.locator("details.above-input", has=page.locator("summary", has_text="Show solution"))
    n_code = sum(1 for c in _solution_cells(chapter.name) if c.cell_type == "code")
    assert toggles.count() == n_code, f"{n_code} solution cells but {toggles.count()} solution toggles"
    for i in range(toggles.count()):
        toggle = toggles.nth(i)
        code = toggle.locator(".cell_input")
        assert not code.is_visible(), f"solution {i} is visible before a click"
        assert not toggle.locator(".cell_output").first.is_visible(), (
            f"solution {i} shows its output unfolded"
        )
        toggle.locator("summary").click()
        assert code.is_visible(), f"solution {i} did not open"
        assert toggle.locator("summary").inner_text().strip() == "Hide solution"
        toggle.locator("summary").click()
        assert not code.is_visible(), f"solution {i} did not close"
    dropdowns = page.locator(".admonition.dropdown.solution")
    for i in range(dropdowns.count()):
        body = dropdowns.nth(i).locator(".admonition-title ~ *").first
        assert not body.is_visible()
        dropdowns.nth(i).locator(".admonition-title").click()
        assert body.is_visible(), f"written answer {i} did not open"


def test_chapter_download_link_serves_the_lesson_notebook(chapter):
    page = chapter.page
    link = page.locator("a.reference.download[href$='.ipynb']")
    assert link.count() == 1, "expected one download link to the lesson notebook"
    assert f"ekf-course check {chapter.name}.ipynb" in page.locator("article").inner_text()
    url = urljoin(chapter.url, link.get_attribute("href"))
    response = page.context.request.get(url)
    assert response.status == 200
    body = response.body()
    assert body == (REPO / "lessons" / chapter.name / f"{chapter.name}.ipynb").read_bytes()
    nb = nbformat.reads(body.decode("utf-8"), as_version=4)
    nbformat.validate(nb)
    text = json.dumps(nb)
    assert "NotImplementedError" in text, "the download is not the release (no exercise raises)"
    for marker in ("BEGIN SOLUTION", "BEGIN HIDDEN TESTS"):
        assert marker not in text


def test_chapter_declares_its_icon(chapter):
    """Without one, Chromium fetches /favicon.ico after the page loads and logs the 404."""
    icon = chapter.page.locator("link[rel~='icon']")
    assert icon.count() == 1
    assert chapter.page.context.request.get(urljoin(chapter.url, icon.get_attribute("href"))).status == 200


def test_chapter_has_no_console_errors_or_failed_requests(chapter):
    """Last, so that the clicks and scrubbing of the tests above are covered too."""
    _assert_clean(chapter)


# --- the other pages ---------------------------------------------------------------------------------


@pytest.mark.parametrize("path", OTHER_PAGES)
def test_page_loads_offline_without_errors(browser, book_url, screenshots, path):
    visit = _open(browser, urljoin(book_url, path))
    try:
        if path == "intro.html":
            visit.page.screenshot(path=str(screenshots / "intro.png"), full_page=True)
            toc = visit.page.locator("nav.bd-links a.reference.internal")
            assert toc.count() >= len(CHAPTERS), "the left-hand table of contents misses chapters"
        _assert_clean(visit)
    finally:
        _close(visit)


def test_search_finds_a_chapter_offline(browser, book_url):
    visit = _open(browser, urljoin(book_url, "search.html?q=Jacobian"))
    try:
        results = visit.page.locator("#search-results ul.search li a")
        results.first.wait_for(timeout=10_000)
        hrefs = [results.nth(i).get_attribute("href") for i in range(results.count())]
        assert any("chapters/" in h for h in hrefs), hrefs
        _assert_clean(visit)
    finally:
        _close(visit)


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


@pytest.mark.parametrize("query", ["Jacobian", "innovation"])
def test_search_snippets_are_page_text_without_math_source(browser, book_url, built_book, query):
    visit = _open(browser, urljoin(book_url, f"search.html?q={query}"))
    try:
        snippets = _snippets(visit)
        pages_text = {h.split("#")[0]: _prose_of(built_book, h.split("#")[0]) for h, _ in snippets}
        _assert_page_text(snippets, pages_text)
        _assert_clean(visit)
    finally:
        _close(visit)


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
        _assert_clean(visit)
    finally:
        _close(visit)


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
        _close(visit)
