"""Checks of analytic Jacobians: a learner's Jacobian against finite differences, entry by entry
(chapters 4, 5 and 9), and a direction the Jacobian cannot see (chapter 9).

Each wrong entry is named (``∂φ/∂x``), quoted with the learner's value and the finite difference
at the first point where it fails, and given a diagnosis when the pattern across all points fits
one: sign flipped, off by a constant factor (a dropped chain-rule term), degrees instead of radians,
missing, should be zero, constant where it should vary (a global used instead of the argument),
evaluated at the wrong state, or the whole matrix transposed.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

import ekf_ref

from .common import (
    VISIBLE_SEED,
    CheckFailed,
    as_result,
    call,
    call_on_copies,
    dtype_of,
    failure,
    fmt,
    nis_text,
)
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .harness import per_pose, rerun_trap
from .mistakes import Mistake, diagnose
from .models import LESSON_LANDMARK, LESSON_POSE
from .reference_use import RULES

#: An entry passes if |yours - fd| <= ATOL + RTOL * |fd|. The central difference with ε = 1e-5 is
#: accurate to ~1e-9 on these smooth models, so 1e-4 leaves a wide margin for correct answers
#: while any real mistake (a sign, a factor, a swapped entry) is off by O(0.01) or more.
ATOL = 1e-4
RTOL = 1e-3
#: Entries whose finite difference is below this are treated as zero when computing ratios.
ZERO = 1e-6
#: Number of random points per check; the lesson's point comes first.
N_RANDOM = 25


def _close(a, b):
    return np.abs(a - b) <= ATOL + RTOL * np.abs(b)


#: A candidate factor must vary by at least this fraction of its size over the points where it is
#: tried, or a constant factor would pass for it.
FACTOR_SPREAD = 0.05


class Factor(NamedTuple):
    """A quantity a Jacobian entry may lack or carry too much of: its name as the lesson writes it
    (``v``, ``r²``, ``cos θ``) and its value at a point's arguments."""

    name: str
    value: Callable[[tuple], float]


def input_factors(names: Sequence[Sequence[str]]) -> list[Factor]:
    """Every component of every argument as a factor: ``names[k][i]`` names ``args[k][i]``."""
    return [
        Factor(label, lambda args, k=k, i=i: float(np.asarray(args[k], dtype=float)[i]))
        for k, labels in enumerate(names)
        for i, label in enumerate(labels)
    ]


def _factor_fit(ratio: np.ndarray, values: dict[str, np.ndarray]) -> str:
    """The factor that the ratio yours / fd follows across the points, if one does: the ratio equals
    1/g (g is missing) or g (one g too many) at every point, up to a sign. ``values``: each
    factor's values at the same points."""
    for fname, g in values.items():
        if np.any(np.abs(g) <= ZERO) or np.ptp(g) < FACTOR_SPREAD * np.max(np.abs(g)):
            continue  # cannot be divided by, or too close to constant to be told from one
        for power, text in ((-1, f"missing a factor {fname}"), (1, f"a factor {fname} too many")):
            scaled = ratio / g**power
            c = float(np.median(scaled))
            if abs(abs(c) - 1) < 1e-3 and np.all(np.abs(scaled - c) <= 1e-3):
                how = "×" if power == -1 else "÷"
                sign = " and the sign flipped" if c < 0 else ""
                return f"{text}{sign} (yours {how} {fname} is the finite difference at every point)"
    return ""


