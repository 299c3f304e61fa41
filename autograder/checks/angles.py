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

from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref.filters import range_bearing_residual

from ..errors import failure
from ..kernel.gate import as_result
from .common import lowest_dtype, nis_text
from .harness import rerun_trap
from .kit import SINGLE_RTOL, Check, Tol, check, shown
from .mistakes import Mistake, diagnose
from .reference_use import RULES
from .transport import Fn
from .update_mistakes import lower_only, upper_only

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


def _wrap_errors(out: np.ndarray, a, dtype=None) -> np.ndarray:
    """Boolean mask of wrong entries of ``out = wrap(a)`` (+π is not −π: they are a turn apart), to
    single precision for an answer in float32 (:class:`~.kit.Tol`)."""
    a = np.asarray(a, dtype=float)
    want = ekf_ref.wrap_angle(a)
    right = [
        Tol(WRAP_RTOL * max(1.0, abs(float(ai))), 0.0).close(g, w, dtype)
        for ai, g, w in zip(a.ravel(), np.ravel(out), np.ravel(want), strict=True)
    ]
    return ~np.array(right, dtype=bool).reshape(a.shape)


def _wrap_diagnosis(a: np.ndarray, out: np.ndarray, wrong: np.ndarray, single: bool = False) -> str:
    """The likely cause of the wrong entries; ``single``: some answer came back in float32 (its
    values are then compared to single precision here too)."""
    a, out, wrong = np.ravel(a), np.ravel(out), np.ravel(wrong)
    expected = ekf_ref.wrap_angle(a)
    tol = WRAP_RTOL * np.maximum(1.0, np.abs(a))
    if single:
        tol = np.maximum(tol, SINGLE_RTOL * np.pi)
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


def _array_error(name: str, msg: str):
    """The usual error of an ``if``-based wrap given an array, explained (or None)."""
    if "truth value of an array" not in msg:
        return None
    return failure(
        f"{name} fails on an array: a plain `if a > π:` only works on one number: use numpy operations "
        "(np.mod, np.where) so that the same code wraps whole arrays",
        msg,
    )


def wrap_cases(seed: int) -> list[tuple[str, object]]:
    """The boundary cases and ordinary numbers (labelled by value), then random arrays, one holding
    the boundaries, and large angles."""
    rng = np.random.default_rng(seed)
    return [(label, a) for a, label in WRAP_BOUNDARIES + WRAP_SCALARS] + [
        ("an array of 7 angles in [−20, 20]", rng.uniform(-20, 20, 7)),
        ("a (3, 4) array of angles in [−50, 50]", rng.uniform(-50, 50, (3, 4))),
        ("an array holding −π, π and 3π", np.array([-np.pi, np.pi, 3 * np.pi, 0.25, -0.25])),
        ("an array of large angles (|a| up to 1e5)", rng.uniform(-1e5, 1e5, 6)),
    ]


def _wrap_line(name: str, label: str, a, out: np.ndarray, wrong: np.ndarray) -> str:
    """The details line of one wrong case."""
    if np.ndim(a) == 0:
        got, want = shown(float(out), ekf_ref.wrap_angle(a), 3, signed=True)
        return f"  {name}({label}) = {got}, expected {want}"
    k = tuple(int(i) for i in np.argwhere(wrong)[0])
    got, want = shown(out[k], ekf_ref.wrap_angle(a[k]), 3, signed=True)
    return (
        f"  on {label}: entry {k} = {a[k]:.6g} wrapped to {got}, expected {want} "
        f"({int(wrong.sum())} of {wrong.size} entries wrong)"
    )


@check("check_wrap_angle", ("wrap_angle",))
def check_wrap_angle(learner, seed: int, names=("wrap_angle",)) -> str:
    """A learner's ``wrap_angle(a)``: the boundary cases, ordinary numbers, random arrays, large angles."""
    fn = Fn(learner, names[0], ("a",), RULES["check_wrap_angle"])
    cases = wrap_cases(seed)
    failures, all_a, all_out, all_wrong, single = [], [], [], [], False
    for (label, a), out in zip(cases, fn.each([(a,) for _, a in cases]), strict=True):
        value = fn.answer(
            out,
            (a,),
            f" ({label})",
            "wrap a copy, return the result",
            on_error=lambda m: _array_error(fn.name, m),
        )
        scalar = np.ndim(a) == 0
        got = as_result(
            value,
            np.shape(a),
            f"{fn.name}({label})" if scalar else f"{fn.name} on {label}",
            "number" if scalar else "array",
        )
        dtype = lowest_dtype(value)
        single = single or dtype != np.dtype(float)
        wrong = _wrap_errors(got, a, dtype)
        all_a.extend(np.ravel(a))
        all_out.extend(np.ravel(got))
        all_wrong.extend(np.ravel(wrong))
        if wrong.any():
            failures.append(_wrap_line(fn.name, label, a, got, wrong))
    if failures:
        diag = _wrap_diagnosis(np.array(all_a, dtype=float), np.array(all_out), np.array(all_wrong), single)
        raise failure(
            f"{fn.name} is wrong in {len(failures)} case(s)" + (f". Likely cause: {diag}" if diag else ""),
            f"The wrong cases (seed {seed}):",
            *failures[:6],
        )
    return (
        f"✓ {fn.name} sends π, −π and 3π to π, −358° to +2°, and wraps arrays and large angles into (−π, π] "
        f"(seed {seed})"
    )


