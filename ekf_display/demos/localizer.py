"""Chapter 6's demo: the full EKF localizer around the loop, good start against confidently wrong."""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import ipywidgets as widgets
import numpy as np
from matplotlib.lines import Line2D

from ekf_ref.localizer import estimation_error, run_localizer
from ekf_ref.scenario import DEFAULT_Q_STD, DEFAULT_R_STD, DEFAULT_SEED, simulate

from .. import plotting as pl
from .base import SLIDER_INTERVAL_MS, Demo
from .controls import _finite, _run_row, _slider
from .drawing import N_SIGMA, _axis_fonts, _limits, _one_axes, _robot, _stacked_axes, _two_axes
from .forms import LEGEND_SIZE, Form

# --- chapter 6: the full localizer --------------------------------------------------------------------

#: Slider (min, max, step) of the noise multipliers applied to the scenario's default stds.
NOISE_SCALE_SLIDER = (0.5, 4.0, 0.5)
#: Steps shown by the static animation: dense at the start, where a bad init plays out.
LOCALIZER_STATIC_STEPS = (
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    8,
    10,
    12,
    15,
    18,
    22,
    26,
    30,
    35,
    40,
    50,
    60,
    70,
    80,
    90,
    100,
    110,
    120,
)
LOCALIZER_ELLIPSE_EVERY = 10
#: The localizer's ellipses (a few cm) would vanish on a 20 m map: they are drawn this many times
#: their size, and the legend says so.
LOCALIZER_ELLIPSE_SCALE = 5.0
LOCALIZER_MAP_PAD = 1.5
#: The forms (see :mod:`.base`): live, one map (the Bad init toggle picks the start); in the book
#: both starts, side by side, or on a phone one above the other, with one legend under the maps.
LOCALIZER_LIVE = Form((6.0, 5.0), legend=LEGEND_SIZE - 1)
LOCALIZER_BOOK = Form(
    (8.0, 4.8),
    title=9.5,
    legend=9.5,
    ticks=9.5,
    wrap=True,
    margins={"left": 0.07, "right": 0.99, "bottom": 0.15, "top": 0.85},
)
LOCALIZER_PHONE = Form(
    (4.0, 6.3),
    title=10.0,
    legend=10.0,
    ticks=10.0,
    stacked=True,
    wrap=True,
    margins={"left": 0.15, "right": 0.97, "bottom": 0.2, "top": 0.915},
)


class LocalizerFrame(NamedTuple):
    """A simulated scenario and the EKF localizer run over it (the arrays are shared: don't modify)."""

    scenario: object
    run: object


@lru_cache(maxsize=32)
def localizer_frame(q_scale: float = 1.0, r_scale: float = 1.0, bad_init: bool = False) -> LocalizerFrame:
    """Simulate the chapter 6 loop with scaled noise and run the localizer with honest Q and R."""
    q_scale, r_scale = _finite("q_scale", q_scale), _finite("r_scale", r_scale)
    if q_scale <= 0 or r_scale <= 0:
        raise ValueError(f"q_scale, r_scale: expected > 0, got {q_scale}, {r_scale}")
    scn = simulate(
        seed=DEFAULT_SEED,
        q_std=np.asarray(DEFAULT_Q_STD) * q_scale,
        r_std=np.asarray(DEFAULT_R_STD) * r_scale,
        bad_init=bool(bad_init),
    )
    return LocalizerFrame(scn, run_localizer(scn))


@lru_cache(maxsize=1)
def _localizer_limits():
    scn = localizer_frame().scenario
    return _limits(np.concatenate([scn.landmarks, scn.truth[:, :2]]), pad=LOCALIZER_MAP_PAD)


