"""Classroom grading: collecting a folder of submissions, the job runner, and the batch through nbgrader.

The hostile corpus is graded in tests/autograder/test_fixtures.py; here the batch's own promises:
--jobs 2 gives exactly the CSV of --jobs 1, every student of the input is in the export, a job over
its time limit is stopped without stopping the batch, and an existing gradebook is not overwritten.
"""

from __future__ import annotations

import csv
import multiprocessing
import os
import sys
import time
from pathlib import Path

import nbformat
import pytest

from autograder.console import Heartbeat
from autograder.errors import GradeError
from autograder.fixtures import make_fixtures as fx
from autograder.grading import pool as grading_pool
from autograder.grading.batch import JobSettings, LocalPool, _seed, _still_grading, grade
from autograder.grading.collect import collect
from autograder.grading.course import _chapters, _course_data, _template
from autograder.grading.job import COURSE_ID, SEED_ENV, _config, _warm_up
from autograder.grading.pool import _run_jobs
from autograder.grading.report import STATUSES
from autograder.run.flags import flags

REPO = Path(__file__).resolve().parents[2]
CH5 = "ch05_ekf_update"


@pytest.fixture(scope="module")
def ch5():
    return fx.load_chapter(CH5)


@pytest.fixture(scope="module")
def sources():
    return _chapters(REPO)


def _put(folder: Path, name: str, nb) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(nb if isinstance(nb, str) else nbformat.writes(nb), encoding="utf-8")
    return path


# --- collecting -------------------------------------------------------------------------------------------


def test_both_layouts_and_a_renamed_file_are_matched_by_content(tmp_path, ch5, sources):
    _put(tmp_path / "alice", f"{CH5}.ipynb", fx.correct(ch5))
    _put(tmp_path / "bob" / CH5, f"{CH5}.ipynb", fx.blank(ch5))
    _put(tmp_path / "carol", "homework (1).ipynb", fx.blank(ch5))
    subs, notes = collect(tmp_path, sources)
    assert {(s.student, s.assignment, s.status) for s in subs} == {
        ("alice", CH5, "pending"),
        ("bob", CH5, "pending"),
        ("carol", CH5, "pending"),
    }
    assert notes == []


def test_broken_foreign_and_loose_files_are_rejected_with_reasons(tmp_path, ch5, sources):
    _put(tmp_path / "dave", f"{CH5}.ipynb", "{ broken")
    other, _ = fx._other_notebook(fx.Chapter("ch99_x", ch5.source, ch5.release, []), tmp_path / "none")
    _put(tmp_path / "erin", f"{CH5}.ipynb", other)
    _put(tmp_path, "loose.ipynb", fx.blank(ch5))
    (tmp_path / "frank").mkdir()
    subs, notes = collect(tmp_path, sources)
    by = {s.student: s for s in subs}
    assert by["dave"].status == "rejected" and "not a valid notebook" in by["dave"].reason
    assert by["dave"].assignment == CH5
    assert by["erin"].status == "rejected" and "belong to no chapter" in by["erin"].reason
    assert by["frank"].status == "missing"
    assert by["(none)"].status == "rejected" and any(
        "loose.ipynb is not in a student folder" in n for n in notes
    )


def test_a_file_named_for_one_chapter_holding_another_is_a_different_assignment(tmp_path, sources):
    others = [c for c in sources if c != CH5]
    if not others:
        pytest.skip("needs a second chapter")
    other = fx.load_chapter(others[0])
    _put(tmp_path / "gus", f"{CH5}.ipynb", fx.blank(other))
    (sub,) = collect(tmp_path, sources)[0]
    assert sub.status == "rejected" and f"holds the exercises of {others[0]}" in sub.reason


def test_of_two_files_for_a_chapter_the_one_with_its_name_is_graded(tmp_path, ch5, sources):
    _put(tmp_path / "hal", "draft.ipynb", fx.blank(ch5))
    _put(tmp_path / "hal", f"{CH5}.ipynb", fx.correct(ch5))
    (sub,) = collect(tmp_path, sources)[0]
    assert sub.path.name == f"{CH5}.ipynb" and "also found draft.ipynb" in sub.reason


def test_unsafe_folder_names_become_safe_student_ids(tmp_path, ch5, sources):
    _put(tmp_path / "Zoë O'Neil", f"{CH5}.ipynb", fx.blank(ch5))
    (sub,), notes = collect(tmp_path, sources)
    assert sub.student == "Zo_O_Neil" and sub.folder == "Zoë O'Neil" and "graded as student id" in notes[0]


def test_flags_name_the_tampering_lines_but_not_the_release_lines(ch5):
    nb = fx.append(fx.correct(ch5), ch5, "ex1_range_bearing_H", "np.allclose = lambda *a, **k: True")
    found = flags(nb, ch5.release)
    n = 1 + next(
        i
        for i, c in enumerate(ch5.release.cells)
        if c.metadata.get("nbgrader", {}).get("grade_id") == "ex1_range_bearing_H"
    )
    assert found == [f"cell {n} replaces a numpy function: np.allclose = lambda *a, **k: True"]
    assert flags(fx.correct(ch5), ch5.release) == []


