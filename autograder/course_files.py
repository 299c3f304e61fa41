"""The course's clone on disk: where it is, what a chapter is, and one digest of files.

A chapter is a folder ``chNN_slug`` (:data:`CHAPTER_RE`) of ``solutions/`` (the nbgrader source)
holding ``chNN_slug.ipynb``; its release is the same under ``lessons/``. :data:`REPO` is the folder
this package was imported from: the clone for an editable install (``pip install -e .``), the
``site-packages`` folder for a regular one, which has no ``solutions/``; a command that needs the
notebooks asks :func:`course_root`, which takes the clone given as ``--course CLONE``.

This module imports nothing of ours but :mod:`autograder.errors`, so that every room (the
self-check, the batch, ``ekf_course``'s build and release) can use it.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable
from pathlib import Path

from .errors import GradeError

REPO = Path(__file__).resolve().parents[1]
#: A chapter's name: ``ch`` and two digits, ``_``, a slug (``ch05_ekf_update``). ``fullmatch`` tells
#: a chapter folder; ``search`` finds the chapter a file is named after (``ch05_ekf_update (1)``).
CHAPTER_RE = re.compile(r"ch\d\d_[a-z0-9_]+")
SOURCE = "solutions"
RELEASE = "lessons"
#: Folders no digest reads: Python's bytecode and Jupyter's autosaves.
CACHES = ("__pycache__", ".ipynb_checkpoints")


def chapter_notebook(name: str, root: Path = REPO, folder: str = SOURCE) -> Path:
    """The notebook of chapter ``name`` in ``root/folder`` (``solutions/ch05_x/ch05_x.ipynb``)."""
    return Path(root) / folder / name / f"{name}.ipynb"


def chapters(root: Path = REPO, folder: str = SOURCE) -> list[str]:
    """The chapters of ``root/folder`` (``solutions/`` by default, or ``lessons/``), sorted: its
    folders named like a chapter that hold the chapter's notebook; none when the folder is missing."""
    base = Path(root) / folder
    if not base.is_dir():
        return []
    return sorted(
        p.name
        for p in base.iterdir()
        if p.is_dir() and CHAPTER_RE.fullmatch(p.name) and chapter_notebook(p.name, root, folder).is_file()
    )


def course_root(given: str | Path | None = None) -> Path:
    """The course's clone, whose ``solutions/`` grades are computed from: ``given`` (``ekf-course
    grade --course CLONE``), else :data:`REPO`. Raises :class:`GradeError` saying what to pass when
    that folder has no ``solutions/`` (a regular install, or a ``--course`` that is not the clone)."""
    root = Path(given).expanduser().resolve() if given else REPO
    if (root / SOURCE).is_dir():
        return root
    if given:
        raise GradeError(f"{root} is not the course's clone: it has no {SOURCE}/ folder")
    raise GradeError(
        f"this install has no course notebooks ({SOURCE}/): it is a regular install, not the clone. "
        "Pass the clone with --course PATH (git clone the course, then --course that folder), or "
        "install the clone in editable mode (pip install -e .)."
    )


def tree_files(base: Path, pattern: str = "**/*") -> list[Path]:
    """The files under ``base`` that match the glob ``pattern`` (every file at any depth by
    default), sorted, none inside :data:`CACHES`; ``[base]`` when it is a file, ``[]`` when missing."""
    base = Path(base)
    if base.is_file():
        return [base]
    if not base.is_dir():
        return []
    return [
        p
        for p in sorted(base.glob(pattern))
        if p.is_file() and not set(CACHES) & set(p.relative_to(base).parts)
    ]


def files_digest(files: Iterable[Path], root: Path, salt: str = "", length: int = 16) -> str:
    """A digest of ``files`` in the order given: the SHA-256 of ``salt``, then of each file's path
    relative to ``root`` and its bytes (each followed by a zero byte), as ``length`` hex digits.
    It changes when a file is added, removed, renamed or edited, and not when ``root`` moves."""
    digest = hashlib.sha256(salt.encode() + b"\0")
    for path in files:
        for part in (Path(path).relative_to(root).as_posix().encode(), Path(path).read_bytes()):
            digest.update(part)
            digest.update(b"\0")
    return digest.hexdigest()[:length]
