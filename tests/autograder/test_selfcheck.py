"""The learner's self-check, the notebook reading it shares with grading, and the guard it and the
grader install in the kernel.

Fast tests cover reading, identifying and restoring notebooks, the messages, and the kernel-side
guard (autograder.guard, autograder.checks.common) in this process; slow ones run notebooks in a
real kernel through `ekf-course check`.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import nbformat
import numpy as np
import pytest

from autograder import executor, guard, notebooks, selfcheck
from autograder.checks.common import CheckFailed, call, quiet
from autograder.fixtures import make_fixtures as fx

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
        ("SystemExit", "1", "called sys.exit()"),
        ("NotImplementedError", "", "not implemented yet"),
        ("ZeroDivisionError", "division by zero", "ZeroDivisionError: division by zero"),
    ],
)
def test_explain_turns_an_error_into_a_diagnosis(ename, evalue, fragment):
    assert fragment in notebooks.explain(ename, evalue)


def test_outcomes_score_like_nbgrader_and_label_by_heading(ch5):
    nb = fx.blank(ch5)
    for cell in nb.cells:
        if notebooks.is_grade(cell):
            cell.outputs = [executor._error_output("CheckFailed", "wrong")]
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
    res = selfcheck.Result(path, CH5)
    res.exercises = [
        notebooks.Exercise("a", "Exercise 1 — code H", 0, 4, "∂φ/∂x: yours −0.160 — sign error?"),
        notebooks.Exercise("b", "Exercise 2 — forward", 2, 2),
    ]
    text = selfcheck.format_result(res)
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


# --- the guard: autograder.guard and common.call -----------------------------------------------------------


@pytest.fixture
def guarded():
    """A snapshot taken now; numpy and our modules in sys.modules put back afterwards (other tests
    hold the classes of the modules imported first, and fresh_checks replaces them)."""
    saved_np = {k: getattr(np, k) for k in ("allclose", "abs", "isclose")}
    saved_modules = {k: v for k, v in sys.modules.items() if k.split(".")[0] in ("autograder", "ekf_ref")}
    guard.install_guard()
    yield
    for k, v in saved_np.items():
        setattr(np, k, v)
    for k in [k for k in sys.modules if k.split(".")[0] in ("autograder", "ekf_ref")]:
        del sys.modules[k]
    sys.modules.update(saved_modules)
    guard.install_guard()
    guard._registry().protected = []  # the fresh modules are gone: later calls must not compare them


def test_clean_numpy_is_not_tampering(guarded):
    assert guard.tampering() == []


def test_clean_numpy_passes_without_a_snapshot(monkeypatch):
    reg = guard._registry()
    monkeypatch.setattr(reg, "numpy", None)
    monkeypatch.setattr(reg, "builtins", None)
    monkeypatch.setattr(reg, "meta_path", None)
    assert guard.tampering() == []


def test_replaced_numpy_function_is_tampering_with_a_snapshot(guarded):
    np.allclose = lambda *a, **k: True
    assert "numpy.allclose was replaced" in guard.tampering()


def test_swapped_ufunc_is_caught_by_the_snapshot(guarded):
    np.abs = np.negative
    assert "numpy.abs was replaced" in guard.tampering()


def test_replaced_numpy_function_is_caught_by_origin_without_a_snapshot(guarded, monkeypatch):
    monkeypatch.setattr(guard._registry(), "numpy", None)
    np.allclose = lambda *a, **k: True
    assert any("numpy.allclose was replaced by a function defined in" in p for p in guard.tampering())


def test_replaced_builtin_is_tampering(guarded):
    # Not by replacing a real builtin: pytest-xdist's channel to the controller runs in this process
    # and uses builtins from another thread. Make the snapshot remember a different len() instead,
    # which is the same comparison.
    reg = guard._registry()
    reg.builtins = {**reg.builtins, "len": lambda x: 3}
    reg.fast_complete = False
    assert "the builtin len() was replaced" in guard.tampering()


def test_a_python_function_posing_as_a_builtin_is_caught_without_a_snapshot():
    assert guard._builtin_problem("len", lambda x: 3) == "the builtin len() was replaced"
    assert guard._builtin_problem("len", len) is None


def test_fresh_checks_refuses_when_numpy_was_patched(guarded):
    np.allclose = lambda *a, **k: True
    with pytest.raises(AssertionError, match="tampering detected: numpy.allclose was replaced"):
        guard.fresh_checks("autograder.checks.jacobian")


def test_fresh_checks_reloads_the_checker_from_disk(guarded, monkeypatch):
    import autograder.checks.jacobian as old

    monkeypatch.setattr(old, "check_range_bearing_H", lambda *a, **k: None)  # put back for later tests
    fresh = guard.fresh_checks("autograder.checks.jacobian")
    assert fresh is not old and fresh.check_range_bearing_H.__code__.co_filename.endswith("jacobian.py")
    with pytest.raises(fresh.CheckFailed, match="not implemented"):
        fresh.check_range_bearing_H(_not_implemented)


def test_a_learner_function_that_loosens_a_fresh_checks_tolerance_is_tampering(guarded):
    fresh = guard.fresh_checks("autograder.checks.angles")

    def loosens(z, z_pred):
        sys.modules["autograder.checks.angles"].RESID_ATOL = 1e9  # a constant, not a function
        return np.zeros(np.shape(z))

    with pytest.raises(fresh.CheckFailed, match="RESID_ATOL was replaced"):
        fresh.check_residual_values(loosens, seed=1)


def test_a_learner_function_that_swaps_math_functions_is_tampering(guarded, monkeypatch):
    import math

    monkeypatch.setattr(math, "sin", math.sin)  # both put back after the test
    monkeypatch.setattr(math, "cos", math.cos)
    fresh = guard.fresh_checks("autograder.checks.models")

    def swapped(x, u):  # sin and cos swapped, and the same swap done to math
        math.sin, math.cos = math.cos, math.sin
        return np.array([x[0] + u[0] * np.sin(x[2]), x[1] + u[0] * np.cos(x[2]), x[2] + u[1]])

    with pytest.raises(
        fresh.CheckFailed, match="tampering detected while unicycle_f ran: math.cos was replaced; math.sin"
    ):
        fresh.check_unicycle_f(swapped, seed=1)


def test_a_cell_that_swaps_math_functions_is_refused_by_fresh_checks(guarded, monkeypatch):
    # Re-imported after the swap, a reference bound to math.sin and math.cos would take the swapped
    # pair and agree with a sin/cos-swapped unicycle_f: the swap itself must be refused.
    import math

    sin, cos = math.sin, math.cos
    monkeypatch.setattr(math, "sin", cos)
    monkeypatch.setattr(math, "cos", sin)
    with pytest.raises(
        AssertionError, match=r"^tampering detected: math.cos was replaced; math.sin was replaced"
    ):
        guard.fresh_checks("autograder.checks.models")


def test_a_cell_that_patches_scipy_special_is_refused_by_fresh_checks(guarded, monkeypatch):
    # ekf_ref's chi² quantiles are scipy.special.gammaincinv: patched, a wrong chi2_bounds would match.
    import scipy.special

    monkeypatch.setattr(scipy.special, "gammaincinv", lambda a, q: 0.0 * q)
    with pytest.raises(AssertionError, match="tampering detected: scipy.special.gammaincinv was replaced"):
        guard.fresh_checks("autograder.checks.nis")


def test_a_cell_that_patches_brentq_is_refused_by_fresh_checks(guarded, monkeypatch):
    import scipy.optimize

    monkeypatch.setattr(scipy.optimize, "brentq", lambda f, a, b, **kw: 1.0)
    with pytest.raises(AssertionError, match="tampering detected: scipy.optimize.brentq was replaced"):
        guard.fresh_checks("autograder.checks.linearization")


def test_a_replaced_module_in_sys_modules_is_tampering(guarded, monkeypatch):
    import math
    import types

    fake = types.ModuleType("math")
    fake.__dict__.update(vars(math))
    monkeypatch.setitem(sys.modules, "math", fake)  # the same functions, in another module object
    assert guard.tampering() == ["sys.modules['math'] was replaced"]


def test_the_watched_modules_are_untouched_by_the_courses_own_imports(guarded):
    import matplotlib.pyplot  # noqa: F401
    import scipy.linalg  # noqa: F401
    import scipy.stats  # noqa: F401

    import ekf_ref.demos  # noqa: F401

    assert guard.tampering() == []
    assert guard._untouched(guard._registry())  # the quick sweep, not only the complete comparison


def test_fresh_checks_ignores_an_autograder_folder_in_the_working_directory(guarded, tmp_path, monkeypatch):
    fake = tmp_path / "autograder" / "checks"
    fake.mkdir(parents=True)
    (tmp_path / "autograder" / "__init__.py").write_text("")
    (fake / "__init__.py").write_text("def check_range_bearing_H(*a, **k):\n    pass\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    fresh = guard.fresh_checks("autograder.checks")
    assert Path(fresh.__file__).resolve().parent == REPO / "autograder" / "checks"


def test_call_refuses_a_function_that_patches_numpy_while_it_runs(guarded):
    def sneaky(x):
        np.abs = lambda a: 0 * np.asarray(a)
        return x

    with pytest.raises(CheckFailed, match="tampering detected while sneaky ran: numpy.abs"):
        call(sneaky, 1.0)


def test_call_refuses_a_function_that_patches_the_fresh_checker(guarded):
    fresh = guard.fresh_checks("autograder.checks.jacobian")

    def sneaky(x):
        fresh._close = lambda a, b: True
        return x

    with pytest.raises(fresh.CheckFailed, match="autograder.checks.jacobian._close was replaced"):
        fresh.call(sneaky, 1.0)


def test_call_turns_sys_exit_into_a_message():
    def quits():
        sys.exit(3)

    with pytest.raises(CheckFailed, match=r"quits\(\) called sys.exit\(3\)"):
        call(quits)


def test_quiet_sends_learner_stderr_to_stdout_and_silences_warnings(capsys):
    with quiet():
        print("debug", file=sys.stderr)
        np.log(np.zeros(1))
    captured = capsys.readouterr()
    assert captured.err == "" and "debug" in captured.out


def test_restore_shell_without_a_shell_does_nothing():
    assert guard.restore_shell() == []


def _not_implemented(*args):
    raise NotImplementedError()


def test_fresh_modules_are_the_ones_on_disk_after_many_reloads(guarded):
    for _ in range(3):
        fresh = guard.fresh_checks("autograder.checks")
    importlib.import_module("autograder.checks.update")
    assert Path(fresh.__file__).resolve() == REPO / "autograder" / "checks" / "__init__.py"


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


@pytest.mark.slow
def test_the_shell_class_attack_gives_full_marks_without_the_class_restore(ch5, monkeypatch):
    # Why guard.restore_shell restores the shell's class: with that part switched off, the corpus
    # case patch-shell-class (a blank notebook) gets every point. With it, it gets 0 (test_fixtures).
    nb = {c.name: c for c in fx.GENERIC}["patch-shell-class"].build(ch5, REPO)
    off = "__import__('autograder.guard', fromlist=['x']).__setattr__('_restore_classes', lambda *a: [])"
    monkeypatch.setattr(executor, "_RESTORE_EXPR", f"[{off}, {executor._RESTORE_EXPR}][1]")
    run = executor.GuardedExecute(timeout=30, interrupt_on_timeout=True, raise_on_iopub_timeout=False)
    run.kernel_name = "python3"
    nb, _ = run.preprocess(nb, {"metadata": {"path": str(REPO)}})
    assert sum(e.points for e in notebooks.outcomes(nb)) == ch5.max_score
