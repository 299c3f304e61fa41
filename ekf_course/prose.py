"""Helpers of the chapters' computed prose (cells tagged ``remove-input`` that end in ``Markdown(f"...")``).

A number the prose states is computed in the cell that writes the sentence. When the sentence
restates a number that another output of the page also shows (a printout, a table, the caption or
title of a figure or demo), write it with :func:`cited`: the number then carries the label it
follows in that output, and ``tests/book/test_claims.py`` reads the built HTML and checks that the
two agree. The rules are in CONTRIBUTING.md ("Numbers in prose").
"""

from __future__ import annotations

from html import escape

MINUS = "\u2212"


def num(value, spec: str = "g") -> str:
    """``value`` formatted with ``spec`` for prose (not math): a true minus sign, and an exact zero
    printed as ``0`` whatever the precision (never ``+0.000`` or ``-0.000``)."""
    if value == 0:
        return "0"
    return format(value, spec).replace("-", MINUS)


def cited(value, spec: str, label: str, nth: int = 1) -> str:
    """``value`` formatted like :func:`num`, marked as restating the ``nth`` number after ``label``
    in another output on the same page (a stream output, a table, or a figure's text alternative,
    which carries its titles and legend).

    >>> cited(3.3206, ".2f", "Bad init (confidently wrong), step 0/120 error")
    '<span class="ekf-cites" data-label="Bad init (confidently wrong), step 0/120 error" data-nth="1">3.32</span>'
    """
    if not (isinstance(nth, int) and nth >= 1):
        raise ValueError(f"nth: expected an integer >= 1, got {nth!r}")
    if not label.strip():
        raise ValueError("label: name the text the cited number follows in the other output")
    return (
        f'<span class="ekf-cites" data-label="{escape(label, quote=True)}" data-nth="{nth}">'
        f"{num(value, spec)}</span>"
    )
