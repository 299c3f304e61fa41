"""The batch's CSVs are safe to open in a spreadsheet (autograder/grading/report.py): a text cell that
starts like a formula (``=``, ``+``, ``-``, ``@``, a tab, a carriage return) gets a leading ``'``,
numbers in number columns are written as they are, and the reasons that quote a student's file name
start with fixed text.

Fast: the rule itself, the CSV writer, the LMS export of a gradebook whose ids look like formulas, the
collected reasons. Slow: a class graded through :func:`autograder.grading.batch.grade` with files and
folders named like formulas beside an honest classmate (about 30 s: two batches of one graded job).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import nbformat
import pytest
from grading_files import put_notebook

from autograder.fixtures import make_fixtures as fx
from autograder.grading.collect import collect
from autograder.grading.course import _chapters
from autograder.grading.report import (
    FORMULA_START,
    LMS_CSV,
    LMS_ID,
    NUMBER_COLUMNS,
    _write_csv,
    export_lms,
    spreadsheet_cell,
)
from autograder.run.notebooks import releases

REPO = Path(__file__).resolve().parents[2]
CH = "ch01_kf_recap"
OTHER = "ch05_ekf_update"

#: Files a student can put beside a notebook, named to run in a spreadsheet: (name, content).
HYPERLINK = '=HYPERLINK("evil.example?"&B2,"click me").ipynb'
PLUS = f"+SUM(1,1) {CH}.ipynb"
MINUS = "-2+3.ipynb"


def _read(path: Path) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def _dict_rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _formula_cells(path: Path) -> list[str]:
    """Every cell of a CSV (its header included) that a spreadsheet would read as a formula."""
    return [cell for row in _read(path) for cell in row if cell.startswith(FORMULA_START)]


# --- the rule ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    [
        HYPERLINK + " is not a valid notebook",
        "+SUM(1,1) ch01_kf_recap.ipynb",
        "-2+3.ipynb: no nbgrader cells",
        "@SUM(A1:A9)",
        "\t=1+1",
        "-0.5",  # a number, but in a text column it is text
    ],
)
def test_a_text_cell_that_starts_like_a_formula_gets_a_leading_quote(text):
    assert text[0] in FORMULA_START
    assert spreadsheet_cell(text) == "'" + text


def test_a_carriage_return_is_written_out_so_that_no_formula_follows_it():
    # a control character is written as \xNN in every cell (console.printable): "\r=1+1" is text
    assert "\r" in FORMULA_START
    assert spreadsheet_cell("\r=1+1") == "\\x0d=1+1"


@pytest.mark.parametrize(
    "text",
    [
        "",
        "graded",
        "alice",
        "ch01_kf_recap",
        f'file "{HYPERLINK}" is not a valid notebook',
        "ex2_kf_update_test: kf_update is wrong on 3 of 9 cases",
        "cell 16 (not a test) raised =HYPERLINK",
        "2024-05-01 10:00:00.123456",
        "'already quoted",
        "a = b",
    ],
)
def test_harmless_text_is_written_as_it_is(text):
    assert spreadsheet_cell(text) == text


@pytest.mark.parametrize("number", ["-0.5", "0.0", "7", "11.0", "-3", "1e+06", "2.5E-3", "1234567890"])
def test_a_number_in_a_number_column_is_written_as_it_is(number):
    assert spreadsheet_cell(number, number=True) == number


@pytest.mark.parametrize("text", ["=1+1", "-2+3", "-inf", "+7", "@A1", "-"])
def test_text_in_a_number_column_is_still_neutralised(text):
    assert spreadsheet_cell(text, number=True) == "'" + text


def test_values_that_are_not_text_are_written_as_csv_writes_them():
    assert spreadsheet_cell(None) == "" and spreadsheet_cell(12345, number=True) == "12345"
    assert spreadsheet_cell(-0.5, number=True) == "-0.5" and spreadsheet_cell(-0.5) == "'-0.5"


def test_the_writer_neutralises_text_columns_and_keeps_number_columns(tmp_path):
    fields = ["student_id", "score", "seed", "reason", "file"]
    row = {"student_id": "-bob", "score": "-0.5", "seed": 42, "reason": HYPERLINK, "file": "alice/x.ipynb"}
    _write_csv(tmp_path / "x.csv", fields, [row])
    (back,) = _dict_rows(tmp_path / "x.csv")
    assert back == {
        "student_id": "'-bob",
        "score": "-0.5",
        "seed": "42",
        "reason": "'" + HYPERLINK,
        "file": "alice/x.ipynb",
    }
    assert {"score", "seed", "raw_score", "max_score"} <= NUMBER_COLUMNS and "reason" not in NUMBER_COLUMNS


def test_the_lms_export_neutralises_ids_and_keeps_the_points(tmp_path):
    from nbgrader.api import Gradebook

    from autograder.grading.job import COURSE_ID
    from autograder.run.pipeline import ensure_alembic

    ensure_alembic()
    db = tmp_path / "gradebook.db"
    with Gradebook(f"sqlite:///{db}", COURSE_ID) as gb:  # ids as formgrader's gradebook may hold them
        gb.add_assignment(CH)
        gb.add_notebook(CH, CH)
        gb.add_grade_cell("ex1_test", CH, CH, max_score=7, cell_type="code")
        for student in ("=cmd|' /C calc'!A0", "@eve", "alice"):
            gb.add_student(student)
        gb.add_submission(CH, "alice")
        gb.find_grade("ex1_test", CH, CH, "alice").auto_score = 3
        gb.db.commit()
    rows = export_lms(db, tmp_path / LMS_CSV)
    assert [r[LMS_ID] for r in rows] == ["=cmd|' /C calc'!A0", "@eve", "alice"]  # the gradebook's ids
    written = _dict_rows(tmp_path / LMS_CSV)
    assert [(r["Student"], r[LMS_ID]) for r in written] == [
        ("'=cmd|' /C calc'!A0", "'=cmd|' /C calc'!A0"),
        ("'@eve", "'@eve"),
        ("alice", "alice"),
    ]
    assert [r[f"{CH} (7)"] for r in written] == ["0", "0", "3"]
    assert _formula_cells(tmp_path / LMS_CSV) == []


# --- the reasons --------------------------------------------------------------------------------------------


def _plant(folder: Path) -> None:
    """The three files of the red team's ``mallory_csv``: broken JSON, another chapter's cells under
    this chapter's name, a notebook without nbgrader cells."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / HYPERLINK).write_text('{"cells": [', encoding="utf-8")
    (folder / PLUS).write_text(nbformat.writes(releases(REPO)[OTHER]), encoding="utf-8")
    plain = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("1 + 1")])
    (folder / MINUS).write_text(nbformat.writes(plain), encoding="utf-8")


