"""How long a learner waits after shift-enter on a graded test cell, over every chapter, in one run.

    python bench/bench_test_cells.py [CHAPTER ...] [--repeat N] [--baseline DIR]

Executes each solution notebook (hidden tests included, as grading runs them) in a fresh kernel with
nbclient and reads the wall time of every graded test cell from nbclient's own timing metadata
(``execute_input`` to ``execute_reply``). Prints the slowest cells, the median, and the ratio of the
slowest to the median: issue 11's target is slowest ≤ 8 × median (and ≤ 2 s on a quiet 2-core
machine). With ``--repeat N`` each notebook runs N times and each cell keeps its fastest time, which
takes most of a shared machine's noise out. ``--baseline DIR`` runs another checkout's notebooks
with its own packages, chapter by chapter interleaved with this one, and prints both summaries (the
before and after of one run). Nothing is asserted: this is a benchmark, not a test.

Figures are drawn as in Jupyter: the kernels use IPython's inline backend, whatever
``MPLBACKEND`` says here (under ``agg`` a displayed figure is its repr only, and a check's figure,
the largest part of chapter 6's wait, would not be measured; grading sets ``agg`` on purpose).

Compiled modules. The kernels import ``ekf_ref`` and ``autograder`` from compiled bytecode, as on
a learner's machine, where Python writes it at the first import (``--bytecode cached``, the
default: compiled once into a temporary ``PYTHONPYCACHEPREFIX`` before the first run).
``--bytecode none`` keeps this process's environment; on the project's machine that has
``PYTHONDONTWRITEBYTECODE=1`` and no bytecode, so every import compiles from source (the first
cell's, and any a check makes lazily inside a test cell, which then inflates that cell).
"""

from __future__ import annotations

import argparse
import compileall
import os
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import nbformat
from nbclient import NotebookClient

REPO = Path(__file__).resolve().parents[1]


def _seconds(cell) -> float | None:
    timing = cell.metadata.get("execution", {})
    start, end = timing.get("iopub.execute_input"), timing.get("shell.execute_reply")
    if not (start and end):
        return None
    parse = lambda s: datetime.fromisoformat(s.replace("Z", "+00:00"))  # noqa: E731
    return (parse(end) - parse(start)).total_seconds()


def graded_cell_times(path: Path) -> dict[str, float]:
    """Execute one notebook; the seconds of each graded test cell by its grade id."""
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    out = {}
    for cell in nb.cells:
        meta = cell.metadata.get("nbgrader", {})
        if cell.cell_type == "code" and meta.get("grade") and "points" in meta:
            seconds = _seconds(cell)
            if seconds is not None:
                out[meta["grade_id"]] = seconds
    return out


def _run(root: Path, chapter: str) -> dict[str, float]:
    """One execution of ``chapter``'s solution notebook of the checkout at ``root``; its kernel
    imports that checkout's packages (PYTHONPATH) when it is not this one."""
    env = os.environ.get("PYTHONPATH")
    if root != REPO:
        os.environ["PYTHONPATH"] = str(root) + (os.pathsep + env if env else "")
    try:
        return graded_cell_times(root / "solutions" / chapter / f"{chapter}.ipynb")
    finally:
        if env is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = env


def _summary(label: str, best: dict[tuple[str, str], float], repeat: int, top: int) -> None:
    times = sorted(best.items(), key=lambda kv: kv[1])
    median = statistics.median(best.values())
    print(f"\n{label}: slowest graded test cells (fastest of {repeat} run(s) each):")
    for (chapter, gid), seconds in times[-top:][::-1]:
        print(f"  {seconds:6.2f} s  {seconds / median:5.1f} × median   {chapter} {gid}")
    slowest = times[-1][1]
    print(
        f"{label}: {len(times)} graded cells: median {median:.2f} s, slowest {slowest:.2f} s, "
        f"slowest / median = {slowest / median:.1f} (target ≤ 8, and ≤ 2 s)"
    )


def _compile(roots) -> None:
    """Bytecode for each checkout's packages in a temporary cache the kernels read (and write, for
    anything else they import), whatever ``PYTHONDONTWRITEBYTECODE`` says."""
    prefix = tempfile.mkdtemp(prefix="ekf-bench-pycache-")
    os.environ["PYTHONPYCACHEPREFIX"] = prefix
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    sys.pycache_prefix = prefix  # (compileall writes where this process would)
    for root in roots:
        for package in ("ekf_ref", "autograder"):
            compileall.compile_dir(root / package, quiet=1)
    print(f"bytecode: compiled into {prefix}", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("chapters", nargs="*", help="chapter folders (default: every chapter)")
    parser.add_argument("--repeat", type=int, default=1, help="runs per notebook; the fastest counts")
    parser.add_argument("--top", type=int, default=8, help="how many of the slowest cells to list")
    parser.add_argument(
        "--baseline",
        default=None,
        help="another checkout (e.g. `git archive main | tar -x -C DIR`), run interleaved with this one",
    )
    parser.add_argument(
        "--bytecode",
        choices=("cached", "none"),
        default="cached",
        help="cached: the kernels import compiled modules, as on a learner's machine (default); "
        "none: this environment as it is",
    )
    args = parser.parse_args(argv)
    # The kernels draw figures as in Jupyter (the inline backend renders each displayed figure to a
    # PNG): under MPLBACKEND=agg a displayed figure is only its repr, and its wait would be missed.
    os.environ.pop("MPLBACKEND", None)
    os.environ.setdefault("EKF_DEMO_MODE", "static")
    roots = {"this checkout": REPO}
    if args.baseline:
        roots["baseline"] = Path(args.baseline).resolve()
    if args.bytecode == "cached":
        _compile(roots.values())
    chapters = sorted(p.name for p in (REPO / "solutions").iterdir() if p.is_dir())
    if args.chapters:
        chapters = [c for c in chapters if c in args.chapters]
    best: dict[str, dict[tuple[str, str], float]] = {label: {} for label in roots}
    repeat = max(1, args.repeat)
    for chapter in chapters:
        for _ in range(repeat):
            for label, root in roots.items():  # interleaved: a busy minute slows both alike
                if not (root / "solutions" / chapter).is_dir():
                    continue
                start = time.perf_counter()
                for gid, seconds in _run(root, chapter).items():
                    key = (chapter[:4], gid)
                    best[label][key] = min(seconds, best[label].get(key, float("inf")))
                print(f"  {chapter:<24} {label:<14} {time.perf_counter() - start:6.1f} s", flush=True)
    if not best["this checkout"]:
        print("no graded cells found", file=sys.stderr)
        return 1
    for label in roots:
        _summary(label, best[label], repeat, args.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
