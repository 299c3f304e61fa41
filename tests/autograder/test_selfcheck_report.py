"""The learner's report (issue 13 §2, §5, §6): the diagnosis is never cut, rows stream while the
notebook runs, and nbgrader's own Validate shows the same diagnosis whole.

Fast tests take real messages from the checks (a chapter-6 consistency failure, chapter 5's
Jacobian with its offsets reversed) and lay them out as ``ekf-course check`` does; slow ones run
``ekf-course check`` and ``nbgrader validate`` as processes.
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import learner_variants
import nbformat
import numpy as np
import pytest
from nbgrader.utils import determine_grade as nbgrader_determine_grade

from autograder import nbgrader_validate
from autograder.checks.common import CheckFailed
from autograder.checks.consistency import check_ekf_step_consistency
from autograder.checks.jacobian import check_range_bearing_H
from autograder.fixtures import make_fixtures as fx
from autograder.run import notebooks
from autograder.selfcheck.report import Report, Result, Streamer, _wrap, format_result, message_lines

REPO = Path(__file__).resolve().parents[2]
CH5 = "ch05_ekf_update"
BIN = Path(sys.executable).parent


def _failure(fn, *args, **kwargs) -> str:
    with pytest.raises(CheckFailed) as err:
        fn(*args, **kwargs)
    return str(err.value)


def _offsets_reversed_H(x, landmark):
    # dx, dy written robot minus landmark: all four position entries flipped (chapter 5's classic),
    # in the learner's own code (an answer built on ekf_ref.range_bearing_H is refused as such)
    dx, dy = x[0] - landmark[0], x[1] - landmark[1]
    q = dx**2 + dy**2
    r = np.sqrt(q)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / q, -dx / q, -1.0]])


#: chapter 6's ekf_step with R ten times too large in the update
_step_R10 = learner_variants.step("R_x10")


@pytest.fixture(scope="module")
def jacobian_message():
    return _failure(check_range_bearing_H, _offsets_reversed_H)


@pytest.fixture(scope="module")
def consistency_message():
    return _failure(check_ekf_step_consistency, _step_R10, show=False)


def _flat(text: str) -> str:
    """Words only: the report wraps lines, the assertions compare sentences."""
    return " ".join(text.split())


def _report(message: str, **kwargs) -> str:
    path = Path(__file__)
    result = Result(path, CH5)
    result.exercises = [notebooks.Exercise("ex", "Exercise 1 — code H", 0, 4, message)]
    return format_result(result, **kwargs)


# --- the diagnosis reaches the learner ---------------------------------------------------------------


def test_the_jacobian_summary_reaches_the_report(jacobian_message):
    summary = "all four position entries are flipped: dx and dy are landmark minus robot"
    assert summary in jacobian_message  # the check says it ...
    assert len(_wrap(jacobian_message, 94, "")) > 8  # ... below where 8 lines cut it
    assert summary in _flat(_report(jacobian_message))


def test_the_likely_cause_of_a_consistency_failure_reaches_the_report(consistency_message):
    cause = "R is 10 times too large"
    assert cause in consistency_message
    assert len(_wrap(consistency_message, 94, "")) > 8
    report = _report(consistency_message)
    assert cause in _flat(report)
    # the diagnosis (the first paragraph) is shown whole; the numbers after it are shown or folded
    # behind --verbose, and --verbose shows every line
    diagnosis, numbers = consistency_message.split("\n\n", 1)
    assert cause in diagnosis and _flat(diagnosis) in _flat(report)
    assert "NEES" in numbers and ("NEES" in report or "--verbose" in report)
    verbose = _flat(_report(consistency_message, verbose=True))
    for line in consistency_message.splitlines():
        assert _flat(line) in verbose, line


def test_the_first_paragraph_is_shown_whole_however_long():
    diagnosis = "\n".join(f"diagnosis line {i}: what is wrong and why" for i in range(20))
    table = "\n".join(f"  row {i}: 1.0 2.0 3.0" for i in range(30))
    lines = message_lines(f"{diagnosis}\n\n{table}", max_lines=5)
    text = "\n".join(lines)
    assert all(f"diagnosis line {i}:" in text for i in range(20))
    assert "row 0:" not in text
    assert (
        lines[-1].strip()
        == "[30 more lines of detail folded: `ekf-course check --verbose NOTEBOOK` shows them]"
    )


def test_a_long_block_after_the_diagnosis_folds_and_short_ones_stay():
    message = "A is wrong: the likely cause is B.\n\n" + "\n".join(f"  n{i} = {i}" for i in range(15))
    message += "\n\nfirst difference: step 3"
    lines = message_lines(message, max_lines=12)
    text = "\n".join(lines)
    assert "A is wrong: the likely cause is B." in text
    assert "n0 = 0" not in text and "[15 more lines of detail folded" in text
    assert "first difference: step 3" in text  # a short block after the folded one still fits
    verbose = "\n".join(message_lines(message, max_lines=12, verbose=True))
    assert all(f"n{i} = {i}" in verbose for i in range(15)) and "folded" not in verbose


def test_a_message_within_the_limit_is_shown_whole_with_its_blank_lines():
    message = "Wrong sign.\n\n  yours +1, expected -1"
    assert message_lines(message, indent="") == ["Wrong sign.", "", "  yours +1, expected -1"]


def test_max_lines_and_verbose_are_options_of_ekf_course_check():
    from ekf_course.cli import main

    with pytest.raises(SystemExit):
        main(["check", "--help"])
    # parsed, not only documented: a missing notebook is exit 2 with the options given
    assert main(["check", "/nonexistent/ch05_ekf_update.ipynb", "--verbose", "--max-lines", "3"]) == 2


# --- the grade, as nbgrader computes it, without importing nbgrader ----------------------------------


def _grade_cell(*outputs, cell_type="code"):
    meta = {"grade": True, "grade_id": "t", "locked": True, "points": 3, "solution": False}
    if cell_type == "code":
        cell = nbformat.v4.new_code_cell("check()", metadata={"nbgrader": meta})
        cell.outputs = [nbformat.from_dict(o) for o in outputs]
    else:
        cell = nbformat.v4.new_markdown_cell("text", metadata={"nbgrader": meta})
    return cell


def _result(text):
    return {
        "output_type": "execute_result",
        "execution_count": 1,
        "metadata": {},
        "data": {"text/plain": text},
    }


@pytest.mark.parametrize(
    "outputs",
    [
        [],
        [{"output_type": "stream", "name": "stdout", "text": "✓ fine\n"}],
        [{"output_type": "stream", "name": "stderr", "text": "warning\n"}],
        [{"output_type": "error", "ename": "CheckFailed", "evalue": "no", "traceback": []}],
        [{"output_type": "stream", "name": "stdout", "text": "x"}, _result("1.5")],
        [_result("hello")],
        [_result(["2"])],
        [_result(["1", "2"])],
        [_result("-1")],
        [_result("0")],
        [{"output_type": "display_data", "metadata": {}, "data": {"text/plain": "<Figure>"}}],
        [_result("1"), {"output_type": "error", "ename": "E", "evalue": "", "traceback": []}],
    ],
)
def test_determine_grade_is_nbgraders(outputs):
    cell = _grade_cell(*outputs)
    assert notebooks.determine_grade(cell) == nbgrader_determine_grade(cell)


def test_determine_grade_of_a_markdown_grade_cell_is_nbgraders():
    cell = _grade_cell(cell_type="markdown")
    assert notebooks.determine_grade(cell) == nbgrader_determine_grade(cell)


def test_the_self_check_does_not_import_nbgrader():
    code = (
        "import sys; from autograder import selfcheck; from autograder.run import executor; "
        "executor.SelfCheckExecute(timeout=1); "
        "print('nbgrader' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


# --- while the learner waits: the streamer, without a kernel -----------------------------------------


class _Tty(io.StringIO):
    def isatty(self):
        return True


def _two_exercise_notebook():
    nb = nbformat.v4.new_notebook()
    for i in (1, 2):
        nb.cells.append(nbformat.v4.new_markdown_cell(f"## Exercise {i} — part {i} (1 point)"))
        nb.cells.append(
            nbformat.v4.new_code_cell(
                "check()",
                metadata={
                    "nbgrader": {"grade": True, "grade_id": f"ex{i}_test", "locked": True, "points": 1}
                },
            )
        )
    nb.cells.insert(2, nbformat.v4.new_code_cell("# the long one\nrun_localizer(scenario)"))
    return nb


def _run_fake(stream, tty, hold: float):
    """Cells 'run' as the executor would tell them: ex1's test (cell 2) passes, cell 3 takes ``hold``
    seconds, ex2's test (cell 5) fails; what the stream holds after each code cell, by index."""
    nb = _two_exercise_notebook()
    report = Report(label_width=20)
    streamer = Streamer(nb, report, timeout=60, stream=stream, tty=tty, after=0.3)
    seen = {}
    with streamer:
        for index, cell in enumerate(nb.cells):
            if cell.cell_type != "code":
                continue
            streamer.cell_started(index, cell)
            if index == 2:
                time.sleep(hold)
            elif index == 4:
                cell.outputs = [
                    nbformat.v4.new_output("error", ename="CheckFailed", evalue="wrong", traceback=[])
                ]
            streamer.cell_done(index, cell)
            seen[index] = stream.getvalue()
    return seen


