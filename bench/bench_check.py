"""The learner's wait: ``ekf-course check`` of a notebook against a bare nbconvert run of it.

    python bench/bench_check.py [--chapter ch05_ekf_update] [--repeat 5] [--case correct]

Both commands are run as a learner runs them, as fresh processes on the same file (a chapter's
correct notebook, or a corpus case, written to a temporary folder): ``ekf-course check NB`` and
``jupyter nbconvert --to notebook --execute NB --output OUT``. They alternate (check, bare, bare,
check, ...) so a drift in the machine's load hits both alike; the medians and their ratio are
printed, and the median CPU time of each (user + system of the command and the kernel it waited for),
which a loaded machine disturbs less than wall time. Target (issue 11): the check ≤ 1.3× the bare
run.

``--baseline DIR`` adds a third command, the check of another checkout (``git archive main | tar -x
-C DIR``), run as ``python -m ekf_course.cli check`` with ``PYTHONPATH=DIR``, in the same rotation.

``--profile`` adds where the check's own time goes, from its ``--timings`` report (one extra run):
reading and restoring the notebook, starting the kernel, the guard, each cell, the per-test-cell
restore, shutting the kernel down.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from autograder.fixtures import make_fixtures as fx  # noqa: E402

BIN = Path(sys.executable).parent


def _env() -> dict:
    return {**os.environ, "PATH": str(BIN) + os.pathsep + os.environ.get("PATH", "")}


#: CPU seconds (user + system) of each timed command and everything it waited for (the kernel).
CPU: dict[str, list[float]] = {}


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(cmd, cwd, env=None, name=None) -> float:
    cpu, start = _cpu(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env or _env(), capture_output=True, text=True)
    took = time.perf_counter() - start
    if proc.returncode not in (0, 1):
        sys.exit(f"{cmd[0]} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    if name:
        CPU.setdefault(name, []).append(_cpu() - cpu)
    return took


def _notebook(chapter: str, case: str, folder: Path) -> Path:
    ch = fx.load_chapter(chapter)
    if case == "correct":
        nb = fx.correct(ch)
    else:
        cases = {c.name: c for c in [*fx.GENERIC, *fx.CHAPTER_CASES.get(chapter, [])]}
        nb = cases[case].build(ch, REPO)
    path = folder / f"{chapter}.ipynb"
    nbformat.write(nb, path)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chapter", default="ch05_ekf_update")
    parser.add_argument("--case", default="correct", help="correct, or a corpus case's name")
    parser.add_argument("--repeat", type=int, default=5, help="runs of each command (default 5)")
    parser.add_argument("--profile", action="store_true", help="also print the check's own timings")
    parser.add_argument("--baseline", type=Path, help="another checkout's tree, checked in the same rotation")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = _notebook(args.chapter, args.case, folder)
        check = [str(BIN / "ekf-course"), "check", path.name]
        bare = [
            str(BIN / "jupyter"),
            "nbconvert",
            "--to",
            "notebook",
            "--execute",
            path.name,
            "--output",
            str(folder / "bare_out.ipynb"),
        ]
        commands = {"bare": (bare, None), "check": (check, None)}
        if args.baseline:
            env = {**_env(), "PYTHONPATH": str(args.baseline.resolve())}
            commands["baseline"] = ([sys.executable, "-m", "ekf_course.cli", "check", path.name], env)
        for cmd, env in commands.values():  # warm the file cache and the bytecode of each
            _timed(cmd, folder, env)
        names = list(commands)
        times = {name: [] for name in names}
        for i in range(args.repeat):
            for name in names if i % 2 == 0 else names[::-1]:
                times[name].append(_timed(commands[name][0], folder, commands[name][1], name))
        med = {k: statistics.median(v) for k, v in times.items()}
        load = os.getloadavg()[0]
        print(
            f"{args.chapter} ({args.case}), {args.repeat} runs each, alternating; load {load:.1f} at the end"
        )
        for name in names:
            runs = " ".join(f"{t:.2f}" for t in times[name])
            print(f"  {name:8s} median {med[name]:6.2f} s   runs: {runs}")
        print(f"  ratio check / bare: {med['check'] / med['bare']:.2f}  (target ≤ 1.3)")
        if args.baseline:
            print(f"  ratio baseline check / bare: {med['baseline'] / med['bare']:.2f}")
        cpu = {k: statistics.median(v) for k, v in CPU.items()}
        print(
            "  CPU seconds (user + system, the kernel included), medians: "
            + ", ".join(f"{k} {v:.2f}" for k, v in cpu.items())
        )
        print(f"  CPU ratio check / bare: {cpu['check'] / cpu['bare']:.2f}", end="")
        print(f"; baseline / bare: {cpu['baseline'] / cpu['bare']:.2f}" if args.baseline else "")
        if args.profile:
            proc = subprocess.run(
                [*check, "--timings"], cwd=folder, env=_env(), capture_output=True, text=True
            )
            print("\nwhere the check's time goes (one run, --timings):")
            print("\n".join(line for line in proc.stdout.splitlines() if line.startswith("  timing")))
    return 0


if __name__ == "__main__":
    start = time.perf_counter()
    code = main()
    print(f"(bench took {time.perf_counter() - start:.0f} s)")
    sys.exit(code)
