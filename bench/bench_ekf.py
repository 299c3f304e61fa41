"""Benchmark ekf_ref's EKF step against filterpy's, and the batched step against a loop.

Run by hand (not part of the test suite; filterpy is the ``bench`` extra)::

    python bench/bench_ekf.py            # about half a minute
    python bench/bench_ekf.py --quick    # fewer repeats, for a smoke run

Every comparison is timed in the same process, interleaved repeat by repeat, and reports the best
(minimum) of the repeats, which is the least disturbed by other load on the machine. Both sides first
run the same scenario and must agree on the estimates before anything is timed.

(a) one EKF step (unicycle predict + range-bearing update to one landmark): ekf_ref.ekf_step with
    validate=True (the default) and validate=False, against filterpy's ExtendedKalmanFilter using the
    same model functions and residual. A second table times the filter arithmetic alone, with model
    functions that return precomputed arrays, which separates the filters from the shared models.
(b) 50 runs x 200 steps: ekf_step_batch against a Python loop of ekf_step over the runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import timeit
from functools import partial

import numpy as np

import ekf_ref
from ekf_ref import (
    ekf_step,
    ekf_step_batch,
    range_bearing_H,
    range_bearing_h,
    range_bearing_residual,
    simulate,
    unicycle_F,
    unicycle_f,
)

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

# targets from the issue
SCALAR_SPEEDUP_TARGET = 2.0
BATCH_MS_TARGET = 20.0


class UnicycleEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the unicycle as its state transition (filterpy's documented hook)."""

    def predict_x(self, u=0):
        self.x = unicycle_f(self.x, u)


# --- the two filters over one sequence -----------------------------------------------------------


def lesson_models(lm):
    """The models both filters share: f, F_jac, h, H_jac."""
    return (
        unicycle_f,
        unicycle_F,
        partial(range_bearing_h, landmark=lm),
        partial(range_bearing_H, landmark=lm),
    )


def run_ekf_ref(scn, lm, validate=True, models=None):
    f, F_jac, h, H_jac = models or lesson_models(lm)
    x, P = scn.x0, scn.P0
    xs = []
    for u, z in zip(scn.controls, scn.z[:, LANDMARK], strict=True):
        x, P, *_ = ekf_step(x, P, u, z, scn.Q, scn.R, f, h, F_jac, H_jac, validate=validate)
        xs.append(x)
    return np.array(xs)


def make_filterpy(scn):
    kf = UnicycleEKF(dim_x=3, dim_z=2)
    kf.Q, kf.R = scn.Q, scn.R
    return kf


def run_filterpy(scn, lm, kf, models=None):
    f, F_jac, h, H_jac = models or lesson_models(lm)
    kf.x, kf.P = scn.x0.copy(), scn.P0.copy()  # 1-D state, as ekf_ref's
    if models is not None:
        kf.predict_x = lambda u=0: setattr(kf, "x", f(kf.x, u))
    xs = []
    for u, z in zip(scn.controls, scn.z[:, LANDMARK], strict=True):
        kf.F = F_jac(kf.x, u)  # the Jacobian at the current estimate, before predict moves it
        kf.predict(u)
        kf.update(z, H_jac, h, residual=range_bearing_residual)
        xs.append(kf.x)
    return np.array(xs)


def constant_models(scn, lm):
    """Model functions returning fixed, precomputed arrays: what is left is the filter's own work."""
    x, u = scn.x0, scn.controls[0]
    F, x1 = unicycle_F(x, u), unicycle_f(x, u)
    H, z = range_bearing_H(x1, lm), range_bearing_h(x1, lm)
    return (lambda x, u: x1, lambda x, u: F, lambda x: z, lambda x: H)


def best_of(candidates: dict, number: int, repeats: int) -> dict:
    """Interleave the candidates repeat by repeat; the best time of each, in seconds per call."""
    best = dict.fromkeys(candidates, np.inf)
    for _ in range(repeats):
        for name, fn in candidates.items():
            best[name] = min(best[name], timeit.timeit(fn, number=number) / number)
    return best


# --- (a) -----------------------------------------------------------------------------------------