def test_rows_stream_as_tests_end_and_a_pipe_gets_plain_progress_lines():
    stream = io.StringIO()
    seen = _run_fake(stream, tty=False, hold=1.0)
    assert "Exercise 1 — part 1" in seen[1] and "Exercise 2" not in seen[2]
    progress = [line for line in seen[2].splitlines() if "still running" in line]
    pattern = r"  … still running cell 3 \(run_localizer\(scenario\)\) \(\d s; the timeout stops it at 60 s\)"
    assert progress and all(re.fullmatch(pattern, line) for line in progress), progress
    assert "\r" not in stream.getvalue()
    assert "Exercise 2 — part 2" in seen[4] and "FAIL" in seen[4] and "wrong" in seen[4]


def test_a_terminal_gets_one_progress_line_rewritten_and_erased_before_the_next_row():
    stream = _Tty()
    seen = _run_fake(stream, tty=True, hold=2.6)
    during = seen[2][len(seen[1]) :]
    assert during.count("\r  … still running cell 3") >= 2 and "\n" not in during  # in place, each second
    assert during.endswith("\r\x1b[K")  # erased as soon as the cell ended
    after = seen[4][len(seen[2]) :]
    assert after.startswith("  Exercise 2 — part 2")


def test_a_fast_cell_gets_no_progress_line():
    stream = io.StringIO()
    _run_fake(stream, tty=False, hold=0.0)
    assert "still running" not in stream.getvalue()


