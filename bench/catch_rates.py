"""How often the statistical checks fail each learner variant, over many seeds: the power analysis's
measurements (``autograder/checks/POWER.md``).

    python bench/catch_rates.py [--checks kf,step,localizer] [--seeds 200] [--code DIR] [--bugs A,B]

For each check (chapter 1's ``check_kf_consistency``, chapter 6's ``check_ekf_step_consistency`` and
``check_localizer_consistency``) and each variant of ``tests/_helpers/learner_variants.py`` (the
bugs the chapter names, Q and R wrong by 2× either way, the right answer and right alternatives),
runs the check at seeds 0..N−1 as a hidden cell would and counts the seeds at which it raises
CheckFailed. ``--code DIR`` imports ``autograder`` and ``ekf_ref`` from DIR instead (an older
checkout: ``git archive main autograder ekf_ref | tar -x -C DIR``), which is how the rates of the
checks before issue 11 were measured. Prints one line per variant and, at the end, the rates as a
Python dict to paste into ``tests/autograder/test_power.py``.

The chapter-6 variants are computed for all runs of the check's batch at once and handed out run
by run (``served_localizer``, ``served_step``): the verdict depends only on what they return, and it
makes 200 seeds affordable. Not a test: the slow test ``tests/autograder/test_power.py`` asserts, with the same functions
(``tests/_helpers/power.py``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _load(code: str | None):
    if code:
        sys.path.insert(0, str(Path(code).resolve()))
    sys.path.insert(1 if code else 0, str(REPO / "tests" / "_helpers"))
    consistency = importlib.import_module("autograder.checks.consistency")
    harness = importlib.import_module("autograder.checks.harness")
    common = importlib.import_module("autograder.checks.common")
    variants = importlib.import_module("learner_variants")
    power = importlib.import_module("power")
    return consistency, harness, common, variants, power


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checks", default="kf,step,localizer")
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--code", default=None, help="import autograder and ekf_ref from this folder")
    parser.add_argument("--bugs", default=None, help="only these variants (comma-separated; 'right' = None)")
    args = parser.parse_args(argv)
    consistency, harness, common, variants, power = _load(args.code)
    print(f"checks from {Path(consistency.__file__).parents[1]}", flush=True)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    wanted = None if args.bugs is None else {None if b == "right" else b for b in args.bugs.split(",")}
    rates: dict[str, dict] = {}
    for name in args.checks.split(","):
        bugs, run = power.checks(consistency, harness, variants)[name]
        rates[name] = {}
        for bug in bugs:
            if wanted is not None and bug not in wanted:
                continue
            start = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):
                rate, crashed = power.catch_rate(run, bug, seeds, common.CheckFailed)
            rates[name][bug] = rate
            note = f"  ({crashed} crashed)" if crashed else ""
            print(f"  {name:<9} {str(bug):<20} caught at {rate:6.1%} of {len(seeds)} seeds "
                  f"({time.perf_counter() - start:5.1f} s){note}", flush=True)  # fmt: skip
    print("\nRATES =", repr(rates))
    return 0


if __name__ == "__main__":
    sys.exit(main())
