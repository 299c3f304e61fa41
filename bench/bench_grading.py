"""Grading cost, as ratios from one run (not part of the test suite).

    python bench/bench_grading.py [--n 40] [--chapter ch05_ekf_update] [--parts one,jobs,sandbox,notebook,cluster]
    python bench/bench_grading.py --parts corpus,jobs --baseline DIR [--repeat 2] [--timeout 15] [--baseline-timeout 15]
    python bench/bench_grading.py --parts cells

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
5b. Dask against the local pool (``--parts dask``, needs the cluster extra; ``--repeat`` rounds, at
   least 2): the N submissions with ``--jobs 2`` and on a ``LocalCluster`` of two one-thread worker
   processes (loopback), on the same cores, alternating (local, then Dask; then Dask, then local...).
   Each Dask round grades the batch twice on one fresh cluster: first on new workers (their
   forkserver's start, trial sandbox and warm-up inside the timing, as the first batch on a new
   cluster), then again on the same workers (as every later batch); the cluster's own start is
   outside. Prints each run's wall time and CPU seconds (all its processes, :func:`_tree_cpu`: what
   the shared machine's load changes least), the load average before and after it, the medians and
   their ratios to ``--jobs 2`` (target ≤ 1.05), and whether ``grades.csv`` and ``report.csv`` are
   byte-identical across all the runs.

6. the fixture corpus (``--parts corpus``): the 61 cases of ``autograder/fixtures`` that
   ``tests/autograder/test_fixtures.py`` grades, with ``--jobs 2``, ``--timeout`` (default 15, the
   test's) and seed 2026, as that test does: the wall time, submissions per second, and the slowest
   submissions (the hang cases);
7. the slowest cell (``--parts cells``): every chapter's solution notebook (hidden tests included,
   as grading runs the correct submission) executed by the grader's sandboxed executor, each code
   cell's wall time (the guard's restore before a test cell included), once on the quiet machine
   (one notebook at a time) and once busy (two at a time, as ``--jobs 2``, while as many CPU-bound
   processes as the machine has cores spin beside them): what the corpus' per-cell ``TIMEOUT``
   is set from. Not in the default parts.

``--baseline DIR`` (another checkout, e.g. ``git archive main | tar -x -C DIR``) runs that
checkout's grading beside this one's in ``jobs`` and ``corpus``, alternating (this, baseline, then
baseline, this with ``--repeat 2``), with the same interpreter and that checkout's packages first
on ``PYTHONPATH``; it prints both, their ratio, and whether ``grades.csv``, ``report.csv`` and every
feedback file are byte-identical between the two.

The throughput timings are one wall-clock run each; the machine should be otherwise idle.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from autograder.course_files import chapter_notebook, chapters  # noqa: E402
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


def _env(root: Path = REPO) -> dict:
    env = {**os.environ, "PATH": str(BIN) + os.pathsep + os.environ.get("PATH", "")}
    if root != REPO:  # that checkout's packages before this one's (an editable install's finder)
        env["PYTHONPATH"] = str(root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _timed(cmd, cwd, root: Path = REPO) -> float:
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=_env(root), capture_output=True, text=True)
    took = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return took


def _grade(subs: Path, out: Path, jobs: int, *extra, root: Path = REPO) -> float:
    return _timed(
        [BIN / "ekf-course", "grade", subs, "--out", out, "--jobs", str(jobs), "--seed", "1", *extra],
        out.parent,
        root,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=40, help="submissions for the throughput run (default 40)")
    parser.add_argument("--chapter", default="ch05_ekf_update")
    parser.add_argument(
        "--parts",
        default="one,jobs,sandbox,notebook",
        help="which parts to run (default: one,jobs,sandbox,notebook; also corpus, cells, cluster, dask)",
    )
    parser.add_argument("--baseline", default=None, help="another checkout, run beside this one")
    parser.add_argument("--repeat", type=int, default=1, help="rounds of the baseline comparison")
    parser.add_argument("--timeout", type=int, default=15, help="seconds per cell for --parts corpus")
    parser.add_argument(
        "--baseline-timeout",
        type=int,
        default=None,
        help="the baseline's seconds per cell for --parts corpus (default: --timeout), for the "
        "corpus as each checkout's test_fixtures.py grades it",
    )
    args = parser.parse_args(argv)
    parts = set(args.parts.split(","))
    roots = {"this checkout": REPO}
    if args.baseline:
        roots["baseline"] = Path(args.baseline).resolve()
        if not (roots["baseline"] / "autograder" / "__init__.py").is_file():
            raise SystemExit(f"--baseline {roots['baseline']}: not a checkout of the course (no autograder/)")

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
    for k, root in enumerate(roots.values()):  # fills nbgrader's template cache, as any earlier run would
        _grade(work / "one", work / f"warm{k}", 1, root=root)
    if "cells" in parts:
        _cells()
    if "corpus" in parts:
        timeouts = {"this checkout": args.timeout, "baseline": args.baseline_timeout or args.timeout}
        _corpus(work, roots, timeouts, args.repeat)
    if "one" in parts:
        _one(work, notebook, one)
    if "jobs" in parts and len(roots) > 1:
        _throughput_side_by_side(work, many, args.n, roots, args.repeat)
    elif "jobs" in parts:
        _throughput(work, many, args.n)
    if "sandbox" in parts:
        _sandbox_cost(work, many, args.n)
    if "notebook" in parts:
        os.environ["PATH"] = _env()["PATH"]
        _notebook(work, ch)
    if "cluster" in parts:
        _cluster(work, many, args.n)
    if "dask" in parts:
        _dask_against_local(work, many, args.n, max(2, args.repeat))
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


def _rounds(roots: dict, repeat: int) -> list[tuple[str, Path]]:
    """This checkout and the baseline alternating: A B, then B A, ... (a drift in load hits both)."""
    order = list(roots.items())
    return [pair for k in range(max(1, repeat)) for pair in (order if k % 2 == 0 else order[::-1])]


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


#: Where one stream output of a feedback page ends and the next of the same stream begins.
_SPLIT_STREAM = re.compile(
    r'(output_stream output_(\w+) output_text">\n<pre>(?:(?!</pre>).)*?)</pre>\n</div>\n</div>\n'
    r'<div class="output_area">\n<div class="prompt"></div>\n'
    r'<div class="output_subarea output_stream output_\2 output_text">\n<pre>',
    re.S,
)


#: A cell's id on a feedback page: random for a cell the grader put back (a deleted one).
_CELL_ID = re.compile(r'id="cell-id=[0-9a-f-]+"')


def _joined(page: bytes) -> bytes:
    """A feedback page with consecutive outputs of one stream joined and cell ids blanked, where two
    runs of the same code with the same seed differ (main against main: 30 of the corpus' 58 pages,
    all of them in the first, 3 in the second). nbclient keeps each stream message as an output of
    its own, and how a kernel's prints fall into messages depends on timing; a cell put back in
    place of a deleted one gets a random id."""
    text, n = page.decode("utf-8"), 1
    while n:
        text, n = _SPLIT_STREAM.subn(r"\1", text)
    return _CELL_ID.sub('id="cell-id="', text).encode("utf-8")


def _same_outcome(a: Path, b: Path) -> str:
    """Whether two course directories hold byte-identical CSVs and feedback, in words."""
    words = []
    for name in ("grades.csv", "report.csv"):
        same = (a / name).read_bytes() == (b / name).read_bytes()
        words.append(f"{name} {'identical' if same else 'DIFFER'}")
    fa, fb = _tree(a / "feedback"), _tree(b / "feedback")
    raw = sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k))
    differ = [k for k in raw if k not in fa or k not in fb or _joined(fa[k]) != _joined(fb[k])]
    words.append(
        f"{len(fa)} feedback pages identical ({len(fa) - len(raw)} byte for byte, the others once "
        "split stream outputs are joined and cell ids blanked)"
        if not differ
        else f"feedback DIFFERS in {len(differ)} of {len(set(fa) | set(fb))} pages: {', '.join(differ[:5])}"
    )
    if (a / "report.csv").read_bytes() != (b / "report.csv").read_bytes():
        _show_differences(a / "report.csv", b / "report.csv")
    return "; ".join(words)


def _throughput_side_by_side(work: Path, many: Path, n: int, roots: dict, repeat: int) -> None:
    times: dict = {}
    for label, root in _rounds(roots, repeat):
        for jobs in (1, 2):
            out = work / f"t-{label.split()[0]}-{jobs}-{len(times.get((label, jobs), []))}"
            times.setdefault((label, jobs), []).append(_grade(many, out, jobs, root=root))
            print(f"  {label:<14} --jobs {jobs}  {times[(label, jobs)][-1]:7.1f} s", flush=True)
    print(f"{n} submissions (the corpus mix), median of {max(1, repeat)} run(s):")
    for jobs in (1, 2):
        new, old = (statistics.median(times[(label, jobs)]) for label in roots)
        print(
            f"  --jobs {jobs}: this checkout {new:6.1f} s ({n / new:.3f} submissions/s), "
            f"baseline {old:6.1f} s ({n / old:.3f}/s): ratio new/old {new / old:.2f}"
        )
    labels = [label.split()[0] for label in roots]
    print(
        f"  outcome, this checkout against the baseline (--jobs 2): "
        f"{_same_outcome(work / f't-{labels[0]}-2-0', work / f't-{labels[1]}-2-0')}"
    )


#: What ``--parts corpus`` runs in a fresh interpreter, in the checkout whose corpus it grades: the
#: test's corpus fixture (tests/autograder/test_fixtures.py), and the seconds it took.
CORPUS_SCRIPT = """
import json, sys, time
from pathlib import Path
subs, out, timeout = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
quiet = lambda m: None
try:
    from autograder.grading.batch import JobSettings, LocalPool, grade
    run = lambda: grade(subs, out, runner=LocalPool(2), settings=JobSettings(timeout=timeout), seed=2026, log=quiet)
