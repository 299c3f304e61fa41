"""Checks of analytic Jacobians: a learner's Jacobian against finite differences, entry by entry
(chapters 4, 5 and 9), and a direction the Jacobian cannot see (chapter 9).

Each wrong entry is named (``∂φ/∂x``), quoted with the learner's value and the finite difference
at the first point where it fails, and given a diagnosis when the pattern across all points fits
one: sign flipped, off by a constant factor (a dropped chain-rule term), degrees instead of radians,
missing, should be zero, constant where it should vary (a global used instead of the argument),
evaluated at the wrong state, or the whole matrix transposed.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

import ekf_ref

from ..errors import CheckFailed, failure
from ..kernel.gate import as_result
from .common import dtype_of, fmt, lowest_dtype, nis_text
from .harness import rerun_trap
from .kit import check
from .mistakes import Mistake, diagnose
from .models import LESSON_LANDMARK, LESSON_POSE
from .reference_use import RULES
from .transport import Fn, in_place

#: An entry passes if |yours - fd| <= ATOL + RTOL * |fd|. The central difference with ε = 1e-5 is
#: accurate to ~1e-9 on these smooth models, so 1e-4 leaves a wide margin for correct answers
#: while any real mistake (a sign, a factor, a swapped entry) is off by O(0.01) or more.
ATOL = 1e-4
RTOL = 1e-3
#: Entries whose finite difference is below this are treated as zero when computing ratios.
ZERO = 1e-6
#: Number of random points per check; the lesson's point comes first.
N_RANDOM = 25


#: A Jacobian that came back in single precision is compared at this much more (float32 keeps
#: about 7 digits; the finite difference's own error is ~1e-9).
SINGLE_ATOL = 2e-4


def _close(a, b, single: bool = False):
    return np.abs(a - b) <= (SINGLE_ATOL if single else ATOL) + RTOL * np.abs(b)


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


def jacobian_verdict(
    fn: Fn,
    model: Callable,
    points: Sequence[tuple],
    *,
    in_names: Sequence[str],
    out_names: Sequence[str],
    describe: Callable[[tuple], str],
    mistakes: Sequence[Mistake] = (),
    notes: Sequence[Mistake] = (),
    seed: int | None = None,
    factors: Sequence[Factor] = (),
) -> str:
    """Compare the learner's Jacobian at ``points`` with the finite-difference Jacobian of ``model``
    with respect to ``args[0]``; the ✓ line, or CheckFailed listing every wrong entry.

    points: argument tuples, the first one being the lesson's worked example. ``mistakes`` and
    ``notes``: Mistakes over a :class:`JacobianPoint`, giving the Jacobian each would return there; a
    mistake that reproduces the learner's at every point is named instead of the wrong entries
    (``f"{name} {hint}"``: "is evaluated at the predicted state"), a note after them (the list says
    which entries are wrong, the note why). A transposed square Jacobian is always named. An
    argument changed in place is refused (the finite difference would then be taken at a point the
    learner moved, and a wrong Jacobian could pass). ``factors``: quantities an entry may lack (or
    carry too much of) from point to point, tried after the constant ratios (the state's components
    always are).
    """
    m, n = len(out_names), len(in_names)
    name = fn.name
    yours, fds, single = _jacobians_at(fn, model, points, (m, n), describe)
    ok = _close(yours, fds, single)
    where = f"checked at {len(points)} points" + (
        f", random ones from seed {seed}" if seed is not None else ""
    )
    if ok.all():
        return f"✓ {name} matches finite differences in all {m * n} entries ({where})"

    cases = [JacobianPoint(args, fd) for args, fd in zip(points, fds, strict=True)]
    transposed = Mistake(
        f"is transposed: rows are outputs ({', '.join(out_names)}), columns are inputs",
        lambda p: p.fd.T,
        lambda p: m == n,
    )
    permuted = permutation_mistakes(out_names, in_names)
    why = diagnose(yours, fds, cases, [transposed, *permuted, *mistakes], close=_all_close, across=True)
    if why:
        raise CheckFailed(f"{name} {why}")

    all_factors = [*input_factors([in_names]), *factors]
    values = {f.name: np.array([f.value(args) for args in points], dtype=float) for f in all_factors}
    lines, by_diagnosis = [], {}
    for i, j in zip(*np.nonzero(~ok.all(axis=0)), strict=True):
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
        f"{name} is wrong in {len(lines)} of {m * n} entries: {summary}", f"Entry by entry ({where}):", *lines
    )


def _order(names: Sequence[str], perm: Sequence[int], what: str) -> str:
    """How rows or columns in the order ``perm`` are told: two swapped by name, else the order."""
    moved = [k for k, p in enumerate(perm) if p != k]
    if len(moved) == 2:
        a, b = (names[k] for k in moved)
        return f"{what} {a} and {b} swapped"
    return f"{what} in the order ({', '.join(names[p] for p in perm)})"


def permutation_mistakes(out_names: Sequence[str], in_names: Sequence[str]) -> list[Mistake]:
    """A Jacobian with its rows, or its columns, in another order: every other order of either, each
    named with the order it should have (rows are outputs, columns are inputs)."""
    rows_are = f"row i is output i ({', '.join(out_names)}), column j is input j ({', '.join(in_names)})"
    out = []
    for perm in itertools.permutations(range(len(out_names))):
        if list(perm) != sorted(perm):
            out.append(
                Mistake(
                    f"has {_order(out_names, perm, 'the rows')}: {rows_are}",
                    lambda p, perm=perm: p.fd[list(perm), :],
                )
            )
    for perm in itertools.permutations(range(len(in_names))):
        if list(perm) != sorted(perm):
            out.append(
                Mistake(
                    f"has {_order(in_names, perm, 'the columns')}: {rows_are}",
                    lambda p, perm=perm: p.fd[:, list(perm)],
                )
            )
    return out


def _jacobians_at(fn: Fn, model: Callable, points, shape: tuple, describe):
    """The learner's Jacobians and the finite-difference ones at ``points``, stacked, and whether
    any answer came in single precision; an argument changed in place is refused (the finite
    difference would then be taken at a point the learner moved, and a wrong Jacobian could pass)."""
    yours, fds, dtypes = [], [], []
    for args, out in zip(points, fn.each(points), strict=True):
        value = fn.returned(out, args)
        if out.changed:
            fix = (
                "a Jacobian only reads the point it is evaluated at: compute into new variables "
                "(`th = x[2] + ...`, `d = landmark - x[:2]`)"
            )
            raise failure(str(in_place(fn.name, out.changed[0], "", fix)), f"At {describe(args)}.")
        yours.append(as_result(value, shape, fn.name, "matrix"))
        dtypes.append(lowest_dtype(value))
        fds.append(fd_at(model, args))
    return np.array(yours), np.array(fds), any(d != np.dtype(float) for d in dtypes)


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


@check("check_range_bearing_H", ("range_bearing_H",))
def check_range_bearing_H(learner, seed: int, names=("range_bearing_H",)) -> str:
    """A learner's ``range_bearing_H(x, landmark)`` at the lesson's pose and random poses."""
    points = [(LESSON_POSE.copy(), LESSON_LANDMARK.copy())] + random_measurement_points(
        np.random.default_rng(seed)
    )
    fn = Fn(learner, names[0], ("x", "landmark"), RULES["check_range_bearing_H"])
    return jacobian_verdict(
        fn,
        ekf_ref.range_bearing_h,
        points,
        in_names=("x", "y", "θ"),
        out_names=("r", "φ"),
        describe=lambda a: f"{_pose_text(a[0])}, landmark [{a[1][0]:.2f}, {a[1][1]:.2f}]",
        notes=RANGE_BEARING_H_NOTES,
        seed=seed,
        factors=RANGE_BEARING_FACTORS,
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


def _after_turn(args):
    x, u = args
    return (np.array([x[0], x[1], x[2] + u[1]]), u)


def _unicycle_F(args, *, heading=None, swap=False, controls=False) -> np.ndarray:
    """The unicycle's F at ``args`` = (x, u), computed the way a slip computes it: ``heading`` applied
    to θ before its sin and cos, sin and cos ``swap``-ped, or v and ω exchanged (``controls``)."""
    x, u = (np.asarray(a, dtype=float) for a in args)
    th = x[2] if heading is None else heading(x[2])
    v = u[1] if controls else u[0]
    c, s = np.cos(th), np.sin(th)
    if swap:
        c, s = s, c
    return np.array([[1.0, 0.0, -v * s], [0.0, 1.0, v * c], [0.0, 0.0, 1.0]])


#: The slips of a unicycle_F, each as the F it returns at a point (named instead of the entries).
UNICYCLE_F_MISTAKES = [
    Mistake(
        "is evaluated at the heading after the turn (θ + ω) instead of the current heading θ",
        lambda p: fd_at(ekf_ref.unicycle_f, _after_turn(p.args)),
    ),
    Mistake(
        "treats the heading as degrees (np.deg2rad / np.radians applied to θ): θ is already in radians, "
        "so take np.sin(θ) and np.cos(θ) directly",
        lambda p: _unicycle_F(p.args, heading=np.deg2rad),
    ),
    Mistake(
        "takes sin and cos of the heading in degrees (np.degrees applied to θ): θ is in radians, and "
        "np.sin and np.cos take radians",
        lambda p: _unicycle_F(p.args, heading=np.rad2deg),
    ),
    Mistake(
        "has cos and sin swapped: ∂x'/∂θ = −v sin θ and ∂y'/∂θ = v cos θ (x' = x + v cos θ, y' = y + v sin θ)",
        lambda p: _unicycle_F(p.args, swap=True),
    ),
    Mistake(
        "uses ω where v belongs: u = (v, ω), so v = u[0] and ω = u[1] (∂x'/∂θ = −v sin θ, ∂y'/∂θ = v cos θ)",
        lambda p: _unicycle_F(p.args, controls=True),
    ),
]


@check("check_unicycle_F", ("unicycle_F",))
def check_unicycle_F(learner, seed: int, names=("unicycle_F",)) -> str:
    """A learner's ``unicycle_F(x, u)`` at the lesson's pose (2, 1, 30°), v = 1, and random ones."""
    points = [(np.array([2.0, 1.0, np.deg2rad(30.0)]), np.array([1.0, 0.0]))]
    points += random_motion_points(np.random.default_rng(seed))
    return jacobian_verdict(
        Fn(learner, names[0], ("x", "u"), RULES["check_unicycle_F"]),
        ekf_ref.unicycle_f,
        points,
        in_names=("x", "y", "θ"),
        out_names=("x'", "y'", "θ'"),
        describe=lambda a: f"{_pose_text(a[0])}, u [{a[1][0]:.2f}, {a[1][1]:.2f}]",
        mistakes=UNICYCLE_F_MISTAKES,
        seed=seed,
        factors=UNICYCLE_FACTORS,
    )


# --- the repaired Jacobian of trap 1 (chapter 9) ------------------------------------------------------


@check("check_fixed_H_jac", ("fixed_H_jac",))
def check_fixed_H_jac(learner, seed: int, names=("fixed_H_jac",)) -> str:
    """The repaired range-bearing Jacobian: entry by entry against finite differences, then the trap 1
    filter rerun with it must be consistent."""
    check_range_bearing_H.run(learner, seed, names)
    fn = Fn(learner, names[0], ("x", "landmark"), RULES["check_range_bearing_H"], watch=0)
    s = rerun_trap(fn, 1, "H_jac")
    return (
        f"✓ {fn.name} matches finite differences in all 6 entries at 26 poses (seed {seed}), and the trap 1 "
        f"filter rerun with it is consistent: {nis_text(s)}"
    )


# --- a direction the Jacobian cannot see (chapter 9) --------------------------------------------------

NULL_TOL = 1e-8
UNIT_TOL = 1e-6


def _unobservable_points(seed: int) -> list[tuple]:
    rng = np.random.default_rng(seed)
    points = [(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0]))]
    for _ in range(12):
        x = np.array([*rng.uniform(-10, 10, 2), rng.uniform(-np.pi, np.pi)])
        ang = rng.uniform(-np.pi, np.pi)
        points.append((x, x[:2] + rng.uniform(1, 15) * np.array([np.cos(ang), np.sin(ang)])))
    return points


@check("check_unobservable_direction", ("unobservable_direction",))
def check_unobservable_direction(learner, seed: int, names=("unobservable_direction",)) -> str:
    """A learner's ``unobservable_direction(x, landmark)``: a unit (3,) vector n with H(x) n = 0."""
    fn = Fn(learner, names[0], ("x", "landmark"))
    points = _unobservable_points(seed)
    for (x, lm), out in zip(points, fn.each(points), strict=True):
        value = fn.returned(out, (x, lm))
        _null_direction(fn.name, x, lm, as_result(value, (3,), fn.name, "vector"), dtype_of(value))
    return f"✓ {fn.name}: H n = 0 with |n| = 1 at the lesson's pose and {len(points) - 1} random ones (seed {seed})"