# --- nbgrader's own Validate ---------------------------------------------------------------------------


def test_wrap_message_keeps_every_line_within_the_validators_cut(jacobian_message, consistency_message):
    for message in (jacobian_message, consistency_message):
        lines = nbgrader_validate.wrap_message("CheckFailed: " + message)
        # nbgrader indents by 4 and cuts a line longer than width - 3 = 87 characters
        assert all(len("    " + line) <= 87 for line in lines), [line for line in lines if len(line) > 83]
        assert _flat(" ".join(lines)) == _flat("CheckFailed: " + message)


class _Shell:
    """The two things the handler uses of IPython's shell."""

    def __init__(self):
        self.shown = []

        class _TB:
            @staticmethod
            def structured_traceback(etype, value, tb, tb_offset=None):
                return ["Traceback (most recent call last):", f"{etype.__name__}: {value}"]

        self.InteractiveTB = _TB()

    def _showtraceback(self, etype, value, stb):
        self.shown.append((etype, str(value), stb))


def test_the_validate_handler_shows_a_check_failure_wrapped_and_other_assertions_as_usual(jacobian_message):
    shell = _Shell()
    nbgrader_validate._handler(shell, CheckFailed, CheckFailed(jacobian_message), None)
    etype, value, stb = shell.shown[0]
    assert etype is CheckFailed and value == jacobian_message  # the error itself unchanged
    assert stb[0].startswith("\x1b[0;31mCheckFailed\x1b[0m: range_bearing_H is wrong")
    assert "all four position entries are flipped" in _flat(" ".join(stb))
    nbgrader_validate._handler(shell, AssertionError, AssertionError("my own assert"), None)
    assert shell.shown[1][2] == ["Traceback (most recent call last):", "AssertionError: my own assert"]


def test_the_handler_is_installed_only_while_nbgrader_validates(monkeypatch):
    monkeypatch.delenv("NBGRADER_VALIDATING", raising=False)
    assert nbgrader_validate.install() is False
    monkeypatch.setenv("NBGRADER_VALIDATING", "1")
    assert nbgrader_validate.install() is False  # and not outside IPython either


def test_the_course_config_keeps_validate_going_and_names_the_hanging_cell():
    from traitlets.config import Config

    from autograder.run.pipeline import configure

    cfg = configure(Config(), sandbox=False, timeout=60)
    assert cfg.Execute.raise_on_iopub_timeout is False
    tb = cfg.Validator.Execute.error_on_timeout["traceback"]
    assert "an earlier one still running" in _flat(" ".join(tb))
    assert all(len("    " + re.sub(r"\x1b\[[0-9;]*m", "", line)) <= 87 for line in tb)


# --- as processes -------------------------------------------------------------------------------------


def _env():
    return {**os.environ, "PATH": str(BIN) + os.pathsep + os.environ.get("PATH", "")}


