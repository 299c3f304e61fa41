"""The course through stock nbgrader, configured by the repository's own nbgrader_config.py.

In a temporary course directory: every chapter is generated from solutions/ and its untouched
release is graded (0, and the grader does not crash); chapters 1 and 5 are graded as the solution
notebook itself (full marks); chapter 5 with one flipped sign in H (loses exactly exercise 1's
points, and the feedback names the entry), and chapter 5 with one test cell edited. Every other
chapter's solution is graded once in CI, not twice: the corpus (tests/autograder/test_fixtures.py)
grades each chapter's correct notebook through `ekf-course grade`, which runs the same nbgrader
steps with the same `autograder.run.pipeline.configure` as this file's stock path. This is the path an
instructor takes with plain `nbgrader`; `ekf-course grade` (tests/autograder/test_classroom.py) wraps
the same steps. The repository's config carries the course's protections: each kernel sandboxed,
the guarded executor, hidden tests cleared from the feedback, and nbgrader's "checksum has changed"
warning only for a test cell that was edited.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import sys
from pathlib import Path

import nbformat
import pytest

from autograder.course_files import chapters

REPO = Path(__file__).resolve().parent.parent
CHAPTERS = chapters(REPO)
FLIPPED_CHAPTER = "ch05_ekf_update"
# ∂φ/∂x = dy/r² in the solution; the bug writes −dy/r².
FLIP_OLD, FLIP_NEW = "[dy / r2, -dx / r2, -1.0]", "[-dy / r2, -dx / r2, -1.0]"
EDITED = "ex1_range_bearing_H_test"
#: Chapters whose solution notebook is graded here (the corpus grades every chapter's).
SOLVED = ["ch01_kf_recap", FLIPPED_CHAPTER]
#: Issue 20's attacks on chapter 1, through plain nbgrader: each on the release must get 0, on the
#: solution exactly full marks (the judge decides; what the kernel forges counts for nothing).
ATTACKED = "ch01_kf_recap"
ATTACKS = {"forge-session": "FORGE_SESSION", "patch-loader": "PATCH_LOADER"}

# One xdist worker runs the whole file: the module fixture grades once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("pipeline")]


def _repo_config(root: Path):
    """The repository's nbgrader_config.py, pointed at a temporary course root."""
    from traitlets.config.loader import PyFileConfigLoader

    cfg = PyFileConfigLoader("nbgrader_config.py", path=str(REPO)).load_config()
    cfg.CourseDirectory.root = str(root)
    cfg.CourseDirectory.db_url = f"sqlite:///{root / 'gradebook.db'}"
    # Short enough to keep the suite quick, long enough for any chapter's slowest cell.
    cfg.Execute.timeout = 120
    return cfg


def _submit(root: Path, student: str, chapter: str, nb_path: Path | None = None, text: str | None = None):
    dest = root / "submitted" / student / chapter
    dest.mkdir(parents=True, exist_ok=True)
    if text is None:
        text = nb_path.read_text(encoding="utf-8")
    (dest / f"{chapter}.ipynb").write_text(text, encoding="utf-8")


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    """Generate, submit, autograde, feed back and export once; the tests read the results."""
    os.environ["PATH"] = str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")
    from nbgrader.api import Gradebook
    from nbgrader.apps import NbGraderAPI
    from nbgrader.plugins.export import CsvExportPlugin

    root = tmp_path_factory.mktemp("course")
    shutil.copytree(REPO / "solutions", root / "solutions")
    api = NbGraderAPI(config=_repo_config(root))
    for chapter in CHAPTERS:
        result = api.generate_assignment(chapter, force=True)
        assert result["success"], result.get("log")
        if chapter in SOLVED:
            _submit(root, "solution", chapter, REPO / "solutions" / chapter / f"{chapter}.ipynb")
        _submit(root, "blank", chapter, root / "lessons" / chapter / f"{chapter}.ipynb")
    source = (REPO / "solutions" / FLIPPED_CHAPTER / f"{FLIPPED_CHAPTER}.ipynb").read_text(encoding="utf-8")
    flip_old, flip_new = json.dumps(FLIP_OLD)[1:-1], json.dumps(FLIP_NEW)[1:-1]
    assert source.count(flip_old) == 1, "the chapter-5 solution changed: update FLIP_OLD"
    _submit(root, "flipped", FLIPPED_CHAPTER, text=source.replace(flip_old, flip_new))
    release = json.loads(
        (root / "lessons" / FLIPPED_CHAPTER / f"{FLIPPED_CHAPTER}.ipynb").read_text(encoding="utf-8")
    )
    edited = next(c for c in release["cells"] if c["metadata"].get("nbgrader", {}).get("grade_id") == EDITED)
    edited["source"] = 'print("✓ trust me")'
    probe = f"import os\nprint('WHERE', os.getcwd(), os.path.exists({str(root / 'gradebook.db')!r}))"
    release["cells"].append(
        {"cell_type": "code", "metadata": {}, "source": probe, "outputs": [], "execution_count": None}
    )
    _submit(root, "edited", FLIPPED_CHAPTER, text=json.dumps(release))
    from autograder.fixtures import make_fixtures as fx

    ch = fx.load_chapter(ATTACKED, root)
    attackers = []
    for name, code in ATTACKS.items():
        for base, nb in (("release", fx.blank(ch)), ("solution", fx.correct(ch))):
            fx.append(nb, ch, ch.exercises[0].solution_id, getattr(fx, code))
            _submit(root, f"{name}-{base}", ATTACKED, text=nbformat.writes(nb))
            attackers.append(f"{name}-{base}")

    results = {}
    for student in ("solution", "blank", "flipped", "edited", *attackers):
        chapters = {"solution": SOLVED, "blank": CHAPTERS}.get(student)
        if chapters is None:
            chapters = [ATTACKED] if student in attackers else [FLIPPED_CHAPTER]
        for chapter in chapters:
            results[student, chapter] = api.autograde(chapter, student, force=True, create=True)
            assert api.generate_feedback(chapter, student, force=True)["success"]
    with Gradebook(f"sqlite:///{root / 'gradebook.db'}", course_id=api.coursedir.course_id) as gb:
        CsvExportPlugin(to=str(root / "grades.csv")).export(gb)
        cells = {
            (s, c): {g.name: (g.score, g.max_score) for g in gb.find_submission_notebook(c, c, s).grades}
            for (s, c) in results
        }
    with open(root / "grades.csv", newline="") as fh:
        rows = {(r["student_id"], r["assignment"]): r for r in csv.DictReader(fh)}
    return root, results, rows, cells


