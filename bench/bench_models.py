"""Do one-pose ``math`` bodies of the models matter to a check a learner waits for?

Run by hand (not part of the test suite)::

    python bench/bench_models.py           # about a minute
    python bench/bench_models.py --quick   # one repeat

``ekf_ref.models`` has one numpy body per model, for one pose and a stack alike. Until issue 10 each
model also had a second body for one pose, on Python floats with :mod:`math` (numpy's per-call
overhead on a (3,) array costs more than the arithmetic). This script times the graded test cells
that call the one-pose models most often, chapter 6's ``check_ekf_step``,
``check_ekf_step_consistency`` and ``check_localizer_consistency`` with the chapter's solution code
(at the visible seed, without the plots), twice in one process, interleaved repeat by repeat: with
ekf_ref's models as they are, and with those float bodies put back in front of them (the code below
is the removed one). Information only: the decision it informed is written in ekf_ref/models.py.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

import ekf_ref
import ekf_ref.models as models
from autograder.checks import consistency, predict
from autograder.course_files import chapter_notebook

CHAPTER = chapter_notebook("ch06_localizer")
SOLUTIONS = ("ex1_ekf_step", "ex2_run_localizer")
MODEL_NAMES = ("unicycle_f", "unicycle_F", "range_bearing_h", "range_bearing_H")


def solution_functions() -> dict:
    """The chapter's solution cells, executed: {"ekf_step": ..., "run_localizer": ...}."""
    nb = json.loads(CHAPTER.read_text(encoding="utf-8"))
    namespace = {"np": np, "ekf_ref": ekf_ref}
    for cell in nb["cells"]:
        if cell["metadata"].get("nbgrader", {}).get("grade_id") in SOLUTIONS:
            exec("".join(cell["source"]), namespace)  # noqa: S102 - the course's own solution code
    return {"ekf_step": namespace["ekf_step"], "run_localizer": namespace["run_localizer"]}


# --- the one-pose float bodies removed by issue 10 ---------------------------------------------------


def _floats(value, n):
    """The n floats of a finite float64 (n,) array, or None (then the numpy body runs)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (n,):
        floats = value.tolist()
        if math.isfinite(sum(floats)):
            return floats
    return None


def _wrap(a):
    wrapped = math.pi - (math.pi - a) % (2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def float_bodies(numpy_models: dict) -> dict:
    """The four models with a one-pose float body in front of the given numpy ones."""
    eye3 = np.eye(3)
    h_zeros = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

    def unicycle_f(x, u):
        xs, us = _floats(x, 3), _floats(u, 2)
        if xs is None or us is None:
            return numpy_models["unicycle_f"](x, u)
        (px, py, th), (v, w) = xs, us
        return np.array([px + v * math.cos(th), py + v * math.sin(th), _wrap(th + w)])

    def unicycle_F(x, u):
        xs, us = _floats(x, 3), _floats(u, 2)
        if xs is None or us is None:
            return numpy_models["unicycle_F"](x, u)
        F = eye3.copy()
        F[0, 2] = -us[0] * math.sin(xs[2])
        F[1, 2] = us[0] * math.cos(xs[2])
        return F

    def offsets(x, landmark):
        xs, lm = _floats(x, 3), _floats(landmark, 2)
        if xs is None or lm is None:
            return None
        dx, dy = lm[0] - xs[0], lm[1] - xs[1]
        r2 = dx * dx + dy * dy
        return None if r2 < models.MIN_RANGE**2 else (dx, dy, r2, xs[2])

    def range_bearing_h(x, landmark):
        one = offsets(x, landmark)
        if one is None:
            return numpy_models["range_bearing_h"](x, landmark)
        dx, dy, r2, th = one
        return np.array([math.sqrt(r2), _wrap(math.atan2(dy, dx) - th)])

    def range_bearing_H(x, landmark):
        one = offsets(x, landmark)
        if one is None:
            return numpy_models["range_bearing_H"](x, landmark)
        dx, dy, r2, _ = one
        r = math.sqrt(r2)
        H = h_zeros.copy()
        H[0, 0], H[0, 1], H[1, 0], H[1, 1] = -dx / r, -dy / r, dy / r2, -dx / r2
        return H

    return {
        "unicycle_f": unicycle_f,
        "unicycle_F": unicycle_F,
        "range_bearing_h": range_bearing_h,
        "range_bearing_H": range_bearing_H,
    }


def use_models(chosen: dict, current: dict) -> None:
    """Make every module of ekf_ref and autograder that holds one of ``current`` hold ``chosen``."""
    import sys

    for name, mod in list(sys.modules.items()):
        if name.split(".")[0] not in ("ekf_ref", "autograder"):
            continue
        for attr in MODEL_NAMES:
            if getattr(mod, attr, None) is current[attr]:
                setattr(mod, attr, chosen[attr])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one repeat")
    repeats = 1 if parser.parse_args(argv).quick else 5
    learner = solution_functions()
    cells = {
        "check_ekf_step (3 pts)": lambda: predict.check_ekf_step(learner["ekf_step"]),
        "check_ekf_step_consistency (1 pt)": lambda: consistency.check_ekf_step_consistency(
            learner["ekf_step"], show=False
        ),
        "check_localizer_consistency (4 pts)": lambda: consistency.check_localizer_consistency(
            learner["run_localizer"], show=False
        ),
    }
    numpy_models = {name: getattr(models, name) for name in MODEL_NAMES}
    variants = {
        "numpy bodies (ekf_ref now)": numpy_models,
        "+ one-pose math bodies": float_bodies(numpy_models),
    }
    best = {(v, c): np.inf for v in variants for c in cells}
    current = numpy_models
    for _ in range(repeats):
        for label, chosen in variants.items():
            use_models(chosen, current)
            current = chosen
            for cell, run in cells.items():
                start = time.perf_counter()
                run()
                best[label, cell] = min(best[label, cell], time.perf_counter() - start)
    use_models(numpy_models, current)
    print(f"\nnumpy {np.__version__}, best of {repeats}, seconds per graded cell (visible seed, no plots):")
    labels = list(variants)
    print(f"    {'':40s}" + "".join(f"{label:>30s}" for label in labels) + "      ratio")
    for cell in cells:
        t = [best[label, cell] for label in labels]
        print(f"    {cell:40s}" + "".join(f"{s:30.3f}" for s in t) + f"   {t[0] / t[1]:8.2f}×")
    total = [sum(best[label, c] for c in cells) for label in labels]
    print(f"    {'all three':40s}" + "".join(f"{s:30.3f}" for s in total) + f"   {total[0] / total[1]:8.2f}×")


if __name__ == "__main__":
    main()
