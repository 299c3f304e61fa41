"""Each figure's image: its alt text from its PNG, and a phone layout as a second, narrow image.

A figure's PNG carries its text alternative, which becomes the ``alt`` of its ``<img>`` (unless the
cell gave one), and its smallest text, which the browser tests read. A figure that carries a phone
layout is shown as two images, ``ekf-wide`` and ``ekf-narrow`` (lazy-loaded: the one a screen does not
show is not fetched); ``custom.css`` shows the narrow one below 720 px.
"""

from __future__ import annotations

import base64
from pathlib import Path

from docutils import nodes
from sphinx.application import Sphinx

from ekf_course import figures

from .edit import write_if_changed


def _source_path(app: Sphinx, docname: str, uri: str) -> Path:
    """The file an image ``uri`` of ``docname`` names (``/...`` is relative to the source folder)."""
    if uri.startswith("/"):
        return Path(app.srcdir) / uri.lstrip("/")
    return (Path(app.srcdir) / docname).parent / uri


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
        if narrow:
            _add_narrow_twin(node, uri, path, png, narrow)


def _add_narrow_twin(node, uri: str, path: Path, png: bytes, narrow: str) -> None:
    """Show the figure ``node`` as two images: its wide layout and, beside it, the phone layout
    ``narrow`` (base64 PNG) carried in its ``png``, with a note when the phone layout stacks panels."""
    wide_path = path.with_name(f"{path.stem}-wide.png")
    narrow_path = path.with_name(f"{path.stem}-narrow.png")
    write_if_changed(wide_path, figures.without_text_chunks(png, [figures.NARROW_KEY]))
    write_if_changed(narrow_path, base64.b64decode(narrow))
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
