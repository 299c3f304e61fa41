"""Opening the built book's pages in headless Chromium, for the book's browser tests.

Every request that is not to the loopback server (or a ``file://`` page's own files) is aborted
and recorded, so "nothing is fetched from the network" is checked by what the page tried.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlsplit

LOOPBACK = {"127.0.0.1", "localhost"}
PHONE = {"width": 390, "height": 844}
#: The smallest phone the book is made for, and a tablet (above the 720 px breakpoint, below the
#: 960 px one where the sidebar appears).
SMALL_PHONE = {"width": 360, "height": 740}
TABLET = {"width": 820, "height": 1180}
DESKTOP = {"width": 1280, "height": 900}
#: Figure text smaller than this on screen (CSS px) is not legible (issue 23: 11 px at 360 px wide).
LEGIBLE_PX = 11.0
#: TeX that would be visible if MathJax did not typeset it.
RAW_TEX = re.compile(r"\$\$|\\\(|\\\[|\\begin\{|\\frac|\\mathbf|\\hat\{")
#: How long the images a page shows may take to load.
IMAGES_TIMEOUT_MS = 15_000


@dataclass
class Visit:
    """One page open in its own browser context, with everything it logged and requested."""

    page: object
    url: str
    console_errors: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    off_host: list = field(default_factory=list)
    bad_status: list = field(default_factory=list)
    #: Set by the caller: the page's file name without ``.html``, the screen it is shown on
    #: (``"phone"``, ``"desktop"``) and its path in the book.
    name: str = ""
    screen: str = ""
    path: str = ""
    #: The shown images that had not loaded when :func:`load_images` gave up waiting.
    unloaded: list = field(default_factory=list)


def open_page(browser, url: str, viewport=DESKTOP, **context_options) -> Visit:
    """``url`` loaded, MathJax done, and the book's scroll marks set (``ekf-book.js``).

    ``context_options`` go to Playwright's ``new_context`` (``color_scheme="dark"``, ``has_touch``)."""
    context = browser.new_context(viewport=viewport, **context_options)
    page = context.new_page()
    visit = Visit(page, url)

    def guard(route):
        parts = urlsplit(route.request.url)
        if parts.hostname in LOOPBACK or parts.scheme in ("file", "data"):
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
    in_flight = set()
    page.on("request", in_flight.add)
    page.on("requestfinished", in_flight.discard)
    page.on("requestfailed", in_flight.discard)
    page.goto(url, wait_until="load")
    if page.locator("script[src*='mathjax']").count():
        page.wait_for_function("() => window.MathJax && MathJax.startup && MathJax.startup.promise")
        page.evaluate("() => MathJax.startup.promise.then(() => true)")
    if page.locator("script[src*='ekf-book.js']").count():
        page.wait_for_function("() => document.documentElement.dataset.ekfScrollers === 'ready'")
    _settle(page, in_flight)
    return visit


#: How long :func:`open_page` waits for the requests a page started while it loaded to end.
SETTLE_TIMEOUT_S = 15.0


def _settle(page, in_flight: set) -> None:
    """Wait until no request the page started is still open (what a test reads then is what the
    page fetched). Playwright's "networkidle" waits for 500 ms without any request, every visit;
    a request that starts later is still recorded, and the last test of a visit checks them all
    (:func:`assert_clean`)."""
    deadline = time.monotonic() + SETTLE_TIMEOUT_S
    while in_flight and time.monotonic() < deadline:
        page.wait_for_timeout(20)


def close(visit: Visit) -> None:
    visit.page.context.close()


def assert_clean(visit: Visit) -> None:
    assert not visit.off_host, f"tried to fetch from the network: {visit.off_host}"
    assert not visit.failed, f"failed requests: {visit.failed}"
    assert not visit.bad_status, f"HTTP errors: {visit.bad_status}"
    assert not visit.console_errors, f"console errors: {visit.console_errors}"


