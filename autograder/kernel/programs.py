"""What the judge can ask a kernel to run: a *program* calls a learner's functions (its *parts*) on data
the judge sent, in a fixed order.

A program runs twice. In the kernel, each part is a :class:`~autograder.kernel.calls.Recorder` around
the learner's function, and the outcomes it records are all that is sent back (what the program
computes there is thrown away). In the judge, the same program runs again with each part replaced by
a replay of those outcomes, in order (:class:`autograder.checks.transport.Replay`, which also refuses
a call of a forbidden reference function), and the judge's own copy of the program computes the
result the verdict rests on. So the kernel's copy of the loop can be changed at will: what reaches
the verdict is the judge's loop fed with the values the learner's functions returned, which is
exactly what an honest run gives. A program therefore only calls parts and computes from what they
return, read through :mod:`.gate`; it never reads anything else of the kernel.

The loops: chapter 1's linear KF over simulated targets (:func:`kf_filter`), chapter 6's localizer
over Monte Carlo runs (:func:`localizer_runs`) and its ``ekf_step`` in the loop (:func:`step_loop`),
and chapter 9's reference localizer with a learner's Jacobian or residual in it (:func:`filter_with`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

import ekf_ref

from ..errors import CheckFailed
from .calls import quiet
from .gate import as_items, as_result, as_state, error_text, returned, shape_of, unpack_state

#: name -> program(data, **parts)
PROGRAMS: dict[str, Callable] = {}


def program(fn):
    PROGRAMS[fn.__name__] = fn
    return fn


@program
def each(cases, fn):
    """Call ``fn`` on every argument tuple of ``cases``, whatever each call gives."""
    return [fn(*args) for args in cases]


@program
def value(data, answer):
    """The value of an answer that is data (a dict, a number, a matrix)."""
    return answer()


# --- the linear KF on simulated targets (chapter 1) ----------------------------------------------------


@program
def kf_filter(data: dict, predict, update):
    """Chapter 1's loop: ``predict`` then ``update`` at every step of every run of ``data`` (x0, P0,
    F, Q, H, R and the readings z (runs, T, m): no truth). Returns the predictions and estimates,
    xs (runs, T, 2, n) and Ps (runs, T, 2, n, n): ``[i, k, 0]`` the prediction of step k of run i,
    ``[i, k, 1]`` the estimate after its update. Stops (CheckFailed) at the first call that raises
    or returns something that is not a state; whether the states are finite is asked once per run."""
    F, Q, H, R, zs = (np.asarray(data[k], dtype=float) for k in ("F", "Q", "H", "R", "z"))
    x0, P0 = np.asarray(data["x0"], dtype=float), np.asarray(data["P0"], dtype=float)
    runs, steps, _ = zs.shape
    n = x0.shape[0]
    xs = np.zeros((runs, steps, 2, n))
    Ps = np.zeros((runs, steps, 2, n, n))
    for i in range(runs):
        x, P = x0.copy(), P0.copy()
        k = 0
        try:
            for k in range(steps):
                x, P = _state(returned(predict.name, predict(x, P, F, Q)), n, predict.name, i, k)
                xs[i, k, 0], Ps[i, k, 0] = x, P
                try:
                    out = returned(update.name, update(x, P, zs[i, k], H, R))
                except CheckFailed:
                    # the earlier cause, if it is one: a predict whose P makes S singular
                    refuse_singular_S(P, H, R, f"{predict.name} (run {i}, step {k})")
                    raise
                x, P = _state(out, n, update.name, i, k)
                xs[i, k, 1], Ps[i, k, 1] = x, P
        except CheckFailed:
            # earlier still: a NaN stored before (this step's rows not yet written are zeros)
            _refuse_nonfinite(xs[i, : k + 1], Ps[i, : k + 1], (predict.name, update.name), i)
            raise
        _refuse_nonfinite(xs[i], Ps[i], (predict.name, update.name), i)
    return xs, Ps


def _state(out, n: int, name: str, run: int, step: int):
    """:func:`~.gate.unpack_state` of what a learner's predict or update returned at ``step`` of
    ``run``. The common case, a pair of float arrays of the right shapes, is taken as it is, without
    building the messages that only a slip needs (4,000 times per check); whether it is finite is
    asked once per run, by :func:`_refuse_nonfinite`."""
    if type(out) in (tuple, list) and len(out) == 2:
        x, P = out
        if (
            type(x) is np.ndarray and type(P) is np.ndarray
            and x.dtype == np.float64 and P.dtype == np.float64
            and x.shape == (n,) and P.shape == (n, n)
        ):  # fmt: skip
            return x, P
    return unpack_state(out, n, f"{name} (run {run}, step {step})")


def _refuse_nonfinite(xs, Ps, names, run: int) -> None:
    """The first (in the order of the calls) of a run's stored states, ``xs`` (k, 2, n) and ``Ps``
    (k, 2, n, n), that is not finite: raise what the gate says of it, naming the call."""
    finite = np.isfinite(xs).all(-1) & np.isfinite(Ps).all((-2, -1))  # (k, 2)
    if finite.all():
        return
    k, which = np.argwhere(~finite)[0]  # (row-major: step by step, the prediction before the update)
    unpack_state((xs[k, which], Ps[k, which]), xs.shape[-1], f"{names[which]} (run {run}, step {k})")


def _singular(S) -> bool:
    try:
        np.linalg.solve(S, np.ones(S.shape[0]))
    except np.linalg.LinAlgError:
        return True
    return False


def refuse_singular_S(P, H, R, where: str) -> None:
    """The prediction ``P`` (of ``where``) makes S = H P Hᵀ + R singular: say so."""
    if _singular(H @ P @ H.T + R):
        raise CheckFailed(f"{where}: S = H P⁻ Hᵀ + R is singular, P⁻ = {np.round(P, 3).tolist()}")


# --- the localizer over Monte Carlo runs (chapter 6) ---------------------------------------------------


def _path(value, shape: tuple, what: str, name: str, run: int) -> np.ndarray:
    """A learner's (T+1, ...) output of run ``run`` through the gate; non-finite values pass (they
    make the verdict "diverged")."""
    try:
        return as_result(value, shape, f"{name} ({what}) in run {run}", finite=False)
    except CheckFailed as exc:
        if shape_of(value) == (shape[0] - 1, *shape[1:]):
            raise CheckFailed(
                f"{exc} — one row short: include the initial estimate x0 (and P0) as row 0"
            ) from None
        raise


@program
def localizer_runs(scenarios, localizer):
    """Chapter 6's localizer on each scenario (one run each, its truth hidden): the estimates
    (n, T+1, 3), covariances (n, T+1, 3, 3) and reported NIS (n, T, L) of those runs, and the
    (run, field) of every scenario field it changed in place."""
    xs, Ps, nis, wrote = [], [], [], []
    for i, scenario in enumerate(scenarios):
        T1 = scenario.controls.shape[0] + 1
        L = scenario.landmarks.shape[0]
        out = localizer(scenario)
        value = returned(localizer.name, out, (scenario,))
        names = ("estimates", "covariances", "nis")
        x, P, v = as_items(value, names, localizer.name, items="three arrays", more=True)
        xs.append(_path(x, (T1, 3), names[0], localizer.name, i))
        Ps.append(_path(P, (T1, 3, 3), names[1], localizer.name, i))
        nis.append(_path(v, (T1 - 1, L), names[2], localizer.name, i))
        wrote += [(i, f.split(".", 1)[1]) for f in out.changed if f.startswith("scenario.")]
    return np.array(xs), np.array(Ps), np.array(nis), wrote


@program
def step_loop(data: dict, step):
    """The localizer loop around a learner's ``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac)``, on
    the runs of ``data`` (the readings, which landmarks are visible, controls, x0, P0, Q, R, the
    landmarks and the model callbacks: no truth).

    Each tick: one step with the odometry and the first visible landmark (``z=None`` if there is
    none); every further sighting of the tick is a step that does not move (``u = (0, 0)``,
    ``Q = 0``: the predict half is then the identity), so the result equals one predict followed by
    one update per visible landmark, in landmark order. A run whose estimate stops being finite
    stays NaN from there. Returns estimates (runs, T+1, 3) and covariances (runs, T+1, 3, 3)."""
    z, visible, controls = data["z"], data["visible"], data["controls"]
    Q, R, x0, P0 = data["Q"], data["R"], data["x0"], data["P0"]
    f, F_jac, hs, Hs = data["f"], data["F_jac"], data["h"], data["H_jac"]
    N, T = visible.shape[:2]
    still, no_q = np.zeros(2), np.zeros((3, 3))
    xs = np.full((N, T + 1, 3), np.nan)
    Ps = np.full((N, T + 1, 3, 3), np.nan)
    for i in range(N):
        x, P = np.array(x0[i], dtype=float), np.array(P0, dtype=float)
        xs[i, 0], Ps[i, 0] = x, P
        for k in range(T):
            seen = np.flatnonzero(visible[i, k])
            calls = [(controls[k], Q, None, None)] if seen.size == 0 else []
            for n, j in enumerate(seen):
                calls.append(((controls[k], Q) if n == 0 else (still, no_q)) + (z[i, k, j], j))
            for u, Qk, zk, j in calls:
                h, H = (hs[j], Hs[j]) if j is not None else (None, None)
                args = (x, P, u, zk, Qk, R, f, h, F_jac, H)
                x, P = _step_state(step, step(*args), args, i, k, j)
                if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                    break
            xs[i, k + 1], Ps[i, k + 1] = x, P
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                break  # diverged: the rest of the run stays NaN
    return xs, Ps


def _step_state(step, out, args, i: int, k: int, j):
    """The (x_new, P_new) of one call of the step in the loop, or CheckFailed saying where."""
    if out.raised is not None and out.raised.kind == "error":
        what = (
            "no landmark is in view, so it was called with z=None and should return the prediction alone"
            if args[3] is None
            else f"with the sighting of landmark {j}"
        )
        raise CheckFailed(
            f"{step.name} raised {error_text(out.raised)}\n(at step {k + 1} of run {i}: {what})"
        )
    x_new, P_new = as_items(returned(step.name, out, args), ("x_new", "P_new"), step.name, more=True)
    return as_state(x_new, P_new, 3, step.name, ("x_new", "P_new"), f" in run {i}", finite=False)


# --- the reference localizer with a learner's part in it (chapter 9) -----------------------------------


def per_pose(part, out_shape: tuple) -> Callable:
    """Lift a learner's single-pose ``fn(x, *rest)`` (a part of a program) to stacks of poses
    (N, 3), gating each output."""

    def one(x, rest):
        args = (x.copy(), *rest)
        return as_result(_rerun_value(part, args), out_shape, part.name)

    def lifted(x, *rest):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return one(x, rest)
        return np.stack([one(xi, rest) for xi in x])

    return lifted


def per_row(part) -> Callable:
    """Lift a learner's ``residual(z, z_pred)`` on (m,) vectors (a part of a program) to stacks (N, m)."""

    def one(a, b):
        return as_result(_rerun_value(part, (a.copy(), b.copy())), a.shape, part.name, "vector")

    def lifted(z, z_pred):
        z, z_pred = np.asarray(z, dtype=float), np.asarray(z_pred, dtype=float)
        if z.ndim == 1:
            return one(z, z_pred)
        return np.stack([one(a, b) for a, b in zip(z, z_pred, strict=True)])

    return lifted


def _rerun_value(part, args):
    out = part(*args)
    if out.raised is not None and out.raised.kind == "error":
        raise CheckFailed(f"{part.name} raised {error_text(out.raised)} (while the filter was rerun with it)")
    return returned(part.name, out, args)


@program
def filter_with(scenario: ekf_ref.Scenario, H_jac=None, residual=None):
    """The reference localizer (:func:`ekf_ref.run_localizer`) with a learner's ``H_jac(x, landmark)`` or
    ``residual(z, z_pred)`` in it, over every run of ``scenario``."""
    parts = {}
    if H_jac is not None:
        parts["H_jac"] = per_pose(H_jac, (2, 3))
    if residual is not None:
        parts["residual"] = per_row(residual)
    with quiet():
        return ekf_ref.run_localizer(scenario, **parts)
