"""Checks of the models a learner writes: the range to a beacon ``range_to(x, y)`` (chapter 0), the
unicycle motion ``unicycle_f(x, u)`` and the range-bearing measurement ``range_bearing_h(x, landmark)``
(chapter 2), against :mod:`ekf_ref.models`.

``range_to`` is the straight-line distance from ``(x, y)`` to the origin, on numbers and, element by
element, on numpy arrays. A wrong answer is compared with the usual variants of each formula, and the
feedback names the one it matches at every probed point: the squared distance, turning before
driving, cos and sin swapped, degrees, a heading or a bearing left unwrapped, ``arctan`` where
``atan2`` is needed (landmarks are probed in all four quadrants around the robot), a bearing measured
from east instead of from the robot's heading, offsets taken robot-minus-landmark, ...
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

import ekf_ref

from ..errors import CheckFailed, failure
from ..kernel.gate import as_result
from .common import fmt_array, lowest_dtype
from .kit import Answer, Case, Compare, Condition, FunctionCheck, Tol, check, shown
from .model_mistakes import (
    BEARING_MISTAKES,
    RANGE_MISTAKES,
    RANGE_TO_MISTAKES,
    SWAPPED,
    UNICYCLE_MISTAKES,
    Motion,
    Offset,
    Sighting,
)
from .reference_use import RULES

#: Positions and ranges must agree to this (metres); angles to ANGLE_TOL (radians) after wrapping
#: the difference. Right formulas agree to ~1e-15; every diagnosed variant is off by > 1e-3.
ATOL = 1e-9
ANGLE_TOL = 1e-9
#: Angles returned must lie in (-π, π]; this much slack absorbs rounding at the ends.
WRAP_SLACK = 1e-9

# The lesson's worked examples: a drive at 30°, and a sighting of the landmark at (5, 5).
LESSON_MOTION = (np.array([2.0, 1.0, np.deg2rad(30.0)]), np.array([1.0, 0.0]))
LESSON_TURN = (np.array([2.0, 1.0, np.deg2rad(30.0)]), np.array([1.0, np.deg2rad(20.0)]))
LESSON_POSE = np.array([2.0, 1.0, 0.3])
LESSON_LANDMARK = np.array([5.0, 5.0])


# --- the range to a beacon (chapter 0) ----------------------------------------------------------------

#: The lesson's table: the robot on the line y = 3, the beacon at the origin.
TABLE_Y = 3.0
TABLE_XS = (0.0, 1.0, 2.0, 3.0, 10.0)
#: Distances are compared to 1e-9 relative: any formula that is right is right to rounding error,
#: and every mistake diagnosed below is off by centimetres or more at the probed points.
RTOL = 1e-9


def range_to_cases(seed: int) -> list[Case]:
    """The lesson's table, random numbers, then numpy arrays (a row, two arrays, a meshgrid)."""
    rng = np.random.default_rng(seed)
    cases = [(x, TABLE_Y, "a row of the lesson's table") for x in TABLE_XS]
    for _ in range(10):
        x, y = (float(v) for v in rng.uniform(-20, 20, 2))
        cases.append((x, y, f"random numbers (seed {seed})"))
    xs = rng.uniform(-20, 20, 7)
    gx, gy = np.meshgrid(rng.uniform(-5, 5, 5), rng.uniform(-5, 5, 4))
    cases += [
        (xs, TABLE_Y, "an array of x positions with y = 3"),
        (xs, rng.uniform(-20, 20, 7), "arrays of x and y"),
        (gx, gy, "a 4 × 5 grid from np.meshgrid"),
    ]
    return [
        Case(label, (x, y), Offset(np.asarray(x, dtype=float), np.asarray(y, dtype=float)))
        for x, y, label in cases
    ]


def _distance(value, case: Case, name: str) -> Answer:
    shape = np.shape(ekf_ref.range_to(*case.args))
    return Answer((as_result(value, shape, name, "number" if shape == () else "array"),), lowest_dtype(value))


