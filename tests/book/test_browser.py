"""The built book in a real browser: Debian's Chromium, headless, with the network cut.

Every request that is not to the loopback server is aborted and recorded, so "nothing is fetched
from the network" is checked by what the page tried, not by what happened to succeed. One
screenshot per chapter goes to ``test-artifacts/screenshots/`` (look at them).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from urllib.parse import urljoin, urlsplit

import nbformat
import pytest

from ekf_course.release import REPO, chapters

pytestmark = pytest.mark.slow

CHAPTERS = chapters()
OTHER_PAGES = ("intro.html", "search.html", "genindex.html")
LOOPBACK = {"127.0.0.1", "localhost"}
#: TeX that would be visible if MathJax did not typeset it.
RAW_TEX = re.compile(r"\$\$|\\\(|\\\[|\\begin\{|\\frac|\\mathbf|\\hat\{")


@dataclass
class Visit:
    """One page open in its own browser context, with everything it logged and requested."""

    page: object
    url: str
    console_errors: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    off_host: list = field(default_factory=list)
    bad_status: list = field(default_factory=list)


def _open(browser, url: str) -> Visit:
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    visit = Visit(page, url)

    def guard(route):
        host = urlsplit(route.request.url).hostname
        if host in LOOPBACK:
            route.continue_()
        else:
            visit.off_host.append(route.request.url)
            route.abort()

    context.route("**/*", guard)
    page.on("console", lambda msg: visit.console_errors.append(msg.text) if msg.type == "error" else None)
    page.on("pageerror", lambda exc: visit.console_errors.append(f"uncaught: {exc}"))
    page.on("requestfailed", lambda req: visit.failed.append(f"{req.url}: {req.failure}"))
    page.on(
        "response",
        lambda res: visit.bad_status.append(f"{res.status} {res.url}") if res.status >= 400 else None,
    )
    page.goto(url, wait_until="load")
    if page.locator("script[src*='mathjax']").count():
        page.wait_for_function("() => window.MathJax && MathJax.startup && MathJax.startup.promise")
        page.evaluate("() => MathJax.startup.promise.then(() => true)")
    page.wait_for_load_state("networkidle")
    return visit


def _close(visit: Visit) -> None:
    visit.page.context.close()


def _assert_clean(visit: Visit) -> None:
    assert not visit.off_host, f"tried to fetch from the network: {visit.off_host}"
    assert not visit.failed, f"failed requests: {visit.failed}"
    assert not visit.bad_status, f"HTTP errors: {visit.bad_status}"
    assert not visit.console_errors, f"console errors: {visit.console_errors}"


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
    broken = chapter.page.evaluate(
        "() => [...document.querySelectorAll('.cell_output img')]"
        ".filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src.slice(0, 60))"
    )
    assert not broken, f"figures that did not load: {broken}"


def test_chapter_animations_scrub_over_their_range(chapter):
    page = chapter.page
    expected = _demo_calls(chapter.name)
    animations = page.locator("div.animation")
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
