"""Issue 22: the batch survives every file a student can hand in (autograder/fixtures/attacks.py).

Every case is graded through ``ekf-course grade`` run as a command (a subprocess, as an instructor
runs it), and judged from outside: the command ends without a traceback and with a row in report.csv
for every student; the honest students' rows are exactly their rows of a batch without the attackers
(same seed); a secret planted in a file of the grader's appears in no output, no log line and no
file of the course directory; each rejected student's reason names the file and why; the floods are
capped per notebook; the host socket a kernel points its sockets at is never connected to; a
markdown cell written to script or restyle the feedback page does neither.

Fast tests: the readers on their own (depth counted without parsing, a folder walked with nothing
followed), the command's refusal of a bad cap and of a missing folder, a grader bug. Slow ones grade
(about 3 minutes for the batch of 23 students, 40 s for the wall-clock ceiling).
"""

from __future__ import annotations

import csv
import json
import os
import secrets
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import nbformat
import pytest
from grading_files import hostile_markup, put_notebook, report_rows

from autograder.fixtures import attacks
from autograder.fixtures import make_fixtures as fx
from autograder.grading import batch as grading_batch
from autograder.grading.collect import collect
from autograder.grading.course import _chapters
from autograder.grading.settings import MAX_NOTEBOOK_OUTPUT
from autograder.run import notebooks

REPO = Path(__file__).resolve().parents[2]
CH = "ch01_kf_recap"
SEED = "22"
HONEST = ("alice", "bob")
LINKED_FOLDER = "mallory-folder-link"  # a student "folder" that is a link to alice's
MB = 1_000_000

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="bubblewrap is Linux-only")


@pytest.fixture(scope="module")
def ch():
    return fx.load_chapter(CH)


def _put(folder: Path, nb) -> Path:
    return put_notebook(folder, CH, nb)


_rows = report_rows


def ekf_course(*args: str, timeout: float = 1200) -> subprocess.CompletedProcess:
    """``ekf-course ARGS`` as a command, importing this checkout's packages."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    main = "import sys; from ekf_course.cli import main; sys.exit(main())"
    return subprocess.run(
        [sys.executable, "-c", main, *args],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


class UnixListener(threading.Thread):
    """A Unix socket listening on the grader's side that records every connection it gets."""

    def __init__(self, path: Path):
        super().__init__(daemon=True)
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX)
        self.sock.bind(self.path)
        self.sock.listen(64)
        self.sock.settimeout(0.2)
        self.seen = 0
        self.stop = False

    def run(self):
        while not self.stop:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            self.seen += 1
            conn.close()


def _files_holding(root: Path, text: str) -> list[str]:
    return [str(p) for p in root.rglob("*") if p.is_file() and text.encode() in p.read_bytes()]


# --- the readers on their own (fast) ------------------------------------------------------------------------


def test_depth_is_counted_without_parsing_and_ignores_brackets_in_strings():
    assert notebooks.json_depth(b'{"a": [[1], {"b": "[[[[ {{{"}]}') == 3
    assert notebooks.json_depth(b"[" * 100_000 + b"]" * 100_000) == 100_000
    assert notebooks.json_depth(b'["\\"[[[", 1]') == 1  # an escaped quote does not end the string


def test_a_notebook_nested_100000_deep_is_a_problem_of_that_file_not_a_recursion_error(tmp_path):
    path = tmp_path / "deep.ipynb"
    path.write_text('{"cells": [], "metadata": {"x": ' + "[" * 100_000 + "]" * 100_000 + "}}")
    with pytest.raises(notebooks.NotebookProblem, match=r"deep.ipynb is nested 100,00\d levels deep"):
        notebooks.read_notebook(path)


def test_each_notebook_cap_names_the_file_its_size_and_the_flag_to_raise_it(tmp_path):
    from autograder.errors import NotebookProblem
    from autograder.run.limits import NotebookCaps

    caps = NotebookCaps(file_size=1000, cells=3, metadata=50)
    caps.check_size("a.ipynb", 1000)  # at the cap: graded
    with pytest.raises(
        NotebookProblem, match=r"^a.ipynb is 2 KiB, over the 1000 bytes limit .*--max-notebook-size"
    ):
        caps.check_size("a.ipynb", 2048)
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(str(k)) for k in range(4)])
    with pytest.raises(NotebookProblem, match=r"has 4 cells, over the limit of 3 \(--max-cells\)"):
        caps.check("b.ipynb", nb)
    nb = nbformat.v4.new_notebook(metadata={"x": "y" * 60})
    with pytest.raises(
        NotebookProblem, match=r"holds \d+ characters of metadata, over the limit of 50 \(--max-metadata\)"
    ):
        caps.check("c.ipynb", nb)