def test_reasons_that_quote_a_file_name_start_with_fixed_text(tmp_path):
    _plant(tmp_path / "mallory")
    subs, _ = collect(tmp_path, _chapters(REPO))
    reasons = {s.path.name: s.reason for s in subs}
    assert all(s.status == "rejected" for s in subs) and set(reasons) == {HYPERLINK, PLUS, MINUS}
    assert reasons[HYPERLINK].startswith(f'file "{HYPERLINK}" is not a valid notebook: its JSON is broken')
    assert reasons[PLUS] == (
        f'file "{PLUS}" is named after {CH} but holds the exercises of {OTHER} (a different assignment)'
    )
    assert reasons[MINUS] == f'file "{MINUS}": no nbgrader cells: was it copied into a new notebook?'


# --- a class graded end to end -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    """alice's correct notebook graded alone, and beside files and folders named like formulas: the red
    team's three files in mallory's folder, a folder ``-dash`` (its id starts with ``-``) holding a
    notebook without nbgrader cells named ``@x.ipynb``, and a loose ``=1+1.ipynb``. Only alice's
    notebook is graded in either batch."""
    from autograder.grading.batch import JobSettings, grade

    base = tmp_path_factory.mktemp("csv-safety")
    ch = fx.load_chapter(CH)
    for batch in ("alone", "class"):
        put_notebook(base / batch / "alice", CH, fx.correct(ch))
    _plant(base / "class" / "mallory")
    plain = nbformat.writes(nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("1 + 1")]))
    (base / "class" / "-dash").mkdir()
    (base / "class" / "-dash" / "@x.ipynb").write_text(plain, encoding="utf-8")
    (base / "class" / "=1+1.ipynb").write_text(plain, encoding="utf-8")
    for batch in ("alone", "class"):
        grade(
            base / batch, base / f"{batch}-out", settings=JobSettings(timeout=30), seed=5, log=lambda m: None
        )
    return base / "alone-out", base / "class-out"


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="bubblewrap is Linux-only")
def test_no_cell_of_the_batchs_csvs_starts_like_a_formula(graded):
    _, out = graded
    for name in ("report.csv", "grades.csv", LMS_CSV):
        assert _formula_cells(out / name) == [], name
    report = _dict_rows(out / "report.csv")
    by_file = {r["file"]: r for r in report}
    assert by_file[f"mallory/{HYPERLINK}"]["reason"].startswith(f'file "{HYPERLINK}" is not a valid notebook')
    assert by_file[f"mallory/{PLUS}"]["reason"].startswith(f'file "{PLUS}" is named after {CH}')
    assert by_file[f"mallory/{MINUS}"]["reason"].startswith(f'file "{MINUS}": no nbgrader cells')
    dash = by_file["'-dash/@x.ipynb"]
    assert dash["student_id"] == "'-dash" and dash["reason"].startswith('file "@x.ipynb": no nbgrader cells')
    assert by_file["'=1+1.ipynb"]["reason"] == "not in a student folder"
    assert {r["student_id"] for r in _dict_rows(out / "grades.csv")} == {"'-dash", "alice", "mallory"}
    assert {r[LMS_ID] for r in _dict_rows(out / LMS_CSV)} == {"'-dash", "alice", "mallory"}
    # report.json is no spreadsheet's input: it keeps the names as they are
    entries = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert {"-dash", "(none)"} <= {e["student"] for e in entries}
    assert "=1+1.ipynb" in {e["file"] for e in entries}


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="bubblewrap is Linux-only")
def test_the_honest_classmates_rows_are_those_of_a_batch_without_the_attacker(graded):
    alone, out = graded

    def alice(path: Path, key: str) -> list[dict]:
        rows = [r for r in _dict_rows(path) if r[key] == "alice"]
        return [{k: v for k, v in r.items() if k != "timestamp"} for r in rows]

    assert alice(out / "report.csv", "student_id") == alice(alone / "report.csv", "student_id")
    assert alice(out / "grades.csv", "student_id") == alice(alone / "grades.csv", "student_id")
    assert alice(out / LMS_CSV, LMS_ID) == alice(alone / LMS_CSV, LMS_ID)
    (row,) = alice(out / "report.csv", "student_id")
    assert (row["status"], float(row["score"]), float(row["max_score"])) == ("graded", 7.0, 7.0), row
