"""Every page of the built book in headless Chromium at four widths (360, 390, 820 and 1280 px),
served from 127.0.0.1 with every other host refused and recorded (``book_pages.open_page``).

Each page is loaded once per screen, by the ``shown`` fixture: a new browser context, the page with
MathJax done, every image it shows loaded, one full-page screenshot. That one visit serves every
test of the page at that width, in the order they are written here: what only reads the page
first, then axe-core, then what clicks and types, and last the console and the requests, so that
those cover the clicks too. The screenshots, one per page per width, are
``test-artifacts/screenshots/<page>-<screen>.jpg``: look at them when a
page changes.

On every page at every width: nothing fetched from the network (checked by what the page tried),
every image it shows loaded, nothing wider than the window unless it says that it scrolls, figure
text at least ``LEGIBLE_PX`` on screen, alt text on every figure, an accessibility audit (axe-core)
with no serious or critical violation, demos that work from the keyboard, and no console error,
failed request or HTTP error. At the desktop width, each chapter also: equations typeset by MathJax
and within the text column, figures in its outputs, animations that scrub, solutions that open and
close, the download link serving the lesson notebook, an icon declared; and the intro's table of
contents lists every chapter. At every width, chapter 4 has a search control in view at its top.
Search results, and the tests that change a page, open pages of their own: ``test_browser.py``.

A test that runs on some visits only names them with ``on(...)``: pytest keys a module-scoped
parameter by its value, so the test shares the visit the other tests of that page use.

How figure text is measured: the book's kernels record in each figure's PNG the height of its
smallest text in image pixels (``ekf:min-text-px``, font size in pt × dpi / 72, see
``ekf_course/figures.py``); on screen that text is ``min-text-px × displayed width / natural
width`` CSS pixels. A demo's animation carries the same number for its first frame as
``data-ekf-min-text-px``. Reading the rendered pixels is not needed, and no figure is exempt.
"""

from __future__ import annotations

import functools
import json
import os
import re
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
    RAW_TEX,
    SMALL_PHONE,
    TABLET,
    assert_clean,
    close,
    image_file,
    load_images,
    open_page,
)

from autograder.course_files import REPO, chapters
from ekf_course import figures, vendor

pytestmark = pytest.mark.slow

CHAPTERS = chapters()
CHAPTER_PAGES = [f"chapters/{name}.html" for name in CHAPTERS]
OTHER_PAGES = ["intro.html", "search.html", "genindex.html"]
#: The four widths of issue 23: 360, 390, 820 and 1280 px.
SCREENS = {"small": SMALL_PHONE, "phone": PHONE, "tablet": TABLET, "desktop": DESKTOP}
#: axe-core impacts that fail a page (minor and moderate ones are reported by axe, not failed here).
FAILING_IMPACTS = ("serious", "critical")
#: The chapters of the first of two xdist groups (``--dist loadgroup``); the other chapters and
#: pages are the second. The tests of one visit must run on one worker, but one group for all would
#: be one serial chunk of 120-150 s (``-n 0``, summed test time, a loaded 2-core machine); the two
#: take about as long each (61-74 s and 64-86 s in the same runs), so two workers share the pages.
FIRST_GROUP = frozenset(CHAPTERS[:6])


def _notebook(name: str):
    return nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)


def _solution_cells(name: str) -> list:
    return [c for c in _notebook(name).cells if c.metadata.get("nbgrader", {}).get("solution")]


@functools.cache
def _demo_calls(name: str) -> frozenset[str]:
    """The demos (``ekf_display.demos.*_demo()``) the chapter's code displays."""
    code = "\n".join(c.source for c in _notebook(name).cells if c.cell_type == "code")
    return frozenset(re.findall(r"\bdemos\.(\w+_demo)\(", code))


def _visit(screen: str, path: str):
    """One (screen, page) parameter of ``shown``, in its xdist group."""
    group = "pages-1" if Path(path).stem in FIRST_GROUP else "pages-2"
    return pytest.param(
        (screen, path), id=f"{screen}-{Path(path).stem}", marks=pytest.mark.xdist_group(group)
    )


EVERY_VISIT = [_visit(screen, path) for screen in SCREENS for path in CHAPTER_PAGES + OTHER_PAGES]
DESKTOP_CHAPTERS = [_visit("desktop", path) for path in CHAPTER_PAGES]
#: The pages with a demo (an animation with its player), at both widths.
DEMO_VISITS = [
    _visit(screen, f"chapters/{name}.html") for screen in SCREENS for name in CHAPTERS if _demo_calls(name)
]


