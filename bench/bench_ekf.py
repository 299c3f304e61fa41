"""Benchmark ekf_ref's EKF step against filterpy's, and the batched step against a loop.

Information only: it prints times and ratios, and sets no target (the two targets of the first
issue, scalar step >= 2x filterpy and 50 x 200 batch <= 20 ms, were retired by issue 10: nobody
waits on the scalar step, and ekf_ref is written to be read). Run by hand (not part of the test
suite; filterpy is the ``bench`` extra)::

    python bench/bench_ekf.py            # about ten seconds
    python bench/bench_ekf.py --quick    # fewer repeats, for a smoke run
    mkdir /tmp/before && git archive main ekf_ref | tar -x -C /tmp/before
    python bench/bench_ekf.py --baseline /tmp/before   # also times that version, side by side

Every comparison is timed in the same process, interleaved repeat by repeat, and reports the best
(minimum) of the repeats, which is the least disturbed by other load on the machine. Both sides first
run the same scenario and must agree on the estimates before anything is timed.

(a) one EKF step (unicycle predict + range-bearing update to one landmark): ekf_ref.ekf_step with
    validate=True (the default, what learners call) and validate=False, against filterpy's
    ExtendedKalmanFilter used idiomatically (F set from the same Jacobian, Q as an attribute,
    ``update(z, HJacobian, Hx, R, residual=...)``) with the same model functions and residual, so a
    faster model helps both sides alike. A second table times the filter arithmetic alone, with model
    functions that return precomputed arrays, which separates the filters from the shared models.
(b) 50 runs x 200 steps: ekf_step_batch against a Python loop of ekf_step over the runs.

``--baseline DIR`` also times the ``ekf_ref`` package found in DIR (an older checkout) in the same
run, each version with its own model functions, against filterpy given those same functions.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import timeit
from functools import partial
from pathlib import Path
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref import simulate

try:
    from filterpy.kalman import ExtendedKalmanFilter
except ImportError:  # pragma: no cover - the bench extra is missing
    sys.exit("filterpy is needed for this benchmark: pip install -e '.[bench]'")

SEED = 7
LANDMARK = 0  # every step measures range and bearing to this landmark, seen or not
SCALAR_STEPS = 120
BATCH_RUNS = 50
BATCH_STEPS = 200
AGREE_ATOL = 1e-9


class Models(NamedTuple):
    """The model functions and residual both filters are given."""

    f: object
    F_jac: object
    h: object
    H_jac: object
    residual: object


class UnicycleEKF(ExtendedKalmanFilter):
    """filterpy's EKF with a nonlinear state transition, through its documented predict_x hook."""

    def __init__(self, f, dim_x, dim_z):
        super().__init__(dim_x=dim_x, dim_z=dim_z)
        self.motion = f

    def predict_x(self, u=0):
        self.x = self.motion(self.x, u)


def lesson_models(lib, lm) -> Models:
    """The lesson's models from ``lib`` (ekf_ref or a baseline), the landmark bound."""
    return Models(
        lib.unicycle_f,
        lib.unicycle_F,
        partial(lib.range_bearing_h, landmark=lm),
        partial(lib.range_bearing_H, landmark=lm),
        lib.range_bearing_residual,
    )


def constant_models(lib, scn, lm) -> Models:
    """Model functions returning fixed, precomputed arrays: what is left is the filter's own work."""
    x, u = scn.x0, scn.controls[0]
    F, x1 = lib.unicycle_F(x, u), lib.unicycle_f(x, u)
    H, z = lib.range_bearing_H(x1, lm), lib.range_bearing_h(x1, lm)
    return Models(lambda x, u: x1, lambda x, u: F, lambda x: z, lambda x: H, lib.range_bearing_residual)


# --- the two filters over one sequence -----------------------------------------------------------


def run_ekf_ref(lib, scn, models: Models, validate=True):
    x, P = scn.x0, scn.P0
    xs = []
    for u, z in zip(scn.controls, scn.z[:, LANDMARK], strict=True):
        m = models
        x, P, *_ = lib.ekf_step(
            x, P, u, z, scn.Q, scn.R, m.f, m.h, m.F_jac, m.H_jac, m.residual, validate=validate
        )
        xs.append(x)
    return np.array(xs)


