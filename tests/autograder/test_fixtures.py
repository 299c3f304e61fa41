"""The hostile-submission corpus, graded through nbgrader by `ekf-course grade`.

Each case of autograder/fixtures (generated into a temporary folder from the chapters as they are
now) must get its expected status, score and message fragments; no submission may be lost; the
committed manifest must be what the generator computes; and each chapter's correct code must pass
its own test cells at 200 hidden seeds (chapter 5; EKF_SEEDS=N adds the others at N seeds).
`EKF_FIXTURES=all` grades the generic cases of every chapter, not only chapter 5's.
"""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import nbformat
import pytest

from autograder.fixtures import make_fixtures as fx
from autograder.grading.batch import JobSettings, LocalPool, grade
from autograder.run.judge import judged_calls

REPO = Path(__file__).resolve().parents[2]
GENERIC = None if os.environ.get("EKF_FIXTURES", "").strip().lower() == "all" else fx.DEFAULT_GENERIC
EXPECTED = fx.expectations(generic=GENERIC)
#: Seconds per cell while grading the corpus: the two hang cases cost this much each (and the one
#: ignoring the interrupt autograder.run.kernel_probe.PROBE_SECONDS more). Set from measurement
#: (`python bench/bench_grading.py --parts cells`, bench/README.md, 2026-12-17, 2 cores shared
#: with other work): the slowest cell of any chapter's correct notebook, hidden tests included
#: (in ten chapters of eleven the first import cell), took 0.97 and 1.97 s one notebook at a time
#: and 1.89 and 3.52 s busy (two notebooks at once beside two CPU-bound processes, load 6-8), at
#: most 4.0 s in a third, busier run. 12 s is 3x that worst busy cell. The corpus' heaviest cell
#: that must finish, ch05-print-100mb's 100 MB print, took at most 4.9 s in that run (2.4x).
TIMEOUT = 12
#: Hidden seeds: 200 for chapter 5, the reference chapter. The other chapters' checks are swept over
#: seeds by their own tests (tests/autograder/test_<concept>.py); ``EKF_SEEDS=N`` runs their test
#: cells here too, at N seeds. With EKF_SEEDS=200 every chapter passed all 200 (698 s on 2 cores,
#: ch06 alone 357 s), too long for CI.
SEEDS_REFERENCE = 200
SEEDS_OTHERS = int(os.environ.get("EKF_SEEDS", "0"))
SEEDED = [c for c in fx.chapters() if c in fx.DEFAULT_GENERIC or SEEDS_OTHERS > 0]


def test_committed_manifest_is_what_the_generator_computes():
    expected, readme = fx.manifest()
    assert (fx.HERE / "expected.json").read_text(encoding="utf-8") == expected, (
        "run `python -m autograder.fixtures.make_fixtures --manifest`"
    )
    assert (fx.HERE / "README.md").read_text(encoding="utf-8") == readme


def test_the_graded_corpus_holds_every_chapters_correct_notebook():
    # tests/test_pipeline.py grades only two chapters' solutions through stock nbgrader because
    # the corpus grades every chapter's correct notebook; this keeps that true.
    correct = {e["assignment"] for e in EXPECTED if e["student"].endswith("-correct")}
    assert correct == set(fx.chapters())


def test_every_case_builds_for_every_chapter(tmp_path):
    written = fx.generate(tmp_path, generic=None)
    assert len(written) == len({e["student"] for e in written})
    for e in written:
        assert (tmp_path / e["student"] / e["file"]).stat().st_size > 0


def test_each_chapter_case_changes_the_solution(tmp_path):
    for name, cases in fx.CHAPTER_CASES.items():
        if name not in fx.chapters():
            continue
        ch = fx.load_chapter(name)
        right = nbformat.writes(fx.correct(ch))
        for case in cases:
            assert nbformat.writes(case.build(ch, REPO)) != right, case.name