def on(visits):
    """The test runs on these visits of ``shown`` only (the same pages, not new ones)."""
    return pytest.mark.parametrize("shown", visits, indirect=True, scope="module")


@pytest.fixture(scope="module")
def axe_source() -> str:
    path = vendor.axe_js()
    if path is None:
        pytest.fail(f"axe-core is not installed in book/node_modules: {vendor.SETUP_HINT}")
    return path.read_text(encoding="utf-8")


@pytest.fixture(scope="module", params=EVERY_VISIT)
def shown(request, browser, book_url, screenshots):
    """The page at the screen's size, its images loaded, its screenshot saved; closed after the
    last test of that page and screen."""
    screen, path = request.param
    visit = open_page(browser, urljoin(book_url, path), SCREENS[screen])
    visit.name, visit.screen, visit.path = Path(path).stem, screen, path
    visit.unloaded = load_images(visit.page)
    # JPEG: the page as a reader sees it, written in half the time of a PNG of the same page
    shot = screenshots / f"{visit.name}-{screen}.jpg"
    visit.page.screenshot(path=str(shot), full_page=True, type="jpeg", quality=80)
    yield visit
    close(visit)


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


# --- what the page loaded -------------------------------------------------------------------------------


def test_page_fetches_nothing_from_the_network(shown):
    assert not shown.off_host, f"{shown.name} at {shown.screen} width tried to fetch: {shown.off_host}"


def test_the_images_a_page_shows_load(shown):
    assert not shown.unloaded, (
        f"{shown.name} at {shown.screen} width: images that did not load: {shown.unloaded}"
    )


#: Up from this window width the search box is in the page itself, not behind a button.
SEARCH_BOX_FROM_PX = 960


@on([_visit(screen, "chapters/ch04_ekf_predict.html") for screen in SCREENS])
def test_search_is_visible_without_scrolling(shown):
    """At 960 px and wider a search box is in view at the top of the page (before: only Ctrl+K found
    it); narrower, the header's search button is. (Before any test here scrolls or presses a key.)"""
    page, width = shown.page, SCREENS[shown.screen]["width"]
    assert page.evaluate("() => window.scrollY") == 0, "the page is not at its top"
    in_view = page.evaluate(
        """() => [...document.querySelectorAll('.search-button-field, .search-button__button, form.bd-search input')]
            .filter(el => el.checkVisibility())
            .map(el => { const r = el.getBoundingClientRect();
                         return {tag: el.tagName, cls: el.className, top: r.top, bottom: r.bottom,
                                 left: r.left, right: r.right, w: r.width}; })
            .filter(r => r.w > 0 && r.top >= 0 && r.bottom <= window.innerHeight
                         && r.left >= 0 && r.right <= window.innerWidth)"""
    )
    assert in_view, f"no search control in view at {width} px"
    if width >= SEARCH_BOX_FROM_PX:
        assert any(
            r["tag"] == "INPUT" or "search-button-field" in r["cls"] and r["w"] >= 150 for r in in_view
        ), in_view


# --- the chapters at the desktop width: math, figures; the intro's contents -----------------------------


@on(DESKTOP_CHAPTERS)
def test_chapter_equations_are_typeset(shown):
    page = shown.page
    total = page.locator(".math").count()
    typeset = page.locator(".math mjx-container").count()
    assert total > 0, "no equations on the page"
    assert typeset == total, f"{total - typeset} of {total} equations were not typeset by MathJax"
    assert page.locator("mjx-merror").count() == 0, "MathJax reported a TeX error"
    raw = RAW_TEX.findall(_visible_prose(page))
    assert not raw, f"raw TeX visible in the prose: {raw[:5]}"


@on(DESKTOP_CHAPTERS)
def test_chapter_display_equations_fit_the_text_column(shown):
    # At 1280 px the text column is about 690 px wide; a wider equation is cut off behind a
    # scroll bar. Long notes go in the prose, long lines are split into rows.
    too_wide = shown.page.evaluate(
        """() => [...document.querySelectorAll('mjx-container[display="true"]')]
            .filter(el => el.scrollWidth > el.clientWidth + 2)
            .map(el => `${el.scrollWidth} px in ${el.clientWidth} px: ${el.textContent.slice(0, 50)}`)"""
    )
    assert not too_wide, f"{shown.name}: display equations wider than the page: {too_wide}"


