"""Grades out of nbgrader: the LMS CSV, and ``ekf-course grade`` on a course directory fed by the exchange."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

pytest.importorskip("nbgrader")

from nbgrader.api import Gradebook  # noqa: E402

from autograder.grading.batch import course_input  # noqa: E402
from autograder.grading.job import COURSE_ID  # noqa: E402
from autograder.grading.report import LMS_ID, export_lms  # noqa: E402
from autograder.run.pipeline import ensure_alembic  # noqa: E402


def _gradebook(path):
    """Two chapters (7 and 11 points); alice scored 3 + 4, bob handed in chapter 5 only, 0 points."""
    ensure_alembic()  # nbgrader runs it by name when it makes a gradebook
    with Gradebook(f"sqlite:///{path}", COURSE_ID) as gb:
        for chapter, cells in (("ch04_ekf_predict", (3, 4)), ("ch05_ekf_update", (4, 2, 2, 3))):
            gb.add_assignment(chapter)
            gb.add_notebook(chapter, chapter)
            for k, top in enumerate(cells):
                gb.add_grade_cell(f"ex{k}_test", chapter, chapter, max_score=top, cell_type="code")
        for student in ("alice", "bob"):
            gb.add_student(student)
        scores = {("alice", "ch04_ekf_predict"): (3, 0), ("alice", "ch05_ekf_update"): (4, 0, 0, 0)}
        scores[("bob", "ch05_ekf_update")] = (0, 0, 0, 0)
        for (student, chapter), points in scores.items():
            gb.add_submission(chapter, student)
            for k, got in enumerate(points):
                grade = gb.find_grade(f"ex{k}_test", chapter, chapter, student)
                grade.auto_score = got
            gb.db.commit()


def test_the_csv_has_the_id_one_column_per_chapter_and_the_total(tmp_path):
    _gradebook(tmp_path / "gradebook.db")
    export_lms(tmp_path / "gradebook.db", tmp_path / "lms.csv")
    with open(tmp_path / "lms.csv", newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    assert reader.fieldnames == [
        "Student",
        LMS_ID,
        "ch04_ekf_predict (7)",
        "ch05_ekf_update (11)",
        "Total (18)",
    ]
    assert rows == [
        {
            "Student": "alice",
            LMS_ID: "alice",
            "ch04_ekf_predict (7)": "3",
            "ch05_ekf_update (11)": "4",
            "Total (18)": "7",
        },
        {
            "Student": "bob",
            LMS_ID: "bob",
            "ch04_ekf_predict (7)": "0",
            "ch05_ekf_update (11)": "0",
            "Total (18)": "0",
        },
    ]


def test_a_course_directory_is_graded_from_its_submitted_folder_beside_it(tmp_path):
    course = tmp_path / "ekf-course"
    (course / "submitted" / "alice").mkdir(parents=True)
    (course / "source").mkdir()
    said = []
    assert course_input(course, log=said.append) == (course / "submitted", tmp_path / "ekf-course-grading")
    assert "nbgrader course directory" in said[0]
    assert course_input(course, tmp_path / "elsewhere", log=said.append)[1] == tmp_path / "elsewhere"


def test_a_plain_folder_of_submissions_is_graded_as_given(tmp_path):
    (tmp_path / "subs" / "alice").mkdir(parents=True)
    assert course_input(tmp_path / "subs", log=lambda _: None) == (tmp_path / "subs", Path("grading"))
