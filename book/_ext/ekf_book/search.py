"""Search without math: math source is not indexed (``\\mathbf`` or ``aligned`` are not words of
the book), and the snippet under a result is the page's own text without its math source, its code
or the theme's navigation, taken from ``_static/ekf-search-text.js`` (written here) instead of
downloading the page, so search shows snippets from a ``file://`` page too
(``static/ekf-search.js`` on the search page)."""

from __future__ import annotations

import json
import re
from html import escape
from pathlib import Path

from docutils import nodes
from sphinx.application import Sphinx

from .edit import position, write_if_changed

#: Written into the build's ``_static/``: the search page's text of every page.
SEARCH_TEXT = "ekf-search-text.js"

_GREEK = {
    "alpha": "α",
    "varepsilon": "ε",
    "epsilon": "ε",
    "theta": "θ",
    "varphi": "φ",
    "phi": "φ",
    "sigma": "σ",
    "nu": "ν",
    "chi": "χ",
    "pi": "π",
    "partial": "∂",
    "top": "ᵀ",
    "Delta": "Δ",
    "omega": "ω",
    "mu": "μ",
    "times": "×",
    "cdot": "·",
    "le": "≤",
    "ge": "≥",
    "pm": "±",
    "approx": "≈",
    "infty": "∞",
    "to": "→",
}
_TEX_COMMAND = re.compile(r"\\([A-Za-z]+)")
_TEX_FRAC = re.compile(r"\\frac\{([^{}]*)\}\{([^{}]*)\}")


def tex_to_text(tex: str) -> str:
    """Inline TeX as the few characters a reader would say (``\\hat{\\mathbf x}^-`` → ``x^-``)."""
    text = _TEX_FRAC.sub(r"\1/\2", tex)
    text = _TEX_COMMAND.sub(lambda m: _GREEK.get(m.group(1), " "), text)
    text = re.sub(r"\\.", " ", text).replace("{", "").replace("}", "").replace("&", " ")
    return " ".join(text.split())


def _is_math(node) -> bool:
    return isinstance(node, (nodes.math, nodes.math_block))


def _page_html(node, mime_priority=()) -> str:
    """A page's searchable text as minimal HTML: sections with their ids, prose, tables and
    outputs (the form of each that an HTML page shows); no math source, no code cells, no raw
    HTML (animations), no images."""
    if isinstance(node, nodes.container) and node.get("nb_element") == "mime_bundle":
        forms = {child.get("mime_type"): child for child in node.children}
        chosen = next((forms[m] for m in mime_priority if m in forms), None)
        return "" if chosen is None else _page_html(chosen, mime_priority)
    if isinstance(node, nodes.Text):
        return escape(node.astext())
    if isinstance(node, (nodes.raw, nodes.image, nodes.comment, nodes.math_block, nodes.system_message)):
        return ""
    if isinstance(node, nodes.math):
        return escape(tex_to_text(node.astext()))
    if isinstance(node, nodes.container) and node.get("nb_element") == "cell_code_source":
        return ""
    inner = "".join(_page_html(child, mime_priority) for child in node.children)
    if isinstance(node, nodes.section) and node["ids"]:
        return f'<section id="{escape(node["ids"][0])}">{inner}</section>'
    if isinstance(node, (nodes.paragraph, nodes.title, nodes.list_item, nodes.entry, nodes.literal_block)):
        return inner + " "
    return inner


def collect_search_text(app: Sphinx, doctree: nodes.document) -> None:
    env = app.env
    if not hasattr(env, "ekf_search_text"):
        env.ekf_search_text = {}
    from myst_nb.core.render import get_mime_priority

    priority = get_mime_priority("html", app.config.nb_mime_priority_overrides)
    env.ekf_search_text[env.docname] = re.sub(r"\s+", " ", _page_html(doctree, priority)).strip()


def purge_search_text(app: Sphinx, env, docname: str) -> None:
    getattr(env, "ekf_search_text", {}).pop(docname, None)


def merge_search_text(app: Sphinx, env, docnames, other) -> None:
    env.ekf_search_text = {**getattr(env, "ekf_search_text", {}), **getattr(other, "ekf_search_text", {})}


def write_search_text(app: Sphinx, exception) -> None:
    if exception is not None or app.builder.format != "html":
        return
    texts = {
        k: v for k, v in sorted(getattr(app.env, "ekf_search_text", {}).items()) if k in app.env.found_docs
    }
    body = "window.EKF_SEARCH_TEXT = " + json.dumps(texts, ensure_ascii=False, indent=0) + ";\n"
    target = Path(app.outdir) / "_static" / SEARCH_TEXT
    target.parent.mkdir(parents=True, exist_ok=True)
    write_if_changed(target, body.encode("utf-8"))


def search_page_scripts(app: Sphinx, pagename, templatename, context, doctree) -> None:
    if pagename == "search":
        app.add_js_file(SEARCH_TEXT)
        app.add_js_file("ekf-search.js")


def index_without_math(feed):
    """Wrap :meth:`sphinx.search.IndexBuilder.feed` so that math source is not indexed.

    Inline math in a title is indexed as its letters (``Deriving $H$`` stays "Deriving H"); all
    other math is left out. The doctree is restored afterwards (it is then written as HTML).
    """

    def feed_without_math(self, docname, filename, title, doctree):
        swapped = []
        for node in list(doctree.findall(_is_math)):
            in_title = isinstance(node.parent, nodes.title)
            # An element, not a Text: Text nodes compare equal by value, so the restore below
            # would find the first equal one instead of this one.
            stand_in = nodes.inline("", tex_to_text(node.astext()) if in_title else "")
            parent = node.parent
            parent.children[position(parent, node)] = stand_in
            stand_in.parent = parent
            swapped.append((parent, stand_in, node))
        try:
            return feed(self, docname, filename, title, doctree)
        finally:
            for parent, stand_in, node in reversed(swapped):
                parent.children[position(parent, stand_in)] = node
                node.parent = parent

    feed_without_math.__wrapped__ = feed
    return feed_without_math