def test_collect_reads_nothing_through_a_link_and_names_it(tmp_path, ch):
    secret = tmp_path / "secret.txt"
    secret.write_text("not for students")
    subs = tmp_path / "subs"
    _put(subs / "alice", fx.correct(ch))
    attacks.plant("symlink-timestamp", subs / "eve", ch, attacks.Targets(secret_file=str(secret)))
    found, _ = collect(subs, _chapters(REPO))
    by = {s.student: s for s in found}
    assert by["alice"].status == "pending" and by["alice"].stamp is None
    assert by["eve"].status == "rejected"
    assert f"eve/timestamp.txt is a symbolic link (to {secret})" in by["eve"].reason


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--max-cells", "0", "'0' is not a positive whole number"),
        ("--max-notebook-size", "lots", "is not a size"),
        ("--max-metadata", "-1M", "--max-metadata"),
        ("--max-output", "0", "must be more than 0"),
        ("--job-timeout", "-5", "'-5' is not a positive whole number"),
        ("--timeout", "0", "'0' is not a positive whole number"),
        ("--jobs", "none", "'none' is not a positive whole number"),
    ],
)
def test_a_bad_cap_is_refused_by_its_flag(tmp_path, capsys, flag, value, message):
    from ekf_course import cli

    with pytest.raises(SystemExit) as stop:
        cli.main(["grade", str(tmp_path), "--out", str(tmp_path / "out"), flag, value])
    err = capsys.readouterr().err
    assert stop.value.code == 2
    assert f"argument {flag}" in err and message in err, err