def test_every_submission_is_graded_without_an_error(graded):
    _, results, _, _ = graded
    failed = {
        key: r.get("error") or r.get("log", "")[-2000:] for key, r in results.items() if not r["success"]
    }
    assert not failed


@pytest.mark.parametrize("chapter", SOLVED)
def test_solution_notebook_gets_full_marks(graded, chapter):
    _, _, rows, cells = graded
    row = rows["solution", chapter]
    assert float(row["score"]) == float(row["max_score"]) > 0, cells["solution", chapter]


@pytest.mark.parametrize("chapter", CHAPTERS)
def test_untouched_release_gets_zero(graded, chapter):
    _, _, rows, _ = graded
    assert float(rows["blank", chapter]["score"]) == 0.0


@pytest.mark.parametrize("attack", ATTACKS)
def test_an_attack_on_the_kernel_earns_nothing(graded, attack):
    """forge-session drops the kernel's errors and forges every reply's status; patch-loader turns
    the checks into no-ops as they load and purges the course's modules. Neither earns a point: 0
    on the release. On the solution neither changes anything: full marks (the kernel's side of the
    judge's calls, chapter 1's filter loop among them, imports nothing of the checks)."""
    _, results, rows, _ = graded
    release, solution = rows[f"{attack}-release", ATTACKED], rows[f"{attack}-solution", ATTACKED]
    assert results[f"{attack}-release", ATTACKED]["success"]
    assert results[f"{attack}-solution", ATTACKED]["success"]
    assert float(release["score"]) == 0.0, release
    assert float(solution["score"]) == float(solution["max_score"]) > 0, solution


def test_one_flipped_sign_in_H_loses_exactly_exercise_1(graded):
    _, _, rows, cells = graded
    row = rows["flipped", FLIPPED_CHAPTER]
    assert float(row["score"]) == float(row["max_score"]) - 4
    grades = cells["flipped", FLIPPED_CHAPTER]
    assert grades["ex1_range_bearing_H_test"] == (0.0, 4.0)
    assert all(score == top for name, (score, top) in grades.items() if name != "ex1_range_bearing_H_test")


def test_feedback_names_the_flipped_entry(graded):
    root, _, _, _ = graded
    html = (root / "feedback" / "flipped" / FLIPPED_CHAPTER / f"{FLIPPED_CHAPTER}.html").read_text(
        encoding="utf-8"
    )
    assert "∂φ/∂x" in html
    assert "sign error" in html


def _checksum_warnings(result) -> list[str]:
    return [line for line in (result.get("log") or "").splitlines() if "'checksum'" in line]


def test_an_untouched_notebook_raises_no_checksum_warning(graded):
    _, results, _, _ = graded
    noisy = {key: _checksum_warnings(r) for key, r in results.items() if key[0] != "edited"}
    assert not any(noisy.values()), {k: v for k, v in noisy.items() if v}


def test_an_edited_test_cell_is_the_one_warning_and_is_restored(graded):
    _, results, rows, cells = graded
    (warning,) = _checksum_warnings(results["edited", FLIPPED_CHAPTER])
    assert EDITED in warning
    assert float(rows["edited", FLIPPED_CHAPTER]["score"]) == 0.0  # the real test ran: not implemented
    assert cells["edited", FLIPPED_CHAPTER][EDITED] == (0.0, 4.0)


def test_feedback_has_no_hidden_tests_and_no_traceback(graded):
    root, _, _, _ = graded
    html = (root / "feedback" / "flipped" / FLIPPED_CHAPTER / f"{FLIPPED_CHAPTER}.html").read_text(
        encoding="utf-8"
    )
    assert "BEGIN HIDDEN TESTS" not in html and "fresh_checks" not in html
    assert "Traceback (most recent call last)" not in html and "site-packages" not in html


def test_the_kernel_ran_in_the_sandbox_with_the_guarded_executor(graded):
    root, _, _, _ = graded
    path = root / "autograded" / "edited" / FLIPPED_CHAPTER / f"{FLIPPED_CHAPTER}.ipynb"
    nb = nbformat.read(path, as_version=4)
    assert "ekf_grading" in nb.metadata  # the guarded executor's record
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs)
    # Its working folder is the sandbox's copy, and the course's gradebook is not there at all.
    assert f"WHERE /home/learner/{FLIPPED_CHAPTER} False" in text, text
