"""The book's own Sphinx extension: a page fetches nothing from the network, reads on a phone,
searches cleanly and passes an accessibility audit.

Offline:

- serves ``book/_vendor/`` (MathJax, require.js, the widget manager; made by ``ekf-course setup``)
  as an extra static path, and stops the build with a clear message if it is missing;
- switches sphinx-thebe off entirely: Jupyter Book always loads it, and it declares
  ``THEBE_JS_URL`` twice per page (a console error) and points at unpkg.com;
- removes the Font Awesome 4 stylesheet that matplotlib's HTML animations link from a CDN (the
  theme's own Font Awesome draws their buttons).

Figures (the kernels' half is ``ekf_course/figures.py``):

- a figure's PNG carries its text alternative, which becomes the ``alt`` of its ``<img>``
  (unless the cell gave one), and its smallest text, which the browser tests read;
- a figure that carries a phone layout is shown as two images, ``ekf-wide`` and ``ekf-narrow``
  (lazy-loaded: the one a screen does not show is not fetched); ``custom.css`` shows the narrow
  one below 720 px;
- an animation's slider gets an accessible name.

Search (``static/ekf-search.js`` on the search page):

- math is not indexed: ``\\mathbf`` or ``aligned`` are not words of the book;
- the snippet under a result is the page's own text without its math source, its code or the
  theme's navigation, taken from ``_static/ekf-search-text.js`` (written here) instead of
  downloading the page, so search shows snippets from a ``file://`` page too.

Accessibility: myst-nb's "Show solution" toggle and two theme buttons had an ``aria-label`` that
did not contain their visible text (axe's ``label-content-name-mismatch``): the toggle is redrawn
here, the buttons by ``book/_templates/``.

It is loaded through ``sphinx.local_extensions`` in ``_config.yml``.
"""

from __future__ import annotations

import base64
import json
import re
from html import escape
from pathlib import Path

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.errors import ConfigError

from ekf_course import figures, vendor

STATIC = Path(__file__).parent / "static"
#: Written into the build's ``_static/``: the search page's text of every page.
SEARCH_TEXT = "ekf-search-text.js"

#: ``<link rel="stylesheet" href="https://.../font-awesome...css">`` as matplotlib writes it.
CDN_STYLESHEET = re.compile(r"<link\b[^>]*\bhref=\"https?://[^\"]*font-awesome[^\"]*\"[^>]*>\s*", re.I | re.S)
#: matplotlib's animation slider, which has no label.
ANIM_SLIDER = re.compile(r'<input (id="_anim_slider\w+" type="range")')


def check_vendor(app: Sphinx, config) -> None:
    absent = vendor.missing()
    if absent:
        raise ConfigError(
            f"the book's offline assets are missing from {vendor.VENDOR} ({', '.join(absent)}): {vendor.SETUP_HINT}"
        )
    wanted = [config.mathjax_path, *getattr(config, "nb_ipywidgets_js", {})]
    for path in wanted:
        if "://" in path or not (vendor.VENDOR / path).is_file():
            raise ConfigError(
                f"{path!r} (mathjax_path / nb_ipywidgets_js in _config.yml) is not a vendored file"
            )
    config.html_static_path.append(str(vendor.VENDOR))
    config.html_static_path.append(str(STATIC))


def disable_thebe(app: Sphinx) -> None:
    for listeners in app.events.listeners.values():
        for listener in list(listeners):
            if getattr(listener.handler, "__module__", "").startswith("sphinx_thebe"):
                app.disconnect(listener.id)
    app.registry.css_files = [(name, attrs) for name, attrs in app.registry.css_files if "thebe" not in name]


def clean_raw_html(app: Sphinx, doctree: nodes.document) -> None:
    """Matplotlib's animations: no CDN stylesheet, and a name for the slider."""
    for node in list(doctree.findall(nodes.raw)):
        if "html" not in node.get("format", "").split():
            continue
        text = node.astext()
        cleaned = CDN_STYLESHEET.sub("", text)
        cleaned = ANIM_SLIDER.sub(r'<input \1 aria-label="Frame of the animation"', cleaned)
        if cleaned != text:
            node.replace_self(nodes.raw(cleaned, cleaned, format=node["format"]))


# Kept for the name the tests and older notes use.
strip_cdn_stylesheets = clean_raw_html


# --- figures ------------------------------------------------------------------------------------------


def _source_path(app: Sphinx, docname: str, uri: str) -> Path:
    """The file an image ``uri`` of ``docname`` names (``/...`` is relative to the source folder)."""
    if uri.startswith("/"):
        return Path(app.srcdir) / uri.lstrip("/")
    return (Path(app.srcdir) / docname).parent / uri