@on(DESKTOP_CHAPTERS)
def test_chapter_figures_are_present(shown):
    # The images loaded (lazy ones too, test_the_images_a_page_shows_load); the phone layout of a
    # two-panel demo is hidden here.
    images = shown.page.locator(".cell_output img")
    assert images.count() > 0, "no figure in the chapter's outputs"


@on([_visit("desktop", "intro.html")])
def test_intro_lists_every_chapter(shown):
    toc = shown.page.locator("nav.bd-links a.reference.internal")
    assert toc.count() >= len(CHAPTERS), "the left-hand table of contents misses chapters"


# --- every page on both screens: layout, figure text, accessibility -------------------------------------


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


def test_figure_text_is_legible(shown, built_book):
    small = []
    for fig in _figures(shown):
        if fig["animation"]:
            continue
        path = image_file(shown.page.url, fig["src"], built_book).resolve()
        facts = figures.read_text_chunks(path.read_bytes())
        assert figures.MIN_TEXT_KEY in facts, (
            f"{fig['src']}: no text size recorded (not a book-kernel figure?)"
        )
        on_screen = float(facts[figures.MIN_TEXT_KEY]) * fig["shown"] / fig["natural"]
        if on_screen < LEGIBLE_PX:
            small.append(f"{os.path.basename(fig['src'])}: {on_screen:.1f} px ({fig['alt'][:60]})")
    assert not small, f"{shown.name} at {shown.screen} width: figure text under {LEGIBLE_PX} px: {small}"


@on(DEMO_VISITS)
def test_demo_frame_text_is_legible(shown):
    """The frame a screen shows (a two-panel demo's phone form on a phone, its book form on a
    desktop: ekf_display/demos/forms.py) has no text under LEGIBLE_PX once scaled to the column."""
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


# --- what clicks and types ------------------------------------------------------------------------------


@on(DESKTOP_CHAPTERS)
def test_chapter_animations_scrub_over_their_range(shown):
    page = shown.page
    expected = _demo_calls(shown.name)
    # The animations this window shows: a two-panel demo's phone form is hidden on a desktop (it
    # is driven at phone width by test_demos_work_from_the_keyboard).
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


@on(DESKTOP_CHAPTERS)
def test_chapter_solutions_open_and_close(shown):
    page = shown.page
    toggles = page.locator("details.above-input", has=page.locator("summary", has_text="Show solution"))
    n_code = sum(1 for c in _solution_cells(shown.name) if c.cell_type == "code")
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


#: Pages whose demo has a phone form besides its book form (two panels: ekf_display/demos/forms.py).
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


@on(DEMO_VISITS)
def test_demos_work_from_the_keyboard(shown):
    """On each screen, the animation it shows: Tab reaches its slider, every button and the
    repetition mode, in order; arrows move the slider and the mode, Enter and Space press the
    buttons; the control with the focus shows it; the form the screen hides (a two-panel demo's
    phone form on a desktop, its book form on a phone) takes no focus."""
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


@on(DESKTOP_CHAPTERS)
def test_chapter_download_link_serves_the_lesson_notebook(shown):
    page = shown.page
    link = page.locator("a.reference.download[href$='.ipynb']")
    assert link.count() == 1, "expected one download link to the lesson notebook"
    assert f"ekf-course check {shown.name}.ipynb" in page.locator("article").inner_text()
    url = urljoin(shown.url, link.get_attribute("href"))
    response = page.context.request.get(url)
    assert response.status == 200
    body = response.body()
    assert body == (REPO / "lessons" / shown.name / f"{shown.name}.ipynb").read_bytes()
    nb = nbformat.reads(body.decode("utf-8"), as_version=4)
    nbformat.validate(nb)
    text = json.dumps(nb)
    assert "NotImplementedError" in text, "the download is not the release (no exercise raises)"
    for marker in ("BEGIN SOLUTION", "BEGIN HIDDEN TESTS"):
        assert marker not in text


@on(DESKTOP_CHAPTERS)
def test_chapter_declares_its_icon(shown):
    """Without one, Chromium fetches /favicon.ico after the page loads and logs the 404."""
    icon = shown.page.locator("link[rel~='icon']")
    assert icon.count() == 1
    assert shown.page.context.request.get(urljoin(shown.url, icon.get_attribute("href"))).status == 200


