"""Files of a graded batch, as the grading tests write and read them (a feedback page included)."""

from __future__ import annotations

import base64
import csv
import hashlib
import re
from html.parser import HTMLParser
from pathlib import Path

import nbformat


def put_notebook(folder: Path, chapter: str, nb) -> Path:
    """Write ``nb`` as ``folder/<chapter>.ipynb`` (a student's hand-in), making the folder."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{chapter}.ipynb"
    path.write_text(nbformat.writes(nb), encoding="utf-8")
    return path


def report_rows(path: Path) -> dict:
    """A ``report.csv``'s rows by student id."""
    with open(path, newline="", encoding="utf-8") as fh:
        return {r["student_id"]: r for r in csv.DictReader(fh)}


def page_scripts_and_policy(html: str) -> tuple[list[str], str]:
    """A feedback page's inline scripts (their text) and its Content-Security-Policy ('' if none)."""
    found = _PageParts()
    found.feed(html)
    found.close()
    return found.scripts, found.policy


def hostile_markup(html: str) -> list[str]:
    """What in a feedback page could run a script or restyle the page beyond the page's own: a
    ``<script>`` in its body, or one in its head that its Content-Security-Policy does not list by
    hash (when the policy lists scripts at all: with the CDN's MathJax it leaves them alone), an
    ``on*`` attribute, a ``javascript:`` (or ``vbscript:``, ``data:text/html``) address, a
    ``<style>`` after the head, a ``style`` attribute other than a table column's ``text-align``,
    a frame, plugin or form."""
    found = _PageParts()
    found.feed(html)
    found.close()
    listed = "script-src" in found.policy
    allowed = set(re.findall(r"'sha256-([^']+)'", found.policy))
    bad = [
        f"<script> {text[:60]!r}"
        for text, in_body in found.located_scripts
        if in_body or (listed and _sha256(text) not in allowed)
    ]
    return bad + found.hostile


def _sha256(text: str) -> str:
    return base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode()


_SCRIPT_URL = re.compile(r"^(javascript|vbscript|data:text/html)", re.I)
_URL_NOISE = re.compile(r"[\x00-\x20]")


class _PageParts(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.scripts: list[str] = []
        self.located_scripts: list[tuple[str, bool]] = []  # (text, in the body)
        self.policy = ""
        self.hostile: list[str] = []
        self._in_script = False
        self._script: list[str] = []
        self._body = False

    def handle_starttag(self, tag, attrs):
        attrs = [(name, value or "") for name, value in attrs]
        if tag == "meta" and dict(attrs).get("http-equiv", "").lower() == "content-security-policy":
            self.policy = dict(attrs).get("content", "")
        if tag == "body":
            self._body = True
        if tag == "script":
            self._in_script, self._script = True, []
        if tag in ("iframe", "frame", "object", "embed", "form", "base") or (tag == "style" and self._body):
            self.hostile.append(f"<{tag}>")
        for name, value in attrs:
            if name.startswith("on"):
                self.hostile.append(f"<{tag} {name}={value[:40]!r}>")
            if name in ("href", "src", "action", "formaction", "xlink:href") and _SCRIPT_URL.match(
                _URL_NOISE.sub("", value)
            ):
                self.hostile.append(f"<{tag} {name}={value[:40]!r}>")
            if name == "style" and not re.fullmatch(r"\s*text-align\s*:\s*\w+\s*;?\s*", value):
                self.hostile.append(f"<{tag} style={value[:40]!r}>")

    def handle_data(self, data):
        if self._in_script:
            self._script.append(data)

    def handle_endtag(self, tag):
        if tag == "script" and self._in_script:
            self.scripts.append("".join(self._script))
            self.located_scripts.append((self.scripts[-1], self._body))
            self._in_script = False
