"""Static checks of the committed notebooks: fast, no execution."""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest

from autograder.course_files import REPO, chapters

SOLUTIONS = sorted((REPO / "solutions").glob("ch*/ch*.ipynb"))
LESSONS = sorted((REPO / "lessons").glob("ch*/ch*.ipynb"))


def _ids(paths):
    return [p.parent.name for p in paths]


def test_there_are_chapters():
    assert "ch05_ekf_update" in chapters()


@pytest.mark.parametrize(
    "path", SOLUTIONS + LESSONS, ids=_ids(SOLUTIONS) + [f"{n}-release" for n in _ids(LESSONS)]
)
def test_notebook_is_committed_without_outputs(path: Path):
    nb = nbformat.read(path, as_version=4)
    with_outputs = [
        i for i, c in enumerate(nb.cells) if c.cell_type == "code" and (c.outputs or c.execution_count)
    ]
    assert not with_outputs, f"{path.relative_to(REPO)}: cells {with_outputs} have outputs; strip them"


@pytest.mark.parametrize("path", SOLUTIONS, ids=_ids(SOLUTIONS))
def test_every_chapter_has_its_release(path: Path):
    assert (REPO / "lessons" / path.parent.name / path.name).exists(), "run `ekf-course release`"


@pytest.mark.parametrize("path", SOLUTIONS, ids=_ids(SOLUTIONS))
def test_grade_ids_are_unique_and_tests_have_points(path: Path):
    nb = nbformat.read(path, as_version=4)
    metas = [c.metadata["nbgrader"] for c in nb.cells if "nbgrader" in c.metadata]
    ids = [m["grade_id"] for m in metas]
    assert len(ids) == len(set(ids)), f"duplicate grade_id in {path.name}: {ids}"
    for m in metas:
        if m.get("grade"):
            assert m.get("points", 0) > 0 and m.get("locked"), (
                f"{m['grade_id']}: graded cells need points and a lock"
            )


@pytest.mark.parametrize("path", SOLUTIONS, ids=_ids(SOLUTIONS))
def test_solution_cells_have_markers_and_test_cells_hidden_tests(path: Path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        meta = cell.metadata.get("nbgrader", {})
        if meta.get("solution") and cell.cell_type == "code":
            assert "### BEGIN SOLUTION" in cell.source and "### END SOLUTION" in cell.source, meta["grade_id"]
        if meta.get("grade"):
            assert re.search(r"### BEGIN HIDDEN TESTS.*### END HIDDEN TESTS", cell.source, re.S), meta[
                "grade_id"
            ]


@pytest.mark.parametrize("path", LESSONS, ids=_ids(LESSONS))
def test_release_has_no_solutions_or_hidden_tests(path: Path):
    text = path.read_text()
    for marker in ("BEGIN SOLUTION", "END SOLUTION", "BEGIN HIDDEN TESTS", "fresh_checks"):
        assert marker not in text, f"{path.relative_to(REPO)} contains {marker!r}"


def test_readme_lists_every_chapters_graded_cells_and_points():
    rows = {}
    for line in (REPO / "README.md").read_text().splitlines():
        m = re.match(r"\| `(ch\d\d_\w+)` \| [^|]+ \| (\d+) \| (\d+) \|", line)
        if m:
            rows[m.group(1)] = (int(m.group(2)), int(m.group(3)))
    actual = {}
    for path in SOLUTIONS:
        nb = nbformat.read(path, as_version=4)
        graded = [c.metadata["nbgrader"] for c in nb.cells if c.metadata.get("nbgrader", {}).get("grade")]
        actual[path.parent.name] = (len(graded), sum(m["points"] for m in graded))
    assert rows == actual
    total = re.search(r"\*\*total\*\* \| \*\*(\d+)\*\* \| \*\*(\d+)\*\*", (REPO / "README.md").read_text())
    assert total and (int(total.group(1)), int(total.group(2))) == tuple(map(sum, zip(*actual.values())))
