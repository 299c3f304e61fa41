"""The book's pages that a test changes or opens with a query, each in a visit of its own, in
headless Chromium with the network cut (``book_pages.open_page``): search served and from a file,
its snippets page text without math source, and a code line marked when the column narrows.

Every other test of a page in a browser (network, console, equations, figures, animations,
solutions, the download link, both screen sizes, accessibility) shares one visit per page and
screen in ``test_screens.py``, which also saves the screenshots.
"""

from __future__ import annotations

import gzip
import re
import threading
from urllib.parse import urljoin

import pytest
from book_pages import (
    DESKTOP,
    LEGIBLE_PX,
    OVERFLOW_AUDIT,
    PHONE,
    RAW_TEX,
    SMALL_PHONE,
    TABLET,
    Visit,
    assert_clean,
    close,
    image_file,
    load_images,
    open_page,
)

from ekf_course import figures, serve, vendor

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


def _file_of(href: str) -> str:
    """The page a result links, without its ``?highlight=`` query and its ``#section``."""
    return re.split(r"[?#]", href, maxsplit=1)[0]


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
        page = pages_text.get(_file_of(href))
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
    pages_text = {_file_of(h): _prose_of(built_book, _file_of(h)) for h, _ in snippets}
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
        pages_text = {_file_of(h): _prose_of(built_book, _file_of(h)) for h, _ in snippets}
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


# --- issue 23: search, dark mode, touch, compression, the glossary; at 360, 390, 820 and 1280 px -------


WIDTHS = {"small": SMALL_PHONE, "phone": PHONE, "tablet": TABLET, "desktop": DESKTOP}
# Whether search is in view at the top of a page is test_screens.py's, on the visits it makes anyway.


@pytest.mark.parametrize("screen", WIDTHS)
def test_a_search_result_opens_its_section_with_the_word_highlighted(browser, book_url, screen):
    """A result found in the text links to the section the word is in, and the page it opens marks
    the word there (before: the top of the page, nothing marked)."""
    visit = open_page(browser, urljoin(book_url, "search.html?q=innovation"), WIDTHS[screen])
    try:
        snippets = _snippets(visit)
        chapter_links = [h for h, _ in snippets if h.startswith("chapters/")]
        assert chapter_links and all("#" in h and "highlight=innovation" in h for h in chapter_links), (
            snippets
        )
        target = chapter_links[0]
        page = visit.page
        page.goto(urljoin(book_url, target), wait_until="load")
        page.wait_for_function(
            "() => document.querySelectorAll('span.highlighted').length > 0", timeout=10_000
        )
        section = target.split("#")[1]
        found = page.evaluate(
            """id => { const s = document.getElementById(id);
                       const marks = [...s.querySelectorAll('span.highlighted')].map(m => m.textContent.toLowerCase());
                       const r = s.getBoundingClientRect();
                       return {marks, top: r.top, text: s.textContent.toLowerCase().includes('innovation')}; }""",
            section,
        )
        assert found["text"] and any("innovation" in m for m in found["marks"]), found
        assert -5 <= found["top"] <= WIDTHS[screen]["height"], f"the section is not in view: {found['top']}"
        assert_clean(visit)
    finally:
        close(visit)


#: The figures of a page as drawn: their filter, and the width their picture gets inside any padding.
DRAWN_FIGURES = """() => [...document.querySelectorAll('.cell_output img')].filter(i => i.checkVisibility())
    .map(i => { const s = getComputedStyle(i);
        const inset = ['paddingLeft', 'paddingRight', 'borderLeftWidth', 'borderRightWidth']
            .reduce((sum, k) => sum + parseFloat(s[k]), 0);
        return {src: i.getAttribute('src'), filter: s.filter, natural: i.naturalWidth,
                picture: i.getBoundingClientRect().width - inset,
                minTextPx: i.dataset.ekfMinTextPx ? Number(i.dataset.ekfMinTextPx) : null}; })"""