def _range_error(name: str, msg: str, case: Case) -> CheckFailed | None:
    if np.shape(ekf_ref.range_to(*case.args)) == ():
        return None
    return failure(
        f"{name} has to work on whole numpy arrays too ({case.label}): use np.sqrt or np.hypot "
        "(math.sqrt and math.hypot take single numbers only) and no `if` or `for` on the inputs.",
        msg,
    )


def _finite_and(close):
    return lambda got, alt: bool(np.all(np.isfinite(alt))) and close(got, alt)


RANGE_TOL = Tol(ATOL, RTOL)

RANGE_TO = FunctionCheck(
    function="range_to",
    params=("x", "y"),
    cases=range_to_cases,
    reference=lambda c: (ekf_ref.range_to(c.x, c.y),),
    output=_distance,
    compare=(
        Compare(
            0,
            "",
            RANGE_TOL,
            RANGE_TO_MISTAKES,
            "the distance to the beacon at the origin is √(x² + y²) (np.hypot(x, y))",
            _finite_and(RANGE_TOL.close),
            lambda got, want, name: f"{name} returned {fmt_array(got)}, expected {fmt_array(want)}",
        ),
    ),
    rule=RULES["check_range_to"],
    on_error=_range_error,
    in_place={"x": "compute into a new one, e.g. np.sqrt(x**2 + y**2)", "y": "compute into a new one"},
    success="{name} gives the table's 3.00, 3.16, 3.61, 4.24, 10.44 and works on numbers and arrays (seed {seed})",
)
check_range_to = check("check_range_to")(RANGE_TO)


# --- the unicycle (chapter 2) -------------------------------------------------------------------------


def random_motion_cases(rng: np.random.Generator, n: int = 12) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses all round the circle; every third one heads within 0.3 rad of ±π and turns across it."""
    out = []
    for k in range(n):
        if k % 3 == 0:
            side = rng.choice([-1.0, 1.0])
            th = side * (np.pi - rng.uniform(0.0, 0.3))
            om = side * rng.uniform(0.35, 0.8)  # carries the heading past ±π
        else:
            th, om = rng.uniform(-np.pi, np.pi), rng.uniform(-0.8, 0.8)
        x = np.array([*rng.uniform(-10, 10, 2), th])
        v = rng.uniform(0.2, 2.0) * (1 if k % 5 else -1)  # a few reversing moves
        out.append((x, np.array([v, om])))
    return out


#: A move whose new heading is exactly π in float64: (−π, π] keeps it, [−π, π) sends it to −π.
ARRIVES_AT_PI = (np.array([1.0, 2.0, np.deg2rad(170.0)]), np.array([1.0, np.deg2rad(10.0)]))


def unicycle_cases(seed: int) -> list[Case]:
    """The lesson's drive at 30° (and with a turn), a turn across ±π from either side, random moves."""
    cases = [
        ("the lesson's drive (2, 1, 30°), v = 1", LESSON_MOTION),
        ("the lesson's drive with a 20° turn", LESSON_TURN),
        # a turn across ±π from either side, so a wrap written for one side only fails one of them
        (
            "heading 170°, turning +20° (to −170°)",
            (np.array([1.0, 2.0, np.deg2rad(170.0)]), np.array([1.0, np.deg2rad(20.0)])),
        ),
        (
            "heading −170°, turning −20° (to 170°)",
            (np.array([1.0, 2.0, np.deg2rad(-170.0)]), np.array([1.0, np.deg2rad(-20.0)])),
        ),
        # a turn onto exactly π (170° + 10° is π in float64), which a wrap into [−π, π) sends to −π
        ("heading 170°, turning +10° (to exactly 180°)", ARRIVES_AT_PI),
    ]
    cases += [
        (f"random case {k} (seed {seed})", c)
        for k, c in enumerate(random_motion_cases(np.random.default_rng(seed)))
    ]
    return [Case(label, args, Motion(*args)) for label, args in cases]


def vector_answer(n: int):
    """The gate of a function that returns one (n,) vector."""
    return lambda value, case, name: Answer((as_result(value, (n,), name, "vector"),), lowest_dtype(value))