# --- issue 23: colours, sizes, targets and keys at 360, 390, 820 and 1280 px ---------------------------

#: The words a chapter may use for a drawn colour, by the palette's name (ekf_display.plotting.PALETTE).
COLOUR_WORDS = {
    "blue": "blue",
    "orange": "orange",
    "green": "green",
    "red": "red",
    "purple": "purple",
    "grey": "grey",
    "gray": "grey",
    "black": "black",
}


def _figure_colours(shown, built_book) -> list[dict]:
    """The recorded colours of every figure and demo frame the page shows at this width."""
    out = []
    for fig in _figures(shown):
        if fig["animation"]:
            assert fig["colors"] is not None, f"{fig['src'][:40]}: the frame records no colours"
            out += [{**c, "figure": "demo frame"} for c in fig["colors"]]
            continue
        path = image_file(shown.page.url, fig["src"], built_book).resolve()
        facts = figures.read_text_chunks(path.read_bytes())
        assert figures.COLORS_KEY in facts, f"{fig['src']}: no colours recorded (not a book-kernel figure?)"
        out += [{**c, "figure": os.path.basename(fig["src"])} for c in json.loads(facts[figures.COLORS_KEY])]
    return out


def test_graphic_colours_have_3_to_1_contrast(shown, built_book):
    """Every line, marker and edge of a figure or a demo frame the page shows is at least 3:1
    against its background (WCAG 2.1, 1.4.11); translucent shading is not a graphic on its own."""
    low = [
        f"{c['figure']}: {c['name']} {c['kind']} {c['label']!r} {c['contrast']}:1"
        for c in _figure_colours(shown, built_book)
        if c["kind"] != "fill" and c["contrast"] < 3.0
    ]
    assert not low, f"{shown.name} at {shown.screen} width: {sorted(set(low))[:8]}"


@on(DESKTOP_CHAPTERS)
def test_the_prose_s_colour_words_are_colours_drawn_on_the_page(shown, built_book):
    """ "The orange tangent", "the red bar": every colour the prose names is one a figure or a demo
    frame of the page draws (the palette's names are the prose's words)."""
    drawn = {c["name"] for c in _figure_colours(shown, built_book)}
    for frame in shown.page.evaluate(
        "() => [...document.querySelectorAll('.animation img[data-ekf-colors]')].map(i => i.dataset.ekfColors)"
    ):
        drawn |= {c["name"] for c in json.loads(frame)}  # both forms of a demo
    words = set(re.findall(r"\b(" + "|".join(COLOUR_WORDS) + r")\b", _visible_prose(shown.page).lower()))
    named = {COLOUR_WORDS[w] for w in words}
    assert named <= drawn, f"{shown.name}: the prose names {sorted(named - drawn)}, drawn: {sorted(drawn)}"


def _keyboard_at_the_top(page) -> None:
    """The keyboard where it is for a reader who has just opened the page: the next Tab goes to
    the first Tab stop. Blurring is not enough: Chromium's next Tab starts from the element that
    last had the focus (a demo's control, after the keyboard tests of the same visit), and
    ``body`` takes no focus unless it has a tabindex for a moment."""
    page.evaluate(
        """() => { window.scrollTo(0, 0);
            const body = document.body;
            body.setAttribute('tabindex', '-1');
            body.focus({preventScroll: true});
            body.removeAttribute('tabindex'); }"""
    )
    assert page.evaluate("() => document.activeElement === document.body")


#: Tab presses a test walks from the top of a page (chapter 0 had 71 stops before its demo).
TAB_WALK = 120


def test_formulas_are_not_tab_stops(shown):
    """Tab from the top of the page never stops on a formula, unless it scrolls sideways (then it
    is a region that says so). Before: MathJax's menu and Chromium's focusable scrollers put 33 of
    chapter 0's inline formulas in the tab order."""
    page = shown.page
    _keyboard_at_the_top(page)
    # Each element the Tab presses focus is recorded by the page as it takes the focus, so that the
    # walk is one round trip to the browser per key press, not two.
    page.evaluate(
        """() => { window.ekfTabStops = [];
            window.ekfOnFocus = (event) => { const el = event.target;
                const math = el.closest && el.closest('mjx-container, span.math, div.math');
                if (math && !math.classList.contains('ekf-scrolls') && !el.closest('.ekf-scrolls'))
                    window.ekfTabStops.push((math.textContent || '').slice(0, 30)); };
            document.addEventListener('focusin', window.ekfOnFocus, true); }"""
    )
    for _ in range(TAB_WALK):
        page.keyboard.press("Tab")
    stops = page.evaluate(
        """() => { document.removeEventListener('focusin', window.ekfOnFocus, true);
            document.activeElement && document.activeElement.blur();
            return window.ekfTabStops; }"""
    )
    assert not stops, (
        f"{shown.name} at {shown.screen} width: {len(stops)} formulas are tab stops: {stops[:5]}"
    )


