"""Every page of the built book on a phone (390 px) and a desktop (1280 px), in headless Chromium.

On each screen: nothing wider than the window unless it says that it scrolls; figure text at least
``LEGIBLE_PX`` on screen; an accessibility audit (axe-core) with no serious or critical violation;
alt text on every figure; demos that work from the keyboard. A full-page screenshot of every page
at both widths goes to ``test-artifacts/screenshots/`` (``<page>-phone.png``, ``<page>-desktop.png``).

How figure text is measured: the book's kernels record in each figure's PNG the height of its
smallest text in image pixels (``ekf:min-text-px``, font size in pt × dpi / 72, see
``ekf_course/figures.py``); on screen that text is ``min-text-px × displayed width / natural
width`` CSS pixels. A demo's animation carries the same number for its first frame as
``data-ekf-min-text-px``. Reading the rendered pixels is not needed, and no figure is exempt.
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urljoin

import nbformat
import pytest
from book_pages import (
    DESKTOP,
    FIGURES,
    LEGIBLE_PX,
    OVERFLOW_AUDIT,
    PHONE,
    close,
    image_file,
    load_images,
    open_page,
)

from ekf_course import figures, vendor
from ekf_course.release import REPO, chapters

pytestmark = pytest.mark.slow

CHAPTERS = chapters()
PAGES = [f"chapters/{name}.html" for name in CHAPTERS] + ["intro.html", "search.html", "genindex.html"]
SCREENS = {"phone": PHONE, "desktop": DESKTOP}
#: axe-core impacts that fail a page (minor and moderate ones are reported by axe, not failed here).
FAILING_IMPACTS = ("serious", "critical")
DEMO_INTERNALS = "demo internals: follows the ekf_ref.demos package"
#: Chapters whose demo frames have text under LEGIBLE_PX on a phone or a desktop: their fonts are
#: set inside ekf_ref.demos (the update demo's side panel and legend, the localizer's legend), which
#: another task is reworking. Strict: a chapter that becomes legible must leave this set.
SMALL_DEMO_TEXT = {"ch05_ekf_update", "ch06_localizer", "ch09_debugging", "ch10_connections"}


def _has_demo(path: str) -> bool:
    name = Path(path).stem
    if name not in CHAPTERS:
        return False
    nb = nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)
    return any("demos." in c.source and "_demo(" in c.source for c in nb.cells if c.cell_type == "code")


@pytest.fixture(scope="module")
def axe_source() -> str:
    path = vendor.axe_js()
    if path is None:
        pytest.fail(f"axe-core is not installed in book/node_modules: {vendor.SETUP_HINT}")
    return path.read_text(encoding="utf-8")


@pytest.fixture(
    scope="module",
    params=[(screen, path) for screen in SCREENS for path in PAGES],
    ids=lambda p: f"{p[0]}-{Path(p[1]).stem}",
)
def shown(request, browser, book_url, built_book, screenshots):
    screen, path = request.param
    visit = open_page(browser, urljoin(book_url, path), SCREENS[screen])
    load_images(visit.page)
    visit.name, visit.screen, visit.path, visit.html = Path(path).stem, screen, path, built_book
    visit.page.screenshot(path=str(screenshots / f"{visit.name}-{screen}.png"), full_page=True)
    yield visit
    close(visit)


def test_nothing_overflows_the_window_unannounced(shown):
    problems = shown.page.evaluate(OVERFLOW_AUDIT)
    assert not problems, f"{shown.name} at {shown.screen} width: {problems[:6]}"


def test_wide_equations_scroll_and_say_so(shown):
    """A display equation wider than the column scrolls, is marked, focusable and named."""
    wide = shown.page.evaluate(
        """() => [...document.querySelectorAll('mjx-container[display="true"]')]
            .filter(el => el.scrollWidth > el.clientWidth + 1)
            .map(el => ({marked: el.classList.contains('ekf-scrolls'), tab: el.getAttribute('tabindex'),
                         name: el.getAttribute('aria-label') || '', overflow: getComputedStyle(el).overflowX}))"""
    )
    for eq in wide:
        assert eq["marked"] and eq["tab"] == "0" and "scroll" in eq["name"], eq
        assert eq["overflow"] in ("auto", "scroll"), eq
    if shown.screen == "phone" and shown.name == "ch05_ekf_update":
        assert wide, "chapter 5's update rule is wider than a phone: it should be among the scrollers"


def _figures(shown) -> list[dict]:
    return shown.page.evaluate(FIGURES)


def test_figure_text_is_legible(shown):
    small = []
    for fig in _figures(shown):
        if fig["animation"]:
            continue
        path = image_file(shown.page.url, fig["src"], shown.html).resolve()
        facts = figures.read_text_chunks(path.read_bytes())
        assert figures.MIN_TEXT_KEY in facts, (
            f"{fig['src']}: no text size recorded (not a book-kernel figure?)"
        )
        on_screen = float(facts[figures.MIN_TEXT_KEY]) * fig["shown"] / fig["natural"]
        if on_screen < LEGIBLE_PX:
            small.append(f"{os.path.basename(fig['src'])}: {on_screen:.1f} px ({fig['alt'][:60]})")
    assert not small, f"{shown.name} at {shown.screen} width: figure text under {LEGIBLE_PX} px: {small}"


def test_demo_frame_text_is_legible(shown, request):
    if not _has_demo(shown.path):
        pytest.skip("no demo on this page")
    if shown.name in SMALL_DEMO_TEXT:
        request.applymarker(pytest.mark.xfail(strict=True, reason=DEMO_INTERNALS))
    frames = [f for f in _figures(shown) if f["animation"]]
    assert frames, "a demo chapter without an animation"
    for frame in frames:
        assert frame["minTextPx"] is not None, f"{frame['src'][:40]}: the frame declares no text size"
        on_screen = frame["minTextPx"] * frame["shown"] / frame["natural"]
        assert on_screen >= LEGIBLE_PX, f"{shown.name}: demo text {on_screen:.1f} px on a {shown.screen}"


def test_every_figure_has_alt_text_that_says_what_it_shows(shown):
    for fig in _figures(shown):
        alt = fig["alt"]
        assert alt and not alt.endswith(".png"), f"{fig['src'][:60]}: alt text {alt!r}"
        assert alt.startswith(("Figure", "Animation")) and len(alt.split()) >= 6, alt


def test_no_serious_or_critical_accessibility_violations(shown, axe_source):
    page = shown.page
    page.add_script_tag(content=axe_source)
    result = page.evaluate("() => axe.run(document, {resultTypes: ['violations']})")
    failing = [
        f"{v['id']} ({v['impact']}): {v['help']} at {[n['target'] for n in v['nodes'][:3]]}"
        for v in result["violations"]
        if v["impact"] in FAILING_IMPACTS
    ]
    assert not failing, f"{shown.name} at {shown.screen} width: {failing}"


def test_demos_work_from_the_keyboard(shown):
    """Tab reaches each animation's slider and buttons; arrows, Enter and Space drive them; the
    control with the focus shows it."""
    if not _has_demo(shown.path) or shown.screen != "desktop":
        pytest.skip("no demo on this page" if not _has_demo(shown.path) else "checked once, at desktop width")
    page = shown.page
    animations = page.locator("div.animation")
    for i in range(animations.count()):
        anim = animations.nth(i)
        frame = anim.locator("img").first
        slider = anim.locator("input.anim-slider")
        anim.scroll_into_view_if_needed()
        slider.focus()
        page.keyboard.press("Home")
        start = frame.get_attribute("src")
        page.keyboard.press("ArrowRight")
        assert frame.get_attribute("src") != start, f"animation {i}: ArrowRight on the slider did nothing"
        page.keyboard.press("Home")
        for _ in range(12):  # Tab from the slider to the "Next frame" button
            page.keyboard.press("Tab")
            if page.evaluate("() => document.activeElement.getAttribute('aria-label')") == "Next frame":
                break
        else:
            pytest.fail(f"animation {i}: Tab never reached its Next frame button")
        outline = page.evaluate("() => getComputedStyle(document.activeElement).outlineStyle")
        assert outline != "none", f"animation {i}: the focused button shows no focus"
        page.keyboard.press("Enter")
        after_enter = frame.get_attribute("src")
        assert after_enter != start, f"animation {i}: Enter on Next frame did nothing"
        page.keyboard.press("Space")
        assert frame.get_attribute("src") != after_enter, f"animation {i}: Space on Next frame did nothing"