def wrapped(index: int, text: str) -> Condition:
    """Entry ``index`` (an angle) of a right answer lies in (−π, π], to the precision it came in;
    else the message ``"{name} on {label}: " + text``."""

    def holds(answer: Answer, case: Case) -> bool:
        slack = WRAP_SLACK if answer.dtype == np.dtype(float) else 1e-6
        a = float(answer.parts[0][index])
        return -np.pi - slack < a <= np.pi + slack

    return Condition(holds, lambda name, label: f"{name} on {label}: {text}")


#: What a heading of π sent to −π is told: the wording of chapter 8's wrap_angle check.
PI_TO_MINUS_PI = (
    "π came back as −π: that is the interval [−π, π), which `(a + π) % (2π) − π` gives. The course's "
    "interval is (−π, π]: use `π − (π − a) % (2π)` or ekf_ref.wrap_angle, or send −π to π afterwards"
)


def keeps_pi(index: int, reference: Callable[[Case], float]) -> Condition:
    """Entry ``index`` (an angle) is not −π where the right answer, ``reference(case)``, is π: the
    interval (−π, π] is closed at π (the comparison itself wraps the difference, so cannot see it);
    else the message ``"{name} on {label}: " + PI_TO_MINUS_PI``."""

    def holds(answer: Answer, case: Case) -> bool:
        slack = WRAP_SLACK if answer.dtype == np.dtype(float) else 1e-6
        a = float(answer.parts[0][index])
        return not (abs(reference(case) - np.pi) <= WRAP_SLACK and abs(a + np.pi) <= slack)

    return Condition(holds, lambda name, label: f"{name} on {label}: {PI_TO_MINUS_PI}")


def _unicycle_otherwise(got, want) -> str:
    bad = [p for p, i in (("x'", 0), ("y'", 1)) if abs(got[i] - want[i]) > ATOL]
    if not Tol(ANGLE_TOL, 0.0, angles=(0,)).close(got[2], want[2]):
        bad.append("θ'")
    return f"wrong in {', '.join(bad)}: x' = x + v cos θ, y' = y + v sin θ, θ' = wrap(θ + ω)"


def _motion_matches(g, alt) -> bool:
    return bool(np.all(np.abs(g[:2] - alt[:2]) <= 1e-6) and np.abs(g[2] - alt[2]) <= 1e-6)


def _pose_detail(got, want, name) -> str:
    yours, expected = shown(got, want)  # as many digits as it takes to tell them apart
    return f"{name} returned {yours}, expected {expected}"


POSE_TOL = Tol(ATOL, 0.0, angles=(2,))

UNICYCLE_F = FunctionCheck(
    function="unicycle_f",
    params=("x", "u"),
    cases=unicycle_cases,
    reference=lambda c: (ekf_ref.unicycle_f(c.x, c.u),),
    output=vector_answer(3),
    compare=(
        Compare(0, "", POSE_TOL, UNICYCLE_MISTAKES, _unicycle_otherwise, _motion_matches, _pose_detail),
    ),
    conditions=(
        wrapped(
            2,
            "the heading is right but not wrapped into (−π, π] — wrap θ + ω (ekf_ref.wrap_angle, or "
            "np.arctan2(np.sin(a), np.cos(a)))",
        ),
        keeps_pi(2, lambda c: float(ekf_ref.unicycle_f(c.of.x, c.of.u)[2])),
    ),
    rule=RULES["check_unicycle_f"],
    in_place={"x": "build a new array and return it — the filter still needs the old one"},
    success="{name} drives (2, 1, 30°) to (2.866, 1.500) and matches {more} more moves (seed {seed})",
)
check_unicycle_f = check("check_unicycle_f")(UNICYCLE_F)


# --- range and bearing (chapter 2) --------------------------------------------------------------------


