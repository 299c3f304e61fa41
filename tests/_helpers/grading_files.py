"""Files of a graded batch, as the grading tests write and read them."""

from __future__ import annotations

import csv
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
