"""What watching for calls to the reference costs (autograder.checks.reference_use, issue 13).

Information only (no target): the watch is a ``sys.setprofile`` function that runs at every Python
call and return, and every C call, while a learner's function runs. This prints, side by side in
one run, interleaved, best of the repeats:

(a) one call of chapter 5's solution ``ekf_update`` and chapter 6's ``ekf_step`` through
    ``common.call``, watched (``forbid=``) and not;
(b) whole checks (``check_range_bearing_H``, ``check_ekf_update``, ``check_ekf_step``) as they run,
    and with the watch replaced by a no-op;
(c) a Monte Carlo check's load: the learner's ``ekf_step`` called 9,000 times (the order of
    ``check_ekf_step_consistency``), watched and not.

    python bench/bench_reference_use.py          # about half a minute
    python bench/bench_reference_use.py --quick  # fewer repeats
"""

from __future__ import annotations

import argparse
import contextlib
import io
import timeit

import numpy as np

import ekf_ref
from autograder.checks import common, reference_use
from autograder.checks.jacobian import check_range_bearing_H
from autograder.checks.step import check_ekf_step
from autograder.checks.update import check_ekf_update

LM = np.array([5.0, 5.0])


def range_bearing_H(x, landmark):
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    r2 = dx**2 + dy**2
    r = np.sqrt(r2)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / r2, -dx / r2, -1.0]])


def ekf_update(x, P, z, R, h, H_jac):
    y = z - h(x)
    y[1] = ekf_ref.wrap_angle(y[1])
    H = H_jac(x)
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    A = np.eye(len(x)) - K @ H
    P_new = A @ P @ A.T + K @ R @ K.T
    return x + K @ y, 0.5 * (P_new + P_new.T)


def ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    F = F_jac(x, u)
    x_pred = f(x, u)
    P_pred = F @ P @ F.T + Q
    if z is None:
        return x_pred, P_pred, None, None
    y = z - h(x_pred)
    y[1] = ekf_ref.wrap_angle(y[1])
    H = H_jac(x_pred)
    S = H @ P_pred @ H.T + R
    K = np.linalg.solve(S, H @ P_pred).T
    A = np.eye(len(x)) - K @ H
    P_new = A @ P_pred @ A.T + K @ R @ K.T
    return x_pred + K @ y, 0.5 * (P_new + P_new.T), y, S


class _NoWatch:
    """The watch's interface, doing nothing: the same checks with the profile function off."""

    def __init__(self, rule, callbacks=()):
        self.rule, self.hit, self.switched_off = rule, None, False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def best(fn, number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number


def side_by_side(label, watched, unwatched, number, repeat, unit=1e6, unit_name="µs"):
    """Interleave the two, ``repeat`` rounds, best of each."""
    w, u = [], []
    for _ in range(repeat):
        w.append(best(watched, number, 1))
        u.append(best(unwatched, number, 1))
    w, u = min(w), min(u)
    print(f"{label:<52} {w * unit:10.1f} {unit_name}  {u * unit:10.1f} {unit_name}  {w / u:6.2f}×")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    repeat = 3 if args.quick else 7

    x, P = np.array([2.0, 1.0, 0.3]), np.diag([0.04, 0.04, 0.04])
    z, R, Q, u = (
        np.array([5.0, 0.5]),
        np.diag([0.15**2, 0.03**2]),
        np.diag([1e-3, 1e-3, 1e-4]),
        np.array([0.5, 0.1]),
    )

    def h(s):
        return ekf_ref.range_bearing_h(s, LM)

    def H_jac(s):
        return ekf_ref.range_bearing_H(s, LM)

    up_rule, step_rule = reference_use.RULES["check_ekf_update"], reference_use.RULES["check_ekf_step"]
    step_args = (x, P, u, z, Q, R, ekf_ref.unicycle_f, h, ekf_ref.unicycle_F, H_jac)
    print(f"{'':<52} {'watched':>13}  {'not watched':>13}  {'ratio':>7}")

    print("(a) one call through common.call")
    side_by_side(
        "ekf_update (chapter 5's solution)",
        lambda: common.call(ekf_update, x, P, z, R, h, H_jac, name="ekf_update", forbid=up_rule),
        lambda: common.call(ekf_update, x, P, z, R, h, H_jac, name="ekf_update"),
        200,
        repeat,
    )
    side_by_side(
        "ekf_step (chapter 6's solution)",
        lambda: common.call(ekf_step, *step_args, name="ekf_step", forbid=step_rule),
        lambda: common.call(ekf_step, *step_args, name="ekf_step"),
        200,
        repeat,
    )

    print("(b) a whole check (visible seed)")
    real_watch = reference_use.Watch
    for label, check, answer in (
        ("check_range_bearing_H", check_range_bearing_H, range_bearing_H),
        ("check_ekf_update", check_ekf_update, ekf_update),
        ("check_ekf_step", check_ekf_step, ekf_step),
    ):

        def run(check=check, answer=answer):
            with contextlib.redirect_stdout(io.StringIO()):
                check(answer)

        def unwatched(run=run):
            reference_use.Watch = _NoWatch
            try:
                run()
            finally:
                reference_use.Watch = real_watch

        side_by_side(label, run, unwatched, 3, repeat, 1e3, "ms")

    print("(c) a Monte Carlo check's load: 9,000 calls of the learner's ekf_step")
    side_by_side(
        "9,000 × ekf_step through common.call",
        lambda: [common.call(ekf_step, *step_args, name="ekf_step", forbid=step_rule) for _ in range(9000)],
        lambda: [common.call(ekf_step, *step_args, name="ekf_step") for _ in range(9000)],
        1,
        max(2, repeat // 2),
        1.0,
        "s ",
    )


if __name__ == "__main__":
    main()
