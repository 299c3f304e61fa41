"""Checks of angle wrapping: chapter 8's ``wrap_angle(a)``, which folds angles into (−π, π] on numbers
and arrays, and chapter 9's ``wrapped_residual(z, z_pred)``, the range-bearing innovation of stacked
sightings ``[r0, φ0, r1, φ1, …]`` with every bearing wrapped and every range left as it is.

Both are probed on both sides of ±π (a wrap written for one side only fails the mirror image), at
exactly half a turn, with angles of many turns and with integer input; a wrong answer is named by the
interval its results land in ([0, 2π), [−π, π), degrees) or by the slip that reproduces it.

Exactly half a turn is the one place where the two differ in what they accept. ``wrap_angle`` is
chapter 8's exercise *about* the convention (−π, π], so it must send −π to +π. A residual is an
angle that is used, not a name for one: +π and −π are the same surprise and feed the same update,
and the usual wrap idioms (``arctan2(sin, cos)``, ``(a + π) % 2π − π``, ``math.remainder``) return
−π there, so ``wrapped_residual`` accepts either sign at exactly ±π.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.filters import range_bearing_residual

from .common import VISIBLE_SEED, CheckFailed, as_result, call, failure, fmt, nis_text
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .harness import per_row, rerun_trap
from .mistakes import Mistake, diagnose
from .reference_use import RULES

# --- wrap_angle (chapter 8) ---------------------------------------------------------------------------

#: An angle a is wrapped right if it is within WRAP_RTOL·max(1, |a|) of the reference: any correct
#: method (np.mod, arctan2 of sin/cos, subtracting whole turns) agrees to ~1e-15·|a|, while every
#: slip diagnosed below is off by 2π or more.
WRAP_RTOL = 1e-10
#: Inputs whose correct answer is +π; a right function returns π, never -π. (Not -3π: in floating
#: point, -3 * np.pi lies a hair inside (-π, π] after wrapping, at -π + 4e-16.)
WRAP_BOUNDARIES = (
    (np.pi, "π"),
    (-np.pi, "−π"),
    (3 * np.pi, "3π"),
)
#: Ordinary scalars: (input, label). The lesson's innovation −179° − (+179°) = −358° must become +2°.
WRAP_SCALARS = (
    (0.0, "0"),
    (np.pi / 2, "π/2"),
    (-np.pi / 2, "−π/2"),
    (2 * np.pi, "2π"),
    (np.deg2rad(-358.0), "−358° (the lesson's innovation)"),
    (7, "7 (an int)"),
    (-10.0, "−10"),
)


def _wrap_errors(out: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Boolean mask of wrong entries of ``out = wrap(a)``."""
    a = np.asarray(a, dtype=float)
    expected = ekf_ref.wrap_angle(a)
    tol = WRAP_RTOL * np.maximum(1.0, np.abs(a))
    wrong = np.abs(out - expected) > tol
    # Near the closed end the answer must be +π: a value within tol of -π is the wrong end.
    at_pi = np.abs(expected - np.pi) <= tol
    wrong |= at_pi & (np.abs(out - np.pi) > tol)
    return wrong


def _wrap_diagnosis(a: np.ndarray, out: np.ndarray, wrong: np.ndarray) -> str:
    a, out, wrong = np.ravel(a), np.ravel(out), np.ravel(wrong)
    expected = ekf_ref.wrap_angle(a)
    tol = WRAP_RTOL * np.maximum(1.0, np.abs(a))
    at_pi = np.abs(expected - np.pi) <= tol
    if np.allclose(out, 180.0 - np.mod(180.0 - a, 360.0)):
        return "that wraps into (−180, 180], as for degrees: the course's angles are radians, so wrap by 2π."
    if np.allclose(out[wrong], a[wrong]) and np.any(np.abs(a[wrong]) > np.pi + tol[wrong]):
        return "the angle came back unchanged: nothing was wrapped."
    if np.all(np.abs(out[wrong] - expected[wrong]) <= 1e-5 * np.maximum(1.0, np.abs(a[wrong]))):
        return (
            "right only to about 7 digits: single precision (float32), or a rounded π such as 3.14159 — "
            "compute in float64 with np.pi."
        )
    gave_minus_pi = wrong & at_pi & (np.abs(out + np.pi) <= tol)
    if gave_minus_pi.any():
        plus_pi_ok = np.abs(a - np.pi) <= tol
        if gave_minus_pi[plus_pi_ok].any():
            return (
                "π came back as −π: that is the interval [−π, π), which `(a + π) % (2π) − π` gives. The "
                "course's interval is (−π, π]: use `π − (π − a) % (2π)`, or send −π to π afterwards."
            )
        return (
            "−π (or an odd multiple of π) came back as −π, but the interval (−π, π] is open at −π: "
            "`arctan2(sin a, cos a)` returns −π there, so send −π to +π afterwards."
        )
    if np.all((out[wrong] >= -tol[wrong]) & (out[wrong] < 2 * np.pi + tol[wrong])) and np.any(
        out[wrong] > np.pi
    ):
        return "results lie in [0, 2π): shift them by one turn so they land in (−π, π]."
    small = np.abs(a) <= 3 * np.pi
    if not wrong[small].any() and wrong[~small].any():
        return (
            "right for |a| ≤ 3π but wrong for larger angles: removing a single 2π (an `if`) is not enough; "
            "remove whole turns (np.mod, or a `while` loop)."
        )
    return ""


