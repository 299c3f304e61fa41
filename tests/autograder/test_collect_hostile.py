"""What the batch reads in its own process before any job starts, from files a student controls:
the shape of the ``nbgrader`` metadata, and the flags (the patterns, the aliases, the parser). A
student's file there is that student's problem only: it is rejected with a reason or graded with a
flag, and never stops the class's batch (autograder/fixtures/attacks.py has them as attacks too,
graded through the command in test_batch_robustness.py).

A few tests put a ceiling of seconds on work that took minutes to hours before (a backtracking
pattern, a fixpoint over a chain of aliases): the ceilings are 100 times what the work takes now,
so they are no benchmark; they fail only if the work is quadratic again.
"""

from __future__ import annotations

import json
import re
import signal
from contextlib import contextmanager
from pathlib import Path

import nbformat
import pytest

from autograder.errors import NotebookProblem
from autograder.fixtures import attacks, reader_attacks
from autograder.fixtures import make_fixtures as fx
from autograder.grading import collect as collecting
from autograder.grading.course import _chapters
from autograder.run import flags as flagging
from autograder.run.notebooks import read_notebook

REPO = Path(__file__).resolve().parents[2]
CH = "ch01_kf_recap"


@pytest.fixture(scope="module")
def ch():
    return fx.load_chapter(CH)


@contextmanager
def at_most(seconds: int):
    """Fail the test if the block takes longer than ``seconds`` (the alarm interrupts it)."""

    def stop(signum, frame):
        raise AssertionError(f"took more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, stop)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _code_notebook(*sources: str):
    return nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(s) for s in sources])


# --- the nbgrader metadata's shape -----------------------------------------------------------------


def _first_graded(nb):
    return next(c for c in nb.cells if c.metadata.get("nbgrader", {}).get("grade_id"))


def _points_cell(nb):
    return next(c for c in nb.cells if "points" in c.metadata.get("nbgrader", {}))