def _visible_player(page):
    return page.locator("div.animation:visible").first


#: How far (summed over R, G and B) a screenshot's pixel may be from the handle's colour.
HANDLE_COLOUR_TOLERANCE = 60


def _painted_handle(page, slider) -> tuple[int, int]:
    """Width and height in CSS px of what the slider paints in its handle's colour, with the handle
    at the start: the handle as seen. (``getComputedStyle(slider, '::-webkit-slider-thumb')``
    answers the slider's own box in Chromium, 328 px wide on a phone: it cannot fail.)"""
    import io

    from PIL import Image

    slider.scroll_into_view_if_needed()
    slider.focus()
    page.keyboard.press("Home")
    page.evaluate("() => document.activeElement.blur()")  # no focus ring in the picture
    colour = slider.evaluate("s => getComputedStyle(s).getPropertyValue('--pst-color-primary').trim()")
    target = tuple(int(colour.lstrip("#")[i : i + 2], 16) for i in (0, 2, 4))
    picture = Image.open(io.BytesIO(slider.screenshot(scale="css"))).convert("RGB")
    painted = [
        (x, y)
        for y in range(picture.height)
        for x in range(picture.width)
        if sum(abs(a - b) for a, b in zip(picture.getpixel((x, y)), target)) <= HANDLE_COLOUR_TOLERANCE
    ]
    if not painted:
        return 0, 0
    xs, ys = [x for x, _ in painted], [y for _, y in painted]
    return max(xs) - min(xs) + 1, max(ys) - min(ys) + 1


@on(DEMO_VISITS)
def test_player_targets_are_at_least_24_px(shown):
    """WCAG 2.2, 2.5.8: the slider's handle, the repetition radios and the buttons are 24 x 24 CSS
    px or more (before: a 16 px handle, drawn 14 px across, and 13 px radios)."""
    anim = _visible_player(shown.page)
    handle = _painted_handle(shown.page, anim.locator("input.anim-slider"))
    sizes = anim.evaluate(
        """anim => {
            const box = el => { const r = el.getBoundingClientRect(); return [r.width, r.height]; };
            return {slider: box(anim.querySelector('input.anim-slider')),
                    radios: [...anim.querySelectorAll('input[type=radio]')].map(box),
                    buttons: [...anim.querySelectorAll('.anim-buttons button')].map(box)};
        }"""
    )
    small = [
        f"{what} {w:.0f}x{h:.0f}"
        for what, boxes in (
            ("handle", [handle]),
            ("radio", sizes["radios"]),
            ("button", sizes["buttons"]),
        )
        for w, h in boxes
        if w < 24 or h < 24
    ]
    assert sizes["slider"][1] >= 24, f"the slider is {sizes['slider'][1]:.0f} px tall"
    assert not small, f"{shown.name} at {shown.screen} width: {small}"


@on([v for v in DEMO_VISITS if v.values[0][0] in ("small", "phone")])
def test_a_demo_frame_fits_the_phone_with_its_slider_and_buttons(shown):
    """On a phone (360 x 740, 390 x 844), the frame a demo shows, its slider and its buttons are
    seen at once, under the page's top bar (before: 775 to 887 px for chapters 6, 9 and 10)."""
    page = shown.page
    height = page.viewport_size["height"]
    for i in range(page.locator("div.animation:visible").count()):
        anim = page.locator("div.animation:visible").nth(i)
        span = anim.evaluate(
            """anim => {
                const bar = document.querySelector('.bd-header');
                const top = bar && getComputedStyle(bar).position === 'sticky' ? bar.getBoundingClientRect().height : 0;
                const frame = anim.querySelector('img').getBoundingClientRect();
                const buttons = anim.querySelector('.anim-buttons').getBoundingClientRect();
                return {bar: top, frame: frame.height, span: buttons.bottom - frame.top};
            }"""
        )
        needed = span["bar"] + span["span"]
        assert needed <= height, (
            f"{shown.name} at {shown.screen} width, animation {i}: frame {span['frame']:.0f} px, with the "
            f"slider and buttons {span['span']:.0f} px under a {span['bar']:.0f} px bar: {needed:.0f} > {height} px"
        )