def _two(got: float, want: float) -> tuple[str, str]:
    """Two numbers as the feedback quotes them, with enough digits to tell them apart."""
    if fmt(got) == fmt(want):
        return f"{got:+.9f}", f"{want:+.9f}"
    return fmt(got), fmt(want)


def _wrap_call(candidate, a, name):
    """Call ``candidate(a)``; explain the usual array error of an ``if``-based version."""
    try:
        return call(candidate, a, name=name, forbid=RULES["check_wrap_angle"])
    except CheckFailed as exc:
        if "truth value of an array" in str(exc):
            raise failure(
                f"{name} fails on an array: a plain `if a > π:` only works on one number: use numpy "
                "operations (np.mod, np.where) so that the same code wraps whole arrays",
                str(exc),
            ) from None
        raise


def check_wrap_angle(candidate: Callable, *, seed: int | None = None, name: str = "wrap_angle") -> None:
    """A learner's ``wrap_angle(a)``: the boundary cases, ordinary numbers, random arrays, large angles."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    failures = []
    all_a, all_out, all_wrong = [], [], []
    for a, label in WRAP_BOUNDARIES + WRAP_SCALARS:
        out = float(as_result(_wrap_call(candidate, a, name), (), f"{name}({label})", "number"))
        wrong = bool(_wrap_errors(np.array(out), a))
        all_a.append(float(a))
        all_out.append(out)
        all_wrong.append(wrong)
        if wrong:
            got, want = _two(out, ekf_ref.wrap_angle(a))
            failures.append(f"  {name}({label}) = {got}, expected {want}")
    arrays = [
        ("an array of 7 angles in [−20, 20]", rng.uniform(-20, 20, 7)),
        ("a (3, 4) array of angles in [−50, 50]", rng.uniform(-50, 50, (3, 4))),
        ("an array holding −π, π and 3π", np.array([-np.pi, np.pi, 3 * np.pi, 0.25, -0.25])),
        ("an array of large angles (|a| up to 1e5)", rng.uniform(-1e5, 1e5, 6)),
    ]
    for label, a in arrays:
        original = a.copy()
        out = as_result(_wrap_call(candidate, a, name), a.shape, f"{name} on {label}")
        if not np.array_equal(a, original):
            raise CheckFailed(
                f"{name} changed its input array in place ({label}): wrap a copy, return the result"
            )
        wrong = _wrap_errors(out, a)
        all_a.extend(a.ravel())
        all_out.extend(out.ravel())
        all_wrong.extend(wrong.ravel())
        if wrong.any():
            k = tuple(int(i) for i in np.argwhere(wrong)[0])
            got, want = _two(out[k], ekf_ref.wrap_angle(a[k]))
            failures.append(
                f"  on {label}: entry {k} = {a[k]:.6g} wrapped to {got}, expected {want} "
                f"({int(wrong.sum())} of {wrong.size} entries wrong)"
            )
    if failures:
        diag = _wrap_diagnosis(np.array(all_a), np.array(all_out), np.array(all_wrong))
        raise failure(
            f"{name} is wrong in {len(failures)} case(s)" + (f". Likely cause: {diag}" if diag else ""),
            f"The wrong cases (seed {seed}):",
            *failures[:6],
        )
    print(
        f"✓ {name} sends π, −π and 3π to π, −358° to +2°, and wraps arrays and large angles into (−π, π] "
        f"(seed {seed})"
    )


# --- the wrapped residual of trap 3 (chapter 9) -------------------------------------------------------

RESID_ATOL = 1e-9


def residual_errors(got, want) -> np.ndarray:
    """How far each entry of a stacked residual is from the reference's, every bearing compared as
    an angle: exactly half a turn may come back as +π or −π (the same surprise, the same update)."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    err = np.abs(got - want)
    half_turn = (np.abs(np.abs(want[1::2]) - np.pi) <= RESID_ATOL) & (
        np.abs(np.abs(got[1::2]) - np.pi) <= RESID_ATOL
    )
    err[1::2] = np.where(half_turn, 0.0, err[1::2])
    return err