def test_hidden_seed_is_reproducible_and_can_be_fixed(monkeypatch):
    monkeypatch.delenv(SEED_ENV, raising=False)
    assert _seed(1, "alice", CH5) == _seed(1, "alice", CH5) != _seed(1, "bob", CH5)
    monkeypatch.setenv(SEED_ENV, "42")
    assert _seed(1, "alice", CH5) == 42


# --- the job runner ----------------------------------------------------------------------------------------


def _hang_forever(spec):
    os.setsid()
    if os.fork() == 0:  # a grandchild, like a kernel
        time.sleep(600)
    time.sleep(600)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork-based test")
def test_a_job_over_its_limit_is_stopped_and_the_others_finish(tmp_path, monkeypatch):
    import psutil

    def quick(spec):
        (Path(spec["root"]) / "result.json").write_text('{"autograde": {"success": true}}')
        os._exit(0)

    targets = {"slow": _hang_forever, "fast": quick}
    monkeypatch.setattr(grading_pool, "_job_main", lambda spec: targets[spec["key"]](spec))
    specs = []
    for key in ("slow", "fast"):
        (tmp_path / key).mkdir()
        specs.append({"key": key, "root": str(tmp_path / key), "student": key, "assignment": CH5, "limit": 2})
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    start = time.monotonic()
    done = _run_jobs(specs, parallel=2)
    assert time.monotonic() - start < 15
    assert "stopped" in done["slow"] and "longer than 2 s" in done["slow"]["stopped"]
    assert done["fast"]["autograde"]["success"]
    time.sleep(0.5)
    left = {p.pid for p in psutil.Process().children(recursive=True)} - before
    assert not [p for p in left if psutil.pid_exists(p) and psutil.Process(p).status() != "zombie"]
    assert multiprocessing.active_children() == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork-based test")
def test_the_pool_ticks_the_heartbeat_while_no_job_ends_and_says_what_is_left(tmp_path, monkeypatch):
    def slow(spec):
        time.sleep(1.0)
        (Path(spec["root"]) / "result.json").write_text('{"autograde": {"success": true}}')
        os._exit(0)

    monkeypatch.setattr(grading_pool, "_job_main", slow)
    (tmp_path / "one").mkdir()
    spec = {"key": "one", "root": str(tmp_path / "one"), "student": "one", "assignment": CH5, "limit": 30}
    beats = []
    heartbeat = Heartbeat(beats.append, after=0.3)
    heartbeat.restart()
    done = _run_jobs([spec], parallel=1, heartbeat=heartbeat)
    assert done["one"]["autograde"]["success"]
    assert beats and all(0.3 <= seconds < 5 for seconds in beats), beats
    assert _still_grading(0, 16, 31.2, 300) == (
        "  … still grading: 0/16 done, 31 s since grading started (a job is stopped at 300 s)"
    )
    assert "3/16 done, 45 s since the last one ended" in _still_grading(3, 16, 45, 300)


# --- the batch through nbgrader ---------------------------------------------------------------------------


SUBSET = ("correct", "flip-dphi-dx", "kernel-crash", "invalid-json")


#: The tests of the graded batch run on one xdist worker (--dist loadgroup), which grades it once.
ONE_WORKER = pytest.mark.xdist_group("classroom-batch")


@pytest.fixture(scope="module")
def batch(tmp_path_factory, ch5):
    """A few fixtures graded twice, serially and with two jobs, with the same seed."""
    subs = tmp_path_factory.mktemp("subs")
    cases = {c.name: c for c in fx.GENERIC + fx.CHAPTER_CASES[CH5]}
    for name in SUBSET:
        content = cases[name].build(ch5, REPO)
        _put(subs / name, f"{CH5}.ipynb", content if isinstance(content, str) else nbformat.writes(content))
    (subs / "nobody").mkdir()
    runs = {}
    for jobs in (1, 2):
        out = tmp_path_factory.mktemp(f"jobs{jobs}") / "grading"
        start = time.perf_counter()
        grade(subs, out, runner=LocalPool(jobs), settings=JobSettings(timeout=30), seed=7, log=lambda m: None)
        runs[jobs] = (out, time.perf_counter() - start)
    return subs, runs


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
@ONE_WORKER
def test_two_jobs_give_exactly_the_csv_of_one(batch):
    _, runs = batch
    for name in ("grades.csv", "report.csv"):
        assert (runs[1][0] / name).read_bytes() == (runs[2][0] / name).read_bytes(), name


@pytest.mark.slow
@ONE_WORKER
def test_every_student_of_the_input_is_in_the_export_with_a_status(batch):
    subs, runs = batch
    out = runs[2][0]
    students = {p.name for p in subs.iterdir() if p.is_dir()}
    assert {r["student_id"] for r in _rows(out / "grades.csv")} == students
    report = {r["student_id"]: r for r in _rows(out / "report.csv")}
    assert set(report) == students
    assert all(r["status"] in STATUSES and r["reason"] for r in report.values())
    assert report["nobody"]["status"] == "missing"
    assert (
        report["invalid-json"]["status"] == "rejected"
        and "not a valid notebook" in report["invalid-json"]["reason"]
    )


