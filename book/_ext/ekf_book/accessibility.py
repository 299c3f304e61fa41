"""myst-nb's toggle of a folded cell ("Show solution"), redrawn without the ``aria-label`` that hid its
visible text (axe's ``label-content-name-mismatch``)."""

from __future__ import annotations

from html import escape


def visit_hide_cell(self, node) -> None:
    """myst-nb's toggle of a folded cell, without an ``aria-label`` that hid its visible text."""
    classes = " ".join(node["classes"])
    self.body.append(f'<details class="admonition hide {classes}">\n<summary>\n')
    self.body.append(f'<p class="collapsed admonition-title">{escape(node["prompt_show"])}</p>\n')
    self.body.append(f'<p class="expanded admonition-title">{escape(node["prompt_hide"])}</p>\n')
    self.body.append("</summary>\n")


def depart_hide_cell(self, node) -> None:
    self.body.append("</details>\n")