def run_filterpy(scn, models: Models, kf: UnicycleEKF):
    kf.x, kf.P = scn.x0.copy(), scn.P0.copy()  # 1-D state, as ekf_ref's
    xs = []
    for u, z in zip(scn.controls, scn.z[:, LANDMARK], strict=True):
        kf.F = models.F_jac(kf.x, u)  # the Jacobian at the current estimate, before predict moves it
        kf.predict(u)
        kf.update(z, models.H_jac, models.h, scn.R, residual=models.residual)
        xs.append(kf.x)
    return np.array(xs)


def make_filterpy(scn, models: Models) -> UnicycleEKF:
    kf = UnicycleEKF(models.f, dim_x=3, dim_z=2)
    kf.Q, kf.R = scn.Q, scn.R
    return kf


def best_of(candidates: dict, number: int, repeats: int) -> dict:
    """Interleave the candidates repeat by repeat; the best time of each, in seconds per call."""
    best = dict.fromkeys(candidates, np.inf)
    for _ in range(repeats):
        for name, fn in candidates.items():
            best[name] = min(best[name], timeit.timeit(fn, number=number) / number)
    return best


# --- (a) -----------------------------------------------------------------------------------------


def _scalar_candidates(libs: dict, scn, lm, model_maker) -> tuple[dict, dict]:
    """Timed callables, and for each the filterpy candidate it is compared with (same models)."""
    candidates, reference = {}, {}
    for label, lib in libs.items():
        models = model_maker(lib, scn, lm)
        kf = make_filterpy(scn, models)
        ours = run_ekf_ref(lib, scn, models)
        np.testing.assert_allclose(run_ekf_ref(lib, scn, models, False), ours, rtol=0, atol=AGREE_ATOL)
        np.testing.assert_allclose(run_filterpy(scn, models, kf), ours, rtol=0, atol=AGREE_ATOL)
        fp = "filterpy ExtendedKalmanFilter" + ("" if label == "ekf_ref" else f", {label}'s models")
        for validate in (True, False):
            name = f"{label}.ekf_step (validate={validate})"
            candidates[name] = partial(run_ekf_ref, lib, scn, models, validate)
            reference[name] = fp
        candidates[fp] = partial(run_filterpy, scn, models, kf)
        reference[fp] = fp
    return candidates, reference


def bench_scalar(libs: dict, repeats: int) -> dict:
    scn = simulate(SCALAR_STEPS, seed=SEED)
    lm = scn.landmarks[LANDMARK]
    candidates, reference = _scalar_candidates(libs, scn, lm, lambda lib, s, m: lesson_models(lib, m))
    print(f"(a) one step, {SCALAR_STEPS} steps of the seed-{SEED} loop; estimates agree to {AGREE_ATOL:g}")
    t = best_of(candidates, number=5, repeats=repeats)
    ratios = _table(t, reference, SCALAR_STEPS)

    print("    filter arithmetic only (model functions return precomputed arrays):")
    candidates, reference = _scalar_candidates(libs, scn, lm, constant_models)
    _table(best_of(candidates, number=5, repeats=repeats), reference, SCALAR_STEPS)
    return ratios


def _table(times: dict, reference: dict, steps: int) -> dict:
    """Print µs per step and the speed relative to filterpy with the same models; return the ratios."""
    ratios = {}
    for name, seconds in times.items():
        ratios[name] = times[reference[name]] / seconds
        print(f"    {name:52s} {seconds / steps * 1e6:7.1f} µs/step  {ratios[name]:5.2f}× filterpy's speed")
    return ratios


# --- (b) -----------------------------------------------------------------------------------------


def run_batch(lib, scn, lm, validate=True):
    m = lesson_models(lib, lm)
    x, P = scn.x0, np.broadcast_to(scn.P0, (scn.x0.shape[0], 3, 3))
    for k, u in enumerate(scn.controls):
        x, P, *_ = lib.ekf_step_batch(
            x, P, u, scn.z[:, k, LANDMARK], scn.Q, scn.R, m.f, m.h, m.F_jac, m.H_jac, validate=validate
        )
    return x, P


def run_loop(lib, scn, lm, validate=True):
    m = lesson_models(lib, lm)
    xs, Ps = [], []
    for x, P, zs in zip(
        scn.x0, np.broadcast_to(scn.P0, (scn.x0.shape[0], 3, 3)), scn.z[:, :, LANDMARK], strict=True
    ):
        for u, z in zip(scn.controls, zs, strict=True):
            x, P, *_ = lib.ekf_step(x, P, u, z, scn.Q, scn.R, m.f, m.h, m.F_jac, m.H_jac, validate=validate)
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps)


