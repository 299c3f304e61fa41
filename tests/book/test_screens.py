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

# One xdist worker per file (--dist loadgroup): each page is opened once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("screens")]

CHAPTERS = chapters()
PAGES = [f"chapters/{name}.html" for name in CHAPTERS] + ["intro.html", "search.html", "genindex.html"]
SCREENS = {"phone": PHONE, "desktop": DESKTOP}
#: axe-core impacts that fail a page (minor and moderate ones are reported by axe, not failed here).
FAILING_IMPACTS = ("serious", "critical")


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


def test_demo_frame_text_is_legible(shown):
    """The frame a screen shows (a two-panel demo's phone form on a phone, its book form on a
    desktop: ekf_ref/demos/base.py) has no text under LEGIBLE_PX once scaled to the column."""
    if not _has_demo(shown.path):
        pytest.skip("no demo on this page")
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


#: Pages whose demo has a phone form besides its book form (two panels: ekf_ref/demos/base.py).
TWO_FORM_DEMOS = {"ch05_ekf_update", "ch06_localizer", "ch09_debugging", "ch10_connections"}
#: The buttons of matplotlib's animation player, in their order, by their accessible names.
PLAYER_BUTTONS = [
    "Decrease speed",
    "First frame",
    "Previous frame",
    "Play backwards",
    "Pause",
    "Play",
    "Next frame",
    "Last frame",
    "Increase speed",
]


def _focused(page) -> dict:
    return page.evaluate(
        """() => { const el = document.activeElement;
            return {label: el.getAttribute('aria-label'), type: el.type || '', value: el.value || '',
                    inside: !!el.closest('div.animation'), outline: getComputedStyle(el).outlineStyle}; }"""
    )


def _drive_player(page, anim, name: str) -> None:
    """Every control of one animation player, from the keyboard only."""
    frame, slider = anim.locator("img").first, anim.locator("input.anim-slider")
    last = int(slider.get_attribute("max"))
    anim.scroll_into_view_if_needed()
    slider.focus()
    page.keyboard.press("Home")
    start = frame.get_attribute("src")
    page.keyboard.press("ArrowRight")
    assert slider.input_value() == "1" and frame.get_attribute("src") != start, (
        f"{name}: ArrowRight on the slider did nothing"
    )
    page.keyboard.press("End")
    assert slider.input_value() == str(last), f"{name}: End did not reach the last frame"
    page.keyboard.press("Home")

    order = []  # Tab from the slider through the whole player, until the focus leaves it
    for _ in range(len(PLAYER_BUTTONS) + 3):
        page.keyboard.press("Tab")
        now = _focused(page)
        if not now["inside"]:
            break
        order.append(now)
        if now["type"] != "radio":
            assert now["outline"] != "none", f"{name}: {now['label']} shows no focus"
    labels = [f["label"] for f in order if f["type"] != "radio"]
    assert labels == PLAYER_BUTTONS, f"{name}: Tab reached {labels}"
    assert [f["value"] for f in order if f["type"] == "radio"] == ["once"], order

    def press(label, key):
        anim.locator(f'button[aria-label="{label}"]').focus()
        page.keyboard.press(key)
        return slider.input_value()

    assert press("Last frame", "Enter") == str(last), f"{name}: Enter on Last frame"
    assert press("First frame", "Space") == "0", f"{name}: Space on First frame"
    assert press("Next frame", "Enter") == "1", f"{name}: Enter on Next frame"
    page.keyboard.press("Space")
    assert slider.input_value() == "2", f"{name}: Space on Next frame"
    assert frame.get_attribute("src") != start, f"{name}: the frame did not change"
    assert press("Previous frame", "Enter") == "1", f"{name}: Enter on Previous frame"

    anim.locator('input[type="radio"][value="once"]').focus()
    page.keyboard.press("ArrowRight")
    assert anim.locator('input[type="radio"][value="loop"]').is_checked(), (
        f"{name}: ArrowRight on the repetition mode did not pick Loop"
    )


def test_demos_work_from_the_keyboard(shown):
    """On each screen, the animation it shows: Tab reaches its slider, every button and the
    repetition mode, in order; arrows move the slider and the mode, Enter and Space press the
    buttons; the control with the focus shows it; the form the screen hides (a two-panel demo's
    phone form on a desktop, its book form on a phone) takes no focus."""
    if not _has_demo(shown.path):
        pytest.skip("no demo on this page")
    page = shown.page
    visible = page.locator("div.animation:visible")
    assert visible.count() >= 1, "no visible animation"
    unfocusable = page.evaluate(
        """() => [...document.querySelectorAll('div.animation input, div.animation button')]
            .filter(el => !el.checkVisibility())
            .map(el => { el.focus(); return document.activeElement !== el; })"""
    )
    assert all(unfocusable), "a control of the hidden form takes the focus"
    if shown.name in TWO_FORM_DEMOS:  # slider, buttons and three radios of the hidden player
        assert len(unfocusable) == len(PLAYER_BUTTONS) + 4, "no hidden second form on a two-panel page"
    for i in range(visible.count()):
        _drive_player(page, visible.nth(i), f"{shown.name} at {shown.screen} width, animation {i}")