def _write_if_changed(path: Path, data: bytes) -> None:
    if not (path.is_file() and path.read_bytes() == data):
        path.write_bytes(data)


def describe_figures(app: Sphinx, doctree: nodes.document) -> None:
    """Alt text from each figure's PNG, and the phone layout as a second, narrow image."""
    docname = app.env.docname
    for node in list(doctree.findall(nodes.image)):
        uri = node["uri"]
        if not uri.endswith(".png") or "://" in uri:
            continue
        path = _source_path(app, docname, uri)
        if not path.is_file():
            continue
        png = path.read_bytes()
        facts = figures.read_text_chunks(png)
        if figures.ALT_KEY not in facts:
            continue
        if not node.get("alt"):
            node["alt"] = facts[figures.ALT_KEY]
        node["loading"] = "lazy"
        narrow = facts.get(figures.NARROW_KEY)
        if not narrow:
            continue
        wide_path = path.with_name(f"{path.stem}-wide.png")
        narrow_path = path.with_name(f"{path.stem}-narrow.png")
        _write_if_changed(wide_path, figures.without_text_chunks(png, [figures.NARROW_KEY]))
        _write_if_changed(narrow_path, base64.b64decode(narrow))
        node["uri"] = uri[: -len(path.name)] + wide_path.name
        node["classes"] = [*node.get("classes", []), "ekf-wide"]
        twin = nodes.image(
            uri=uri[: -len(path.name)] + narrow_path.name,
            alt=node["alt"],
            loading="lazy",
            classes=["ekf-narrow"],
        )
        node.parent.insert(node.parent.index(node) + 1, twin)
        stacked = figures.read_text_chunks(base64.b64decode(narrow)).get(figures.STACKED_KEY)
        if stacked:
            # The prose says "on the left": on a phone the left panel is the top one.
            note = nodes.paragraph(
                "",
                f"On a narrow screen the {stacked} panels of this figure are stacked: "
                "the left one on top, the right one below.",
                classes=["ekf-narrow-note"],
            )
            twin.parent.insert(twin.parent.index(twin) + 1, note)


# --- accessibility -----------------------------------------------------------------------------------


def visit_hide_cell(self, node) -> None:
    """myst-nb's toggle of a folded cell, without an ``aria-label`` that hid its visible text."""
    classes = " ".join(node["classes"])
    self.body.append(f'<details class="admonition hide {classes}">\n<summary>\n')
    self.body.append(f'<p class="collapsed admonition-title">{escape(node["prompt_show"])}</p>\n')
    self.body.append(f'<p class="expanded admonition-title">{escape(node["prompt_hide"])}</p>\n')
    self.body.append("</summary>\n")


def depart_hide_cell(self, node) -> None:
    self.body.append("</details>\n")


# --- what a learner expects of a course book: the lesson in the header, launch links, the glossary ----

#: Chapter pages are ``chapters/<name>``; their lesson notebook is ``chapters/downloads/<name>.ipynb``.
CHAPTER_PREFIX = "chapters/"
#: Where a learner's own JupyterLab listens by default (``jupyter lab`` in the course folder).
DEFAULT_JUPYTERLAB_URL = "http://localhost:8888"


def _context_option(app: Sphinx, key: str, default: str = "") -> str:
    return str((app.config.html_context or {}).get(key, default) or "").rstrip("/")


def _download_uri(app: Sphinx, source: str, pathto) -> str | None:
    """Where Sphinx put a file the page's ``{download}`` role names (``_downloads/<hash>/<name>``)."""
    entry = app.env.dlfiles.get(source)
    return None if entry is None else pathto(f"_downloads/{entry[1]}", 1)