def _ratio_diagnosis(yours: np.ndarray, fd: np.ndarray, factors: dict[str, np.ndarray] | None = None) -> str:
    """Explain one entry's error from its values at every checked point (1-D arrays); ``factors``:
    candidate factors' values at the same points (see :func:`_factor_fit`)."""
    nonzero = np.abs(fd) > ZERO
    if not nonzero.any():
        return "should be 0 everywhere"
    if np.all(np.abs(yours[nonzero]) <= ZERO):
        return "you have 0 but it is not zero — a missing term?"
    if np.ptp(yours) <= ZERO and np.ptp(fd) > 10 * ATOL:
        return (
            "yours is the same at every point — computed from a global instead of the function's arguments?"
        )
    ratio = yours[nonzero] / fd[nonzero]
    r = float(np.median(ratio))
    if np.all(np.abs(ratio - r) <= 1e-3 * max(1.0, abs(r))):
        if abs(r + 1) < 1e-3:
            return "sign error?"
        for factor, text in (
            (180 / np.pi, "degrees instead of radians?"),
            (np.pi / 180, "radians converted to degrees?"),
        ):
            if abs(abs(r) - factor) < 1e-3 * factor:
                return text
        return f"off by a constant factor {r:.3g} — a dropped or extra chain-rule term?"
    fit = (
        _factor_fit(ratio, {k: v[nonzero] for k, v in (factors or {}).items()}) if nonzero.sum() >= 3 else ""
    )
    if fit:
        return fit
    if np.all(ratio < 0):
        return "wrong sign, and the size is off too"
    return ""


class JacobianPoint(NamedTuple):
    """A point a Jacobian is checked at: the model's arguments (the state first), and the finite
    difference of the model there."""

    args: tuple
    fd: np.ndarray


def fd_at(model: Callable, args: tuple) -> np.ndarray:
    """The finite-difference Jacobian of ``model(*args)`` with respect to ``args[0]``."""
    return ekf_ref.fd_jacobian(lambda s, rest=args[1:]: model(s, *rest), args[0])


def _all_close(a, b) -> bool:
    return bool(np.all(_close(a, b)))


def check_jacobian(
    candidate: Callable,
    model: Callable,
    points: Sequence[tuple],
    *,
    name: str,
    in_names: Sequence[str],
    out_names: Sequence[str],
    describe: Callable[[tuple], str],
    mistakes: Sequence[Mistake] = (),
    notes: Sequence[Mistake] = (),
    seed: int | None = None,
    arg_names: Sequence[str] = ("x", "u"),
    factors: Sequence[Factor] = (),
    forbid=None,
) -> None:
    """Compare ``candidate(*args)`` with the finite-difference Jacobian of ``model`` w.r.t. ``args[0]``.

    points: argument tuples, the first one being the lesson's worked example. ``mistakes`` and
    ``notes``: Mistakes over a :class:`JacobianPoint`, giving the Jacobian each would return there; a
    mistake that reproduces the candidate at every point is named instead of the wrong entries
    (``f"{name} {hint}"``: "is evaluated at the predicted state"), a note after them (the list says
    which entries are wrong, the note why). A transposed square Jacobian is always named. Raises
    :class:`CheckFailed` listing every wrong entry. ``arg_names``: the candidate's parameters, to
    name one it changes in place (the finite difference would then be taken at a point the learner
    moved, and a wrong Jacobian could pass). ``factors``: quantities an entry may lack (or carry
    too much of) from point to point, tried after the constant ratios (the state's components
    always are). ``forbid``: the exercise's reference-use rule (:mod:`.reference_use`).
    """
    m, n = len(out_names), len(in_names)
    yours, fds = [], []
    for args in points:
        out, changed = call_on_copies(
            candidate, dict(zip(arg_names, args, strict=True)), name=name, forbid=forbid
        )
        if changed:
            raise failure(
                f"{name} changed its argument {changed[0]} in place: a Jacobian only reads the point it is "
                f"evaluated at, and the caller still needs its {changed[0]}. Compute into new variables "
                f"(`th = x[2] + ...`, `d = landmark - x[:2]`) instead of assigning into {changed[0]}",
                f"At {describe(args)}.",
            )
        J = as_result(out, (m, n), name, "matrix")
        yours.append(J)
        fds.append(fd_at(model, args))
    yours, fds = np.array(yours), np.array(fds)
    ok = _close(yours, fds)
    where = f"checked at {len(points)} points" + (
        f", random ones from seed {seed}" if seed is not None else ""
    )
    if ok.all():
        print(f"✓ {name} matches finite differences in all {m * n} entries ({where})")
        return

    cases = [JacobianPoint(args, fd) for args, fd in zip(points, fds, strict=True)]
    transposed = Mistake(
        f"is transposed: rows are outputs ({', '.join(out_names)}), columns are inputs",
        lambda p: p.fd.T,
        lambda p: m == n,
    )
    why = diagnose(yours, fds, cases, [transposed, *mistakes], close=_all_close, across=True)
    if why:
        raise CheckFailed(f"{name} {why}")

    all_factors = [*input_factors([in_names]), *factors]
    values = {f.name: np.array([f.value(args) for args in points], dtype=float) for f in all_factors}
    lines, by_diagnosis = [], {}
    for i in range(m):
        for j in range(n):
            if ok[:, i, j].all():
                continue
            k = int(np.argmin(ok[:, i, j]))
            diag = _ratio_diagnosis(yours[:, i, j], fds[:, i, j], values)
            entry = f"∂{out_names[i]}/∂{in_names[j]}"
            by_diagnosis.setdefault(diag, []).append(entry)
            lines.append(
                f"  {entry}: yours {fmt(yours[k, i, j])}, finite difference "
                f"{fmt(fds[k, i, j])} at {describe(points[k])}" + (f" — {diag}" if diag else "")
            )
    note = diagnose(yours, fds, cases, notes, close=_all_close, across=True)
    summary = note or "; ".join(
        f"{_and(entries)}: {diag}"
        if diag
        else f"{_and(entries)} {'is' if len(entries) == 1 else 'are'} wrong"
        for diag, entries in by_diagnosis.items()
    )
    raise failure(
        f"{name} is wrong in {len(lines)} of {m * n} entries: {summary}",
        f"Entry by entry ({where}):",
        *lines,
    )