def residual_right(got, want) -> bool:
    """:func:`residual_errors` all within RESID_ATOL (and the same shape)."""
    if np.shape(got) != np.shape(want):
        return False
    return bool(np.all(residual_errors(got, want) <= RESID_ATOL))


# a landmark at +90° and at −90°: their bearing differences are exactly ±π
_UP, _DOWN = np.array([5.0, np.pi / 2]), np.array([5.0, -np.pi / 2])


def _residual_cases(rng):
    cases = [
        (
            "the lesson's bearings: measured −179°, predicted +179°",
            np.array([5.0, np.deg2rad(-179.0)]),
            np.array([5.1, np.deg2rad(179.0)]),
        ),
        (
            "a small negative surprise (bearing 0.10 measured, 0.20 predicted)",
            np.array([4.0, 0.1]),
            np.array([4.2, 0.2]),
        ),
        # The lesson's mirror image: a wrap written for one side of ±π fails one of the two. (After
        # the small negative surprise, so that np.mod's [0, 2π) is named as such.)
        (
            "the lesson's bearings mirrored: measured +179°, predicted −179°",
            np.array([5.0, np.deg2rad(179.0)]),
            np.array([5.1, np.deg2rad(-179.0)]),
        ),
        (
            "a range difference larger than π (12 m measured, 4 m predicted)",
            np.array([12.0, 0.3]),
            np.array([4.0, 0.2]),
        ),
        # exactly half a turn, both ways: +π or −π, either is right (a wrap must not add a turn)
        ("a surprise of exactly half a turn (+90° measured, −90° predicted)", _UP, _DOWN),
        ("a surprise of exactly minus half a turn (−90° measured, +90° predicted)", _DOWN, _UP),
    ]
    for k in (1, 2, 3):
        for _ in range(2):
            r = rng.uniform(1, 15, k)
            phi = rng.uniform(-np.pi, np.pi, k)
            # Half of the bearings straddle the ±π seam.
            seam = rng.random(k) < 0.5
            phi_pred = np.where(
                seam, -np.sign(phi) * (np.pi - rng.uniform(0, 0.1, k)), phi + rng.normal(0, 0.2, k)
            )
            phi = np.where(seam, np.sign(phi) * (np.pi - rng.uniform(0, 0.1, k)), phi)
            z = np.column_stack([r, ekf_ref.wrap_angle(phi)]).ravel()
            zp = np.column_stack([r + rng.normal(0, 5.0, k), ekf_ref.wrap_angle(phi_pred)]).ravel()
            cases.append((f"{k} landmark(s) stacked [r0, φ0, …]", z, zp))
    return cases


LOWER_ONLY = "the bearings were wrapped below −π only: one above +π must lose 2π as well"
UPPER_ONLY = "the bearings were wrapped above +π only: one below −π must gain 2π as well"


def _sides(z, zp) -> set:
    """Which ends of (−π, π] the raw bearing differences of this case cross."""
    b = (np.asarray(z) - np.asarray(zp))[1::2]
    return {
        side for side, crossed in (("below", np.any(b < -np.pi)), ("above", np.any(b > np.pi))) if crossed
    }


def _mirror_sides(candidate, z, zp, name) -> set:
    """The sides of ±π the learner handles on the mirror image of this case (bearings negated):
    a residual that is right there but wrong here wraps one side only."""
    mz, mzp = z.copy(), zp.copy()
    mz[1::2], mzp[1::2] = -mz[1::2], -mzp[1::2]
    try:
        got = np.asarray(call(candidate, mz.copy(), mzp.copy(), name=name), dtype=float)
        right = residual_right(got, range_bearing_residual(mz, mzp))
    except Exception:  # noqa: BLE001 - only a hint: any failure means "not handled"
        right = False
    return _sides(mz, mzp) if right else set()


class Residual(NamedTuple):
    """Stacked measurements z, z_pred [r0, φ0, r1, φ1, …], and the sides of ±π that earlier cases
    crossed and the learner got right."""

    z: np.ndarray
    z_pred: np.ndarray
    wrapped_before: frozenset

    @property
    def y(self) -> np.ndarray:
        return self.z - self.z_pred

    @property
    def bearings(self) -> np.ndarray:
        return self.y[1::2]

    @property
    def handles_both(self) -> bool:
        return {"below", "above"} <= self.wrapped_before


def _with_bearings(c: Residual, bearings) -> np.ndarray:
    y = c.y
    y[1::2] = bearings
    return y