def load_images(page) -> list[str]:
    """Load every image the page shows now (lazy ones too), and wait for them.

    Returns the start of the address of each shown image that had not loaded within
    ``IMAGES_TIMEOUT_MS`` (empty when all did), for a test to report them by name."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    page.evaluate(
        "() => document.querySelectorAll('img[loading=\"lazy\"]').forEach(i => { i.loading = 'eager'; })"
    )
    not_loaded = (
        "() => [...document.querySelectorAll('img')].filter(i => i.checkVisibility())"
        ".filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src.slice(0, 60))"
    )
    try:
        page.wait_for_function(f"() => ({not_loaded})().length === 0", timeout=IMAGES_TIMEOUT_MS)
    except PlaywrightTimeout:
        pass  # reported by the caller, with the images' names
    return page.evaluate(not_loaded)


#: Boxes wider than the window or than their own content box, that a reader is not told about.
OVERFLOW_AUDIT = """() => {
    const vw = document.documentElement.clientWidth;
    const problems = [];
    const page = document.scrollingElement.scrollWidth;
    if (page > vw + 1) problems.push(`the page scrolls sideways: ${page} px in a ${vw} px window`);
    const describe = (el) => {
        const id = el.id ? '#' + el.id : '';
        const cls = typeof el.className === 'string' && el.className ? '.' + el.className.trim().split(/\\s+/).join('.') : '';
        return `${el.tagName.toLowerCase()}${id}${cls} "${(el.textContent || '').trim().slice(0, 40)}"`;
    };
    for (const el of document.querySelectorAll('main *')) {
        if (!el.checkVisibility() || el.clientWidth === 0) continue;
        if (el.scrollWidth <= el.clientWidth + 1) continue;
        const style = getComputedStyle(el);
        if (style.display === 'inline') continue;  // overflow does not apply to an inline box
        if (el.closest('.ekf-scrolls') && !el.classList.contains('ekf-scrolls')) continue;  // inside a marked scroller
        const ox = style.overflowX;
        if (ox === 'auto' || ox === 'scroll') {
            if (!el.classList.contains('ekf-scrolls')) {
                problems.push(`${describe(el)} scrolls sideways (${el.scrollWidth} px in ${el.clientWidth} px) without saying so`);
            }
        } else if (ox === 'hidden' || ox === 'clip') {
            // Cut off means a visible part of the content lies outside the box (MathJax's hidden
            // copy for screen readers, mjx-assistive-mml, is wider than the box but never seen).
            const box = el.getBoundingClientRect();
            const cut = [...el.querySelectorAll('*')].filter(d => {
                if (d.closest('mjx-assistive-mml') || !d.checkVisibility({visibilityProperty: true})) return false;
                const r = d.getBoundingClientRect();
                return r.width > 0 && (r.right > box.right + 1 || r.left < box.left - 1);
            });
            if (cut.length) problems.push(`${describe(el)} cuts off ${describe(cut[0])}`);
        }
    }
    return problems;
}"""

#: The visible figures of a page's outputs: where each comes from and how large it is shown.
FIGURES = """() => [...document.querySelectorAll('.cell_output img')]
    .filter(i => i.checkVisibility() && i.clientWidth > 0)
    .map(i => ({src: i.getAttribute('src'), natural: i.naturalWidth, shown: i.getBoundingClientRect().width,
                alt: i.getAttribute('alt') || '', animation: !!i.closest('.animation'),
                minTextPx: i.dataset.ekfMinTextPx ? Number(i.dataset.ekfMinTextPx) : null,
                colors: i.dataset.ekfColors ? JSON.parse(i.dataset.ekfColors) : null}))"""


def image_file(page_url: str, src: str, html: Path) -> Path:
    """The file of the built book an ``<img src>`` of a page at ``page_url`` names."""
    page_path = unquote(urlsplit(page_url).path)
    base = Path(page_path).parent
    rel = (base / unquote(src)).as_posix()
    # The server's root is the book's HTML folder; a file:// URL is the file itself.
    if urlsplit(page_url).scheme == "file":
        return Path(rel)
    return html / rel.lstrip("/")