@pytest.mark.slow
def test_ekf_course_check_streams_the_first_row_before_a_slow_cell_ends(tmp_path):
    ch = fx.load_chapter(CH5)
    nb = fx.correct(ch)
    first_test = next(i for i, c in enumerate(nb.cells) if notebooks.is_grade(c))
    nb.cells.insert(first_test + 1, nbformat.v4.new_code_cell("import time\ntime.sleep(8)"))
    path = tmp_path / f"{CH5}.ipynb"
    nbformat.write(nb, path)
    proc = subprocess.Popen(
        [str(BIN / "ekf-course"), "check", path.name],
        cwd=tmp_path,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        bufsize=1,
    )
    stamped = []

    def read():
        for line in proc.stdout:
            stamped.append((time.monotonic(), line.rstrip("\n")))

    reader = threading.Thread(target=read)
    reader.start()
    assert proc.wait(timeout=300) == 0
    reader.join()

    def when(pattern):
        return next(t for t, line in stamped if re.search(pattern, line))

    first, progress, second = (
        when(r"Exercise 1 .* pass"),
        when(r"still running cell \d+ \(import time\)"),
        when(r"Exercise 2 .* pass"),
    )
    assert first < progress < second
    assert second - first > 5  # the first row was printed while the 8 s cell was running
    assert not any("\r" in line for _, line in stamped)  # a pipe: plain lines


FLIPPED = "all four position entries are flipped: dx and dy are landmark minus robot"


def _validate(path, cwd, *args):
    return subprocess.run(
        [str(BIN / "nbgrader"), "validate", str(path), *args],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )


def _error_section(out: str) -> list[str]:
    return out.split("The error was:", 1)[1].splitlines()


@pytest.mark.slow
@pytest.mark.parametrize("config", ["the student's (none)", "the course's"])
def test_nbgrader_validate_shows_the_whole_diagnosis(tmp_path, config):
    ch = fx.load_chapter(CH5)
    case = {c.name: c for c in fx.CHAPTER_CASES[CH5]}["offsets-reversed"]
    path = tmp_path / f"{CH5}.ipynb"
    nbformat.write(case.build(ch, REPO), path)
    proc = _validate(path, REPO if config == "the course's" else tmp_path)
    assert proc.returncode == 0  # nbgrader's: validate exits 0 when a test fails (README says so)
    assert "VALIDATION FAILED ON 1 CELL(S)" in proc.stdout, proc.stdout + proc.stderr
    error = _error_section(proc.stdout)
    assert error[2].startswith("    CheckFailed: range_bearing_H is wrong in 4 of 6 entries")
    assert not any(line.endswith("...") for line in error), "a line of the diagnosis was cut"
    assert FLIPPED in _flat(" ".join(error))


@pytest.mark.slow
def test_nbgrader_validate_with_the_course_config_survives_a_kernel_that_ignores_interrupts(tmp_path):
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells.append(
        nbformat.v4.new_code_cell(
            "import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nwhile True:\n    time.sleep(0.1)"
        )
    )
    test = nbformat.v4.new_code_cell("assert True")
    test.metadata["nbgrader"] = {
        "grade": True, "grade_id": "t", "locked": True, "points": 1, "schema_version": 3,
        "solution": False, "task": False,
    }  # fmt: skip
    nb.cells.append(test)
    path = tmp_path / "hangs.ipynb"
    nbformat.write(nb, path)
    proc = _validate(path, REPO, "--Execute.timeout=3")
    assert "fatal error" not in proc.stderr, proc.stderr[-2000:]
    assert proc.returncode == 0 and "VALIDATION FAILED ON 1 CELL(S)" in proc.stdout
    assert "an earlier one still running" in _flat(proc.stdout)


def test_a_message_is_wrapped_without_breaking_a_vector_or_a_line_of_code_it_quotes():
    from autograder.console import wrap
    from autograder.nbgrader_validate import wrap_message

    text = (
        "∂φ/∂y: yours −0.160, finite difference +0.160 at pose [2.000, 1.000, 0.300], landmark "
        "[5.00, 5.00] — sign error? A long line of prose after the numbers, raised at `F = F_jac(u, x)` "
        "(line 2), broken where it must"
    )
    for width in range(30, 100, 7):
        lines = wrap(text, width)
        assert " ".join(line.strip() for line in lines) == text
        for line in lines:
            assert line.count("[") == line.count("]"), (width, lines)  # no vector split in two
            assert line.count("`") % 2 == 0, (width, lines)  # nor a quoted line of code
            assert len(line) <= width or "[" in line, (width, line)
        assert lines[1:] == [] or all(line.startswith("  ") for line in lines[1:])
        assert wrap_message(text, width) == lines
    assert wrap("a\n\n  b c", 3) == ["a", "", "  b", "    c"]  # blank lines kept, indent carried
    assert wrap("a\n", 10) == ["a"] and wrap("", 10) == [""]  # a final newline ends the line
    assert wrap("x = '\x0c'", 20) == ["x = '\\x0c'"]  # a form feed is shown, not a line end