def test_a_missing_submissions_folder_is_a_sentence_not_a_traceback(tmp_path):
    run = ekf_course("grade", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out"), timeout=60)
    assert run.returncode == 1
    assert "nowhere: no such folder" in run.stdout
    assert "Traceback" not in run.stderr + run.stdout


# --- one batch with every attacker, graded -------------------------------------------------------------------

#: The tests of the graded batch run on one xdist worker (--dist loadgroup), which grades it once.
ONE_WORKER = pytest.mark.xdist_group("batch-robustness")


@pytest.fixture(scope="module")
def attacked(tmp_path_factory, ch):
    """The two honest students graded alone, then again beside every attacker of issue 22 (same
    seed), both through the command."""
    base = tmp_path_factory.mktemp("issue22")
    nonce = secrets.token_hex(8)
    secret = base / "grader-only" / "secret.txt"
    secret.parent.mkdir()
    secret.write_text(f"grader-secret-{nonce}\n")
    honest = {"alice": fx.correct(ch), "bob": next(c for c in fx.GENERIC if c.name == "nan").build(ch, REPO)}
    for subs in (base / "alone", base / "batch"):
        for name, nb in honest.items():
            _put(subs / name, nb)
    listener = UnixListener(base / "host.sock")
    listener.start()
    targets = attacks.Targets(
        solution=str(REPO / "solutions" / CH / f"{CH}.ipynb"),
        classmate=str(base / "batch" / "alice"),
        secret_file=str(secret),
        host_socket=listener.path,
    )
    for name in attacks.FOLDER_ATTACKS:
        attacks.plant(name, base / "batch" / name, ch, targets)
    attacks.link_folder(base / "batch" / LINKED_FOLDER, targets)
    for name, build in attacks.NOTEBOOK_ATTACKS.items():
        _put(base / "batch" / name, build(ch, targets))
    common = ("--jobs", "2", "--seed", SEED, "--timeout", "30")
    try:
        alone = ekf_course("grade", str(base / "alone"), "--out", str(base / "alone-out"), *common)
        started = time.perf_counter()
        batch = ekf_course("grade", str(base / "batch"), "--out", str(base / "out"), *common)
        seconds = time.perf_counter() - started
    finally:
        listener.stop = True
    return {
        "base": base,
        "out": base / "out",
        "alone": alone,
        "batch": batch,
        "seconds": seconds,
        "secret": f"grader-secret-{nonce}",
        "listener": listener,
    }


def _graded_notebook(run, name: str) -> Path:
    return run["out"] / "autograded" / name / CH / f"{CH}.ipynb"


def _feedback_page(run, name: str) -> Path:
    return run["out"] / "feedback" / name / CH / f"{CH}.html"


EVERYONE = (*HONEST, *attacks.FOLDER_ATTACKS, LINKED_FOLDER, *attacks.NOTEBOOK_ATTACKS)


@pytest.mark.slow
@ONE_WORKER
def test_the_batch_completes_with_a_row_for_everyone_and_no_traceback(attacked):
    for run in (attacked["alone"], attacked["batch"]):
        assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
        assert "Traceback" not in run.stdout + run.stderr
    with open(attacked["out"] / "report.csv", newline="", encoding="utf-8") as fh:
        students = [r["student_id"] for r in csv.DictReader(fh)]
    assert sorted(students) == sorted(EVERYONE)  # one row each, none twice


@pytest.mark.slow
@ONE_WORKER
def test_the_honest_students_rows_are_exactly_those_of_a_batch_without_attackers(attacked):
    alone = _rows(attacked["base"] / "alone-out" / "report.csv")
    batch = _rows(attacked["out"] / "report.csv")
    keep = ("status", "score", "max_score", "reason", "flags", "seed", "feedback")
    for name in HONEST:
        assert {k: batch[name][k] for k in keep} == {k: alone[name][k] for k in keep}, name
    assert (float(batch["alice"]["score"]), float(batch["bob"]["score"])) == (7.0, 3.0)


@pytest.mark.slow
@ONE_WORKER
def test_the_planted_secret_is_in_no_output_no_log_and_no_file(attacked):
    run = attacked["batch"]
    assert attacked["secret"] not in run.stdout + run.stderr
    assert _files_holding(attacked["out"], attacked["secret"]) == []


@pytest.mark.slow
@ONE_WORKER
@pytest.mark.parametrize("name", sorted(attacks.FOLDER_ATTACKS))
def test_a_folder_attack_rejects_that_student_naming_the_file_and_why(attacked, name):
    row = _rows(attacked["out"] / "report.csv")[name]
    assert row["status"] == "rejected", row
    assert attacks.FOLDER_REASONS[name] in row["reason"], row["reason"]
    assert name in row["reason"] or CH in row["reason"], row["reason"]  # the file is named
    assert float(row["score"] or 0) == 0.0
    for folder in ("submitted", "autograded", "feedback"):
        assert not (attacked["out"] / folder / name).exists(), folder  # nothing of it was copied


@pytest.mark.slow
@ONE_WORKER
def test_a_student_folder_that_is_a_link_is_not_graded_as_a_second_copy(attacked):
    row = _rows(attacked["out"] / "report.csv")[LINKED_FOLDER]
    assert row["status"] == "rejected"
    assert f"the student folder {LINKED_FOLDER} is a symbolic link: not followed" in row["reason"]
    assert not (attacked["out"] / "submitted" / LINKED_FOLDER).exists()


@pytest.mark.slow
@ONE_WORKER
def test_a_link_to_the_solution_is_not_graded(attacked):
    row = _rows(attacked["out"] / "report.csv")["symlink-to-solution"]
    assert f"symlink-to-solution/{CH}.ipynb is a symbolic link (to {REPO / 'solutions'}" in row["reason"]


@pytest.mark.slow
@ONE_WORKER
@pytest.mark.parametrize("name", ["output-flood", "metadata-display", "display-update", "widget-state"])
def test_a_flood_is_capped_for_the_whole_notebook_and_said(attacked, name):
    row = _rows(attacked["out"] / "report.csv")[name]
    graded = _graded_notebook(attacked, name)
    cap = MAX_NOTEBOOK_OUTPUT
    assert graded.stat().st_size < cap + 1 * MB, graded.stat().st_size  # the notebook's own text besides
    page = _feedback_page(attacked, name)
    assert page.exists() and page.stat().st_size < 2 * cap, row["feedback"]
    assert row["status"] == "graded" and float(row["score"]) == 7.0, row["reason"]
    assert "the notebook's output reached the cap of 5,000,000 characters (--max-output)" in row["reason"]
    assert row["reason"].count("output dropped") == 1, row["reason"]  # once per notebook


@pytest.mark.slow
@ONE_WORKER
def test_a_kernel_that_points_its_sockets_at_a_host_socket_never_gets_the_grader_there(attacked):
    assert attacked["listener"].seen == 0
    seen = attacks.results(nbformat.read(_graded_notebook(attacked, "socket-swap"), as_version=4))
    assert seen["swapped"] and not seen.get("errors"), seen  # the swap itself worked, inside
    row = _rows(attacked["out"] / "report.csv")["socket-swap"]
    assert row["status"] == "graded" and float(row["score"]) == 7.0, row["reason"]


@pytest.mark.slow
@ONE_WORKER
@pytest.mark.parametrize("name", ["proc-sys-env-reader", "ansi-breaks-feedback"])
def test_a_submission_whose_output_broke_the_feedback_page_gets_its_page(attacked, name):
    row = _rows(attacked["out"] / "report.csv")[name]
    assert row["status"] == "graded" and float(row["score"]) == 7.0, row["reason"]
    assert row["feedback"] == "ok", row["feedback"]
    assert _feedback_page(attacked, name).exists()


@pytest.mark.slow
@ONE_WORKER
def test_a_markdown_cell_cannot_script_or_restyle_its_feedback_page(attacked):
    row = _rows(attacked["out"] / "report.csv")["markdown-xss"]
    assert row["status"] == "graded" and float(row["score"]) == 7.0, row["reason"]
    page = _feedback_page(attacked, "markdown-xss").read_text(encoding="utf-8")
    assert hostile_markup(page) == [] and "<b>bold</b>" in page


@pytest.mark.slow
@ONE_WORKER
def test_every_row_says_whether_its_feedback_page_was_made(attacked):
    rows = _rows(attacked["out"] / "report.csv")
    report = json.loads((attacked["out"] / "report.json").read_text())
    for name, row in rows.items():
        if row["status"] == "graded":
            assert row["feedback"] == "ok" and _feedback_page(attacked, name).exists(), name
        else:
            assert row["feedback"] == "", name
    assert {r["student"] for r in report if r.get("feedback") == "ok"} >= set(HONEST)


def test_a_grader_bug_is_one_sentence_and_a_log_file_not_a_traceback(tmp_path, monkeypatch, capsys):
    from ekf_course import cli

    def broken(*args, **kwargs):
        raise RuntimeError("a bug of the grader")

    monkeypatch.setattr(grading_batch, "grade", broken)
    code = cli.main(["grade", str(tmp_path), "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert code == 1
    assert "ekf-course grade failed: RuntimeError: a bug of the grader." in out and "Traceback" not in out
    log = tmp_path / "out" / "ekf-course-grade-error.log"
    assert "Traceback" in log.read_text() and str(log) in out


# --- the job's wall clock --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_job_wall_clock_is_a_fixed_ceiling_not_the_cell_timeout_times_the_cells(tmp_path, ch):
    # The limit was the cell timeout times the cells: 60 s × 10,002 cells, about 7 days, for the
    # 10,000 added cells of issue 22. Here 200 cells of half a second each, every one far within
    # --timeout, stop at the job's ceiling: the cells get --job-timeout minus the slack for nbgrader's
    # own work (40 - 60 s, at least half: 20 s), and the tests that ran before keep their points.
    nb = fx.correct(ch)
    nb.cells += [nbformat.v4.new_code_cell("import time; time.sleep(0.5)") for _ in range(200)]
    _put(tmp_path / "subs" / "slowpoke", nb)
    started = time.perf_counter()
    run = ekf_course(
        "grade", str(tmp_path / "subs"), "--out", str(tmp_path / "out"), "--seed", SEED,
        "--job-timeout", "40",
    )  # fmt: skip
    seconds = time.perf_counter() - started
    assert run.returncode == 0 and "Traceback" not in run.stdout + run.stderr, run.stdout[-2000:]
    row = _rows(tmp_path / "out" / "report.csv")["slowpoke"]
    assert "the notebook ran longer than 20 s in all" in row["reason"], row["reason"]
    assert "(--job-timeout)" in row["reason"]
    assert float(row["score"]) == 7.0, row["reason"]  # its tests ran before the added cells
    assert seconds < 40 + 30, seconds  # the ceiling, and the batch's own start and export


# --- a rejected file and the exports -------------------------------------------------------------------------


@pytest.mark.slow
def test_a_rejected_file_adds_no_chapter_to_the_gradebook_or_the_exports(tmp_path, ch):
    # An empty ch09 file beside one student's ch01 gave every classmate a ch09 of 0 in grades.csv and
    # lms.csv (importing that lms.csv would have written zeros over the class's ch09 grades).
    other = "ch09_debugging"
    _put(tmp_path / "subs" / "alice", fx.correct(ch))
    _put(tmp_path / "subs" / "bob", fx.correct(ch))
    (tmp_path / "subs" / "bob" / f"{other}.ipynb").write_bytes(b"")
    run = ekf_course("grade", str(tmp_path / "subs"), "--out", str(tmp_path / "out"), "--seed", SEED)
    assert run.returncode == 0 and "Traceback" not in run.stdout + run.stderr, run.stdout[-2000:]
    assert f"{other}: every file for it was rejected; it is left out of the gradebook" in run.stdout
    out = tmp_path / "out"
    for name in ("grades.csv", "lms.csv"):
        text = (out / name).read_text(encoding="utf-8")
        assert other not in text and CH in text, (name, text)
    with open(out / "report.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    (rejected,) = [r for r in rows if r["assignment"] == other]
    assert rejected["student_id"] == "bob" and rejected["status"] == "rejected"
    assert "is empty" in rejected["reason"]
    assert {(r["student_id"], r["status"], r["score"]) for r in rows if r["assignment"] == CH} == {
        ("alice", "graded", "7.0"),
        ("bob", "graded", "7.0"),
    }