#: Key presses from the top of a page to a demo's slider, at most.
DEMO_KEYS = 3


@on(DEMO_VISITS)
def test_a_demo_is_a_few_keys_from_the_top_of_the_page(shown):
    """Tab, Tab ("Skip to the demo"), Enter: the keyboard is on the demo's slider (before: 64 Tabs
    on chapter 0, 45 of them formulas)."""
    page = shown.page
    _keyboard_at_the_top(page)
    keys = []
    for _ in range(DEMO_KEYS):
        page.keyboard.press("Tab")
        keys.append("Tab")
        now = page.evaluate("() => document.activeElement.textContent.trim()")
        if now == "Skip to the demo":
            page.keyboard.press("Enter")
            keys.append("Enter")
            break
    on_slider = page.evaluate(
        "() => document.activeElement.matches('input.anim-slider') && document.activeElement.checkVisibility()"
    )
    assert on_slider and len(keys) <= DEMO_KEYS, (
        f"{shown.name} at {shown.screen} width: {keys} did not reach it"
    )


@on(DEMO_VISITS)
def test_a_screen_reader_hears_what_the_frame_shows_as_the_slider_moves(shown):
    page = shown.page
    anim = _visible_player(page)
    status, frame, slider = (
        anim.locator(".ekf-frame-status"),
        anim.locator("img").first,
        anim.locator("input.anim-slider"),
    )
    assert status.get_attribute("aria-live") == "polite" and status.get_attribute("role") == "status"
    slider.focus()
    page.keyboard.press("Home")
    first_text, first_alt = status.inner_text(), frame.get_attribute("alt")
    page.keyboard.press("ArrowRight")
    page.wait_for_timeout(50)
    n = int(slider.get_attribute("max")) + 1
    assert status.inner_text().startswith(f"Frame 2 of {n}"), status.inner_text()
    assert first_text.startswith(f"Frame 1 of {n}")
    assert frame.get_attribute("alt") != first_alt and f"frame 2 of {n}" in frame.get_attribute("alt")
    page.keyboard.press("Home")


@on([v for v in EVERY_VISIT if v.values[0][1].startswith("chapters/")])
def test_the_lesson_notebook_is_in_the_page_header(shown):
    page = shown.page
    link = page.locator(".article-header-buttons a.btn-ekf-download-lesson")
    assert link.count() == 1 and link.is_visible(), (
        f"{shown.name} at {shown.screen} width: no header download"
    )
    # The same file as the note's link under the title: the lesson (release) notebook.
    note = page.locator("a.reference.download[href$='.ipynb']")
    assert link.get_attribute("href") == note.get_attribute("href")
    body = page.context.request.get(urljoin(shown.url, link.get_attribute("href"))).body()
    assert body == (REPO / "lessons" / shown.name / f"{shown.name}.ipynb").read_bytes()
    menu = page.locator(".dropdown-ekf-launch-buttons")
    assert menu.count() == 1 and menu.locator("button").is_visible()
    lab = menu.locator("a.btn-ekf-launch-jupyterlab")
    assert lab.get_attribute("href").endswith(f"/lab/tree/lessons/{shown.name}/{shown.name}.ipynb")
    why = menu.locator("a.btn-ekf-launch-why").get_attribute("href")
    assert why.endswith("glossary.html#running-a-chapter")


@on(DESKTOP_CHAPTERS)
def test_glossary_links_point_at_entries(shown, built_book):
    hrefs = shown.page.evaluate(
        "() => [...document.querySelectorAll('article a.ekf-glossary')].map(a => a.getAttribute('href'))"
    )
    glossary = (built_book / "glossary.html").read_text(encoding="utf-8")
    labels = [h.split("#")[1] for h in hrefs]
    assert len(labels) == len(set(labels)), f"{shown.name}: a symbol linked twice: {labels}"
    for label in labels:
        assert f'id="{label}"' in glossary, label


# --- last: what the page logged and requested, the clicks above included --------------------------------


def test_page_has_no_console_errors_or_failed_requests(shown):
    assert_clean(shown)
