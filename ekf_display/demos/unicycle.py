"""Chapter 2's demo: the unicycle against a linear model frozen at the start heading."""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import ipywidgets as widgets
import numpy as np

from ekf_ref.models import unicycle_f

from .. import plotting as pl
from .base import Demo
from .controls import _finite, _run_row, _slider, _values
from .drawing import _axis_fonts, _fill_equal, _limits, _one_axes, _robot
from .forms import ONE_PANEL_BOOK, ONE_PANEL_LIVE, ONE_PANEL_PHONE, Form

# --- chapter 2: the unicycle vs a frozen linear model -------------------------------------------------

UNICYCLE_START = (0.0, 0.0, 0.0)
#: Forward distance per step (metres).
UNICYCLE_SPEED = 0.5
UNICYCLE_STEPS = 20
#: Slider (min, max, step) of the turn rate, radians per step.
TURN_RATE_SLIDER = (0.0, 0.2, 0.01)
UNICYCLE_TURN = 0.12


class UnicycleFrame(NamedTuple):
    """True unicycle poses and the frozen linear prediction, (n+1, 3) each; gap: (n+1,) metres."""

    true: np.ndarray
    linear: np.ndarray
    gap: np.ndarray
    turn_rate: float


def frozen_linear_path(x0, u, n_steps: int) -> np.ndarray:
    """Poses of the linear model ``x_{k+1} = x_k + B0 u`` with B0 frozen at the start heading: (n+1, 3).

    ``B0 = [[cos θ0, 0], [sin θ0, 0], [0, 1]]``: the heading still counts up, but it never changes
    the direction of travel, so the path is a straight line.
    """
    x0 = np.asarray(x0, dtype=float)
    th = x0[2]
    B0 = np.array([[np.cos(th), 0.0], [np.sin(th), 0.0], [0.0, 1.0]])
    k = np.arange(n_steps + 1)[:, None]
    return x0 + k * (B0 @ np.asarray(u, dtype=float))


def unicycle_frame(turn_rate: float, n_steps: int = UNICYCLE_STEPS) -> UnicycleFrame:
    """True path (``unicycle_f`` iterated) and the frozen linear path for one turn rate."""
    turn_rate = _finite("turn_rate", turn_rate)
    if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 0):
        raise ValueError(f"n_steps: expected an integer >= 0, got {n_steps!r}")
    u = np.array([UNICYCLE_SPEED, turn_rate])
    true = np.empty((n_steps + 1, 3))
    true[0] = UNICYCLE_START
    for k in range(n_steps):
        true[k + 1] = unicycle_f(true[k], u)
    linear = frozen_linear_path(UNICYCLE_START, u, n_steps)
    gap = np.linalg.norm(true[:, :2] - linear[:, :2], axis=1)
    return UnicycleFrame(true, linear, gap, turn_rate)


@lru_cache(maxsize=1)
def _unicycle_limits():
    pts = [unicycle_frame(w).true[:, :2] for w in _values(*TURN_RATE_SLIDER)]
    pts.append(unicycle_frame(0.0).linear[:, :2])
    return _limits(np.concatenate(pts), pad=0.8)


def draw_unicycle(ax, turn_rate: float = UNICYCLE_TURN, step: int | None = None, form: Form = ONE_PANEL_LIVE):
    """Draw chapter 2's frame: the true path and the frozen linear path up to ``step`` (default: all)."""
    fr = unicycle_frame(turn_rate)
    k = UNICYCLE_STEPS if step is None else int(np.clip(step, 0, UNICYCLE_STEPS))
    t, lin = fr.true[: k + 1], fr.linear[: k + 1]
    ax.plot(
        t[:, 0],
        t[:, 1],
        color=pl.CURVE_COLOR,
        lw=2.2,
        marker=".",
        label="true path (cos/sin model)",
        zorder=3,
    )
    ax.plot(
        lin[:, 0],
        lin[:, 1],
        color=pl.TANGENT_COLOR,
        ls="--",
        lw=1.8,
        marker=".",
        label="frozen linear model",
        zorder=3,
    )
    # Thin red links join the poses of the same step; the thick one is the gap now.
    ax.plot(
        np.stack([t[:, 0], lin[:, 0]]),
        np.stack([t[:, 1], lin[:, 1]]),
        color=pl.ERROR_COLOR,
        lw=0.7,
    )
    ax.plot(
        [t[-1, 0], lin[-1, 0]],
        [t[-1, 1], lin[-1, 1]],
        color=pl.ERROR_COLOR,
        lw=2.5,
        label="gap (linearization error)",
        zorder=1,
    )
    _robot(ax, t[-1], pl.CURVE_COLOR, 0.6)
    _robot(ax, lin[-1], pl.TANGENT_COLOR, 0.6)
    _fill_equal(ax, *_unicycle_limits())
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"Turn rate {fr.turn_rate:.2f} rad/step, {UNICYCLE_SPEED:g} m/step:\n"
        f"after {k} steps the frozen linear guess is {fr.gap[k]:.2f} m off",
        fontsize=form.title,
    )
    ax.legend(loc="upper left", fontsize=form.legend)
    ax.grid(alpha=0.3)
    _axis_fonts(ax, form)


def _render_unicycle(fig, form=ONE_PANEL_LIVE, turn_rate=UNICYCLE_TURN, step=None):
    draw_unicycle(_one_axes(fig, form), turn_rate=turn_rate, step=step, form=form)


def _unicycle_controls(show):
    lo, hi, st = TURN_RATE_SLIDER
    turn = _slider(
        widgets.FloatSlider, "turn rate [rad/step]", lo, hi, st, UNICYCLE_TURN, readout_format=".2f"
    )

    def redraw():
        show(turn_rate=turn.value, step=step.value)

    row, step = _run_row(redraw, UNICYCLE_STEPS, 250, UNICYCLE_STEPS)
    turn.observe(lambda change: redraw(), names="value")
    redraw()
    return [turn, row]


def unicycle_demo() -> Demo:
    """Chapter 2: the true unicycle path vs a linear model frozen at the start heading.

    Live: a turn-rate slider and Run (plays the drive step by step). Static: one full drive per
    turn-rate value.
    """
    return Demo(
        "unicycle vs frozen linear model",
        _render_unicycle,
        [{"turn_rate": v} for v in _values(*TURN_RATE_SLIDER)],
        _unicycle_controls,
        book=ONE_PANEL_BOOK,
        phone=ONE_PANEL_PHONE,
    )
