"""Chapter 4's demo: EKF predicts without measurements, the ellipse growing along the track."""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import ipywidgets as widgets
import numpy as np

from ekf_ref.filters import ekf_predict
from ekf_ref.models import unicycle_F, unicycle_f

from .. import plotting as pl
from .base import BUTTON_INTERVAL_MS, Demo
from .drawing import N_SIGMA, _axis_fonts, _ellipse_extent, _fill_equal, _limits, _one_axes, _robot
from .forms import ONE_PANEL_BOOK, ONE_PANEL_LIVE, ONE_PANEL_PHONE, Form

# --- chapter 4: the EKF predict step ------------------------------------------------------------------

#: The lesson's worked example: at (2, 1) facing 30°, drive 1 m per step (and turn right a little).
PREDICT_START = (2.0, 1.0, np.deg2rad(30.0))
PREDICT_CONTROL = (1.0, -0.08)
PREDICT_P0_STD = (0.1, 0.1, 0.02)
#: Process noise per step in the robot's own frame: along-track [m], cross-track [m], heading [rad].
#: Odometry is worse at "how far" than at "which way", so the ellipse stretches along the travel.
PREDICT_NOISE_STD = (0.2, 0.03, 0.005)
PREDICT_MAX_STEPS = 20


def along_track_Q(theta: float, std=PREDICT_NOISE_STD) -> np.ndarray:
    """Process noise (3, 3) for a step taken along heading ``theta``, from robot-frame stds.

    The position block is ``Rot(θ) diag(σ_along², σ_cross²) Rot(θ)ᵀ``; the heading variance is σ_θ².
    """
    a, c, h = (float(s) for s in std)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    Q = np.zeros((3, 3))
    Q[:2, :2] = rot @ np.diag([a * a, c * c]) @ rot.T
    Q[2, 2] = h * h
    return Q


class PredictFrame(NamedTuple):
    """Means (k+1, 3) and covariances (k+1, 3, 3) after k predicts; F and Q of each step: (k, 3, 3)."""

    x: np.ndarray
    P: np.ndarray
    F: np.ndarray
    Q: np.ndarray


def predict_frame(n_steps: int) -> PredictFrame:
    """Dead reckoning: ``n_steps`` EKF predicts from :data:`PREDICT_START`, no measurements."""
    if not (isinstance(n_steps, (int, np.integer)) and 0 <= n_steps):
        raise ValueError(f"n_steps: expected an integer >= 0, got {n_steps!r}")
    u = np.asarray(PREDICT_CONTROL)
    xs, Ps = [np.asarray(PREDICT_START, dtype=float)], [np.diag(np.square(PREDICT_P0_STD))]
    Fs, Qs = [], []
    for _ in range(n_steps):
        Q = along_track_Q(xs[-1][2])
        Fs.append(unicycle_F(xs[-1], u))
        Qs.append(Q)
        pred = ekf_predict(xs[-1], Ps[-1], u, Q, unicycle_f, unicycle_F)
        xs.append(pred.x)
        Ps.append(pred.P)
    return PredictFrame(
        np.array(xs), np.array(Ps), np.array(Fs).reshape(-1, 3, 3), np.array(Qs).reshape(-1, 3, 3)
    )


@lru_cache(maxsize=1)
def _predict_limits():
    fr = predict_frame(PREDICT_MAX_STEPS)
    pts = np.concatenate([_ellipse_extent(x, P) for x, P in zip(fr.x, fr.P, strict=True)])
    return _limits(pts, pad=0.5)


def draw_predict(ax, n_steps: int = 0, form: Form = ONE_PANEL_LIVE):
    """Draw chapter 4's frame: the predicted path and covariance ellipses after ``n_steps`` predicts."""
    fr = predict_frame(n_steps)
    ax.plot(
        fr.x[:, 0], fr.x[:, 1], color=pl.ESTIMATE_COLOR, lw=1.5, marker=".", label="predicted mean f(x, u)"
    )
    for x, P in zip(fr.x[:-1], fr.P[:-1], strict=True):
        # Thin and dotted, not faded: a faded line would fall under 3:1 against white.
        pl.cov_ellipse(ax, x, P, N_SIGMA, ls=":", lw=0.9)
    pl.cov_ellipse(ax, fr.x[-1], fr.P[-1], N_SIGMA, lw=2.2, label="2σ ellipse of P now")
    _robot(ax, fr.x[-1], pl.ESTIMATE_COLOR, 1.0)
    width, height, angle = pl.ellipse_axes(fr.P[-1][:2, :2], N_SIGMA)
    heading = np.degrees(fr.x[-1][2])
    ax.plot([], [], color=pl.ESTIMATE_COLOR, ls=":", lw=0.9, label="earlier ellipses")
    _fill_equal(ax, *_predict_limits())
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"Predict only, step {n_steps}: P⁻ = F P Fᵀ + Q\n"
        f"2σ ellipse {width:.2f} m × {height:.2f} m, long axis at {angle:.0f}° (heading {heading:.0f}°)",
        fontsize=form.title,
    )
    ax.legend(loc="lower left", fontsize=form.legend)
    ax.grid(alpha=0.3)
    _axis_fonts(ax, form)


def _render_predict(fig, form=ONE_PANEL_LIVE, n_steps=0):
    draw_predict(_one_axes(fig, form), n_steps=n_steps, form=form)


def _predict_controls(show):
    state = {"n": 0}
    step = widgets.Button(description="Step (predict)", button_style="success")
    reset = widgets.Button(description="Reset")
    status = widgets.Label()

    def redraw():
        step.disabled = state["n"] >= PREDICT_MAX_STEPS
        status.value = f"{state['n']} / {PREDICT_MAX_STEPS} steps" + (
            " (the end: press Reset)" if step.disabled else ""
        )
        show(n_steps=state["n"])

    def on_step(_):
        state["n"] = min(state["n"] + 1, PREDICT_MAX_STEPS)
        redraw()

    def on_reset(_):
        state["n"] = 0
        redraw()

    step.on_click(on_step)
    reset.on_click(on_reset)
    redraw()
    return [widgets.HBox([step, reset, status])]


def predict_demo() -> Demo:
    """Chapter 4: EKF predicts with no measurement; the ellipse grows and tilts with the heading.

    Live: Step and Reset buttons. Static: steps 0 … PREDICT_MAX_STEPS.
    """
    return Demo(
        "EKF predict",
        _render_predict,
        [{"n_steps": k} for k in range(PREDICT_MAX_STEPS + 1)],
        _predict_controls,
        book=ONE_PANEL_BOOK,
        phone=ONE_PANEL_PHONE,
        interval=BUTTON_INTERVAL_MS,
    )
