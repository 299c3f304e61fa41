"""Checks of chapter 0's warm-up: the range to a beacon at the origin and the table's slope column.

``range_to(x, y)`` is the straight-line distance from ``(x, y)`` to the origin; it must work on
single numbers and, element by element, on numpy arrays. ``slope_column(xs, y)`` is the change in
range per metre of ``x`` between consecutive rows of the table: for positions ``xs`` (1-D,
increasing) along the line at height ``y`` it returns the ``len(xs) - 1`` values
``(r(xs[i+1]) - r(xs[i])) / (xs[i+1] - xs[i])``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .common import VISIBLE_SEED, CheckFailed, as_result, call, call_on_copies, shape_of
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .mistakes import Mistake, diagnose

#: The lesson's table: the robot on the line y = 3, the beacon at the origin.
TABLE_Y = 3.0
TABLE_XS = (0.0, 1.0, 2.0, 3.0, 10.0)
#: Distances are compared to 1e-9 relative: any formula that is right is right to rounding error,
#: and every mistake diagnosed below is off by centimetres or more at the probed points.
RTOL = 1e-9
ATOL = 1e-9


def _close(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= ATOL + RTOL * np.abs(b)))


def _fmt_arr(a) -> str:
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:
        return f"{float(a):.4f}"
    return np.array2string(a, precision=4, separator=", ", suppress_small=True)


# --- range_to ---------------------------------------------------------------------------------------


def _xy(case):
    x, y = case
    return np.asarray(x, dtype=float), np.asarray(y, dtype=float)


def _range_mistake(hint: str, formula: Callable) -> Mistake:
    """A wrong distance formula ``formula(x, y)`` on float arrays (case: the (x, y) given)."""
    return Mistake(hint, lambda c: formula(*_xy(c)))


#: Wrong formulas a learner might write for the distance to the origin.
RANGE_MISTAKES = [
    _range_mistake(
        "this is x² + y², the squared distance: take its square root (np.sqrt or np.hypot)",
        lambda x, y: x**2 + y**2,
    ),
    _range_mistake(
        "this is |x| + |y|, the distance walking along the grid; the straight line is √(x² + y²) "
        "(np.hypot(x, y))",
        lambda x, y: np.abs(x) + np.abs(y),
    ),
    _range_mistake(
        "this is x² + y^1.41: in `x**2 + y**2**0.5` Python reads `y**(2**0.5)`, and only y is raised; "
        "write `(x**2 + y**2) ** 0.5` or np.hypot(x, y)",
        lambda x, y: x**2 + np.abs(y) ** np.sqrt(2.0),
    ),
    _range_mistake(
        "this is (x² + y²) / 2: `** 1/2` means `(** 1) / 2`; write `** 0.5` or np.sqrt",
        lambda x, y: (x**2 + y**2) / 2,
    ),
    _range_mistake("this is x + y: the distance squares each offset, √(x² + y²)", lambda x, y: x + y),
    _range_mistake(
        "this is √(x + y): square each offset before adding, √(x² + y²)", lambda x, y: np.sqrt(x + y)
    ),
    _range_mistake("this is |x|: the y argument is ignored", lambda x, y: np.abs(x)),
    _range_mistake("this is |y|: the x argument is ignored", lambda x, y: np.abs(y)),
    _range_mistake(
        "this is √|x² − y²|: the squares are added, not subtracted", lambda x, y: np.sqrt(np.abs(x**2 - y**2))
    ),
    _range_mistake(
        "this is the right distance rounded: return it unrounded (round only when printing)",
        lambda x, y: np.round(np.hypot(x, y), 2),
    ),
]


def _matches(got, alt) -> bool:
    return bool(np.all(np.isfinite(alt))) and _close(got, alt)


def _range_hint(seen) -> str:
    """The wrong formula that explains every answer seen, if one does: ``seen`` is (x, y, got) triples."""
    hint = diagnose(
        [g for _, _, g in seen],
        [ekf_ref.range_to(x, y) for x, y, _ in seen],
        [(x, y) for x, y, _ in seen],
        RANGE_MISTAKES,
        close=_matches,
        right=_close,
        across=True,
    )
    return f" — {hint}" if hint else ""


def _range_answer(candidate, name, x, y, label):
    shape = np.shape(ekf_ref.range_to(x, y))
    try:
        out, changed = call_on_copies(candidate, {"x": x, "y": y}, name=name)
        if changed:
            raise CheckFailed(
                f"{name} changed its input {changed[0]} in place on {label} (e.g. `{changed[0]} **= 2`): the "
                "caller's array is not yours to change. Compute into a new one, e.g. np.sqrt(x**2 + y**2)"
            )
    except CheckFailed as exc:
        if "in place" in str(exc):
            raise
        if shape != ():
            raise CheckFailed(
                f"{exc} — it has to work on whole numpy arrays too ({label}): use np.sqrt or np.hypot "
                "(math.sqrt and math.hypot take single numbers only) and no `if` or `for` on the inputs"
            ) from None
        raise
    return as_result(out, shape, name, "number" if shape == () else "array")


def check_range_to(candidate: Callable, *, seed: int | None = None, name: str = "range_to") -> None:
    """A learner's ``range_to(x, y)``: the lesson's table, random numbers, then numpy arrays."""
    seed = VISIBLE_SEED if seed is None else seed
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
    wrong = None
    seen = []
    for x, y, label in cases:
        try:
            got = _range_answer(candidate, name, x, y, label)
        except CheckFailed:
            if wrong is None:
                raise
            break  # a wrong answer came first: report it, diagnosed from the answers so far
        seen.append((x, y, got))
        if wrong is None and not _close(got, ekf_ref.range_to(x, y)):
            wrong = (x, y, got, label)
    if wrong is not None:
        x, y, got, label = wrong
        raise CheckFailed(
            f"{name}({_fmt_arr(x)}, {_fmt_arr(y)}) on {label} returned {_fmt_arr(got)}, expected "
            f"{_fmt_arr(ekf_ref.range_to(x, y))}{_range_hint(seen)}"
        )
    print(
        f"✓ {name} gives the table's 3.00, 3.16, 3.61, 4.24, 10.44 and works on numbers and arrays "
        f"(seed {seed})"
    )


# --- slope_column -----------------------------------------------------------------------------------


def reference_slope_column(xs, y) -> np.ndarray:
    """``(r(xs[i+1]) - r(xs[i])) / (xs[i+1] - xs[i])`` for consecutive positions: (n - 1,)."""
    xs = np.asarray(xs, dtype=float)
    return np.diff(ekf_ref.range_to(xs, y)) / np.diff(xs)


class SlopeCase(NamedTuple):
    """Positions xs (n,) along the line at height y, and the ranges r (n,) and steps (n - 1,) there."""

    xs: np.ndarray
    y: float

    @property
    def r(self) -> np.ndarray:
        return ekf_ref.range_to(self.xs, self.y)

    @property
    def steps(self) -> np.ndarray:
        return np.diff(self.xs)


#: Wrong columns: changes not divided by their steps, the local slope instead, ...
SLOPE_MISTAKES = [
    Mistake(
        "these are the changes in range, not divided by the steps xs[i+1] − xs[i]: the column is per "
        "metre of x, and these steps are not all 1 m",
        lambda c: np.diff(c.r),
    ),
    Mistake(
        "the sign is flipped: each value is the later row minus the earlier one, r(xs[i+1]) − r(xs[i])",
        lambda c: -(np.diff(c.r) / c.steps),
    ),
    Mistake(
        "these are the changes of x² + y², the squared distance: is your range missing its square root?",
        lambda c: np.diff(c.xs**2 + c.y**2) / c.steps,
    ),
    Mistake(
        "each step is divided by the first step only: the steps between rows differ, divide each change by "
        "its own step",
        lambda c: np.diff(c.r) / c.steps[0],
    ),
    Mistake(
        "these are the local slopes x / r at the later rows; the column asks for the change between "
        "consecutive rows (the local slope is chapter 3's subject)",
        lambda c: c.xs[1:] / c.r[1:],
    ),
    Mistake(
        "these are the local slopes x / r at the earlier rows; the column asks for the change between "
        "consecutive rows (the local slope is chapter 3's subject)",
        lambda c: c.xs[:-1] / c.r[:-1],
    ),
    Mistake(
        "these are the right values rounded: return them unrounded",
        lambda c: np.round(np.diff(c.r) / c.steps, 2),
    ),
]


def _check_slope_case(candidate, name, xs, y, label):
    n = xs.shape[0]
    out = call(candidate, xs.copy(), y, name=name)
    if out is not None and not isinstance(out, (str, bytes, dict, set)):
        shape = shape_of(out)
        if shape == (n,):
            raise CheckFailed(
                f"{name} returned {n} values for {n} positions, expected {n - 1}: there is one change per "
                "pair of consecutive rows (no value for the first row — leave it out rather than "
                "padding with "
                "0 or NaN)"
            )
        if shape == (n - 2,) and n > 2:
            raise CheckFailed(
                f"{name} returned {n - 2} values for {n} positions, expected {n - 1}: an off-by-one in "
                "the loop? "
                f"Pairs run from (xs[0], xs[1]) to (xs[{n - 2}], xs[{n - 1}])"
            )
    got = as_result(out, (n - 1,), name, "array")
    expected = reference_slope_column(xs, y)
    if not _close(got, expected):
        hint = diagnose(got, expected, SlopeCase(xs, y), SLOPE_MISTAKES, close=_close)
        raise CheckFailed(
            f"{name}(xs = {_fmt_arr(xs)}, y = {y:.4g}) on {label} returned {_fmt_arr(got)}, expected "
            f"{_fmt_arr(expected)}{f' — {hint}' if hint else ''}"
        )


def random_rows(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Increasing positions with uneven steps (0.2 to 2.5 m) and a random height y ≠ 0."""
    n = int(rng.integers(3, 9))
    xs = rng.uniform(-10, 5) + np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 2.5, n - 1))])
    y = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 6.0))
    return xs, y


def check_slope_column(candidate: Callable, *, seed: int | None = None, name: str = "slope_column") -> None:
    """A learner's ``slope_column(xs, y)``: the lesson's rows x = 0, 1, 2, 3, then uneven random rows."""
    seed = VISIBLE_SEED if seed is None else seed
    _check_slope_case(candidate, name, np.array([0.0, 1.0, 2.0, 3.0]), TABLE_Y, "the lesson's table")
    rng = np.random.default_rng(seed)
    for _ in range(10):
        xs, y = random_rows(rng)
        _check_slope_case(candidate, name, xs, y, f"random uneven rows (seed {seed})")
    print(
        f"✓ {name} gives the table's +0.162, +0.443, +0.637 per metre and 10 uneven random tables "
        f"(seed {seed})"
    )