def _and(items: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


# --- the course's two Jacobians (chapters 4 and 5) ----------------------------------------------------


def _pose_text(x) -> str:
    return "pose [" + ", ".join(f"{v:.3f}" for v in x) + "]"


def random_measurement_points(rng: np.random.Generator, n: int = N_RANDOM) -> list[tuple]:
    """Random (pose, landmark) pairs; a third of them put the landmark almost straight behind the
    robot, where the bearing is near ±π and an unwrapped difference would jump by 2π."""
    out = []
    for k in range(n):
        x = np.array([*rng.uniform(-10, 10, 2), rng.uniform(-np.pi, np.pi)])
        dist = rng.uniform(1.0, 15.0)
        if k % 3 == 0:
            ang = x[2] + np.pi + rng.uniform(-1e-3, 1e-3)
        else:
            ang = rng.uniform(-np.pi, np.pi)
        lm = x[:2] + dist * np.array([np.cos(ang), np.sin(ang)])
        out.append((x, lm))
    return out


def check_range_bearing_H(
    candidate: Callable, *, seed: int | None = None, name: str = "range_bearing_H"
) -> None:
    """Check a learner's ``range_bearing_H(x, landmark)`` at the lesson's pose and random poses."""
    seed = VISIBLE_SEED if seed is None else seed
    points = [(LESSON_POSE.copy(), LESSON_LANDMARK.copy())]
    points += random_measurement_points(np.random.default_rng(seed))

    def describe(args):
        return f"{_pose_text(args[0])}, landmark [{args[1][0]:.2f}, {args[1][1]:.2f}]"

    check_jacobian(
        candidate,
        ekf_ref.range_bearing_h,
        points,
        name=name,
        in_names=("x", "y", "θ"),
        out_names=("r", "φ"),
        describe=describe,
        notes=RANGE_BEARING_H_NOTES,
        seed=seed,
        arg_names=("x", "landmark"),
        factors=RANGE_BEARING_FACTORS,
        forbid=RULES["check_range_bearing_H"],
    )


def _offsets(args) -> tuple[float, float]:
    x, lm = (np.asarray(a, dtype=float) for a in args)
    return lm[0] - x[0], lm[1] - x[1]


#: What an entry of H may lack from point to point: the range and its square, the offsets, then the
#: landmark's coordinates (the pose's are tried always).
RANGE_BEARING_FACTORS = [
    Factor("r", lambda a: float(np.hypot(*_offsets(a)))),
    Factor("r²", lambda a: float(np.hypot(*_offsets(a)) ** 2)),
    Factor("dx", lambda a: _offsets(a)[0]),
    Factor("dy", lambda a: _offsets(a)[1]),
    *input_factors([(), ("xL", "yL")]),
]
#: What an entry of F may lack from point to point: the speed, the turn, the heading's cos and sin.
UNICYCLE_FACTORS = [
    Factor("v", lambda a: float(a[1][0])),
    Factor("ω", lambda a: float(a[1][1])),
    Factor("cos θ", lambda a: float(np.cos(a[0][2]))),
    Factor("sin θ", lambda a: float(np.sin(a[0][2]))),
]

#: The four position entries with their sign flipped, the heading column as it is.
_OFFSETS_FLIPPED = np.array([[-1.0, -1.0, 1.0], [-1.0, -1.0, 1.0]])
#: What the entry list of a wrong range_bearing_H cannot say by itself.
RANGE_BEARING_H_NOTES = [
    Mistake(
        "all four position entries are flipped: dx and dy are landmark minus robot (xL − x, yL − y)",
        lambda p: ekf_ref.range_bearing_H(*p.args) * _OFFSETS_FLIPPED,
    ),
]


def random_motion_points(rng: np.random.Generator, n: int = N_RANDOM) -> list[tuple]:
    """Random (pose, control) pairs, headings spread over the whole circle (some within 1e-6 of ±π)."""
    out = []
    for k in range(n):
        th = np.pi - rng.uniform(0, 1e-6) if k % 5 == 0 else rng.uniform(-np.pi, np.pi)
        x = np.array([*rng.uniform(-10, 10, 2), th])
        u = np.array([rng.uniform(0.1, 2.0), rng.uniform(-0.5, 0.5)])
        out.append((x, u))
    return out


def check_unicycle_F(candidate: Callable, *, seed: int | None = None, name: str = "unicycle_F") -> None:
    """Check a learner's ``unicycle_F(x, u)`` at the lesson's pose (2, 1, 30°), v = 1, and random ones."""
    seed = VISIBLE_SEED if seed is None else seed
    points = [(np.array([2.0, 1.0, np.deg2rad(30.0)]), np.array([1.0, 0.0]))]
    points += random_motion_points(np.random.default_rng(seed))

    def after_turn(args):
        x, u = args
        return (np.array([x[0], x[1], x[2] + u[1]]), u)

    check_jacobian(
        candidate,
        ekf_ref.unicycle_f,
        points,
        name=name,
        in_names=("x", "y", "θ"),
        out_names=("x'", "y'", "θ'"),
        describe=lambda a: f"{_pose_text(a[0])}, u [{a[1][0]:.2f}, {a[1][1]:.2f}]",
        mistakes=[
            Mistake(
                "is evaluated at the heading after the turn (θ + ω) instead of the current heading θ",
                lambda p: fd_at(ekf_ref.unicycle_f, after_turn(p.args)),
            )
        ],
        seed=seed,
        factors=UNICYCLE_FACTORS,
        forbid=RULES["check_unicycle_F"],
    )


# --- the repaired Jacobian of trap 1 (chapter 9) ------------------------------------------------------


def check_fixed_H_jac(candidate: Callable, *, seed: int | None = None, name: str = "fixed_H_jac") -> None:
    """The repaired range-bearing Jacobian: entry by entry against finite differences, then the
    trap 1 filter rerun with it must be consistent."""
    seed = VISIBLE_SEED if seed is None else seed
    with contextlib.redirect_stdout(io.StringIO()):
        check_range_bearing_H(candidate, seed=seed, name=name)
    s = rerun_trap(name, 1, H_jac=per_pose(candidate, name, (2, 3)))
    print(
        f"✓ {name} matches finite differences in all 6 entries at 26 poses (seed {seed}), and the trap 1 "
        f"filter rerun with it is consistent: {nis_text(s)}"
    )


# --- a direction the Jacobian cannot see (chapter 9) --------------------------------------------------

NULL_TOL = 1e-8
UNIT_TOL = 1e-6


def check_unobservable_direction(
    candidate: Callable, *, seed: int | None = None, name: str = "unobservable_direction"
) -> None:
    """A learner's ``unobservable_direction(x, landmark)``: a unit (3,) vector n with H(x) n = 0."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    points = [(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0]))]
    for _ in range(12):
        x = np.array([*rng.uniform(-10, 10, 2), rng.uniform(-np.pi, np.pi)])
        ang = rng.uniform(-np.pi, np.pi)
        points.append((x, x[:2] + rng.uniform(1, 15) * np.array([np.cos(ang), np.sin(ang)])))
    for x, lm in points:
        where = f"pose {np.round(x, 3).tolist()}, landmark {np.round(lm, 3).tolist()}"
        out = call(candidate, x.copy(), lm.copy(), name=name)
        n = as_result(out, (3,), name, "vector")
        norm = float(np.linalg.norm(n))
        if norm < 1e-12:
            raise failure(
                f"{name} returned the zero vector: H·0 = 0 says nothing; return a unit vector", f"At {where}"
            )
        if abs(norm - 1) > UNIT_TOL:
            raise failure(
                f"{name} has length {norm:.4g}: divide it by its norm (a unit vector)", f"At {where}"
            )
        H = ekf_ref.range_bearing_H(x, lm)
        Hn = H @ n
        if np.max(np.abs(Hn)) > NULL_TOL:
            single = diagnose(
                Hn,
                np.zeros(2),
                None,
                [],
                dtype=dtype_of(out),
                single=lambda g, w: np.max(np.abs(g - w)) < 1e-5,
                precision=f"{name}: n is the right direction only to single precision (it came back as "
                "{dtype}): compute in float64",
            )
            if single:
                raise failure(
                    single, f"At {where}: n = {np.round(n, 4).tolist()}, H n = [{Hn[0]:.1e}, {Hn[1]:.1e}]"
                )
            dx, dy = lm - x[:2]
            rot = np.array([dy, -dx, 1.0]) / np.sqrt(dx * dx + dy * dy + 1)
            hint = ""
            if abs(Hn[0]) <= NULL_TOL:
                if abs(n[2]) < 1e-9:
                    hint = (
                        " — the range is unchanged, but the bearing moves: circling the landmark by an angle α "
                        "also turns the robot by α, so the heading component is not 0"
                    )
                elif (
                    np.allclose(np.abs(n[:2]), np.abs(rot[:2]), atol=1e-6) and abs(abs(n[2]) - rot[2]) < 1e-6
                ):
                    hint = " — the heading turns the wrong way: circling counter-clockwise turns the robot counter-clockwise"
                else:
                    hint = " — the range is unchanged but the bearing is not: check the heading component"
            elif abs(Hn[1]) <= NULL_TOL:
                hint = " — the bearing is unchanged but the range is not: the position part must be perpendicular to the line to the landmark"
            raise failure(
                f"{name}: moving along n changes what the sensor sees{hint}",
                f"At {where}: n = {np.round(n, 4).tolist()}, but H n = [{fmt(Hn[0])}, {fmt(Hn[1])}]",
            )
    print(
        f"✓ {name}: H n = 0 with |n| = 1 at the lesson's pose and {len(points) - 1} random ones (seed {seed})"
    )
