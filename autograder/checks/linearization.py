"""Checks of chapter 3's tangent line: ``tangent(x0, y=3.0)`` and ``max_step_within(x0, tol=0.05, y=3.0)``.

The curve is the range from a point ``(x, y)`` on a horizontal line to a beacon at the origin,
``r(x) = √(x² + y²)``. Its tangent at ``x0`` has value ``r(x0)`` and slope ``x0 / r(x0)``.

``max_step_within`` answers "how far to the right of the anchor does the tangent stay within
``tol`` of the curve?": the largest ``d ≥ 0`` with ``|r(x0 + d) − (r(x0) + r'(x0)·d)| ≤ tol``. The
curve is convex (``r'' = y² / r³ > 0``), so the gap is zero at ``d = 0`` and grows steadily with
``d``, and because ``|r'(x0)| < 1`` it grows without bound: the answer is the one root of
``gap(d) = tol``. The check finds it with :func:`scipy.optimize.brentq`. Stepping left from ``x0``
is the same as stepping right from ``−x0`` (the curve is symmetric), so one side suffices.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq

from .common import VISIBLE_SEED, CheckFailed, as_result, call, failure
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .mistakes import Mistake, diagnose
from .reference_use import RULES

LESSON_X0 = 3.0
LESSON_Y = 3.0
LESSON_TOL = 0.05
#: Values and slopes must agree to 1e-7: the chain rule is exact, and a central difference with a
#: small step is too; a forward difference with step h is off by about h·r''/2 and is told so.
TANGENT_ATOL = 1e-7
#: Reaches must agree to a millimetre: a bisection, brentq or the closed form is far closer; a scan
#: in steps of 1 mm passes; every slip diagnosed below is off by centimetres or more.
STEP_ATOL = 1e-3
#: A reach this long stands for "never gives out" when matching a variant that never does.
NEVER = 50.0
#: A reach within this of the answer, but not within STEP_ATOL, is called "close: refine the search".
STEP_CLOSE = 0.05


def range_on_line(x, y=LESSON_Y):
    return np.hypot(x, y)


def reference_tangent(x0: float, y: float = LESSON_Y) -> tuple[float, float]:
    """``(r(x0), r'(x0))`` with ``r'(x0) = x0 / r(x0)``."""
    r0 = float(np.hypot(x0, y))
    return r0, x0 / r0


def gap(x0: float, d, y: float = LESSON_Y):
    """Curve minus tangent at ``x0 + d``: never negative, since the curve is convex."""
    r0, s = reference_tangent(x0, y)
    return np.hypot(x0 + d, y) - (r0 + s * d)


def _root(fun, hi: float = 1.0) -> float:
    """The root of an increasing ``fun`` with ``fun(0) < 0``: double ``hi`` to bracket, then brentq."""
    while fun(hi) <= 0:
        hi *= 2.0
        if hi > 1e9:
            raise ValueError("no crossing below 1e9")
    return float(brentq(fun, 0.0, hi, xtol=1e-12, rtol=1e-14))


def reference_max_step(x0: float, tol: float = LESSON_TOL, y: float = LESSON_Y) -> float:
    """The largest ``d ≥ 0`` with ``gap(x0, d, y) ≤ tol``."""
    return _root(lambda d: gap(x0, d, y) - tol)


def _first_crossing(fun, hi: float = 200.0, n: int = 20001) -> float:
    """Smallest ``d ≥ 0`` where a not necessarily monotone ``fun`` reaches 0 (grid, then brentq)."""
    d = np.linspace(0.0, hi, n)
    with np.errstate(all="ignore"):
        v = fun(d)
    above = np.flatnonzero(v >= 0)
    if above.size == 0:
        return np.inf
    k = int(above[0])
    if k == 0:
        return 0.0
    return float(brentq(fun, d[k - 1], d[k], xtol=1e-12))


def _number(out, name) -> float:
    return float(as_result(out, (), name, "number"))


def _pair(out, name) -> tuple[float, float]:
    if callable(out):
        raise CheckFailed(f"{name} returned a function; return the pair (value, slope) of the tangent at x0")
    arr = as_result(out, (2,), name, "pair (value, slope)")
    return float(arr[0]), float(arr[1])


# --- the tangent ---------------------------------------------------------------------------------------


class Anchor(NamedTuple):
    """Where a tangent is drawn: the anchor x0 on the line at height y, and the range r there."""

    x0: float
    y: float

    @property
    def r(self) -> float:
        return float(np.hypot(self.x0, self.y))


#: Wrong slopes of the tangent, each a classic slip of the chain rule or of the question.
SLOPE_MISTAKES = [
    Mistake(
        "this is 2·x0, the slope of x² + y² without the square root: the chain rule through √ gives "
        "2x / (2√(x² + y²)) = x / r",
        lambda a: 2 * a.x0,
    ),
    Mistake(
        "this is x0 / (2r): the 2 from the square root cancels the 2 from x², leaving x / r",
        lambda a: a.x0 / (2 * a.r),
    ),
    Mistake(
        "this is 1 / (2r), the square root's derivative without the inner derivative 2x: the slope is x / r",
        lambda a: 1 / (2 * a.r),
    ),
    Mistake("this is x0 / r²: divide by r, not r²", lambda a: a.x0 / a.r**2),
    Mistake(
        "this is y / r, the slope with respect to y; this tangent runs along x: x / r", lambda a: a.y / a.r
    ),
    Mistake(
        "the sign follows y: with the beacon offset y < 0, a form like sin(arctan(x0 / y)) or x0 / (y·√(1 + "
        "(x0/y)²)) flips it; the slope is x0 / √(x0² + y²), whatever the sign of y",
        lambda a: np.sign(a.y) * a.x0 / a.r,
    ),
    Mistake(
        "the sign is lost for negative x0: moving right from a point left of the beacon brings you closer, "
        "so the range falls and the slope x / r is negative",
        lambda a: abs(a.x0) / a.r,
    ),
    Mistake("the sign is flipped: the slope is x / r", lambda a: -a.x0 / a.r),
    Mistake(
        "this is r(x0 + 1) − r(x0), the change over a whole metre (chapter 0's table); the tangent needs the "
        "slope at x0 itself, x / r",
        lambda a: float(np.hypot(a.x0 + 1, a.y)) - a.r,
    ),
    Mistake(
        "this is r(x0) − r(x0 − 1), the change over the metre before x0; the tangent needs the slope at x0 "
        "itself, x / r",
        lambda a: a.r - float(np.hypot(a.x0 - 1, a.y)),
    ),
    Mistake(
        "this is x0 / r with y = 3 whatever y is: use the y argument",
        lambda a: a.x0 / float(np.hypot(a.x0, LESSON_Y)),
    ),
]
#: Wrong values of the tangent at its anchor.
VALUE_MISTAKES = [
    Mistake("the value is x0² + y², the squared distance: take the square root", lambda a: a.x0**2 + a.y**2),
    Mistake(
        "the value uses y = 3 whatever y is: use the y argument", lambda a: float(np.hypot(a.x0, LESSON_Y))
    ),
]


def _same(got: float, alt: float) -> bool:
    return abs(got - alt) < 1e-9


def check_tangent(candidate: Callable, *, seed: int | None = None, name: str = "tangent") -> None:
    """A learner's ``tangent(x0, y=3.0) -> (value, slope)``: the lesson's anchor, then random ones."""
    seed = VISIBLE_SEED if seed is None else seed
    rule = RULES["check_tangent"]
    default = _pair(call(candidate, LESSON_X0, name=name, forbid=rule), f"{name}(3.0)")
    rng = np.random.default_rng(seed)
    cases = [("the lesson's anchor", LESSON_X0, LESSON_Y), ("the point beside the beacon", 0.0, LESSON_Y)]
    cases.append(("an anchor left of the beacon", -4.0, LESSON_Y))
    for _ in range(10):
        y = float(rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 6.0))
        cases.append((f"a random anchor (seed {seed})", float(rng.uniform(-10, 10)), y))
    for label, x0, y in cases:
        value, slope = _pair(call(candidate, x0, y, name=name, forbid=rule), name)
        r0, s0 = reference_tangent(x0, y)
        where = f"{name}({x0:.4f}, y = {y:.4f})"
        if abs(value - s0) < 1e-9 and abs(slope - r0) < 1e-9 and abs(r0 - s0) > 1e-6:
            raise failure(
                f"{name} on {label}: value and slope are swapped — return (value, slope).",
                f"{where} returned ({value:.4f}, {slope:.4f})",
            )
        if abs(value - r0) > TANGENT_ATOL * max(1.0, r0):
            hint = diagnose(value, r0, Anchor(x0, y), VALUE_MISTAKES, close=_same) or "r(x0) = √(x0² + y²)"
            raise failure(
                f"{name} on {label}: the value is wrong — {hint}.",
                f"{where}: value {value:.6f}, expected {r0:.6f}",
            )
        if abs(slope - s0) > TANGENT_ATOL:
            hint = diagnose(slope, s0, Anchor(x0, y), SLOPE_MISTAKES, close=_same)
            if not hint and abs(slope - s0) < 1e-3:
                hint = (
                    f"close but not exact (off by {abs(slope - s0):.1e}): a finite difference? (or a rounded "
                    "number) The chain rule gives the slope exactly, x0 / r(x0)"
                )
            raise failure(
                f"{name} on {label}: the slope is wrong — {hint or 'the slope of r(x) = √(x² + y²) is x / r'}.",
                f"{where}: slope {slope:.6f}, expected {s0:.6f}",
            )
    if max(abs(a - b) for a, b in zip(default, reference_tangent(LESSON_X0), strict=True)) > TANGENT_ATOL:
        raise failure(
            f"{name}(3.0) differs from {name}(3.0, 3.0), which is right: the default must be y = 3.0",
            f"{name}(3.0) returned ({default[0]:.4f}, {default[1]:.4f})",
        )
    print(
        f"✓ {name}(3.0) = (4.243, 0.707), and {len(cases) - 1} more anchors match r(x0) and x0 / r(x0) "
        f"(seed {seed})"
    )


# --- how far the tangent can be trusted --------------------------------------------------------------------


class Reach(NamedTuple):
    """How far the tangent at x0 (on the line at height y) stays within tol of the curve."""

    x0: float
    tol: float
    y: float


#: Reaches computed by another rule than the question's, each with what to say about it.
STEP_MISTAKES = [
    Mistake(
        "this is the position x0 + d where the tangent gives out; return the distance d from the anchor",
        lambda c: c.x0 + reference_max_step(c.x0, c.tol, c.y),
    ),
    Mistake(
        "this is the reach to the left (decreasing x); this function steps right, to x0 + d — the left reach "
        "from x0 is the right reach from −x0",
        lambda c: reference_max_step(-c.x0, c.tol, c.y),
    ),
    Mistake(
        "this is the smaller of the two sides; this function asks only about stepping right, to x0 + d",
        lambda c: min(reference_max_step(-c.x0, c.tol, c.y), reference_max_step(c.x0, c.tol, c.y)),
    ),
    Mistake(
        "the tol argument is ignored (this is the answer for 5 cm): use tol",
        lambda c: reference_max_step(c.x0, LESSON_TOL, c.y),
    ),
    Mistake(
        "the y argument is ignored (this is the answer for y = 3): use y",
        lambda c: reference_max_step(c.x0, c.tol, LESSON_Y),
    ),
    Mistake(
        "this is the quadratic estimate √(2·tol / r''(x0)) from the second derivative; it is only an "
        "approximation — the question is about the actual gap between curve and tangent",
        lambda c: float(np.sqrt(2 * c.tol / (c.y**2 / reference_tangent(c.x0, c.y)[0] ** 3))),
    ),
    Mistake(
        "this is how far you can go before the range itself changes by tol; the question is how far the "
        "tangent stays within tol of the curve, |r(x0 + d) − (r(x0) + r'(x0)·d)|",
        lambda c: _first_crossing(
            lambda d: np.abs(np.hypot(c.x0 + d, c.y) - reference_tangent(c.x0, c.y)[0]) - c.tol
        ),
    ),
    Mistake(
        "this measures the gap relative to the range (gap / r ≤ tol); tol is in metres: |gap| ≤ tol",
        lambda c: _first_crossing(lambda d: gap(c.x0, d, c.y) / np.hypot(c.x0 + d, c.y) - c.tol),
    ),
]


def _agrees(got: float, alt: float) -> bool:
    """Does a reach match a variant's? A variant that never gives out (inf) matches any reach
    beyond NEVER: a search has to stop somewhere."""
    if not np.isfinite(alt):
        return got >= NEVER
    return abs(got - alt) <= 2 * STEP_ATOL


def random_anchor(rng: np.random.Generator) -> tuple[float, float, float]:
    """(x0, tol, y): anchors on both sides of the beacon, tolerances of 1 to 20 cm, |y| of 1 to 5 m."""
    return (
        float(rng.uniform(-8, 8)),
        float(rng.uniform(0.01, 0.2)),
        float(rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 5.0)),
    )


def check_max_step_within(
    candidate: Callable, *, seed: int | None = None, name: str = "max_step_within"
) -> None:
    """A learner's ``max_step_within(x0, tol=0.05, y=3.0)``: the lesson's anchor with the defaults,
    the point beside the beacon, one left of it, then random anchors, tolerances and heights."""
    seed = VISIBLE_SEED if seed is None else seed
    lesson = reference_max_step(LESSON_X0)
    rule = RULES["check_max_step_within"]
    got = _number(call(candidate, LESSON_X0, name=name, forbid=rule), f"{name}(3.0)")
    defaults_ok = abs(got - lesson) <= STEP_ATOL
    rng = np.random.default_rng(seed)
    cases = [
        ("the lesson's anchor", LESSON_X0, LESSON_TOL, LESSON_Y),
        ("the point beside the beacon", 0.0, LESSON_TOL, LESSON_Y),
        ("an anchor left of the beacon", -3.0, LESSON_TOL, LESSON_Y),
        # far out the curve is nearly straight: the tangent holds for 12 m (a search capped at 10 m fails)
        ("an anchor far from the beacon (x0 = 20)", 20.0, LESSON_TOL, LESSON_Y),
    ]
    cases += [(f"a random anchor (seed {seed})", *random_anchor(rng)) for _ in range(8)]
    seen, wrong = [], None
    for label, x0, tol, y in cases:
        try:
            got = _number(call(candidate, x0, tol, y, name=name, forbid=rule), name)
        except CheckFailed:
            if wrong is None:
                raise
            break
        seen.append(((x0, tol, y), got))
        expected = reference_max_step(x0, tol, y)
        if wrong is None and abs(got - expected) > STEP_ATOL:
            wrong = (label, x0, tol, y, got, expected)
    if wrong is None:
        if not defaults_ok:
            raise CheckFailed(
                f"{name}(3.0) gives a different answer from {name}(3.0, 0.05, 3.0): the defaults must be "
                "tol = 0.05, y = 3.0"
            )
        print(
            f"✓ {name}(3.0) = {lesson:.3f} m: the tangent at x0 = 3 stays within 5 cm for {lesson:.3f} "
            "m to the right; "
            f"{len(cases) - 1} more anchors match to the millimetre (seed {seed})"
        )
        return
    label, x0, tol, y, got, expected = wrong
    hint = ""
    if got < 0:
        hint = "a distance: d ≥ 0 (this function steps right, to x0 + d)"
    else:
        hint = (
            diagnose(
                [g for _, g in seen],
                [reference_max_step(*args) for args, _ in seen],
                [Reach(*args) for args, _ in seen],
                STEP_MISTAKES,
                close=_agrees,
                right=lambda g, w: abs(g - w) <= STEP_ATOL,
                across=True,
            )
            or ""
        )
        if not hint and abs(got - expected) <= STEP_CLOSE:
            hint = (
                f"close, but not within a millimetre: the gap at your d is {gap(x0, got, y):.5f} m "
                "against tol = "
                f"{tol:.4f} — search finer (bisection or scipy.optimize.brentq on gap(d) − tol)"
            )
        if not hint:
            hint = (
                f"at your d the gap between curve and tangent is {gap(x0, got, y):.4f} m; it should equal "
                f"tol = {tol:.4f} m"
            )
    raise failure(
        f"{name} is wrong on {label}: {hint}.",
        f"{name}(x0 = {x0:.4f}, tol = {tol:.4f}, y = {y:.4f}) returned {got:.4f}, expected {expected:.4f}",
    )
