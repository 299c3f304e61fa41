"""How long a learner waits after shift-enter on a graded test cell, over every chapter, in one run.

    python bench/bench_test_cells.py [CHAPTER ...] [--repeat N]

Executes each solution notebook (hidden tests included, as grading runs them) in a fresh kernel with
nbclient and reads the wall time of every graded test cell from nbclient's own timing metadata
(``execute_input`` to ``execute_reply``). Prints the slowest cells, the median, and the ratio of the
slowest to the median: issue 11's target is slowest ≤ 8 × median (and ≤ 2 s on a quiet 2-core
machine). With ``--repeat N`` each notebook runs N times and each cell keeps its fastest time, which
takes most of a shared machine's noise out. Nothing is asserted: this is a benchmark, not a test.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("chapters", nargs="*", help="chapter folders (default: every chapter)")
    parser.add_argument("--repeat", type=int, default=1, help="runs per notebook; the fastest counts")
    parser.add_argument("--top", type=int, default=8, help="how many of the slowest cells to list")
    args = parser.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "agg")
    os.environ.setdefault("EKF_DEMO_MODE", "static")
    folders = sorted(p for p in (REPO / "solutions").iterdir() if p.is_dir())
    if args.chapters:
        folders = [p for p in folders if p.name in args.chapters]
    best: dict[tuple[str, str], float] = {}
    for folder in folders:
        path = folder / f"{folder.name}.ipynb"
        start = time.perf_counter()
        for _ in range(max(1, args.repeat)):
            for gid, seconds in graded_cell_times(path).items():
                key = (folder.name[:4], gid)
                best[key] = min(seconds, best.get(key, float("inf")))
        print(f"  {folder.name:<24} {time.perf_counter() - start:6.1f} s", flush=True)
    if not best:
        print("no graded cells found", file=sys.stderr)
        return 1
    times = sorted(best.items(), key=lambda kv: kv[1])
    median = statistics.median(best.values())
    print(f"\nslowest graded test cells (fastest of {max(1, args.repeat)} run(s) each):")
    for (chapter, gid), seconds in times[-args.top :][::-1]:
        print(f"  {seconds:6.2f} s  {seconds / median:5.1f} × median   {chapter} {gid}")
    slowest = times[-1][1]
    print(
        f"\n{len(times)} graded cells: median {median:.2f} s, slowest {slowest:.2f} s, "
        f"slowest / median = {slowest / median:.1f} (target ≤ 8, and ≤ 2 s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
