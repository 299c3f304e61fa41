"""The course's Validate hook: nbgrader's Validate dialog gets every exercise's points, passing ones too."""

from __future__ import annotations

import nbformat

from autograder.validate_hook import TITLE, points, points_entry, with_points


def _graded_cell(grade_id: str, top: float, failed: bool):
    cell = nbformat.v4.new_code_cell("check_x(x)")
    cell.metadata["nbgrader"] = {
        "grade": True,
        "solution": False,
        "locked": True,
        "grade_id": grade_id,
        "points": top,
        "schema_version": 3,
    }
    if failed:
        cell.outputs = [nbformat.v4.new_output("error", ename="CheckFailed", evalue="no", traceback=[])]
    return cell


def _executed():
    nb = nbformat.v4.new_notebook()
    answer = nbformat.v4.new_code_cell("def f(): ...")
    answer.metadata["nbgrader"] = {"grade": False, "solution": True, "grade_id": "ex1", "schema_version": 3}
    nb.cells = [
        answer,
        _graded_cell("ex1_range_bearing_H_test", 4, failed=False),
        _graded_cell("ex4_ekf_update_test", 3, failed=True),
    ]
    return nb


def test_points_lists_every_graded_exercise_passed_or_not():
    assert points(_executed()) == [("ex1_range_bearing_H", 4.0, 4.0), ("ex4_ekf_update", 0.0, 3.0)]


def test_the_entry_names_the_total_and_each_exercise_with_its_verdict():
    entry = points_entry(points(_executed()))
    assert entry["source"] == f"{TITLE}: 4 / 7"
    assert "ex1_range_bearing_H: 4 / 4 passed" in entry["raw_error"]
    assert "ex4_ekf_update: 0 / 3 failed" in entry["raw_error"]
    assert "<td>ex1_range_bearing_H</td><td>4 / 4</td><td>passed</td>" in entry["error"]


def test_the_points_come_first_and_nbgraders_failures_follow_unchanged():
    failure = {"source": "check_ekf_update(ekf_update)", "error": "CheckFailed: ... (angle-wrap bug)"}
    out = with_points({"failed": [failure]}, _executed())
    assert [e["source"] for e in out["failed"]] == [f"{TITLE}: 4 / 7", failure["source"]]
    assert out["failed"][1] is failure


def test_a_changed_locked_cell_keeps_nbgraders_message_alone():
    result = {"changed": [{"source": "x", "error": "..."}]}
    assert with_points(result, _executed()) is result