@pytest.mark.parametrize("screen", WIDTHS)
def test_dark_mode_follows_the_system_and_keeps_the_figures_contrast(browser, book_url, built_book, screen):
    """Dark mode leaves the figures undimmed (their colours are chosen against white) and as large
    as in light mode: the theme's dark-mode padding around an image took 16 px of a phone's 328 px
    column from the picture, and its text under 11 px."""
    visit = open_page(
        browser, urljoin(book_url, "chapters/ch00_why_kf_breaks.html"), WIDTHS[screen], color_scheme="dark"
    )
    try:
        page = visit.page
        assert page.evaluate("() => document.documentElement.dataset.theme") == "dark"
        assert not load_images(page)
        drawn = page.evaluate(DRAWN_FIGURES)
        filters = {fig["filter"] for fig in drawn}
        assert drawn and filters == {"none"}, f"figures dimmed in dark mode: {filters}"
        small = []
        for fig in drawn:
            text = fig["minTextPx"]
            if text is None:
                png = image_file(page.url, fig["src"], built_book).resolve().read_bytes()
                text = float(figures.read_text_chunks(png)[figures.MIN_TEXT_KEY])
            if text * fig["picture"] / fig["natural"] < LEGIBLE_PX:
                small.append(f"{fig['src'][-30:]}: {text * fig['picture'] / fig['natural']:.1f} px")
        assert not small, f"figure text under {LEGIBLE_PX} px in dark mode: {small}"
        # The page's own text on its dark background (a demo's player included), as axe-core sees it.
        page.add_script_tag(path=str(vendor.axe_js()))
        result = page.evaluate("() => axe.run(document, {runOnly: ['color-contrast']})")
        low = [
            f"{n['target']}: {n['any'][0]['message'][:90]}" for v in result["violations"] for n in v["nodes"]
        ]
        assert not low, f"text under its contrast in dark mode: {low[:5]}"
        assert_clean(visit)
    finally:
        close(visit)
    light = open_page(browser, urljoin(book_url, "intro.html"), WIDTHS[screen], color_scheme="light")
    try:
        assert light.page.evaluate("() => document.documentElement.dataset.theme") == "light"
    finally:
        close(light)


@pytest.mark.parametrize("screen", WIDTHS)
def test_copy_buttons_show_on_a_touch_screen(browser, book_url, screen):
    visit = open_page(
        browser,
        urljoin(book_url, "chapters/ch01_kf_recap.html"),
        WIDTHS[screen],
        has_touch=True,
        is_mobile=True,
    )
    try:
        page = visit.page
        assert page.evaluate("() => matchMedia('(hover: none)').matches"), "the touch context hovers"
        opacity = page.evaluate(
            "() => [...document.querySelectorAll('button.copybtn')].slice(0, 5).map(b => Number(getComputedStyle(b).opacity))"
        )
        assert opacity and min(opacity) >= 0.9, f"copy buttons hidden on touch: {opacity}"
    finally:
        close(visit)


@pytest.fixture(scope="module")
def served_by_the_cli(built_book):
    """The book served by ``ekf-course serve``'s own server (not the tests' plain one)."""
    server = serve.make_server(built_book, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield serve.url_of(server)
    server.shutdown()
    server.server_close()


def test_ekf_course_serve_compresses_the_pages(browser, served_by_the_cli, built_book):
    """ch09's page is 4.7 MB of HTML: served, it travels gzip-compressed, and the page still works.

    On a phone, where the bytes matter: what the server sends does not depend on the window's width,
    and the page at every width is test_screens.py's (the browser decompresses before it renders)."""
    visit = open_page(browser, urljoin(served_by_the_cli, "chapters/ch09_debugging.html"), PHONE)
    try:
        page = visit.page
        response = page.context.request.get(
            urljoin(served_by_the_cli, "chapters/ch09_debugging.html"), headers={"Accept-Encoding": "gzip"}
        )
        assert response.headers.get("content-encoding") == "gzip"
        encodings = page.evaluate(
            "() => performance.getEntriesByType('navigation').map(e => [e.encodedBodySize, e.decodedBodySize])"
        )
        ((sent, size),) = encodings
        raw = (built_book / "chapters" / "ch09_debugging.html").stat().st_size
        assert size == raw and sent < 0.8 * raw, f"sent {sent} of {raw} bytes"
        assert page.locator("div.animation:visible").count() >= 1
        assert_clean(visit)
    finally:
        close(visit)


def test_serve_sends_plain_bytes_to_a_client_without_gzip(served_by_the_cli, built_book):
    import urllib.request

    url = urljoin(served_by_the_cli, "chapters/ch09_debugging.html")
    raw = (built_book / "chapters" / "ch09_debugging.html").read_bytes()
    with urllib.request.urlopen(urllib.request.Request(url, headers={"Accept-Encoding": "identity"})) as r:
        assert r.headers.get("Content-Encoding") is None and r.read() == raw
    with urllib.request.urlopen(urllib.request.Request(url, headers={"Accept-Encoding": "gzip"})) as r:
        assert r.headers["Content-Encoding"] == "gzip" and gzip.decompress(r.read()) == raw


def test_every_glossary_symbol_is_linked_from_a_chapter(built_book):
    linked = set()
    for page in (built_book / "chapters").glob("*.html"):
        linked |= set(
            re.findall(r'href="[^"]*glossary\.html#(sym-[a-z]+)"', page.read_text(encoding="utf-8"))
        )
    wanted = {f"sym-{s}" for s in ("x", "p", "f", "h", "q", "r", "s", "k", "y", "nis", "nees")}
    assert linked == wanted, f"never linked: {sorted(wanted - linked)}"