# --- the wrapped residual of trap 3 (chapter 9) -------------------------------------------------------

RESID_ATOL = 1e-9
RESID_TOL = Tol(RESID_ATOL, 0.0)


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


def residual_right(got, want, dtype=None) -> bool:
    """:func:`residual_errors` all within RESID_ATOL (and the same shape), to single precision for
    an answer in float32 (:class:`~.kit.Tol`)."""
    if np.shape(got) != np.shape(want):
        return False
    want = np.asarray(want, dtype=float)
    return RESID_TOL.close(want + residual_errors(got, want), want, dtype)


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


def _mirrored(z, zp) -> tuple[np.ndarray, np.ndarray]:
    """A case with its bearings negated: a residual right there but wrong here wraps one side only."""
    mz, mzp = z.copy(), zp.copy()
    mz[1::2], mzp[1::2] = -mz[1::2], -mzp[1::2]
    return mz, mzp


def _mirror_sides(out, mz, mzp) -> set:
    """The sides of ±π the learner handles on the mirror image ``(mz, mzp)`` of a case, from the
    ``out``-come of that call."""
    try:
        right = out.raised is None and residual_right(
            np.asarray(out.value, dtype=float), range_bearing_residual(mz, mzp)
        )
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


def _wrapped_below(c: Residual) -> np.ndarray:
    return _with_bearings(c, lower_only(c.bearings))


def _wrapped_above(c: Residual) -> np.ndarray:
    return _with_bearings(c, upper_only(c.bearings))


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
        _wrapped_below,
        lambda c: _one_side_named(c, _wrapped_below(c), "below", bool(np.any(c.bearings > np.pi))),
    ),
    Mistake(
        UPPER_ONLY,
        _wrapped_above,
        lambda c: _one_side_named(c, _wrapped_above(c), "above", bool(np.any(c.bearings < -np.pi))),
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


def _residual_values(learner, seed: int, names=("wrapped_residual",)) -> str:
    """The value part of :func:`check_wrapped_residual`: the lesson's ±179°, ranges, random stacks,
    each case called mirrored too (in the same request) to tell a wrap of one side of ±π."""
    fn = Fn(learner, names[0], ("z", "z_pred"), RULES["check_wrapped_residual"])
    cases = _residual_cases(np.random.default_rng(seed))
    mirrors = [_mirrored(z, zp) for _, z, zp in cases]
    outs = fn.each([(z, zp) for _, z, zp in cases] + mirrors)
    wrapped_before: set = set()
    n = len(cases)
    for (what, z, zp), out, mirror, m_out in zip(cases, outs[:n], mirrors, outs[n:], strict=True):
        value = fn.answer(out, (z, zp), f" on {what}", "compute y = z − z_pred into a new array")
        got, want = as_result(value, z.shape, f"{fn.name} on {what}", "vector"), range_bearing_residual(z, zp)
        if not residual_right(got, want, lowest_dtype(value)):
            i = int(np.argmax(residual_errors(got, want)))
            case = Residual(z, zp, frozenset(wrapped_before | _mirror_sides(m_out, *mirror)))
            hint = diagnose(got, want, case, RESIDUAL_MISTAKES, close=_residual_close, right=residual_right)
            yours, expected = shown(got[i], want[i])
            raise failure(
                f"{fn.name} is wrong on {what}: "
                + (hint or "y = z − z_pred with every bearing (every odd entry) wrapped into (−π, π]"),
                f"z = {np.round(z, 4).tolist()}, z_pred = {np.round(zp, 4).tolist()}: entry {i} is {yours}, "
                f"expected {expected}",
            )
        wrapped_before |= _sides(z, zp)
    return f"✓ {fn.name}: −179° vs +179° gives +2°, ranges untouched, stacks of 1-3 landmarks right (seed {seed})"


#: The value part alone (the tests call it at many seeds; no test cell does).
check_residual_values = Check("check_residual_values", _residual_values, ("wrapped_residual",))


@check("check_wrapped_residual", ("wrapped_residual",))
def check_wrapped_residual(learner, seed: int, names=("wrapped_residual",)) -> str:
    """The repaired residual ``wrapped_residual(z, z_pred)`` on stacked measurements, then the trap 3
    filter rerun with it must be consistent."""
    values = _residual_values(learner, seed, names)
    s = rerun_trap(
        Fn(learner, names[0], ("z", "z_pred"), RULES["check_wrapped_residual"], watch=0), 3, "residual"
    )
    return f"{values}; the trap 3 filter rerun with it: {nis_text(s)}"
