"""Checks of the built HTML book (:func:`check_html`, run by every ``ekf-course build``): every
internal link resolves to a file and an anchor, no page loads anything from the network, no
nbgrader marker and no ipywidgets placeholder reached a page, and every number the prose cites
(:func:`ekf_course.prose.cited`) agrees with the output it cites. Also each page's weight."""

from __future__ import annotations

import re
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urldefrag, urlsplit

#: Never in a page: nbgrader's markers. The release's stub ``raise NotImplementedError`` is looked
#: for in code cells only: prose may explain it, and code after an exercise may catch it.
RELEASE_STUB = re.compile(r"raise\s+NotImplementedError")
NBGRADER_MARKERS = (
    "BEGIN SOLUTION",
    "END SOLUTION",
    "BEGIN HIDDEN TESTS",
    "END HIDDEN TESTS",
    "BEGIN MARK SCHEME",
    "YOUR CODE HERE",
    "YOUR ANSWER HERE",
)
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"
#: Attributes that make the browser fetch something, by tag (``<a href>`` is only followed).
RESOURCE_ATTRS = {
    "script": "src",
    "img": "src",
    "iframe": "src",
    "source": "src",
    "video": "src",
    "audio": "src",
    "embed": "src",
    "input": "src",
}
FETCHING_LINK_RELS = {"stylesheet", "preload", "icon", "shortcut", "modulepreload", "prefetch", "manifest"}
SKIP_SCHEMES = ("mailto:", "javascript:", "data:", "tel:")


class _PageParser(HTMLParser):
    """A page's ids, links and code text; and its outputs (text and image alt text, in page order)
    with the cited numbers in them (:func:`check_claims`).

    An output's phone form (``ekf-narrow``: a figure's twin image, a demo's second animation) says
    again what its wide form says, so its text is left out: a label would occur twice."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.ids: set[str] = set()
        self.links: list[tuple[str, str, bool]] = []  # (tag, url, fetched by the browser)
        self._in_code = 0
        self.code_text: list[str] = []
        self.outputs: list[list[str]] = []  # text pieces of each .cell_output
        self.claims: list[dict] = []  # label, nth, text, output (index of the output holding it)
        self._in_output = 0
        self._in_narrow = 0  # depth inside a <div class="ekf-narrow">
        self._claim = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        classes = (a.get("class") or "").split()
        for key in ("id", "name"):
            if a.get(key) and (key == "id" or tag == "a"):
                self.ids.add(a[key])
        if tag == "a" and a.get("href") is not None:
            self.links.append((tag, a["href"], False))
        elif tag == "link" and a.get("href"):
            rels = set((a.get("rel") or "").lower().split())
            self.links.append((tag, a["href"], bool(rels & FETCHING_LINK_RELS)))
        elif tag in RESOURCE_ATTRS and a.get(RESOURCE_ATTRS[tag]):
            self.links.append((tag, a[RESOURCE_ATTRS[tag]], True))
        if tag == "div" and (self._in_code or "cell_input" in classes):
            self._in_code += 1
        if tag == "div":
            if self._in_output:
                self._in_output += 1
            elif "cell_output" in classes:
                self._in_output = 1
                self.outputs.append([])
            if self._in_narrow:
                self._in_narrow += 1
            elif "ekf-narrow" in classes:
                self._in_narrow = 1
        if not self._in_output or self._in_narrow or "ekf-narrow" in classes:
            return
        if tag == "img" and a.get("alt"):
            self.outputs[-1].append(" " + a["alt"] + " ")
        if tag == "span" and "ekf-cites" in classes:
            self._claim = {
                "label": a.get("data-label", ""),
                "nth": int(a.get("data-nth") or 1),
                "text": "",
                "output": len(self.outputs) - 1,
            }

    def handle_endtag(self, tag):
        if self._in_code and tag == "div":
            self._in_code -= 1
        if tag == "span" and self._claim is not None:
            self.claims.append(self._claim)
            self._claim = None
        if tag == "div" and self._in_output:
            self._in_output -= 1
        if tag == "div" and self._in_narrow:
            self._in_narrow -= 1

    def handle_data(self, data):
        if self._in_code:
            self.code_text.append(data)
        if self._in_output and not self._in_narrow:
            self.outputs[-1].append(data)
            if self._claim is not None:
                self._claim["text"] += data


def pages(html: Path) -> list[Path]:
    """The book's HTML pages (not the themes' templates under ``_static``)."""
    return sorted(
        p for p in html.rglob("*.html") if p.relative_to(html).parts[0] not in ("_static", "_sources")
    )


_PARSED: dict[tuple, _PageParser] = {}


def _parse(path: Path) -> _PageParser:
    """A page's ids, links and code text (parsed once per version of the file)."""
    stat = path.stat()
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    if key not in _PARSED:
        parser = _PageParser()
        parser.feed(path.read_text(encoding="utf-8"))
        parser.close()
        _PARSED[key] = parser
    return _PARSED[key]