def _null_direction(name: str, x, lm, n, dtype) -> None:
    """Raise unless ``n`` is a unit vector H(x) cannot see (to the precision it came in)."""
    where = f"pose {np.round(x, 3).tolist()}, landmark {np.round(lm, 3).tolist()}"
    single = dtype != np.dtype(float)
    norm = float(np.linalg.norm(n))
    if norm < 1e-12:
        raise failure(
            f"{name} returned the zero vector: H·0 = 0 says nothing; return a unit vector", f"At {where}"
        )
    if abs(norm - 1) > (1e-5 if single else UNIT_TOL):
        raise failure(f"{name} has length {norm:.4g}: divide it by its norm (a unit vector)", f"At {where}")
    Hn = ekf_ref.range_bearing_H(x, lm) @ n
    if np.max(np.abs(Hn)) <= (1e-5 if single else NULL_TOL):
        return
    dx, dy = lm - x[:2]
    rot = np.array([dy, -dx, 1.0]) / np.sqrt(dx * dx + dy * dy + 1)
    hint = ""
    if abs(Hn[0]) <= NULL_TOL:
        if abs(n[2]) < 1e-9:
            hint = (
                " — the range is unchanged, but the bearing moves: circling the landmark by an angle α "
                "also turns the robot by α, so the heading component is not 0"
            )
        elif np.allclose(np.abs(n[:2]), np.abs(rot[:2]), atol=1e-6) and abs(abs(n[2]) - rot[2]) < 1e-6:
            hint = " — the heading turns the wrong way: circling counter-clockwise turns the robot counter-clockwise"
        else:
            hint = " — the range is unchanged but the bearing is not: check the heading component"
    elif abs(Hn[1]) <= NULL_TOL:
        hint = (
            " — the bearing is unchanged but the range is not: the position part must be perpendicular to "
            "the line to the landmark"
        )
    raise failure(
        f"{name}: moving along n changes what the sensor sees{hint}",
        f"At {where}: n = {np.round(n, 4).tolist()}, but H n = [{fmt(Hn[0])}, {fmt(Hn[1])}]",
    )
