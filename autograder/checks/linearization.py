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

from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq

from ..errors import CheckFailed, failure
from ..kernel.gate import as_result, shape_of
from ..wire import Foreign
from .common import lowest_dtype
from .kit import Tol, check, shown
from .mistakes import Mistake, diagnose
from .reference_use import RULES
from .transport import Fn

LESSON_X0 = 3.0
LESSON_Y = 3.0
LESSON_TOL = 0.05
#: Values and slopes must agree to 1e-7 (values relative to the range, once it is over 1 m): the
#: chain rule is exact, and a central difference with a small step is too; a forward difference
#: with step h is off by about h·r''/2 and is told so. An answer in float32 is compared to single
#: precision (:class:`~.kit.Tol`, the course's one policy).
TANGENT_ATOL = 1e-7
VALUE_TOL = Tol(TANGENT_ATOL, TANGENT_ATOL)
SLOPE_TOL = Tol(TANGENT_ATOL, 0.0)
#: Reaches must agree to a millimetre: a bisection, brentq or the closed form is far closer; a scan
#: in steps of 1 mm passes; every slip diagnosed below is off by centimetres or more.
STEP_ATOL = 1e-3
STEP_TOL = Tol(STEP_ATOL, 0.0)
#: A reach this long stands for "never gives out" when matching a variant that never does.
NEVER = 50.0
#: A reach within this of the answer, but not within STEP_ATOL, is called "close: refine the search".
STEP_CLOSE = 0.05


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


def _number(fn: Fn, out, args, name: str) -> tuple[float, np.dtype]:
    value = fn.returned(out, args)
    got = shape_of(value)
    if got not in (None, ()) and int(np.prod(got)) == 1 and not isinstance(value, (str, bytes, dict)):
        raise CheckFailed(f"{name} returned shape {got}, expected (): return a number: float(d)")
    return float(as_result(value, (), name, "number")), lowest_dtype(value)


def _pair(fn: Fn, out, args, name: str) -> tuple[np.ndarray, np.dtype]:
    value = fn.returned(out, args)
    if isinstance(value, Foreign) and value.type_name == "function":
        raise CheckFailed(f"{name} returned a function; return the pair (value, slope) of the tangent at x0")
    return as_result(value, (2,), name, "pair (value, slope)"), lowest_dtype(value)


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


def tangent_anchors(seed: int) -> list[tuple[str, Anchor]]:
    """The lesson's anchor, the point beside the beacon, one left of it, then random anchors."""
    rng = np.random.default_rng(seed)
    cases = [("the lesson's anchor", Anchor(LESSON_X0, LESSON_Y))]
    cases += [
        ("the point beside the beacon", Anchor(0.0, LESSON_Y)),
        ("an anchor left of the beacon", Anchor(-4.0, LESSON_Y)),
    ]
    for _ in range(10):
        y = float(rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 6.0))
        cases.append((f"a random anchor (seed {seed})", Anchor(float(rng.uniform(-10, 10)), y)))
    return cases


def _tangent_verdict(name: str, label: str, a: Anchor, pair: np.ndarray, dtype) -> None:
    """Raise the diagnosis of a wrong tangent ``pair`` = (value, slope) at anchor ``a``."""
    (value, slope), (r0, s0) = pair, reference_tangent(a.x0, a.y)
    where = f"{name}({a.x0:.4f}, y = {a.y:.4f})"
    if abs(value - s0) < 1e-9 and abs(slope - r0) < 1e-9 and abs(r0 - s0) > 1e-6:
        raise failure(
            f"{name} on {label}: value and slope are swapped — return (value, slope).",
            f"{where} returned ({value:.4f}, {slope:.4f})",
        )
    if not VALUE_TOL.close(value, r0, dtype):
        hint = diagnose(value, r0, a, VALUE_MISTAKES, close=_same) or "r(x0) = √(x0² + y²)"
        yours, expected = shown(value, r0, 6)
        raise failure(
            f"{name} on {label}: the value is wrong — {hint}.", f"{where}: value {yours}, expected {expected}"
        )
    if not SLOPE_TOL.close(slope, s0, dtype):
        hint = diagnose(slope, s0, a, SLOPE_MISTAKES, close=_same)
        if not hint and abs(slope - s0) < 1e-3:
            hint = (
                f"close but not exact (off by {abs(slope - s0):.1e}): a finite difference? (or a rounded "
                "number) The chain rule gives the slope exactly, x0 / r(x0)"
            )
        yours, expected = shown(slope, s0, 6)
        raise failure(
            f"{name} on {label}: the slope is wrong — {hint or 'the slope of r(x) = √(x² + y²) is x / r'}.",
            f"{where}: slope {yours}, expected {expected}",
        )