def check_links(html: Path) -> list[str]:
    """Broken internal links and network fetches of every page, as readable lines (empty: all good).

    Needs no network: an internal ``href``/``src`` must name a file of the build and, for an HTML
    target with a ``#fragment``, an element with that id; a resource the browser would load by
    itself (script, stylesheet, image...) must not be on another host. Outbound ``<a>`` links to
    other sites are allowed and not followed.
    """
    html = html.resolve()
    parsed = {p: _parse(p) for p in pages(html)}
    ids = {p: parser.ids for p, parser in parsed.items()}
    problems = []
    for page, parser in parsed.items():
        rel = page.relative_to(html)
        for tag, url, fetched in parser.links:
            url = url.strip()
            if not url or url.lower().startswith(SKIP_SCHEMES):
                continue
            parts = urlsplit(url)
            if parts.scheme or parts.netloc:
                if fetched:
                    problems.append(f"{rel}: <{tag}> loads {url} from the network")
                continue
            path, fragment = urldefrag(url)
            path = unquote(urlsplit(path).path)
            if not path:
                target = page
            elif path.startswith("/"):
                problems.append(
                    f"{rel}: <{tag}> {url} is absolute (breaks when the book is not at the site root)"
                )
                continue
            else:
                target = (page.parent / path).resolve()
            if target.is_dir():
                target = target / "index.html"
            if html not in target.parents and target != html:
                problems.append(f"{rel}: <{tag}> {url} points outside the book")
                continue
            if not target.is_file():
                problems.append(f"{rel}: <{tag}> {url} -> missing file {target.relative_to(html)}")
                continue
            fragment = unquote(fragment)
            if fragment and target.suffix == ".html":
                known = ids.get(target)
                if known is None:
                    known = _parse(target).ids
                if fragment not in known:
                    problems.append(
                        f"{rel}: <{tag}> {url} -> no anchor #{fragment} in {target.relative_to(html)}"
                    )
    return problems


def check_content(html: Path) -> list[str]:
    """nbgrader markers, ``raise NotImplementedError`` in code, or ipywidgets placeholders on any page."""
    problems = []
    for page in pages(html):
        rel = page.relative_to(html)
        text = page.read_text(encoding="utf-8")
        for marker in NBGRADER_MARKERS:
            if marker in text:
                problems.append(f"{rel}: contains nbgrader's {marker!r}")
        code = "".join(_parse(page).code_text)
        if RELEASE_STUB.search(code):
            problems.append(
                f"{rel}: a code cell raises NotImplementedError (a release cell reached the book?)"
            )
        if WIDGET_VIEW in text:
            problems.append(
                f"{rel}: an ipywidgets output, which is a dead control without a kernel: show demos through "
                "ekf_display.demos.Demo (static under EKF_DEMO_MODE=static) or tag the cell remove-output"
            )
    return problems


# --- numbers in prose that restate another output ----------------------------------------------------