def _lower_only(c: Residual) -> np.ndarray:
    b = c.bearings
    return _with_bearings(c, np.where(b < -np.pi, b + 2 * np.pi, b))


def _upper_only(c: Residual) -> np.ndarray:
    b = c.bearings
    return _with_bearings(c, np.where(b > np.pi, b - 2 * np.pi, b))


def _one_side_named(c: Residual, wrapped: np.ndarray, side: str, other_crossed: bool) -> bool:
    """A wrap written for one side of ±π only is named when it wrapped something here, or when this
    case crosses the other side from one that an earlier case showed is handled (not when earlier
    cases showed both sides handled: then it is this case's shape that is not)."""
    return not c.handles_both and (
        not np.allclose(wrapped, c.y) or (side in c.wrapped_before and other_crossed)
    )


def _first_bearing_only(c: Residual) -> np.ndarray:
    first = c.y
    first[1] = ekf_ref.wrap_angle(first[1])
    return first


#: Ways to get the stacked residual wrong.
RESIDUAL_MISTAKES = [
    Mistake(
        LOWER_ONLY,
        _lower_only,
        lambda c: _one_side_named(c, _lower_only(c), "below", bool(np.any(c.bearings > np.pi))),
    ),
    Mistake(
        UPPER_ONLY,
        _upper_only,
        lambda c: _one_side_named(c, _upper_only(c), "above", bool(np.any(c.bearings < -np.pi))),
    ),
    Mistake(
        "this stack's bearings were not wrapped at all, though single ones were: wrap every odd entry, y[1::2]",
        lambda c: c.y,
        lambda c: c.handles_both and c.y.size > 2,
    ),
    Mistake("the bearings were not wrapped at all (z − z_pred)", lambda c: c.y),
    Mistake(
        "the ranges were wrapped too: only the odd entries (the bearings) are angles",
        lambda c: ekf_ref.wrap_angle(c.y),
    ),
    Mistake("only the first bearing was wrapped: wrap every odd entry, y[1::2]", _first_bearing_only),
    Mistake(
        "bearings land in [0, 2π) (np.mod): a small negative surprise became almost 2π",
        lambda c: _with_bearings(c, np.mod(c.bearings, 2 * np.pi)),
    ),
]


def _residual_close(a, b) -> bool:
    return bool(np.allclose(a, b, atol=RESID_ATOL))


def check_wrapped_residual(
    candidate: Callable, *, seed: int | None = None, name: str = "wrapped_residual"
) -> None:
    """The repaired residual ``wrapped_residual(z, z_pred)`` on stacked measurements, then the trap 3
    filter rerun with it must be consistent."""
    seed = VISIBLE_SEED if seed is None else seed
    check_residual_values(candidate, seed=seed, name=name)
    s = rerun_trap(name, 3, residual=per_row(candidate, name))
    print(
        f"✓ {name}: −179° vs +179° gives +2°, ranges untouched, stacks of 1-3 landmarks right (seed {seed}); "
        f"the trap 3 filter rerun with it: {nis_text(s)}"
    )


def check_residual_values(candidate: Callable, *, seed: int, name: str = "wrapped_residual") -> None:
    """The value part of :func:`check_wrapped_residual`: the lesson's ±179°, ranges, random stacks."""
    rng = np.random.default_rng(seed)
    wrapped_before: set = set()
    for what, z, zp in _residual_cases(rng):
        z_in, zp_in = z.copy(), zp.copy()
        out = call(candidate, z_in, zp_in, name=name, forbid=RULES["check_wrapped_residual"])
        got = as_result(out, z.shape, f"{name} on {what}", "vector")
        if not (np.array_equal(z_in, z) and np.array_equal(zp_in, zp)):
            raise CheckFailed(
                f"{name} changed its inputs in place on {what}: compute y = z − z_pred into a new array"
            )
        want = range_bearing_residual(z, zp)
        if not residual_right(got, want):
            i = int(np.argmax(residual_errors(got, want)))
            hint = diagnose(
                got,
                want,
                Residual(z, zp, frozenset(wrapped_before | _mirror_sides(candidate, z, zp, name))),
                RESIDUAL_MISTAKES,
                close=_residual_close,
                right=residual_right,
            )
            raise failure(
                f"{name} is wrong on {what}: "
                + (hint or "y = z − z_pred with every bearing (every odd entry) wrapped into (−π, π]"),
                f"z = {np.round(z, 4).tolist()}, z_pred = {np.round(zp, 4).tolist()}: entry {i} is {fmt(got[i])}, "
                f"expected {fmt(want[i])}",
            )
        wrapped_before |= _sides(z, zp)