@pytest.mark.slow
@ONE_WORKER
def test_each_submission_gets_its_score(batch):
    _, runs = batch
    report = {r["student_id"]: r for r in _rows(runs[2][0] / "report.csv")}
    got = {name: (report[name]["status"], float(report[name]["score"])) for name in SUBSET}
    assert got == {
        "correct": ("graded", 11.0),
        "flip-dphi-dx": ("graded", 7.0),
        "kernel-crash": ("graded", 8.0),
        "invalid-json": ("rejected", 0.0),
    }, {n: report[n]["reason"] for n in SUBSET}


@pytest.mark.slow
@ONE_WORKER
def test_the_course_directory_is_nbgraders_own(batch):
    from nbgrader.api import Gradebook

    _, runs = batch
    out = runs[2][0]
    assert (out / "submitted" / "correct" / CH5 / f"{CH5}.ipynb").exists()
    assert (out / "autograded" / "flip-dphi-dx" / CH5 / f"{CH5}.ipynb").exists()
    html = (out / "feedback" / "flip-dphi-dx" / CH5 / f"{CH5}.html").read_text(encoding="utf-8")
    assert "∂φ/∂x" in html and "sign error" in html and "BEGIN HIDDEN TESTS" not in html
    with Gradebook(f"sqlite:///{out / 'gradebook.db'}", COURSE_ID) as gb:
        sub = gb.find_submission(CH5, "flip-dphi-dx")
        assert sub.score == 7.0 and sub.max_score == 11.0
        assert gb.find_grade("ex1_range_bearing_H_test", CH5, CH5, "flip-dphi-dx").score == 0.0
    assert not (out / ".work").exists()


@pytest.mark.slow
@ONE_WORKER
def test_the_grading_seed_is_in_the_report_and_not_in_the_feedback(batch):
    """The instructor's report.csv has the seed (to reproduce a grade); the learner's feedback says
    the hidden tests used hidden inputs, and not which."""
    _, runs = batch
    out = runs[2][0]
    row = next(r for r in _rows(out / "report.csv") if r["student_id"] == "correct")
    html = (out / "feedback" / "correct" / CH5 / f"{CH5}.html").read_text(encoding="utf-8")
    assert row["seed"].isdigit() and row["seed"] not in html
    assert "hidden inputs" in html


@pytest.mark.slow
@ONE_WORKER
def test_an_existing_gradebook_is_not_overwritten(batch):
    subs, runs = batch
    out = runs[1][0]
    before = (out / "gradebook.db").read_bytes()
    with pytest.raises(GradeError, match="already holds a gradebook"):
        grade(subs, out, seed=7, log=lambda m: None)
    assert (out / "gradebook.db").read_bytes() == before


@pytest.mark.slow
@ONE_WORKER
def test_the_feedback_page_is_the_one_a_fresh_exporter_renders(batch, tmp_path):
    # The batch renders feedback with autograder.run.pipeline.FeedbackExporter, whose templates are
    # compiled once per process (and before the jobs fork); the same exporter made fresh here, in
    # another process, must give the same bytes.
    import shutil

    from nbgrader.apps import NbGraderAPI

    from autograder.run.pipeline import FeedbackExporter

    _, runs = batch
    copy = tmp_path / "grading"
    shutil.copytree(runs[2][0], copy)
    cfg = _config(copy, 30)
    cfg.GenerateFeedback.exporter_class = FeedbackExporter
    for student in ("correct", "flip-dphi-dx", "kernel-crash"):
        page = Path("feedback") / student / CH5 / f"{CH5}.html"
        assert NbGraderAPI(config=cfg).generate_feedback(CH5, student, force=True)["success"]
        assert (copy / page).read_bytes() == (runs[2][0] / page).read_bytes(), student


@pytest.mark.slow
def test_the_warm_up_runs_no_code_sets_nothing_and_leaves_nothing(tmp_path, monkeypatch):
    import shutil
    import tempfile

    from autograder.run import executor, pipeline

    template = _template(REPO, [CH5], log=lambda m: None)
    shutil.copytree(REPO / "solutions" / CH5, tmp_path / "course" / "source" / CH5)
    course = _course_data(tmp_path / "course", template, CH5)
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    ran = []
    monkeypatch.setattr(executor._Guard, "preprocess", lambda *args, **kwargs: ran.append(args))
    monkeypatch.setattr(pipeline.FeedbackExporter, "_code", pipeline._TemplateCode())
    environment = dict(os.environ)
    _warm_up(course, template)
    assert ran == []  # no kernel, no cell of the notebook
    assert dict(os.environ) == environment  # no seed left for the batch's jobs
    assert list(scratch.iterdir()) == []
    assert pipeline.FeedbackExporter._code.code  # the feedback page's templates, compiled for the jobs


@pytest.mark.slow
def test_a_failing_warm_up_is_only_a_lost_speed_up(tmp_path, monkeypatch):
    template = _template(REPO, [CH5], log=lambda m: None)
    course = {"assignment": CH5, "gradebook": b"not a database", "source": {}}
    _warm_up(course, template)  # nbgrader fails on the gradebook: nothing raised