except ImportError:  # a baseline checkout from before the batch took a runner
    try:
        from autograder.grading.batch import grade
    except ImportError:  # ... or from before autograder/grading/
        from autograder.classroom import grade
    run = lambda: grade(subs, out=out, jobs=2, timeout=timeout, seed=2026, log=quiet)
from autograder.fixtures import make_fixtures as fx
subs.mkdir(parents=True)
fx.generate(subs, generic=fx.DEFAULT_GENERIC)
start = time.perf_counter()
done = run()
took = time.perf_counter() - start
print(json.dumps({"seconds": took, "n": len(done), "jobs": {s.student: s.seconds for s in done}}))
"""


def _corpus(work: Path, roots: dict, timeouts: dict, repeat: int) -> None:
    runs: dict = {label: [] for label in roots}
    first: dict = {}
    for label, root in _rounds(roots, repeat):
        tag = f"corpus-{label.split()[0]}-{len(runs[label])}"
        proc = subprocess.run(
            [
                sys.executable,
                "-c",
                CORPUS_SCRIPT,
                work / tag / "subs",
                work / tag / "grading",
                str(timeouts[label]),
            ],
            cwd=root,
            env=_env(root),
            capture_output=True,
            text=True,
        )
        if proc.returncode != 0:
            raise SystemExit(f"the corpus of {root} failed:\n{proc.stderr[-3000:]}")
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        runs[label].append(result)
        first.setdefault(label, work / tag / "grading")
        slow = sorted(result["jobs"].items(), key=lambda kv: -kv[1])[:3]
        print(
            f"  corpus, {label:<14} {result['seconds']:6.1f} s for {result['n']} submissions "
            f"({result['n'] / result['seconds']:.3f}/s); slowest: "
            + ", ".join(f"{k} {v:.1f} s" for k, v in slow),
            flush=True,
        )
    each = ", ".join(f"{label} {timeouts[label]} s" for label in roots)
    print(f"the fixture corpus, --jobs 2, timeout per cell {each}, median of {max(1, repeat)} run(s):")
    medians = {label: statistics.median(r["seconds"] for r in rs) for label, rs in runs.items()}
    for label, seconds in medians.items():
        jobs = statistics.median(statistics.median(r["jobs"].values()) for r in runs[label])
        print(f"  {label:<14} {seconds:6.1f} s; median submission {jobs:.2f} s")
    if len(roots) > 1:
        new, old = medians.values()
        print(f"  ratio this checkout / baseline: {new / old:.2f}")
        print(f"  outcome: {_same_outcome(*first.values())}")


def _cell_times(chapter: str, seed: int = 2026) -> list[tuple[int, float, str]]:
    """One execution of ``chapter``'s solution notebook by the sandboxed grading executor: each code
    cell's index, wall seconds and first line."""
    import copy

    import nbformat

    from autograder.run.executor import GuardedExecute, Listener

    class Clock(Listener):
        def __init__(self):
            self.start, self.times = {}, []

        def cell_started(self, index, cell):
            self.start[index] = time.perf_counter()

        def cell_done(self, index, cell):
            if index in self.start:
                line = next((x for x in cell.source.splitlines() if x.strip()), "")
                self.times.append((index, time.perf_counter() - self.start[index], line[:50]))

    os.environ["EKF_GRADING_SEED"] = str(seed)
    path = chapter_notebook(chapter, REPO)
    nb = nbformat.read(path, as_version=4)
    run = GuardedExecute(timeout=600, interrupt_on_timeout=True, raise_on_iopub_timeout=False, sandbox=True)
    run.kernel_name = "python3"
    run.listener = clock = Clock()
    run.preprocess(copy.deepcopy(nb), {"metadata": {"path": str(path.parent)}})
    return clock.times


