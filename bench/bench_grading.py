"""Grading cost, as ratios from one run (not part of the test suite).

    python bench/bench_grading.py [--n 40] [--chapter ch05_ekf_update] [--parts one,jobs,sandbox,notebook,cluster]

1. one submission: ``ekf-course grade`` of a folder with one correct notebook (autograde, feedback,
   export; nbgrader's template gradebook already cached) against a bare
   ``jupyter nbconvert --to notebook --execute`` of the same notebook — target ≤ 1.5×; the median
   of 3 alternating runs of each; also the per-submission cost inside a batch (the job's own time);
2. throughput: the same command on N submissions (a mix of the corpus' correct, buggy and blank
   notebooks) with ``--jobs 1`` and ``--jobs 2`` — target ≥ 1.7× on 2 cores;
3. the sandbox's cost: the N submissions with ``--jobs 2``, every kernel in its bubblewrap sandbox
   against ``--no-sandbox``, in the order sandbox, none, none, sandbox (so a drift in the machine's
   load hits both alike) — target ≤ 1.1×; also the grades, which must be identical;
4. one notebook: the chapter's correct notebook executed by the grader's executor with the
   sandboxed kernel and with the plain one, alternating, the median of 8 each (what the sandbox adds
   per submission, without the batch's noise);
5. a Dask cluster (needs the cluster extra): the N submissions with ``--jobs 1`` here, then with
   ``--scheduler`` on a ``distributed.LocalCluster`` of one worker process, then of two (one thread each,
   on loopback; a fresh cluster for each, so each pays its workers' start-up, as a batch on a new
   cluster would) — the throughput ratio of two workers to one, target ≥ 1.7× on 2 cores; also what a
   one-worker cluster costs against a local job, and whether the three ``grades.csv`` are identical.
   Not in the default parts.

The throughput timings are one wall-clock run each; the machine should be otherwise idle.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from autograder.fixtures import make_fixtures as fx  # noqa: E402

BIN = Path(sys.executable).parent
REPEAT = 3
MIX = (
    "correct",
    "blank",
    "flip-dphi-dx",
    "nan",
    "scalar-missing-wrap",
    "renamed-function",
    "returns-none",
    "degrees",
)


def _env() -> dict:
    return {**os.environ, "PATH": str(BIN) + os.pathsep + os.environ.get("PATH", "")}


def _timed(cmd, cwd) -> float:
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True)
    took = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return took


def _grade(subs: Path, out: Path, jobs: int, *extra) -> float:
    return _timed(
        [BIN / "ekf-course", "grade", subs, "--out", out, "--jobs", str(jobs), "--seed", "1", *extra],
        out.parent,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=40, help="submissions for the throughput run (default 40)")
    parser.add_argument("--chapter", default="ch05_ekf_update")
    parser.add_argument(
        "--parts", default="one,jobs,sandbox,notebook", help="which parts to run (default: all)"
    )
    args = parser.parse_args(argv)
    parts = set(args.parts.split(","))

    work = Path(tempfile.mkdtemp(prefix="ekf-bench-"))
    ch = fx.load_chapter(args.chapter)
    cases = {c.name: c for c in fx.GENERIC + fx.CHAPTER_CASES.get(args.chapter, [])}
    mix = [m for m in MIX if m in cases]

    one = work / "one" / "student"
    one.mkdir(parents=True)
    notebook = one / f"{args.chapter}.ipynb"
    notebook.write_text(fx._text(fx.correct(ch)), encoding="utf-8")
    many = work / "many"
    for i in range(args.n):
        name = mix[i % len(mix)]
        folder = many / f"s{i:03d}-{name}"
        folder.mkdir(parents=True)
        (folder / f"{args.chapter}.ipynb").write_text(fx._text(cases[name].build(ch, REPO)), encoding="utf-8")

    print(f"chapter {args.chapter}; {os.cpu_count()} cores; work in {work}", flush=True)
    _grade(work / "one", work / "warm", 1)  # fills nbgrader's template cache, as any earlier run would
    if "one" in parts:
        _one(work, notebook, one)
    if "jobs" in parts:
        _throughput(work, many, args.n)
    if "sandbox" in parts:
        _sandbox_cost(work, many, args.n)
    if "notebook" in parts:
        os.environ["PATH"] = _env()["PATH"]
        _notebook(work, ch)
    if "cluster" in parts:
        _cluster(work, many, args.n)
    shutil.rmtree(work, ignore_errors=True)
    return 0


def _one(work: Path, notebook: Path, one: Path) -> None:
    bares, grades, jobs = [], [], []
    bare_cmd = [
        BIN / "jupyter",
        "nbconvert",
        "--to",
        "notebook",
        "--execute",
        notebook,
        "--output",
        work / "b",
    ]
    for k in range(REPEAT):  # alternate, so a burst of load on the machine hits both alike
        bares.append(_timed(bare_cmd, one))
        grades.append(_grade(work / "one", work / f"g{k}", 1))
        jobs.append(json.loads((work / f"g{k}" / "report.json").read_text())[0]["seconds"])
    bare, graded, job = (statistics.median(v) for v in (bares, grades, jobs))
    print(f"median of {REPEAT} alternating runs of each:")
    print(f"bare nbconvert --execute         {bare:7.1f} s")
    print(f"ekf-course grade, 1 submission   {graded:7.1f} s   ratio {graded / bare:.2f}  (target ≤ 1.5)")
    print(f"  the submission's own job       {job:7.1f} s   ratio {job / bare:.2f}  (autograde + feedback)")


def _throughput(work: Path, many: Path, n: int) -> None:
    t1 = _grade(many, work / "j1", 1)
    t2 = _grade(many, work / "j2", 2)
    same = (work / "j1" / "grades.csv").read_bytes() == (work / "j2" / "grades.csv").read_bytes()
    print(f"{n} submissions, --jobs 1        {t1:7.1f} s   ({t1 / n:.2f} s per submission)")
    print(f"{n} submissions, --jobs 2        {t2:7.1f} s   throughput ratio {t1 / t2:.2f}  (target ≥ 1.7)")
    print(f"grades.csv identical for --jobs 1 and 2: {same}")


def _sandbox_cost(work: Path, many: Path, n: int) -> None:
    times = {"sandbox": [], "none": []}
    for k, kind in enumerate(("sandbox", "none", "none", "sandbox")):
        extra = () if kind == "sandbox" else ("--no-sandbox",)
        times[kind].append(_grade(many, work / f"s{k}-{kind}", 2, *extra))
    boxed, bare = sum(times["sandbox"]), sum(times["none"])
    grades = {
        kind: (work / f"s{k}-{kind}" / "grades.csv").read_bytes() for k, kind in ((0, "sandbox"), (1, "none"))
    }
    print(f"{n} submissions, --jobs 2, sandboxed    {', '.join(f'{t:.1f}' for t in times['sandbox'])} s")
    print(f"{n} submissions, --jobs 2, --no-sandbox {', '.join(f'{t:.1f}' for t in times['none'])} s")
    print(f"sandbox cost ratio {boxed / bare:.3f}  (target ≤ 1.1)")
    print(f"grades.csv identical with and without the sandbox: {grades['sandbox'] == grades['none']}")
    if grades["sandbox"] != grades["none"]:
        _show_differences(work / "s0-sandbox" / "report.csv", work / "s1-none" / "report.csv")


def _cluster(work: Path, many: Path, n: int) -> None:
    from distributed import LocalCluster

    local = _grade(many, work / "c-local", 1)
    times = {}
    for workers in (1, 2):
        with LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster:
            times[workers] = _grade(many, work / f"c{workers}", 1, "--scheduler", cluster.scheduler_address)
    csvs = [(work / name / "grades.csv").read_bytes() for name in ("c-local", "c1", "c2")]
    print(f"{n} submissions, --jobs 1 (local)          {local:7.1f} s   ({local / n:.2f} s per submission)")
    print(
        f"{n} submissions, Dask, 1 worker            {times[1]:7.1f} s   ratio to local {times[1] / local:.2f}"
    )
    print(
        f"{n} submissions, Dask, 2 workers           {times[2]:7.1f} s   "
        f"throughput ratio {times[1] / times[2]:.2f}  (target ≥ 1.7)"
    )
    print(f"grades.csv identical for local, 1 worker, 2 workers: {csvs[0] == csvs[1] == csvs[2]}")


def _show_differences(a: Path, b: Path) -> None:
    """The rows whose score differs between two report.csv files, with both reasons."""
    import csv

    rows = [{r["student_id"]: r for r in csv.DictReader(open(p, encoding="utf-8"))} for p in (a, b)]
    for student, row in rows[0].items():
        other = rows[1].get(student, {})
        if row["score"] != other.get("score"):
            print(f"  {student}: {row['score']} sandboxed, {other.get('score')} without")
            print(f"    sandboxed: {row['reason'][:300]}")
            print(f"    without:   {other.get('reason', '')[:300]}")


def _notebook(work: Path, ch, repeat: int = 8) -> None:
    import copy

    from autograder.executor import GuardedExecute

    folder = work / "notebook"
    folder.mkdir()
    nb = fx.correct(ch)
    times = {True: [], False: []}
    for k in range(repeat):
        for boxed in (True, False) if k % 2 == 0 else (False, True):
            run = GuardedExecute(
                timeout=60, interrupt_on_timeout=True, raise_on_iopub_timeout=False, sandbox=boxed
            )
            run.kernel_name = "python3"
            start = time.perf_counter()
            run.preprocess(copy.deepcopy(nb), {"metadata": {"path": str(folder)}})
            times[boxed].append(time.perf_counter() - start)
    boxed, bare = statistics.median(times[True]), statistics.median(times[False])
    print(f"the correct notebook, executed (median of {repeat} alternating runs each):")
    print(
        f"  sandboxed {boxed:.2f} s, plain {bare:.2f} s   ratio {boxed / bare:.3f}  (kernel start included)"
    )


if __name__ == "__main__":
    sys.exit(main())