def launch_links(app: Sphinx, pagename: str, pathto) -> list[dict]:
    """The header's buttons of a chapter page: the lesson notebook, and a Launch menu."""
    name = pagename[len(CHAPTER_PREFIX) :]
    lesson = f"lessons/{name}/{name}.ipynb"
    url = _download_uri(app, f"{CHAPTER_PREFIX}downloads/{name}.ipynb", pathto)
    if url is None:  # the page's note links the lesson; without it there is nothing to offer
        return []
    download = {
        "type": "link",
        "url": url,
        "tooltip": "Download the lesson notebook (.ipynb)",
        "icon": "fas fa-download",
        "label": "ekf-download-lesson",
    }
    lab = _context_option(app, "ekf_jupyterlab_url", DEFAULT_JUPYTERLAB_URL)
    menu = [
        {
            "type": "link",
            "url": f"{lab}/lab/tree/{lesson}",
            "text": "JupyterLab on this computer",
            "tooltip": "Open the lesson in your JupyterLab, started with `jupyter lab` in the course folder",
            "icon": "fas fa-laptop-code",
            "label": "ekf-launch-jupyterlab",
        }
    ]
    hub, repo = _context_option(app, "ekf_jupyterhub_url"), _context_option(app, "ekf_repository_url")
    if hub and repo:
        from urllib.parse import quote

        folder = repo.rsplit("/", 1)[-1].removesuffix(".git")
        menu.append(
            {
                "type": "link",
                "url": f"{hub}/hub/user-redirect/git-pull?repo={quote(repo, safe='')}"
                f"&urlpath={quote(f'lab/tree/{folder}/{lesson}', safe='')}",
                "text": "Your JupyterHub",
                "tooltip": "Copy the course to your JupyterHub (nbgitpuller) and open the lesson",
                "icon": "fas fa-server",
                "label": "ekf-launch-jupyterhub",
            }
        )
    menu += [
        {**download, "text": "Download the lesson notebook", "label": "ekf-launch-download"},
        {
            "type": "link",
            "url": pathto("glossary") + "#running-a-chapter",
            "text": "Why no Binder or Colab?",
            "tooltip": "Where a chapter can run, and why Binder and Colab are not offered",
            "icon": "fas fa-circle-question",
            "label": "ekf-launch-why",
        },
    ]
    group = {
        "type": "group",
        "tooltip": "Launch the lesson notebook",
        "icon": "fas fa-rocket",
        "buttons": menu,
        "label": "ekf-launch-buttons",
    }
    return [download, group]


def add_lesson_buttons(app: Sphinx, pagename, templatename, context, doctree) -> None:
    if not pagename.startswith(CHAPTER_PREFIX) or "header_buttons" not in context:
        return
    context["header_buttons"][:0] = launch_links(app, pagename, context["pathto"])


#: The glossary's entries: label, what a reader hears, the TeX forms that are the symbol itself (a
#: formula that is only the symbol, possibly bold, hatted, primed or with a sub- or superscript),
#: or the word (NIS, NEES) in the prose. ``x`` and ``y`` alone are also coordinates: only their
#: bold (vector) forms are the state and the innovation.
GLOSSARY = {
    "sym-x": ("x, the state", r"\hat{\mathbf x}|\mathbf x|\mathbf{x}|\hat{\mathbf{x}}", None),
    "sym-p": ("P, the state covariance", "P|\\mathbf P|\\mathbf{P}", None),
    "sym-f": ("F, the motion model's Jacobian", "F|\\mathbf F|\\mathbf{F}", None),
    "sym-h": ("H, the measurement model's Jacobian", "H|\\mathbf H|\\mathbf{H}", None),
    "sym-q": ("Q, the process noise covariance", "Q|\\mathbf Q|\\mathbf{Q}", None),
    "sym-r": ("R, the measurement noise covariance", "R|\\mathbf R|\\mathbf{R}", None),
    "sym-s": ("S, the innovation covariance", "S|\\mathbf S|\\mathbf{S}", None),
    "sym-k": ("K, the Kalman gain", "K|\\mathbf K|\\mathbf{K}", None),
    "sym-y": ("y, the innovation", "\\mathbf y|\\mathbf{y}", None),
    "sym-nis": ("NIS, the normalized innovation squared", None, "NIS"),
    "sym-nees": ("NEES, the normalized estimation error squared", None, "NEES"),
}
GLOSSARY_PAGE = "glossary"
#: A decoration after the symbol that keeps it the symbol: ^-, ^+, _k, _0, _{k+1}, a prime.
_DECORATION = r"(?:\s*(?:\^\s*[-+]|\^\{[-+]\}|_\s*\w|_\{[^{}]*\}|'))*"


def _symbol_patterns():
    out = {}
    for label, (_, forms, word) in GLOSSARY.items():
        if forms:
            alternatives = "|".join(re.escape(f) for f in forms.split("|"))
            out[label] = ("math", re.compile(rf"^\s*(?:{alternatives}){_DECORATION}\s*$"))
        else:
            out[label] = ("word", re.compile(rf"\b{word}\b"))
    return out


SYMBOL_PATTERNS = _symbol_patterns()
#: Where a first use is not linked: titles, code, links, captions, raw HTML, the folded solutions.
_NO_LINK = (nodes.title, nodes.literal, nodes.literal_block, nodes.reference, nodes.raw, nodes.caption)


def _linkable(node) -> bool:
    parent = node.parent
    while parent is not None:
        if isinstance(parent, _NO_LINK):
            return False
        if isinstance(parent, nodes.container) and parent.get("nb_element") in (
            "cell_code",
            "cell_code_output",
        ):
            return False
        parent = parent.parent
    return True


