"""The first build of the book: chapters read (and executed) one at a time against in parallel.

    python bench/bench_build.py [--repeat 2]

A first build, or one after ``ekf_ref`` changed, executes every chapter; that is the wait of the
README's first command and of CI. Each round copies the repository's tracked files (``git ls-files``)
and its vendored assets into a fresh temporary folder and runs ``ekf-course build`` there twice from
an empty ``book/_build``: once with ``EKF_BUILD_JOBS=1`` and once with the default
(:func:`ekf_course.book.build_jobs` processes), alternating which goes first so that a drift in the
machine's load hits both alike. Printed: each run's wall time of the ``jupyter-book build`` step and
of the whole command, the medians and their ratio. The kernels import the copy's packages
(``PYTHONPATH``), so the copy is what is measured.
"""

from __future__ import annotations

import argparse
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

from ekf_course import book  # noqa: E402

STEP = re.compile(r"jupyter-book build: ([\d.]+) s")


def copy_repo(dest: Path) -> Path:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split("\0")):
        src = REPO / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    shutil.copytree(REPO / "book" / "_vendor", dest / "book" / "_vendor")
    return dest


def one_build(root: Path, jobs: str | None) -> tuple[float, float]:
    shutil.rmtree(root / "book" / "_build", ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(root)}
    env.pop("EKF_BUILD_JOBS", None)
    if jobs is not None:
        env["EKF_BUILD_JOBS"] = jobs
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "ekf_course.cli", "build"], cwd=root, env=env, capture_output=True, text=True
    )
    total = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"the build failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}")
    return float(STEP.search(proc.stdout).group(1)), total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2, help="rounds (each builds twice)")
    args = parser.parse_args()
    os.environ.pop("EKF_BUILD_JOBS", None)
    jobs = book.build_jobs()
    if book.vendor.missing():
        sys.exit(f"the book's offline assets are missing: {book.vendor.SETUP_HINT}")
    print(f"{os.cpu_count()} cores; default {jobs} reading processes; load {os.getloadavg()[0]:.1f}")
    runs: dict[str, list[tuple[float, float]]] = {"1": [], "default": []}
    with tempfile.TemporaryDirectory(prefix="bench-build-") as tmp:
        root = copy_repo(Path(tmp))
        for i in range(args.repeat):
            order = ["1", "default"] if i % 2 == 0 else ["default", "1"]
            for which in order:
                step, total = one_build(root, "1" if which == "1" else None)
                runs[which].append((step, total))
                label = "one at a time" if which == "1" else f"{jobs} at a time"
                print(f"  round {i + 1}, {label:<14}: jupyter-book {step:6.1f} s, whole build {total:6.1f} s")
    med = {
        k: (statistics.median(s for s, _ in v), statistics.median(t for _, t in v)) for k, v in runs.items()
    }
    print(
        f"median: one at a time {med['1'][0]:.1f} s (whole {med['1'][1]:.1f} s), "
        f"{jobs} at a time {med['default'][0]:.1f} s (whole {med['default'][1]:.1f} s); "
        f"parallel / serial = {med['default'][0] / med['1'][0]:.2f} (whole {med['default'][1] / med['1'][1]:.2f}); "
        f"load {os.getloadavg()[0]:.1f}"
    )


if __name__ == "__main__":
    main()
