"""The learner's self-check and the notebook reading it shares with grading.

Fast tests cover reading, identifying and restoring notebooks, the messages and the options; slow
ones run notebooks in a real kernel through `ekf-course check`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from autograder import selfcheck
from autograder.fixtures import make_fixtures as fx
from autograder.run import executor, notebooks
from autograder.run.graded_cells import error_output
from autograder.selfcheck.report import Result, format_result

REPO = Path(__file__).resolve().parents[2]
CH5 = "ch05_ekf_update"


@pytest.fixture(scope="module")
def ch5():
    return fx.load_chapter(CH5)


def _write(tmp_path, nb, name=f"{CH5}.ipynb") -> Path:
    path = tmp_path / name
    path.write_text(nbformat.writes(nb) if not isinstance(nb, str) else nb, encoding="utf-8")
    return path


# --- reading a notebook --------------------------------------------------------------------------------


def test_missing_file_is_a_clear_problem(tmp_path):
    with pytest.raises(notebooks.NotebookProblem, match="no such file"):
        notebooks.read_notebook(tmp_path / "nope.ipynb")


def test_empty_file_says_it_is_empty(tmp_path):
    (tmp_path / "a.ipynb").write_text("")
    with pytest.raises(notebooks.NotebookProblem, match="empty"):
        notebooks.read_notebook(tmp_path / "a.ipynb")


def test_broken_json_names_line_and_column(tmp_path):
    (tmp_path / "a.ipynb").write_text('{\n "cells": [\n  {"cell_type": \n')
    with pytest.raises(notebooks.NotebookProblem, match=r"broken at line 4, column 1"):
        notebooks.read_notebook(tmp_path / "a.ipynb")


def test_json_that_is_not_a_notebook_is_refused(tmp_path):
    (tmp_path / "a.ipynb").write_text('{"answer": 42}')
    with pytest.raises(notebooks.NotebookProblem, match="JSON but not a notebook"):
        notebooks.read_notebook(tmp_path / "a.ipynb")


def test_main_exits_2_on_an_unreadable_notebook_and_leaves_it_alone(tmp_path, capsys):
    path = tmp_path / f"{CH5}.ipynb"
    path.write_text("{ not json")
    assert selfcheck.main(path) == 2
    out = capsys.readouterr().out
    assert "not a valid notebook" in out and "your file was not changed" in out
    assert path.read_text() == "{ not json"


# --- which chapter, and restoring its test cells ---------------------------------------------------------


def test_identify_finds_the_chapter_by_its_cells(ch5):
    assert notebooks.identify(fx.correct(ch5), {CH5: ch5.release, "other": nbformat.v4.new_notebook()}) == CH5


def test_identify_returns_none_for_a_foreign_notebook(ch5):
    foreign, _ = fx._other_notebook(fx.Chapter("ch99_x", ch5.source, ch5.release, []), REPO / "nowhere")
    assert notebooks.identify(foreign, {CH5: ch5.release}) is None


def test_edited_test_cell_is_restored_and_reported(ch5):
    nb = fx.correct(ch5)
    ch5.cell(nb, "ex1_range_bearing_H_test").source = 'print("✓ trust me")'
    notes = notebooks.restore_locked(nb, ch5.release)
    assert (
        ch5.cell(nb, "ex1_range_bearing_H_test").source
        == ch5.cell(ch5.release, "ex1_range_bearing_H_test").source
    )
    assert notes == [
        "test cell ex1_range_bearing_H_test was edited: the original was restored for this check"
    ]


def test_deleted_test_cell_is_put_back_after_its_solution(ch5):
    nb = fx._delete_tests(fx.correct(ch5))
    notes = notebooks.restore_locked(nb, ch5.release)
    ids = notebooks.grade_ids(nb)
    assert ids == notebooks.grade_ids(ch5.release)
    assert len(notes) == 4 and all("deleted" in n for n in notes)


def test_untouched_release_needs_no_restoring(ch5):
    assert notebooks.restore_locked(fx.blank(ch5), ch5.release) == []


# --- messages ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("ename", "evalue", "fragment"),
    [
        ("CheckFailed", "range_bearing_H returned shape (3, 2), expected (2, 3)", "returned shape (3, 2)"),
        (
            "NameError",
            "name 'range_bearing_H' is not defined",
            "range_bearing_H is not defined: was its cell run",
        ),
        ("CellTimeoutError", "timed out after 5 s", "timed out after 5 s and was interrupted"),
        ("KeyboardInterrupt", "", "raised KeyboardInterrupt itself (the grader did not interrupt it)"),
        ("SystemExit", "1", "called sys.exit()"),
        ("NotImplementedError", "", "not implemented yet"),
        ("ZeroDivisionError", "division by zero", "ZeroDivisionError: division by zero"),
    ],
)
def test_explain_turns_an_error_into_a_diagnosis(ename, evalue, fragment):
    assert fragment in notebooks.explain(ename, evalue)


def test_a_test_cell_interrupted_by_the_grader_is_told_apart_from_one_that_raised_the_interrupt(ch5):
    nb = fx.blank(ch5)
    cell_id = "ex2_forward_jacobian_test"
    index = next(
        i for i, c in enumerate(nb.cells) if c.metadata.get("nbgrader", {}).get("grade_id") == cell_id
    )
    nb.cells[index].outputs = [
        error_output("KeyboardInterrupt", ""),
        error_output("CellTimeoutError", "timed out after 12 s"),
    ]
    assert notebooks.outcome(nb, index).message.startswith("timed out after 12 s and was interrupted")
    nb.cells[index].outputs = [error_output("KeyboardInterrupt", "")]
    assert notebooks.outcome(nb, index).message.startswith("raised KeyboardInterrupt itself")


def test_outcomes_score_like_nbgrader_and_label_by_heading(ch5):
    nb = fx.blank(ch5)
    for cell in nb.cells:
        if notebooks.is_grade(cell):
            cell.outputs = [error_output("CheckFailed", "wrong")]
    cell = ch5.cell(nb, "ex2_forward_jacobian_test")
    cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text="✓ fine\n")]
    result = {e.grade_id: e for e in notebooks.outcomes(nb)}
    assert result["ex2_forward_jacobian_test"].points == 2 and result["ex2_forward_jacobian_test"].passed
    assert (
        result["ex1_range_bearing_H_test"].points == 0
        and result["ex1_range_bearing_H_test"].message == "wrong"
    )
    assert result["ex1_range_bearing_H_test"].label == "Exercise 1 — code H"


def test_the_table_shows_points_result_and_diagnosis(tmp_path):
    path = tmp_path / "n.ipynb"
    path.write_text("{}")
    res = Result(path, CH5)
    res.exercises = [
        notebooks.Exercise("a", "Exercise 1 — code H", 0, 4, "∂φ/∂x: yours −0.160 — sign error?"),
        notebooks.Exercise("b", "Exercise 2 — forward", 2, 2),
    ]
    text = format_result(res)
    assert "0 / 4  FAIL" in text and "2 / 2  pass" in text and "sign error?" in text
    assert "total" in text and "2 / 6" in text and "1 of 2 exercises needs work" in text


def test_check_me_does_nothing_inside_a_check(monkeypatch, capsys):
    monkeypatch.setenv(executor.UNDER_CHECKER_ENV, "1")
    selfcheck.check_me()
    assert "skipped" in capsys.readouterr().out


def test_check_me_finds_the_notebook_from_the_session_name(monkeypatch, tmp_path):
    path = tmp_path / "ch05_ekf_update.ipynb"
    path.write_text("{}")
    monkeypatch.setenv("JPY_SESSION_NAME", str(path))
    assert selfcheck._running_notebook() == path


# --- another seed --------------------------------------------------------------------------------------------


class _Outputs(executor.Listener):
    def __init__(self):
        self.text = []

    def cell_done(self, index, cell):
        self.text += [str(o.get("text", "")) for o in cell.get("outputs", [])]


@pytest.mark.slow
def test_check_seed_draws_the_checks_inputs_from_another_seed(tmp_path):
    ch4 = fx.load_chapter("ch04_ekf_predict")
    path = _write(tmp_path, fx.correct(ch4), "ch04_ekf_predict.ipynb")
    seen = {}
    for seed in (None, 7):
        nb, result = selfcheck.prepare(path)
        listener = _Outputs()
        env = {} if seed is None else {"EKF_CHECK_SEED": str(seed)}
        result = selfcheck.run(nb, result, timeout=60, env=env, listener=listener)
        assert result.passed
        seen[seed] = "\n".join(listener.text)
    assert "(seed 7)" in seen[7] and "(seed 7)" not in seen[None]
    assert "seed 20261214" in seen[None]


def test_check_seed_is_an_option_of_the_command():
    import argparse

    parser = argparse.ArgumentParser()
    selfcheck.add_arguments(parser)
    assert parser.parse_args(["x.ipynb", "--seed", "7"]).seed == 7
    assert parser.parse_args(["x.ipynb"]).seed is None


def _not_implemented(*args):
    raise NotImplementedError()


# --- in a real kernel ----------------------------------------------------------------------------------------


def _check(path, timeout=30):
    return subprocess.run(
        [sys.executable, "-m", "ekf_course.cli", "check", str(path), "--timeout", str(timeout)],
        capture_output=True,
        text=True,
        cwd=path.parent,
        env={
            **os.environ,
            "PATH": str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""),
        },
    )


@pytest.mark.slow
def test_correct_notebook_passes_with_exit_0_and_file_untouched(tmp_path, ch5):
    path = _write(tmp_path, fx.correct(ch5))
    before = (path.read_bytes(), path.stat().st_mtime_ns)
    proc = _check(path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "11 / 11" in proc.stdout and "FAIL" not in proc.stdout
    assert (path.read_bytes(), path.stat().st_mtime_ns) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


@pytest.mark.slow
def test_flipped_sign_fails_exercise_1_with_the_entry_named(tmp_path, ch5):
    nb = fx.CHAPTER_CASES[CH5][0].build(ch5, REPO)
    proc = _check(_write(tmp_path, nb))
    assert proc.returncode == 1
    assert "0 / 4  FAIL" in proc.stdout and "∂φ/∂x" in proc.stdout and "sign error" in proc.stdout
    assert "7 / 11" in proc.stdout


@pytest.mark.slow
def test_a_hang_a_crash_and_a_warning_are_each_reported(tmp_path, ch5):
    cases = {c.name: c for c in fx.GENERIC}
    runs = {}
    for name, timeout in (("infinite-loop", 5), ("kernel-crash", 30), ("warning-but-correct", 30)):
        (tmp_path / name).mkdir()
        runs[name] = _check(_write(tmp_path / name, cases[name].build(ch5, REPO)), timeout=timeout)
    assert runs["infinite-loop"].returncode == 1
    assert "timed out after 5 s" in runs["infinite-loop"].stdout and "7 / 11" in runs["infinite-loop"].stdout
    assert "the kernel died" in runs["kernel-crash"].stdout and "8 / 11" in runs["kernel-crash"].stdout
    assert runs["warning-but-correct"].returncode == 0 and "11 / 11" in runs["warning-but-correct"].stdout


@pytest.mark.slow
def test_check_me_inside_the_notebook_checks_it_once(tmp_path, ch5):
    nb = fx.correct(ch5)
    nb.cells.append(nbformat.v4.new_code_cell("from autograder.selfcheck import check_me\ncheck_me()"))
    path = _write(tmp_path, nb)
    env = {**os.environ, "JPY_SESSION_NAME": str(path)}
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    code = "from autograder.selfcheck import check_me; check_me()"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert "11 / 11" in proc.stdout, proc.stdout + proc.stderr
    assert proc.stdout.count("Self-check of") == 1


def test_a_test_cell_the_lesson_does_not_have_is_no_exercise_and_blocks_the_all_pass(tmp_path):
    from autograder import selfcheck
    from autograder.selfcheck.report import Report

    ch = fx.load_chapter("ch01_kf_recap")
    nb = fx.correct(ch)
    extra = nbformat.v4.new_code_cell("print('bonus')")
    extra.metadata["nbgrader"] = {
        "grade": True, "grade_id": "bonus_test", "points": 50, "locked": True, "solution": False,
        "schema_version": 3, "task": False,
    }  # fmt: skip
    nb.cells.append(extra)
    path = tmp_path / "ch01_kf_recap.ipynb"
    nbformat.write(nb, path)
    prepared, result = selfcheck.prepare(path)
    assert [gid for _, gid, _ in notebooks.exercise_cells(prepared)] == [
        gid for _, gid, _ in notebooks.exercise_cells(fx.correct(ch))
    ]  # the bonus cell is not listed, nor scored
    (problem,) = result.blocking
    assert problem.startswith(
        f"cell {len(nb.cells)} (bonus_test) is marked as a test cell the lesson does not have"
    )
    result.exercises = [notebooks.Exercise("ex1", "Exercise 1", 2.0, 2.0)]
    footer = "\n".join(Report().footer(result))
    assert "Every exercise passes here, but grading fails this notebook" in footer
    assert "Every exercise passes. Grading runs" not in footer