def _spin() -> None:
    while True:
        pass


def _cells() -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    os.environ["PATH"] = _env()["PATH"]
    os.environ.setdefault("MPLBACKEND", "agg")
    names = chapters(REPO)
    slowest = {}
    for busy in (False, True):
        burners = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(os.cpu_count() or 1)]
        for p in burners if busy else []:
            p.start()
        try:
            with ProcessPoolExecutor(max_workers=2 if busy else 1) as pool:
                results = dict(zip(names, pool.map(_cell_times, names)))
        finally:
            for p in burners if busy else []:
                p.kill()
        what = f"busy (2 notebooks at once, {len(burners)} CPU-bound processes beside)" if busy else "quiet"
        print(f"slowest cell of each chapter's solution notebook, {what}:")
        for chapter, times in results.items():
            index, seconds, line = max(times, key=lambda t: t[1])
            print(f"  {chapter:<24} {seconds:6.2f} s  cell {index + 1}: {line}")
            slowest[(busy, chapter)] = seconds
        top = max(v for (b, _), v in slowest.items() if b == busy)
        print(f"  slowest of all, {what.split(' (')[0]}: {top:.2f} s", flush=True)
    busiest = max(v for (b, _), v in slowest.items() if b)
    print(f"a per-cell timeout of 3 × the slowest busy cell: {3 * busiest:.1f} s")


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