#: A number as prose and printouts write it (``−`` or ``-``, ``6.4e-05``, ``0.`` from numpy).
NUMBER = re.compile(r"[-\u2212+]?\d+(?:\.\d*)?(?:[eE][-\u2212+]?\d+)?")


def _number(text: str) -> tuple[float, float]:
    """(value, resolution) of a number as written: ``3.32`` is 3.32 to 0.01, ``6.4e-05`` to 1e-06."""
    text = text.replace("\u2212", "-")
    mantissa, _, exponent = text.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return float(text), 10.0 ** (int(exponent or 0) - decimals)


def _cited_number(outputs: list[str], claim: dict) -> tuple[str | None, str]:
    """The number a claim cites, and where it was found (or None and why not)."""
    label = " ".join(claim["label"].split())
    here = claim["output"]
    others = sorted((i for i in range(len(outputs)) if i != here), key=lambda i: (i > here, abs(i - here)))
    for i in others:
        text = outputs[i]
        if label not in text:
            continue
        if text.count(label) > 1:
            return None, f"{label!r} occurs {text.count(label)} times in output {i + 1}: cite a longer label"
        numbers = NUMBER.findall(text[text.index(label) + len(label) :])
        if len(numbers) < claim["nth"]:
            return None, f"output {i + 1} has fewer than {claim['nth']} numbers after {label!r}"
        return numbers[claim["nth"] - 1], f"output {i + 1} ({text[:70].strip()!r}...)"
    return None, f"no other output on the page contains {label!r}"


def check_claims(html: Path) -> list[str]:
    """Cited numbers (:func:`ekf_course.prose.cited`) that disagree with the output they cite.

    A page's computed prose marks a number that restates another output with the label the number
    follows there. The cited output is the nearest one above the sentence whose text (or image
    alternative text: a figure's titles and legend) contains the label, else the nearest below;
    its ``nth`` number after the label must equal the prose's number to the precision of the less
    precise of the two.
    """
    problems = []
    for page in pages(html):
        parser = _parse(page)
        outputs = [" ".join("".join(parts).split()) for parts in parser.outputs]
        rel = page.relative_to(html)
        for claim in parser.claims:
            said = claim["text"].strip()
            cited, where = _cited_number(outputs, claim)
            if cited is None:
                problems.append(f"{rel}: the prose's {said} cites {claim['label']!r}, but {where}")
                continue
            try:
                (a, res_a), (b, res_b) = _number(said), _number(cited)
            except ValueError:
                problems.append(f"{rel}: the cited text {said!r} is not a number")
                continue
            if abs(a - b) > 0.5 * max(res_a, res_b) * (1 + 1e-9) + 1e-12:
                problems.append(
                    f"{rel}: the prose says {said} where {where} says {cited} "
                    f"(number {claim['nth']} after {claim['label']!r})"
                )
    return problems


def cited_claims(html: Path) -> dict[str, int]:
    """How many cited numbers each page has (pages without any are left out)."""
    counts = {}
    for page in pages(html):
        parser = _parse(page)
        if parser.claims:
            counts[str(page.relative_to(html))] = len(parser.claims)
    return counts


def check_html(html: Path) -> list[str]:
    return check_links(html) + check_content(html) + check_claims(html)


def page_weights(html: Path) -> list[tuple[str, int, int]]:
    """(page, bytes of its HTML, bytes of the HTML plus every local file it loads by itself)."""
    html = html.resolve()
    rows = []
    for page in pages(html):
        total = page.stat().st_size
        seen = set()
        for _, url, fetched in _parse(page).links:
            parts = urlsplit(url)
            if not fetched or parts.scheme or parts.netloc or not parts.path:
                continue
            target = (page.parent / unquote(parts.path)).resolve()
            if target.is_file() and target not in seen:
                seen.add(target)
                total += target.stat().st_size
        rows.append((str(page.relative_to(html)), page.stat().st_size, total))
    return rows