@check("check_tangent", ("tangent",))
def check_tangent(learner, seed: int, names=("tangent",)) -> str:
    """A learner's ``tangent(x0, y=3.0) -> (value, slope)``: with its default y, then the lesson's
    anchor and random ones with y given."""
    fn = Fn(learner, names[0], ("x0", "y"), RULES["check_tangent"])
    anchors = tangent_anchors(seed)
    outs = fn.each([(LESSON_X0,), *((a.x0, a.y) for _, a in anchors)])
    default, default_dtype = _pair(fn, outs[0], (LESSON_X0,), f"{fn.name}(3.0)")
    for (label, a), out in zip(anchors, outs[1:], strict=True):
        _tangent_verdict(fn.name, label, a, *_pair(fn, out, (a.x0, a.y), fn.name))
    if not (
        VALUE_TOL.close(default[0], reference_tangent(LESSON_X0)[0], default_dtype)
        and SLOPE_TOL.close(default[1], reference_tangent(LESSON_X0)[1], default_dtype)
    ):
        given = _pair(fn, outs[1], (LESSON_X0, LESSON_Y), fn.name)[0]
        yours, right = shown(default, given)
        raise failure(
            f"{fn.name}(3.0) differs from {fn.name}(3.0, 3.0), which is right: the default must be y = 3.0",
            f"{fn.name}(3.0) returned {yours}, {fn.name}(3.0, 3.0) returned {right}",
        )
    return (
        f"✓ {fn.name}(3.0) = (4.243, 0.707), and {len(anchors) - 1} more anchors match r(x0) and x0 / r(x0) "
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


def step_cases(seed: int) -> list[tuple[str, Reach]]:
    """The lesson's anchor, the point beside the beacon, one left of it, one far out, then random
    anchors, tolerances and heights."""
    rng = np.random.default_rng(seed)
    cases = [
        ("the lesson's anchor", Reach(LESSON_X0, LESSON_TOL, LESSON_Y)),
        ("the point beside the beacon", Reach(0.0, LESSON_TOL, LESSON_Y)),
        ("an anchor left of the beacon", Reach(-3.0, LESSON_TOL, LESSON_Y)),
        # far out the curve is nearly straight: the tangent holds for 12 m (a search capped at 10 m fails)
        ("an anchor far from the beacon (x0 = 20)", Reach(20.0, LESSON_TOL, LESSON_Y)),
    ]
    return cases + [(f"a random anchor (seed {seed})", Reach(*random_anchor(rng))) for _ in range(8)]


def _step_hint(seen: list[tuple[Reach, float]], c: Reach, got: float) -> str:
    """Why the reach ``got`` at ``c`` is wrong, from every reach answered so far (``seen``)."""
    if got < 0:
        return "d must be ≥ 0: it is a distance, the step to the right to x0 + d"
    hint = diagnose(
        [g for _, g in seen],
        [reference_max_step(*r) for r, _ in seen],
        [r for r, _ in seen],
        STEP_MISTAKES,
        close=_agrees,
        right=lambda g, w: abs(g - w) <= STEP_ATOL,
        across=True,
    )
    if hint:
        return hint
    if abs(got - reference_max_step(*c)) <= STEP_CLOSE:
        return (
            f"close, but not within a millimetre: the gap at your d is {gap(c.x0, got, c.y):.5f} m against "
            f"tol = {c.tol:.4f} — search finer (bisection or scipy.optimize.brentq on gap(d) − tol)"
        )
    return f"at your d the gap between curve and tangent is {gap(c.x0, got, c.y):.4f} m; it should equal tol = {c.tol:.4f} m"


@check("check_max_step_within", ("max_step_within",))
def check_max_step_within(learner, seed: int, names=("max_step_within",)) -> str:
    """A learner's ``max_step_within(x0, tol=0.05, y=3.0)``: with its defaults, then anchors with
    tol and y given (:func:`step_cases`)."""
    fn = Fn(learner, names[0], ("x0", "tol", "y"), RULES["check_max_step_within"])
    cases, lesson = step_cases(seed), reference_max_step(LESSON_X0)
    outs = fn.each([(LESSON_X0,), *(tuple(c) for _, c in cases)])
    default, dtype = _number(fn, outs[0], (LESSON_X0,), f"{fn.name}(3.0)")
    seen, wrong = [], None
    for (label, c), out in zip(cases, outs[1:], strict=True):
        try:
            got, dtype = _number(fn, out, tuple(c), fn.name)
        except CheckFailed:
            if wrong is None:
                raise
            break  # a wrong reach came first: report it, explained by the reaches so far
        seen.append((c, got))
        if wrong is None and not STEP_TOL.close(got, reference_max_step(*c), dtype):
            wrong = (label, c, got)
    if wrong is not None:
        label, c, got = wrong
        yours, expected = shown(got, reference_max_step(*c))
        raise failure(
            f"{fn.name} is wrong on {label}: {_step_hint(seen, c, got)}.",
            f"{fn.name}(x0 = {c.x0:.4f}, tol = {c.tol:.4f}, y = {c.y:.4f}) returned {yours}, expected {expected}",
        )
    if not STEP_TOL.close(default, lesson):
        raise CheckFailed(
            f"{fn.name}(3.0) gives a different answer from {fn.name}(3.0, 0.05, 3.0): the defaults must be "
            "tol = 0.05, y = 3.0"
        )
    return (
        f"✓ {fn.name}(3.0) = {lesson:.3f} m: the tangent at x0 = 3 stays within 5 cm for {lesson:.3f} m to the "
        f"right; {len(cases) - 1} more anchors match to the millimetre (seed {seed})"
    )
