"""The first use of each symbol of the glossary on a chapter page links to its glossary entry."""

from __future__ import annotations

import re

from docutils import nodes
from sphinx.application import Sphinx

from .edit import position
from .launch import CHAPTER_PREFIX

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
                link = nodes.reference(
                    "", found.group(0), refuri=f"{page}#{label}", reftitle=title, classes=["ekf-glossary"]
                )
                _split_text(node, found, link)
                del todo[label]
                break


def _split_text(node: nodes.Text, found: re.Match, link: nodes.reference) -> None:
    """Replace the text ``node`` by its text before the match ``found``, ``link``, and the rest."""
    text = str(node)
    pieces = [nodes.Text(text[: found.start()]), link, nodes.Text(text[found.end() :])]
    parent = node.parent
    at = position(parent, node)
    parent.children[at : at + 1] = []
    for offset, piece in enumerate(p for p in pieces if not (isinstance(p, nodes.Text) and not p)):
        parent.insert(at + offset, piece)