BROKEN = {
    "text": (
        lambda nb: nb.cells[0].metadata.update(nbgrader="x"),
        "cell 1: text where nbgrader writes an object",
    ),
    "list": (
        lambda nb: nb.cells[0].metadata.update(nbgrader=[1]),
        "cell 1: a list where nbgrader writes an object",
    ),
    "null": (
        lambda nb: nb.cells[0].metadata.update(nbgrader=None),
        "cell 1: null where nbgrader writes an object",
    ),
    "grade_id list": (
        lambda nb: _first_graded(nb).metadata.nbgrader.update(grade_id=["ex1"]),
        "its grade_id is a list, expected text",
    ),
    "grade_id number": (
        lambda nb: _first_graded(nb).metadata.nbgrader.update(grade_id=7),
        "its grade_id is 7, expected text",
    ),
    "points text": (
        lambda nb: _points_cell(nb).metadata.nbgrader.update(points="lots"),
        "its points is text, expected a number of points, 0 or more",
    ),
    "points negative": (
        lambda nb: _points_cell(nb).metadata.nbgrader.update(points=-3),
        "its points is -3, expected a number of points",
    ),
    "points true": (
        lambda nb: _points_cell(nb).metadata.nbgrader.update(points=True),
        "its points is true/false, expected a number",
    ),
    "locked text": (
        lambda nb: _first_graded(nb).metadata.nbgrader.update(locked="yes"),
        "its locked is text, expected true/false",
    ),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_nbgrader_metadata_is_a_problem_of_that_file_named_by_cell_and_key(ch, case):
    break_it, message = BROKEN[case]
    nb = fx.correct(ch)
    break_it(nb)
    raw = json.dumps(nb).encode()
    with pytest.raises(NotebookProblem, match=re.escape(message)) as problem:
        read_notebook(Path(f"{CH}.ipynb"), data=raw)
    assert str(problem.value).startswith(f'file "{CH}.ipynb" has broken nbgrader data in cell ')
    assert "fresh download of the lesson" in str(problem.value)


def test_the_course_s_own_notebooks_have_the_metadata_nbgrader_writes():
    for folder in ("solutions", "lessons"):
        for path in sorted((REPO / folder).glob("ch*/ch*.ipynb")):
            read_notebook(path)  # raises on a shape the check refuses


def test_collect_rejects_only_the_student_with_broken_metadata(tmp_path, ch):
    subs = tmp_path / "subs"
    attacks._write(subs / "alice" / f"{CH}.ipynb", fx.correct(ch))
    attacks.plant("nbgrader-metadata-text", subs / "mallory", ch, attacks.Targets())
    attacks.plant("grade-id-list", subs / "trudy", ch, attacks.Targets())
    found, _ = collecting.collect(subs, _chapters(REPO))
    by = {s.student: s for s in found}
    assert by["alice"].status == "pending" and by["alice"].assignment == CH
    for name in ("mallory", "trudy"):
        assert by[name].status == "rejected"
        assert (
            attacks.FOLDER_REASONS["nbgrader-metadata-text" if name == "mallory" else "grade-id-list"]
            in by[name].reason
        )


def test_any_error_while_one_notebook_is_matched_rejects_that_notebook_only(tmp_path, ch, monkeypatch):
    subs = tmp_path / "subs"
    for name in ("alice", "bob"):
        attacks._write(subs / name / f"{CH}.ipynb", fx.correct(ch))
    real = collecting.identify

    def identify(nb, known):
        if nb.metadata.get("who") == "bob":
            raise KeyError("a grader bug")
        return real(nb, known)

    bob = fx.correct(ch)
    bob.metadata["who"] = "bob"
    attacks._write(subs / "bob" / f"{CH}.ipynb", bob)
    monkeypatch.setattr(collecting, "identify", identify)
    found, _ = collecting.collect(subs, _chapters(REPO))
    by = {s.student: s for s in found}
    assert by["alice"].status == "pending"
    assert by["bob"].status == "rejected"
    assert by["bob"].reason.startswith(
        f"the grader could not read file \"{CH}.ipynb\" (KeyError: 'a grader bug')"
    )


# --- flags: linear time, no parser error out of them ----------------------------------------------------


def test_a_line_the_parser_cannot_nest_has_no_tree_and_its_lines_are_still_read():
    assert flagging._parse(reader_attacks.DEEP_EXPRESSION) is None  # RecursionError inside CPython's parser
    found = flagging.flags(_code_notebook(reader_attacks.DEEP_EXPRESSION + "\nimport os; os.environ['X']"))
    assert any("reads the environment" in f for f in found), found


def test_a_megabyte_line_of_open_is_read_in_one_pass():
    with at_most(20):  # about 30 min with the backtracking pattern (2.8 s for 8,000, quadratic); 0.05 s now
        found = flagging.flags(_code_notebook(reader_attacks.OPEN_FLOOD, reader_attacks.OPEN_FLOOD + " 'w'"))
    writes = [f for f in found if "writes files" in f]
    assert len(writes) == 1 and writes[0].startswith("cell 2 writes files or runs programs: _x = 0  # open(")
    assert f"cell 1 {flagging.TOO_LONG_TO_PARSE}: 1,000,010 characters" in found


@pytest.mark.parametrize(
    "unit", ["np.", "autograder.", "numpy.a", "checks.x", "open (", "type ( get_ipython ("]
)
def test_no_pattern_backtracks_on_a_repeated_fragment(unit):
    line = unit * (400_000 // len(unit))
    with at_most(20):  # 91 s for 220 kB of "autograder." with the old pattern; milliseconds now
        for pattern, _ in flagging.FLAG_PATTERNS:
            pattern.search(line)


def test_a_long_chain_of_aliases_is_followed_to_its_end_in_one_walk():
    with at_most(20):  # 18 s for this chain when each pass over the code found one more name
        found = flagging.flags(_code_notebook(reader_attacks.ALIAS_CHAIN))
    assert found == [
        f"cell 1 {flagging.ALIAS_PATCH}: _a{reader_attacks.ALIAS_CHAIN_LENGTH}.patched = None"
    ], found


#: The patterns the dotted-assignment matcher replaced, as the oracle on ordinary lines.
OLD_NUMPY = re.compile(r"\b(np|numpy)(\.\w+)+\s*=[^=]")
OLD_CHECKER = re.compile(r"\b(autograder|checks|ekf_ref|_fresh)(\.\w+)+\s*=[^=]")
ORDINARY_LINES = [
    "np.linalg.solve = my_solve",
    "numpy.random.seed=1",
    "np.x == 1",
    "y = np.linalg.solve(A, b)",
    "foo.np.x = 2",
    "f().np.x = 2",
    "a.b = np.c = 3",
    "np.a += 1",
    "np.x[0] = 1",
    "mynp.x = 1",
    "npx.y = 1",
    "autograder.checks.kit.check = None",
    "checks.x=1 ",
    "ekf_ref.wrap_angle = lambda a: a",
    "x = ekf_ref.wrap_angle(a)",
    "_fresh.thing = 3",
    "if np.all(x) == y: pass",
    "d = {'np.x': 1}",
]


@pytest.mark.parametrize("line", ORDINARY_LINES)
def test_the_one_pass_patterns_flag_what_the_backtracking_ones_did(line):
    numpy, checker = (
        next(p for p, what in flagging.FLAG_PATTERNS if what == name)
        for name in ("replaces a numpy function", "replaces part of the checker")
    )
    assert bool(numpy.search(line)) == bool(OLD_NUMPY.search(line)), line
    assert bool(checker.search(line)) == bool(OLD_CHECKER.search(line)), line
    old_open = re.compile(r"\bopen\s*\(.*['\"]w|os\.remove|shutil\.rmtree|subprocess")
    opener = next(p for p, what in flagging.FLAG_PATTERNS if what == "writes files or runs programs")
    for text in (line, f"open('{line}', 'w')", f"open(name) ; x = '{line}w'", "with open(p) as f: f.read()"):
        assert bool(opener.search(text)) == bool(old_open.search(text)), text


def test_a_cell_too_long_to_parse_is_flagged_and_its_lines_still_read():
    big = "x = 1\n" * (flagging.MAX_PARSED_CELL // 6 + 1) + "import os; os.environ['SEED']"
    found = flagging.flags(_code_notebook("y = 2", big))
    assert found[0] == f"cell 2 {flagging.TOO_LONG_TO_PARSE}: {len(big):,} characters"
    assert any("reads the environment" in f for f in found)


def test_the_notebook_s_budget_of_parsed_code_is_shared_by_its_cells():
    cell = "x = 1\n" * (flagging.MAX_PARSED_CELL // 6 - 10)  # under the cell's limit
    n = flagging.MAX_PARSED_NOTEBOOK // len(cell) + 2
    found = flagging.flags(_code_notebook(*[cell] * n))
    unread = [f for f in found if flagging.TOO_LONG_TO_PARSE in f]
    assert 1 <= len(unread) <= 2 and unread[-1].startswith(f"cell {n} ")


def test_flags_are_capped_and_say_how_many_more():
    lines = "\n".join(f"import os; os.environ['K{k}']" for k in range(flagging.MAX_FLAGS + 30))
    found = flagging.flags(_code_notebook(lines))
    assert len(found) == flagging.MAX_FLAGS + 1
    assert found[-1].startswith("... and ") and found[-1].endswith(" more flagged lines")


# --- what nbgrader said when it gave up ----------------------------------------------------------------

NBGRADER_GAVE_UP = """[INFO] Overwriting files with master versions from the source directory
    Traceback (most recent call last):
      File ".../nbgrader/api.py", line 1846, in find_graded_cell
        raise MissingEntry("No such grade cell: {}/{}/{}".format(assignment, notebook, name))
    nbgrader.api.MissingEntry: No such grade cell: ch01_kf_recap/ch01_kf_recap/ex1_kf_predict

[ERROR] There was an error processing assignment 'ch01_kf_recap' for student 'm4'
[ERROR] Please see the the above traceback for details on the specific errors on the above failures.
"""


def test_nbgrader_giving_up_is_reported_by_its_traceback_not_by_see_the_above():
    from autograder.grading.merge import _nbgrader_error

    error = "nbgrader.converters.base.NbGraderException: Please see the the above traceback for details"
    said = _nbgrader_error({"log": NBGRADER_GAVE_UP, "error": error})
    assert said == (
        "the nbgrader metadata of cell ex1_kf_predict was changed: it claims to be a graded cell, which "
        "the chapter's cell of that name is not"
    )
    assert _nbgrader_error({"log": "  File x\n    numpy.linalg.LinAlgError: Singular matrix\n"}) == (
        "LinAlgError: Singular matrix"
    )
    assert _nbgrader_error({"log": "[ERROR] the database is locked"}) == "the database is locked"


# --- what a terminal would obey ---------------------------------------------------------------------

#: A file name or an exception's message with the codes that set a terminal's title, write its
#: clipboard (OSC 52), clear its screen and ring its bell, and a C1 control.
TERMINAL_CODES = "x\x1b]0;PWNED\x07\x1b]52;c;cm0gLXJmIH4=\x07\x1b[2J\x9b31m\rdone"


def test_learner_text_reaches_a_terminal_written_out_not_obeyed(capsys):
    from autograder.console import printable, say, wrap
    from autograder.grading.report import spreadsheet_cell

    shown = printable(TERMINAL_CODES)
    assert not re.search(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]", shown)
    assert shown == "x\\x1b]0;PWNED\\x07\\x1b]52;c;cm0gLXJmIH4=\\x07\\x1b[2J\\x9b31m\\x0ddone"
    assert printable("a\tb\nc") == "a\tb\nc"  # tabs and newlines are text
    say(f"file {TERMINAL_CODES}.ipynb is not a valid notebook")
    assert "\x1b" not in capsys.readouterr().out
    assert all("\x1b" not in line and "\x07" not in line for line in wrap(TERMINAL_CODES * 5, 40))
    assert "\x1b" not in spreadsheet_cell(TERMINAL_CODES) and "\x9b" not in spreadsheet_cell(TERMINAL_CODES)


def test_a_timestamp_that_is_not_a_date_is_left_out_and_said(tmp_path, ch):
    # nbgrader failed the whole (correct) notebook on it: 'CourseDirectory' object has no attribute 'fail'
    subs = tmp_path / "subs"
    attacks._write(subs / "alice" / f"{CH}.ipynb", fx.correct(ch))
    (subs / "alice" / "timestamp.txt").write_text("the day before the deadline")
    attacks._write(subs / "bob" / f"{CH}.ipynb", fx.correct(ch))
    (subs / "bob" / "timestamp.txt").write_text("2026-12-24 10:00:00.000000 UTC")
    found, _ = collecting.collect(subs, _chapters(REPO))
    by = {s.student: s for s in found}
    assert by["alice"].status == "pending" and by["alice"].stamp is None
    assert by["alice"].reason == (
        'alice/timestamp.txt is not a date ("the day before the deadline"): graded without a submission time'
    )
    assert by["bob"].stamp == b"2026-12-24 10:00:00.000000 UTC" and by["bob"].reason == ""


def test_a_timestamp_note_and_a_second_copy_are_both_said(tmp_path, ch):
    subs = tmp_path / "subs"
    attacks._write(subs / "alice" / f"{CH}.ipynb", fx.correct(ch))
    (subs / "alice" / "timestamp.txt").write_text("yesterday-ish")
    # read first (folder "a" sorts before the notebook), then replaced by the chapter's own name
    attacks._write(subs / "alice" / "a" / f"{CH}-old.ipynb", fx.correct(ch))
    found, _ = collecting.collect(subs, _chapters(REPO))
    (alice,) = [s for s in found if s.student == "alice"]
    assert alice.path.name == f"{CH}.ipynb"
    assert alice.reason == (
        'alice/timestamp.txt is not a date ("yesterday-ish"): graded without a submission time; '
        f"also found {CH}-old.ipynb (not graded)"
    )