def link_glossary(app: Sphinx, doctree: nodes.document, docname: str) -> None:
    """Link the first use of each symbol of the glossary on a chapter page to its entry."""
    if not docname.startswith(CHAPTER_PREFIX) or GLOSSARY_PAGE not in app.env.found_docs:
        return
    page = app.builder.get_relative_uri(docname, GLOSSARY_PAGE)
    todo = dict(SYMBOL_PATTERNS)
    for node in list(doctree.findall(lambda n: isinstance(n, (nodes.math, nodes.Text)))):
        if not todo:
            break
        if not _linkable(node):
            continue
        for label, (kind, pattern) in list(todo.items()):
            title = f"Glossary: {GLOSSARY[label][0]}"
            if kind == "math" and isinstance(node, nodes.math) and pattern.match(node.astext()):
                link = nodes.reference(
                    "", "", refuri=f"{page}#{label}", reftitle=title, classes=["ekf-glossary"]
                )
                node.replace_self(link)
                link += node
                del todo[label]
                break
            if kind == "word" and isinstance(node, nodes.Text) and not isinstance(node.parent, nodes.math):
                found = pattern.search(str(node))
                if not found:
                    continue
                text = str(node)
                link = nodes.reference(
                    "", found.group(0), refuri=f"{page}#{label}", reftitle=title, classes=["ekf-glossary"]
                )
                pieces = [nodes.Text(text[: found.start()]), link, nodes.Text(text[found.end() :])]
                parent = node.parent
                at = _position(parent, node)
                parent.children[at : at + 1] = []
                for offset, piece in enumerate(
                    p for p in pieces if not (isinstance(p, nodes.Text) and not p)
                ):
                    parent.insert(at + offset, piece)
                del todo[label]
                break


# --- search --------------------------------------------------------------------------------------------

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
    _write_if_changed(target, body.encode("utf-8"))


def search_page_scripts(app: Sphinx, pagename, templatename, context, doctree) -> None:
    if pagename == "search":
        app.add_js_file(SEARCH_TEXT)
        app.add_js_file("ekf-search.js")


def _position(parent, child) -> int:
    """The index of ``child`` among ``parent``'s children, by identity."""
    return next(i for i, c in enumerate(parent.children) if c is child)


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
            parent.children[_position(parent, node)] = stand_in
            stand_in.parent = parent
            swapped.append((parent, stand_in, node))
        try:
            return feed(self, docname, filename, title, doctree)
        finally:
            for parent, stand_in, node in reversed(swapped):
                parent.children[_position(parent, stand_in)] = node
                node.parent = parent

    feed_without_math.__wrapped__ = feed
    return feed_without_math


#: Extensions Jupyter Book loads that do not declare whether Sphinx may read pages in parallel
#: (Sphinx then warns, which fails the build, and reads serially). Both are: multitoc-numbering only
#: replaces ``TocTreeCollector.assign_section_numbers``, which Sphinx calls in the main process after
#: merging the pages read; jupyterbook-latex only acts when the builder is LaTeX.
PARALLEL_SAFE_UNDECLARED = ("sphinx_multitoc_numbering", "sphinx_jupyterbook_latex")


def declare_parallel_safe(app: Sphinx, config) -> None:
    for name in PARALLEL_SAFE_UNDECLARED:
        extension = app.extensions.get(name)
        if extension is not None:
            extension.parallel_read_safe = True
            extension.parallel_write_safe = True


def setup(app: Sphinx):
    from myst_nb.sphinx_ import HideCodeCellNode
    from sphinx.search import IndexBuilder

    disable_thebe(app)
    app.connect("config-inited", check_vendor)
    app.connect("config-inited", declare_parallel_safe)
    app.connect("doctree-read", clean_raw_html)
    # Before Sphinx's image collector (priority 500), which records each image's file.
    app.connect("doctree-read", describe_figures, priority=400)
    app.connect("doctree-read", collect_search_text)
    app.connect("env-purge-doc", purge_search_text)
    app.connect("env-merge-info", merge_search_text)
    app.connect("html-page-context", search_page_scripts)
    # After sphinx-book-theme's own header buttons (priority 501), before the page is written.
    app.connect("html-page-context", add_lesson_buttons, priority=502)
    app.connect("doctree-resolved", link_glossary)
    app.connect("build-finished", write_search_text)
    app.add_js_file("ekf-book.js", loading_method="defer")
    app.add_node(HideCodeCellNode, override=True, html=(visit_hide_cell, depart_hide_cell))
    if not hasattr(IndexBuilder.feed, "__wrapped__"):
        IndexBuilder.feed = index_without_math(IndexBuilder.feed)
    return {"version": "2", "env_version": 2, "parallel_read_safe": True, "parallel_write_safe": True}