def bench_scalar(repeats: int) -> float:
    scn = simulate(SCALAR_STEPS, seed=SEED)
    lm = scn.landmarks[LANDMARK]
    kf = make_filterpy(scn)

    ours = run_ekf_ref(scn, lm)
    np.testing.assert_allclose(run_ekf_ref(scn, lm, validate=False), ours, rtol=0, atol=AGREE_ATOL)
    np.testing.assert_allclose(run_filterpy(scn, lm, kf), ours, rtol=0, atol=AGREE_ATOL)
    print(f"(a) one step, {SCALAR_STEPS} steps of the seed-{SEED} loop; estimates agree to {AGREE_ATOL:g}")

    t = best_of(
        {
            "ekf_ref.ekf_step (validate=True)": lambda: run_ekf_ref(scn, lm),
            "ekf_ref.ekf_step (validate=False)": lambda: run_ekf_ref(scn, lm, validate=False),
            "filterpy ExtendedKalmanFilter": lambda: run_filterpy(scn, lm, kf),
        },
        number=5,
        repeats=repeats,
    )
    _table(t, "filterpy ExtendedKalmanFilter", SCALAR_STEPS)

    models = constant_models(scn, lm)
    kf_const = make_filterpy(scn)
    print("    filter arithmetic only (model functions return precomputed arrays):")
    t_const = best_of(
        {
            "ekf_ref.ekf_step (validate=True)": lambda: run_ekf_ref(scn, lm, models=models),
            "ekf_ref.ekf_step (validate=False)": lambda: run_ekf_ref(scn, lm, validate=False, models=models),
            "filterpy ExtendedKalmanFilter": lambda: run_filterpy(scn, lm, kf_const, models=models),
        },
        number=5,
        repeats=repeats,
    )
    _table(t_const, "filterpy ExtendedKalmanFilter", SCALAR_STEPS)
    return t["filterpy ExtendedKalmanFilter"] / t["ekf_ref.ekf_step (validate=True)"]


def _table(times: dict, reference: str, steps: int) -> None:
    for name, seconds in times.items():
        ratio = times[reference] / seconds
        print(f"    {name:36s} {seconds / steps * 1e6:8.1f} µs/step   {ratio:5.2f}× filterpy's speed")


# --- (b) -----------------------------------------------------------------------------------------


def run_batch(scn, lm, validate=True):
    h, H_jac = partial(range_bearing_h, landmark=lm), partial(range_bearing_H, landmark=lm)
    x, P = scn.x0, np.broadcast_to(scn.P0, (scn.x0.shape[0], 3, 3))
    for k, u in enumerate(scn.controls):
        x, P, *_ = ekf_step_batch(
            x, P, u, scn.z[:, k, LANDMARK], scn.Q, scn.R, unicycle_f, h, unicycle_F, H_jac, validate=validate
        )
    return x, P


def run_loop(scn, lm, validate=True):
    h, H_jac = partial(range_bearing_h, landmark=lm), partial(range_bearing_H, landmark=lm)
    xs, Ps = [], []
    for x, P, zs in zip(
        scn.x0, np.broadcast_to(scn.P0, (scn.x0.shape[0], 3, 3)), scn.z[:, :, LANDMARK], strict=True
    ):
        for u, z in zip(scn.controls, zs, strict=True):
            x, P, *_ = ekf_step(x, P, u, z, scn.Q, scn.R, unicycle_f, h, unicycle_F, H_jac, validate=validate)
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps)


def bench_batch(repeats: int) -> float:
    scn = simulate(BATCH_STEPS, seed=SEED, runs=BATCH_RUNS)
    lm = scn.landmarks[LANDMARK]
    xb, Pb = run_batch(scn, lm)
    xl, Pl = run_loop(scn, lm)
    np.testing.assert_allclose(xb, xl, rtol=0, atol=AGREE_ATOL)
    np.testing.assert_allclose(Pb, Pl, rtol=0, atol=AGREE_ATOL)
    print(
        f"\n(b) {BATCH_RUNS} runs x {BATCH_STEPS} steps; batched and looped estimates agree to {AGREE_ATOL:g}"
    )
    t = best_of(
        {
            "ekf_step_batch (validate=True)": lambda: run_batch(scn, lm),
            "ekf_step_batch (validate=False)": lambda: run_batch(scn, lm, validate=False),
            "loop of ekf_step (validate=True)": lambda: run_loop(scn, lm),
            "loop of ekf_step (validate=False)": lambda: run_loop(scn, lm, validate=False),
        },
        number=1,
        repeats=repeats,
    )
    loop = t["loop of ekf_step (validate=True)"]
    for name, seconds in t.items():
        print(f"    {name:36s} {seconds * 1e3:8.1f} ms   {loop / seconds:6.1f}× the validated loop")
    return t["ekf_step_batch (validate=True)"] * 1e3


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (noisier numbers)")
    args = parser.parse_args(argv)
    repeats = 3 if args.quick else 9
    print(
        f"numpy {np.__version__}, ekf_ref from {os.path.dirname(ekf_ref.__file__)}, "
        f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}, best of {repeats}\n"
    )
    speedup = bench_scalar(repeats)
    batch_ms = bench_batch(max(3, repeats // 3))
    print("\ntargets:")
    print(
        f"    scalar step >= {SCALAR_SPEEDUP_TARGET:.0f}x filterpy (validate=True): {speedup:.2f}x  "
        f"{'met' if speedup >= SCALAR_SPEEDUP_TARGET else 'MISSED'}"
    )
    verdict = "met" if batch_ms <= BATCH_MS_TARGET else "MISSED"
    target = f"batched {BATCH_RUNS} x {BATCH_STEPS} <= {BATCH_MS_TARGET:.0f} ms (validate=True)"
    print(f"    {target}: {batch_ms:.1f} ms  {verdict}")


if __name__ == "__main__":
    main()
