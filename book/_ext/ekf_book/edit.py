"""Two edits the extension's parts make in place: a node swapped for another among its parent's
children (found by identity), and a file of the build written only when its bytes change."""

from __future__ import annotations

from pathlib import Path


def position(parent, child) -> int:
    """The index of ``child`` among ``parent``'s children, by identity."""
    return next(i for i, c in enumerate(parent.children) if c is child)


def write_if_changed(path: Path, data: bytes) -> None:
    if not (path.is_file() and path.read_bytes() == data):
        path.write_bytes(data)