def bench_batch(libs: dict, repeats: int) -> dict:
    scn = simulate(BATCH_STEPS, seed=SEED, runs=BATCH_RUNS)
    lm = scn.landmarks[LANDMARK]
    xl, Pl = run_loop(ekf_ref, scn, lm)
    candidates = {}
    for label, lib in libs.items():
        xb, Pb = run_batch(lib, scn, lm)
        np.testing.assert_allclose(xb, xl, rtol=0, atol=AGREE_ATOL)
        np.testing.assert_allclose(Pb, Pl, rtol=0, atol=AGREE_ATOL)
        for validate in (True, False):
            candidates[f"{label}.ekf_step_batch (validate={validate})"] = partial(
                run_batch, lib, scn, lm, validate
            )
    for validate in (True, False):
        candidates[f"loop of ekf_ref.ekf_step (validate={validate})"] = partial(
            run_loop, ekf_ref, scn, lm, validate
        )
    print(
        f"\n(b) {BATCH_RUNS} runs x {BATCH_STEPS} steps; batched and looped estimates agree to {AGREE_ATOL:g}"
    )
    t = best_of(candidates, number=1, repeats=repeats)
    loop = t["loop of ekf_ref.ekf_step (validate=True)"]
    for name, seconds in t.items():
        print(f"    {name:52s} {seconds * 1e3:7.1f} ms   {loop / seconds:6.1f}× the validated loop")
    return {name: seconds * 1e3 for name, seconds in t.items()}


def machine_yardstick(repeats: int) -> dict:
    """numpy's per-call cost on this machine, in µs: the floor the batched step is built from.

    Absolute times differ between machines by more than the targets' margins (one ``@`` on
    (50, 3, 3) took 2.3 µs on one machine and 6 µs on another); these two let a reader compare.
    """
    rng = np.random.default_rng(0)
    stack, vec = rng.random((BATCH_RUNS, 3, 3)), rng.random(BATCH_RUNS)
    calls = {
        f"one @ on ({BATCH_RUNS}, 3, 3)": lambda: stack @ stack,
        f"one ufunc on ({BATCH_RUNS},)": lambda: vec + vec,
    }
    return {name: seconds * 1e6 for name, seconds in best_of(calls, number=2000, repeats=repeats).items()}


def load_baseline(directory: str):
    """The ``ekf_ref`` package in ``directory``, imported as ``ekf_ref_baseline`` beside this one."""
    init = Path(directory) / "ekf_ref" / "__init__.py"
    spec = importlib.util.spec_from_file_location(
        "ekf_ref_baseline", init, submodule_search_locations=[str(init.parent)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (noisier numbers)")
    parser.add_argument("--baseline", metavar="DIR", help="also time the ekf_ref package in DIR")
    args = parser.parse_args(argv)
    repeats = 3 if args.quick else 15
    libs = {"ekf_ref": ekf_ref}
    if args.baseline:
        libs["baseline"] = load_baseline(args.baseline)
    where = ", ".join(f"{label} from {os.path.dirname(lib.__file__)}" for label, lib in libs.items())
    print(
        f"numpy {np.__version__}, {where}, "
        f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}, best of {repeats}\n"
    )
    yardstick = machine_yardstick(repeats)
    print("this machine: " + ", ".join(f"{name} {us:.2f} µs" for name, us in yardstick.items()) + "\n")
    ratios = bench_scalar(libs, repeats)
    batch_ms = bench_batch(libs, max(3, repeats // 3))
    print("\nside by side (information, no targets):")
    for validate in (True, False):
        cells = [f"{label} {ratios[f'{label}.ekf_step (validate={validate})']:4.2f}x" for label in libs]
        print(f"    ekf_step vs filterpy, validate={validate!s:5}: " + "   ".join(cells))
    for validate in (True, False):
        cells = [
            f"{label} {batch_ms[f'{label}.ekf_step_batch (validate={validate})']:5.1f} ms" for label in libs
        ]
        print(f"    batch {BATCH_RUNS} x {BATCH_STEPS}, validate={validate!s:5}: " + "   ".join(cells))


if __name__ == "__main__":
    main()