def draw_localizer(
    ax,
    step: int | None = None,
    q_scale: float = 1.0,
    r_scale: float = 1.0,
    bad_init: bool = False,
    form: Form = LOCALIZER_LIVE,
    legend: bool = True,
):
    """Draw chapter 6's frame: truth, estimate and ellipses up to ``step`` (default: the whole loop).

    Returns the legend's handles; ``legend=False`` leaves the legend to the caller (one for two maps).
    """
    scn, run = localizer_frame(float(q_scale), float(r_scale), bool(bad_init))
    T = scn.controls.shape[0]
    k = T if step is None else int(np.clip(step, 0, T))
    x, P = run.x[0], run.P[0]
    n_sigma = N_SIGMA * LOCALIZER_ELLIPSE_SCALE
    pl.plot_trajectory(
        ax,
        scn.truth[: k + 1],
        x[: k + 1],
        P[: k + 1],
        scn.landmarks,
        every=LOCALIZER_ELLIPSE_EVERY,
        n_sigma=n_sigma,
    )
    pl.cov_ellipse(ax, x[k], P[k], n_sigma, lw=2.2)
    if k > 0:
        for j in np.flatnonzero(scn.visible[k - 1]):
            lm = scn.landmarks[j]
            ax.plot([x[k, 0], lm[0]], [x[k, 1], lm[1]], color=pl.CURVE_COLOR, lw=0.8)
    _robot(ax, scn.truth[k], pl.TRUTH_COLOR, 1.2)
    _robot(ax, x[k], pl.ESTIMATE_COLOR, 1.2)
    e = estimation_error(scn.truth[k], x[k])
    err, head_err = float(np.hypot(e[0], e[1])), float(np.degrees(abs(e[2])))
    seen = run.nis[0, :k]
    nis_text = (
        f"mean NIS so far {np.nanmean(seen):.1f} (honest ≈ 2)"
        if np.any(np.isfinite(seen))
        else "no sightings yet"
    )
    xlim, ylim = _localizer_limits()
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    init = "Bad init (confidently wrong)" if bad_init else "Good init"
    ax.set_title(f"{init}, step {k}/{T}\nerror {err:.2f} m, {head_err:.0f}°; {nis_text}", fontsize=form.title)
    handles = [
        Line2D([], [], color=pl.TRUTH_COLOR, lw=pl.TRUTH_WIDTH, label="truth"),
        Line2D([], [], color=pl.ESTIMATE_COLOR, lw=pl.ESTIMATE_WIDTH, label="EKF estimate"),
        Line2D([], [], color=pl.ESTIMATE_COLOR, lw=1.2, label=f"2σ ellipse, ×{LOCALIZER_ELLIPSE_SCALE:g}"),
        Line2D([], [], color=pl.CURVE_COLOR, lw=0.8, label="sightings"),
        Line2D(
            [], [], color=pl.LANDMARK_COLOR, marker=pl.LANDMARK_MARKER, ms=9, ls="none", label="landmarks"
        ),
    ]
    if legend:
        # The lower right corner of the map is empty for the whole loop.
        ax.legend(handles=handles, loc="lower right", fontsize=form.legend, framealpha=0.9)
    ax.grid(alpha=0.3)
    _axis_fonts(ax, form)
    return handles


def _render_localizer(fig, form=LOCALIZER_LIVE, step=None, q_scale=1.0, r_scale=1.0, inits=(False,)):
    if len(inits) == 1:
        axes = [_one_axes(fig, form)]
    elif form.stacked:
        axes = _stacked_axes(fig, hspace=0.34, margins=form.margins)
    else:
        axes = _two_axes(fig, wspace=0.08, margins=form.margins)
    for ax, bad in zip(axes, inits, strict=True):
        handles = draw_localizer(
            ax, step=step, q_scale=q_scale, r_scale=r_scale, bad_init=bad, form=form, legend=len(axes) == 1
        )
    if len(axes) == 1:
        return
    # The maps share their axes: the labels once, under the lower map or left of the left one.
    if form.stacked:
        axes[0].tick_params(labelbottom=False)
        axes[0].set_xlabel("")
    else:
        axes[1].tick_params(labelleft=False)
        axes[1].set_ylabel("")
    fig.legend(
        handles=handles,
        loc="lower center",
        ncols=2 if form.stacked else len(handles),
        fontsize=form.legend,
        frameon=False,
        borderaxespad=0.3,
        columnspacing=1.2,
    )


def _localizer_controls(show):
    lo, hi, st = NOISE_SCALE_SLIDER
    q = _slider(widgets.FloatSlider, "process noise ×", lo, hi, st, 1.0, continuous_update=False)
    r = _slider(widgets.FloatSlider, "sensor noise ×", lo, hi, st, 1.0, continuous_update=False)
    bad = widgets.ToggleButton(
        value=False, description="Bad init", tooltip="start 3 m and 70° off, claiming 5 cm"
    )
    T = localizer_frame().scenario.controls.shape[0]

    def redraw():
        show(step=step.value, q_scale=q.value, r_scale=r.value, inits=(bad.value,))

    row, step = _run_row(redraw, T, 200, T)
    for w in (q, r, bad):
        w.observe(lambda change: redraw(), names="value")
    redraw()
    return [widgets.HBox([q, r, bad]), row]


def localizer_demo() -> Demo:
    """Chapter 6: the full EKF localizer around the loop, good start vs confidently wrong start.

    Live: process- and sensor-noise sliders, a Bad init toggle and Run (plays the loop). Static: good
    and bad init side by side (on a phone, good above bad) at the steps in
    :data:`LOCALIZER_STATIC_STEPS`, default noise.
    """
    return Demo(
        "EKF localizer",
        _render_localizer,
        [{"step": k, "inits": (False, True)} for k in LOCALIZER_STATIC_STEPS],
        _localizer_controls,
        live=LOCALIZER_LIVE,
        book=LOCALIZER_BOOK,
        phone=LOCALIZER_PHONE,
        interval=SLIDER_INTERVAL_MS,
    )