def _tree_cpu() -> float:
    """CPU seconds of this process and every live descendant, each with the children it has reaped:
    over one run, all the processes of a batch (the ``ekf-course`` command, its jobs and kernels, or
    the cluster's scheduler, workers, forkservers, jobs and kernels), whatever else the machine runs."""
    import psutil

    total = 0.0
    me = psutil.Process()
    for proc in [me, *me.children(recursive=True)]:
        try:
            t = proc.cpu_times()
        except psutil.Error:  # ended meanwhile: its parent has it among its children
            continue
        total += t.user + t.system + t.children_user + t.children_system
    return total


def _dask_against_local(work: Path, many: Path, n: int, repeat: int) -> None:
    from distributed import LocalCluster

    labels = ("--jobs 2", "Dask, new workers", "Dask, same workers")
    times: dict = {label: [] for label in labels}
    cpus: dict = {label: [] for label in labels}
    outs = []

    def run(label: str, *extra) -> None:
        out = work / f"d{len(outs)}"
        load, cpu = os.getloadavg()[0], _tree_cpu()
        times[label].append(_grade(many, out, 2 if not extra else 1, *extra))
        cpus[label].append(_tree_cpu() - cpu)
        outs.append(out)
        print(
            f"  {label:<20} {times[label][-1]:7.1f} s, {cpus[label][-1]:6.1f} s of CPU "
            f"(load {load:.1f} to {os.getloadavg()[0]:.1f})",
            flush=True,
        )

    for k in range(repeat):
        for what in ("local", "dask") if k % 2 == 0 else ("dask", "local"):
            if what == "local":
                run("--jobs 2")
                continue
            with LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
            ) as cluster:
                run("Dask, new workers", "--scheduler", cluster.scheduler_address)
                run("Dask, same workers", "--scheduler", cluster.scheduler_address)
    print(f"{n} submissions, median of {repeat} alternating rounds (load now {os.getloadavg()[0]:.1f}):")
    local, local_cpu = statistics.median(times[labels[0]]), statistics.median(cpus[labels[0]])
    for label in labels:
        seconds, cpu = statistics.median(times[label]), statistics.median(cpus[label])
        line = f"  {label:<20} {seconds:7.1f} s ({', '.join(f'{t:.1f}' for t in times[label])}), {cpu:6.1f} s of CPU"
        if label != labels[0]:
            line += f"; to --jobs 2: {seconds / local:.3f} wall (target ≤ 1.05), {cpu / local_cpu:.3f} CPU"
        print(line)
    for name in ("grades.csv", "report.csv"):
        same = len({(out / name).read_bytes() for out in outs}) == 1
        print(f"  {name} byte-identical in all {len(outs)} runs: {same}")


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

    from autograder.run.executor import GuardedExecute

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
