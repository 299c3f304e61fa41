"""What a wrong motion or measurement model usually computes: the catalogues of the model checks
(:mod:`.models`) for the range to a beacon, the unicycle and the range-bearing sensor: the squared
distance, turning before driving, cos and sin swapped, degrees, a heading or a bearing left
unwrapped, ``arctan`` where ``atan2`` is needed, a bearing measured from east instead of from the
robot's heading, offsets taken robot minus landmark, and the bearing's slips combined.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np

import ekf_ref

from .mistakes import Mistake

# --- the range to a beacon (chapter 0) ----------------------------------------------------------------


class Offset(NamedTuple):
    """Where the robot is, relative to the beacon: x and y (numbers or arrays of them, as floats)."""

    x: np.ndarray
    y: np.ndarray


#: Wrong formulas a learner might write for the distance to the origin.
RANGE_TO_MISTAKES = [
    Mistake(
        "this is x² + y², the squared distance: take its square root (np.sqrt or np.hypot)",
        lambda c: c.x**2 + c.y**2,
    ),
    Mistake(
        "this is |x| + |y|, the distance walking along the grid; the straight line is √(x² + y²) "
        "(np.hypot(x, y))",
        lambda c: np.abs(c.x) + np.abs(c.y),
    ),
    Mistake(
        "this is x² + y^1.41: in `x**2 + y**2**0.5` Python reads `y**(2**0.5)`, and only y is raised; "
        "write `(x**2 + y**2) ** 0.5` or np.hypot(x, y)",
        lambda c: c.x**2 + np.abs(c.y) ** np.sqrt(2.0),
    ),
    Mistake(
        "this is (x² + y²) / 2: `** 1/2` means `(** 1) / 2`; write `** 0.5` or np.sqrt",
        lambda c: (c.x**2 + c.y**2) / 2,
    ),
    Mistake("this is x + y: the distance squares each offset, √(x² + y²)", lambda c: c.x + c.y),
    Mistake("this is √(x + y): square each offset before adding, √(x² + y²)", lambda c: np.sqrt(c.x + c.y)),
    Mistake("this is |x|: the y argument is ignored", lambda c: np.abs(c.x)),
    Mistake("this is |y|: the x argument is ignored", lambda c: np.abs(c.y)),
    Mistake(
        "this is √|x² − y²|: the squares are added, not subtracted",
        lambda c: np.sqrt(np.abs(c.x**2 - c.y**2)),
    ),
    Mistake(
        "this is the right distance rounded: return it unrounded (round only when printing)",
        lambda c: np.round(np.hypot(c.x, c.y), 2),
    ),
]


# --- the unicycle (chapter 2) -------------------------------------------------------------------------


def _unicycle(x, u, *, turn_first=False, swap=False, degrees=False, add_turn=True, wrap=True):
    th = x[2] + u[1] if turn_first else x[2]
    if degrees:
        th = np.deg2rad(th)
    c, s = np.cos(th), np.sin(th)
    if swap:
        c, s = s, c
    heading = x[2] + u[1] if add_turn else x[2]
    return np.array([x[0] + u[0] * c, x[1] + u[0] * s, ekf_ref.wrap_angle(heading) if wrap else heading])


class Motion(NamedTuple):
    """One move: the pose x (3,) and the control u = (v, ω)."""

    x: np.ndarray
    u: np.ndarray


#: The usual slips of the unicycle, each as the motion it computes instead.
UNICYCLE_MISTAKES = [
    Mistake(
        "you turn first and then drive (cos(θ + ω), sin(θ + ω)); this model drives forward along the current "
        "heading θ first, then turns by ω",
        lambda m: _unicycle(m.x, m.u, turn_first=True),
    ),
    Mistake(
        "cos and sin are swapped: x changes by v cos θ, y by v sin θ",
        lambda m: _unicycle(m.x, m.u, swap=True),
    ),
    Mistake(
        "the angles are treated as degrees (np.deg2rad / np.radians applied): θ and ω are already in radians",
        lambda m: _unicycle(m.x, m.u, degrees=True),
    ),
    Mistake("the heading does not change: θ' = θ + ω", lambda m: _unicycle(m.x, m.u, add_turn=False)),
    Mistake(
        "you turn first and then drive, and the heading is not wrapped",
        lambda m: _unicycle(m.x, m.u, turn_first=True, wrap=False),
    ),
]


# --- range and bearing (chapter 2) --------------------------------------------------------------------


def _bearing(x, lm, *, angle="atan2", offsets="landmark - robot", relative="minus", wrap=True, degrees=False):
    dx, dy = lm[0] - x[0], lm[1] - x[1]
    if offsets == "robot - landmark":
        dx, dy = -dx, -dy
    with np.errstate(all="ignore"):
        if angle == "atan2":
            a = np.arctan2(dy, dx)
        elif angle == "arctan":
            a = np.arctan(dy / dx)
        else:  # arguments swapped
            a = np.arctan2(dx, dy)
    b = {"minus": a - x[2], "none": a, "reversed": x[2] - a}[relative]
    if wrap:
        b = ekf_ref.wrap_angle(b)
    return np.degrees(b) if degrees else b


_ANGLE_TEXT = {
    "arctan": "np.arctan(dy / dx) only knows the slope, so it cannot tell a landmark ahead-right from one "
    "behind-left: use np.arctan2(dy, dx), which sees both signs",
    "swapped": "the arguments of arctan2 are swapped: np.arctan2(dy, dx), y first",
}


_OFFSET_TEXT = (
    "the offsets are taken robot minus landmark; they point from the robot to the landmark: "
    "dx = xL − x, dy = yL − y"
)


_RELATIVE_TEXT = {
    "none": "the bearing is measured from east, not from the robot's heading: subtract θ",
    "reversed": "the bearing is θ − atan2(dy, dx); it is atan2(dy, dx) − θ (positive to the robot's left)",
}


class Sighting(NamedTuple):
    """One sighting: the pose x (3,) and the landmark (2,), and the offsets dx, dy between them."""

    x: np.ndarray
    landmark: np.ndarray

    @property
    def dx(self):
        return self.landmark[0] - self.x[0]

    @property
    def dy(self):
        return self.landmark[1] - self.x[1]


def _bearing_mistakes() -> list[Mistake]:
    """Every combination of the usual slips of the bearing, fewest slips first, each with its
    explanation."""
    options = []
    for angle, offsets, relative, wrap, degrees in itertools.product(
        ("atan2", "arctan", "swapped"),
        ("landmark - robot", "robot - landmark"),
        ("minus", "none", "reversed"),
        (True, False),
        (False, True),
    ):
        slips = []
        if angle != "atan2":
            slips.append(_ANGLE_TEXT[angle])
        if offsets != "landmark - robot":
            slips.append(_OFFSET_TEXT)
        if relative != "minus":
            slips.append(_RELATIVE_TEXT[relative])
        if not wrap:
            slips.append("the bearing is not wrapped into (−π, π]")
        if degrees:
            slips.append("the bearing is in degrees: keep radians")
        if not slips:
            continue
        kw = dict(angle=angle, offsets=offsets, relative=relative, wrap=wrap, degrees=degrees)
        options.append((len(slips), "; ".join(slips), kw))
    options.sort(key=lambda o: o[0])
    return [Mistake(text, lambda s, kw=kw: _bearing(s.x, s.landmark, **kw)) for _, text, kw in options]


#: The bearing's slips, alone and combined (71 of them).
BEARING_MISTAKES = _bearing_mistakes()


#: The range's slips.
RANGE_MISTAKES = [
    Mistake(
        "the range is dx² + dy², the squared distance: take the square root", lambda s: s.dx**2 + s.dy**2
    ),
    Mistake(
        "the range is |dx| + |dy|; the straight-line distance is √(dx² + dy²) (np.hypot)",
        lambda s: np.abs(s.dx) + np.abs(s.dy),
    ),
]


#: r and φ the wrong way round, the only mistake of the whole vector.
SWAPPED = [
    Mistake(
        "the range and the bearing are swapped: return [r, φ]",
        lambda s: ekf_ref.range_bearing_h(s.x, s.landmark)[::-1],
    )
]