#: The tests of the graded corpus run on one xdist worker (--dist loadgroup), which grades it once.
ONE_WORKER = pytest.mark.xdist_group("corpus")


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    subs = tmp_path_factory.mktemp("corpus")
    fx.generate(subs, generic=GENERIC)
    out = tmp_path_factory.mktemp("graded") / "grading"
    grade(
        subs, out, runner=LocalPool(2), settings=JobSettings(timeout=TIMEOUT), seed=2026, log=lambda m: None
    )
    with open(out / "report.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return subs, out, rows


@pytest.mark.slow
@pytest.mark.parametrize("case", EXPECTED, ids=[e["student"] for e in EXPECTED])
@ONE_WORKER
def test_case_gets_its_expected_outcome(corpus, case):
    _, _, rows = corpus
    (row,) = [r for r in rows if r["student_id"] == case["student"] and r["assignment"] == case["assignment"]]
    text = row["reason"] + " " + row["flags"]
    assert row["status"] == case["status"], text
    assert float(row["score"]) == case["score"], text
    assert float(row["max_score"]) == case["max_score"]
    missing = [f for f in case["fragments"] if f not in text]
    assert not missing, text


@pytest.mark.slow
@ONE_WORKER
def test_no_submission_is_lost(corpus):
    subs, out, rows = corpus
    students = {p.name for p in subs.iterdir() if p.is_dir()}
    assert students <= {r["student_id"] for r in rows}
    with open(out / "grades.csv", newline="", encoding="utf-8") as fh:
        assert students == {r["student_id"] for r in csv.DictReader(fh)}
    assert all(r["status"] and r["reason"] for r in rows)


@pytest.mark.slow
@ONE_WORKER
def test_every_chapters_correct_notebook_runs_without_an_error(corpus):
    # Not only full marks: no cell of it fails in the grader's sandbox either (a package the
    # notebook imports but the sandbox does not show would fail a prose cell, not a test).
    _, _, rows = corpus
    correct = {
        r["student_id"]: r["reason"]
        for r in rows
        if r["student_id"].endswith("-correct") and r["status"] != "missing"  # its own chapter's row
    }
    assert correct and all(reason == "all tests pass" for reason in correct.values()), correct


# --- correct code never fails ----------------------------------------------------------------------------

#: Run in the correct notebook's kernel after its cells: every hidden check call of every test cell,
#: as the judge makes it (the same check, the same wire format both ways; only the transport is
#: in-process), at each seed.
_LOOP = """
import json as _json
from autograder.checks.transport import LocalLearner as _LocalLearner
from autograder.run.judge import judged_calls as _judged_calls, load_checks as _load_checks
_checks, _learner, _failures, _ran = _load_checks(), _LocalLearner(globals()), [], 0
for _gid, _src in %(tests)r:
    for _call in [c for c in _judged_calls(_src) if c.hidden]:
        for _seed in range(%(seeds)d):
            _ran += 1
            try:
                _checks[_call.check].run(_learner, _seed, _call.names, **_call.options)
            except BaseException as _exc:
                _failures.append([_seed, _gid, type(_exc).__name__, str(_exc)[:300]])
print("FAILURES" + _json.dumps([_ran, _failures]))
"""


@pytest.mark.slow
@pytest.mark.parametrize("chapter", SEEDED)
def test_correct_code_passes_its_test_cells_at_many_hidden_seeds(chapter):
    from nbclient import NotebookClient

    ch = fx.load_chapter(chapter)
    nb = fx.correct(ch)
    # The visible calls use the fixed visible seed (the corpus' "correct" case runs them); the
    # hidden ones are what varies with the seed.
    tests = [(c.metadata["nbgrader"]["grade_id"], c.source) for c in ch.tests()]
    seeds = SEEDS_REFERENCE if chapter in fx.DEFAULT_GENERIC else SEEDS_OTHERS
    nb.cells.append(nbformat.v4.new_code_cell(_LOOP % {"seeds": seeds, "tests": tests}))
    os.environ["PATH"] = str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")
    client = NotebookClient(nb, timeout=1200, kernel_name="python3", allow_errors=True)
    client.execute(cwd=str(REPO / "solutions" / chapter))
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs if o.get("output_type") == "stream")
    errors = [o for o in nb.cells[-1].outputs if o.get("output_type") == "error"]
    assert not errors and "FAILURES" in text, errors or text[-2000:]
    ran, failures = json.loads(text.split("FAILURES", 1)[1].strip().splitlines()[0])
    hidden = sum(c.hidden for _, src in tests for c in judged_calls(src))
    assert hidden >= len(tests) and ran == hidden * seeds  # every test cell has its hidden check
    assert failures == [], failures[:5]