def quadrant_cases(rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """One landmark in each quadrant around a random robot (dx, dy of every sign combination), one
    straight behind it (bearing near ±π), and four at random."""
    out = []
    x = np.array([*rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)])
    for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        out.append((x.copy(), x[:2] + np.array([sx, sy]) * rng.uniform(1.0, 8.0, 2)))
    th = rng.uniform(-np.pi, np.pi)
    xb = np.array([*rng.uniform(-5, 5, 2), th])
    behind = th + np.pi + rng.uniform(-0.2, 0.2)
    out.append((xb, xb[:2] + rng.uniform(2.0, 8.0) * np.array([np.cos(behind), np.sin(behind)])))
    for _ in range(4):
        xr = np.array([*rng.uniform(-10, 10, 2), rng.uniform(-np.pi, np.pi)])
        a = rng.uniform(-np.pi, np.pi)
        out.append((xr, xr[:2] + rng.uniform(1.0, 12.0) * np.array([np.cos(a), np.sin(a)])))
    return out


def sighting_cases(seed: int) -> list[Case]:
    """The lesson's sighting, the robot facing ±170° with the landmark at ∓170° (the bearing leaves
    (−π, π] on either side), landmarks in all four quadrants, one straight behind, four at random."""
    cases = [("the lesson's sighting", (LESSON_POSE, LESSON_LANDMARK))]
    for deg in (170.0, -170.0):
        facing = np.array([0.0, 0.0, np.deg2rad(deg)])
        lm = 4.0 * np.array([np.cos(np.deg2rad(-deg)), np.sin(np.deg2rad(-deg))])
        cases.append(
            (f"the robot facing {deg:g}° with the landmark at {-deg:g}°".replace("-", "−"), (facing, lm))
        )
    labels = [
        "a landmark with dx > 0, dy > 0",
        "a landmark with dx < 0, dy > 0",
        "a landmark with dx < 0, dy < 0",
    ]
    labels += ["a landmark with dx > 0, dy < 0", "a landmark behind the robot"] + ["a random landmark"] * 4
    rng = np.random.default_rng(seed)
    cases += [(f"{label} (seed {seed})", c) for label, c in zip(labels, quadrant_cases(rng), strict=True)]
    return [Case(label, args, Sighting(*args)) for label, args in cases]


def _sighting(value, case: Case, name: str) -> Answer:
    """The vector, then its range and bearing: read from where the answer puts them, [φ, r] when it
    is the right pair swapped (whose one diagnosis is the swap, not a wrong range and bearing)."""
    got = as_result(value, (2,), name, "vector")
    r, phi = got[0], got[1]
    right = ekf_ref.range_bearing_h(case.of.x, case.of.landmark)
    if RANGE_TOL.close(got[1], right[0]) and BEARING_TOL.close(got[0], right[1]):
        r, phi = got[1], got[0]
    return Answer((got, r, phi), lowest_dtype(value))


BEARING_TOL = Tol(ATOL, 0.0, angles=(0,))

RANGE_BEARING_H = FunctionCheck(
    function="range_bearing_h",
    params=("x", "landmark"),
    cases=sighting_cases,
    reference=lambda s: (lambda r: (r, r[0], r[1]))(ekf_ref.range_bearing_h(s.x, s.landmark)),
    output=_sighting,
    compare=(
        Compare(
            0, "", Tol(ATOL, 0.0, angles=(1,)), SWAPPED, None, Tol(ATOL, 0.0, angles=(0,)).close, _pose_detail
        ),
        Compare(
            1,
            "range",
            RANGE_TOL,
            RANGE_MISTAKES,
            "the range is √(dx² + dy²)",
            lambda g, alt: abs(g - alt) <= 1e-6,
        ),
        Compare(
            2,
            "bearing",
            BEARING_TOL,
            BEARING_MISTAKES,
            "the bearing is wrap(atan2(dy, dx) − θ) with dx = xL − x, dy = yL − y",
            lambda g, alt: bool(np.isfinite(alt) and abs(g - alt) <= 1e-6),
        ),
    ),
    conditions=(
        wrapped(
            1,
            "the bearing is the right direction but outside (−π, π] — wrap atan2(dy, dx) − θ (ekf_ref.wrap_angle)",
        ),
    ),
    report="all",
    rule=RULES["check_range_bearing_h"],
    success="{name} gives r = 5.000, φ = 0.627 at the lesson's pose and matches landmarks in all four "
    "quadrants and behind the robot (seed {seed})",
)
check_range_bearing_h = check("check_range_bearing_h")(RANGE_BEARING_H)
