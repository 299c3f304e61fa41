"""Chapter 10's demo: the linearized Gaussian drifts from the true one as the prior widens."""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from ekf_ref.angles import wrap_angle
from ekf_ref.models import range_bearing_H, range_bearing_h

from .. import plotting as pl
from .base import Demo
from .controls import _finite, _slider_controls, _values
from .drawing import N_SIGMA, _axis_fonts, _stacked_axes, _title, _two_axes
from .forms import LEGEND_SIZE, WIDE_FIGSIZE, Form

# --- chapter 10: linearization error grows with uncertainty -------------------------------------------

LIN_MEAN = (0.0, 0.0, 0.0)
LIN_LANDMARK = (3.0, 0.0)
LIN_HEADING_STD = 0.05
#: Slider (min, max, step) of the prior's position std, metres.
PRIOR_STD_SLIDER = (0.1, 1.5, 0.1)
LIN_SAMPLES = 20000
#: Only this many samples are drawn as dots (the statistics use all of them).
LIN_DOTS = 700
LIN_SEED = 10
#: The forms (see :mod:`.base`): the prior beside its image in measurement space; on a phone the
#: prior above it.
LIN_LIVE = Form(WIDE_FIGSIZE, legend=LEGEND_SIZE - 1)
LIN_BOOK = Form(
    (8.0, 4.2),
    title=9.5,
    legend=9.5,
    ticks=9.5,
    margins={"left": 0.08, "right": 0.98, "bottom": 0.12, "top": 0.87},
)
LIN_PHONE = Form(
    (4.0, 6.3),
    title=10.0,
    legend=10.0,
    ticks=10.0,
    stacked=True,
    wrap=True,
    margins={"left": 0.19, "right": 0.96, "bottom": 0.08, "top": 0.93},
)


class LinearizationFrame(NamedTuple):
    """Monte Carlo vs linearized push of the prior through ``range_bearing_h``.

    prior_cov: (3, 3); samples: (N, 3) poses; z: (N, 2) their [r, φ]; mc_mean, mc_cov: the cloud's
    mean (circular for φ) and covariance; lin_mean = h(μ), lin_cov = H P Hᵀ; range_bias: mc − lin
    range mean (m); range_spread, bearing_spread: linearized / Monte Carlo std of each component.
    """

    prior_std: float
    prior_cov: np.ndarray
    samples: np.ndarray
    z: np.ndarray
    mc_mean: np.ndarray
    mc_cov: np.ndarray
    lin_mean: np.ndarray
    lin_cov: np.ndarray
    range_bias: float
    range_spread: float
    bearing_spread: float


@lru_cache(maxsize=1)
def _standard_draws():
    draws = np.random.default_rng(LIN_SEED).standard_normal((LIN_SAMPLES, 3))
    draws.flags.writeable = False
    return draws


def linearization_frame(prior_std: float) -> LinearizationFrame:
    """Push ``N(LIN_MEAN, diag(σ², σ², LIN_HEADING_STD²))`` through h by sampling and by linearizing.

    The same standard-normal draws are scaled for every σ, so the cloud grows smoothly.
    """
    sigma = _finite("prior_std", prior_std)
    if sigma <= 0:
        raise ValueError(f"prior_std: expected > 0, got {prior_std!r}")
    std = np.array([sigma, sigma, LIN_HEADING_STD])
    mu = np.asarray(LIN_MEAN, dtype=float)
    samples = mu + _standard_draws() * std
    z = range_bearing_h(samples, LIN_LANDMARK)
    bearing = float(np.arctan2(np.sin(z[:, 1]).mean(), np.cos(z[:, 1]).mean()))
    mc_mean = np.array([z[:, 0].mean(), bearing])
    res = z - mc_mean
    res[:, 1] = wrap_angle(res[:, 1])
    mc_cov = res.T @ res / (len(z) - 1)
    P = np.diag(std**2)
    H = range_bearing_H(mu, LIN_LANDMARK)
    lin_mean = range_bearing_h(mu, LIN_LANDMARK)
    lin_cov = H @ P @ H.T
    return LinearizationFrame(
        sigma,
        P,
        samples,
        z,
        mc_mean,
        mc_cov,
        lin_mean,
        lin_cov,
        float(mc_mean[0] - lin_mean[0]),
        float(np.sqrt(lin_cov[0, 0] / mc_cov[0, 0])),
        float(np.sqrt(lin_cov[1, 1] / mc_cov[1, 1])),
    )


def _percent(ratio: float) -> str:
    """A ratio as a signed percentage change: 0.82 → "−18%"."""
    pct = 100.0 * (ratio - 1.0)
    return f"{'+' if round(pct) >= 0 else '−'}{abs(pct):.0f}%"


_DEG = np.diag([1.0, 180.0 / np.pi])


def _meas_points(z):
    """[r, φ] in rad → plotting coordinates (range m, bearing degrees)."""
    return np.asarray(z) @ _DEG


@lru_cache(maxsize=1)
def _linearization_limits():
    fr = linearization_frame(PRIOR_STD_SLIDER[1])
    meas = _meas_points(fr.z)
    lo, hi = np.percentile(meas, 0.5, axis=0), np.percentile(meas, 99.5, axis=0)
    lin = _meas_points(fr.lin_mean)
    half = N_SIGMA * np.sqrt(np.diag(_DEG @ fr.lin_cov @ _DEG))
    lo, hi = np.minimum(lo, lin - half), np.maximum(hi, lin + half)
    pad = 0.05 * (hi - lo)
    meas_lim = ((lo[0] - pad[0], hi[0] + pad[0]), (lo[1] - pad[1], hi[1] + pad[1]))
    r = 2.6 * PRIOR_STD_SLIDER[1]
    state_lim = ((-r, max(r, LIN_LANDMARK[0] + 1.0)), (-r, r))
    return state_lim, meas_lim


def draw_linearization_error(ax, prior_std: float = 0.5, state_ax=None, form: Form = LIN_LIVE):
    """Draw chapter 10's frame: in measurement space, the Monte Carlo cloud vs the EKF's Gaussian.

    With ``state_ax``, also the prior cloud over the floor with the landmark.
    """
    fr = linearization_frame(prior_std)
    state_lim, meas_lim = _linearization_limits()
    dots = _meas_points(fr.z[:LIN_DOTS])
    ax.scatter(dots[:, 0], dots[:, 1], s=3, color=pl.CURVE_COLOR, alpha=0.25, label="h(samples)")
    mc_m, lin_m = _meas_points(fr.mc_mean), _meas_points(fr.lin_mean)
    pl.cov_ellipse(ax, mc_m, _DEG @ fr.mc_cov @ _DEG, N_SIGMA, edgecolor=pl.CURVE_COLOR, lw=2, label="MC 2σ")
    pl.cov_ellipse(
        ax,
        lin_m,
        _DEG @ fr.lin_cov @ _DEG,
        N_SIGMA,
        edgecolor=pl.TANGENT_COLOR,
        lw=2,
        ls="--",
        label="EKF 2σ, H P Hᵀ",
    )
    ax.plot(*mc_m, "x", color=pl.CURVE_COLOR, ms=9, mew=2, label="MC mean")
    ax.plot(*lin_m, "+", color=pl.TANGENT_COLOR, ms=11, mew=2, label="EKF mean h(μ)")
    ax.set_xlim(*meas_lim[0])
    ax.set_ylim(*meas_lim[1])
    ax.set_xlabel("range r [m]")
    ax.set_ylabel("bearing φ [deg]")
    spreads = f"range {_percent(fr.range_spread)}, bearing {_percent(fr.bearing_spread)}"
    _title(
        ax,
        f"Prior std {fr.prior_std:.1f} m: EKF range mean off by {abs(fr.range_bias):.2f} m;\n"
        f"EKF spread vs Monte Carlo: {spreads}",
        form,
    )
    ax.legend(loc="upper right", fontsize=form.legend)
    ax.grid(alpha=0.3)
    _axis_fonts(ax, form)
    if state_ax is not None:
        pts = fr.samples[:LIN_DOTS]
        state_ax.scatter(pts[:, 0], pts[:, 1], s=3, color=pl.CURVE_COLOR, alpha=0.25, label="prior samples")
        pl.cov_ellipse(state_ax, LIN_MEAN, fr.prior_cov, N_SIGMA, lw=2, label="prior 2σ")
        state_ax.scatter(
            *LIN_LANDMARK,
            marker=pl.LANDMARK_MARKER,
            s=pl.LANDMARK_SIZE,
            color=pl.LANDMARK_COLOR,
            label="landmark",
        )
        state_ax.set_xlim(*state_lim[0])
        state_ax.set_ylim(*state_lim[1])
        state_ax.set_aspect("equal", adjustable="box")
        state_ax.set_xlabel("x [m]")
        state_ax.set_ylabel("y [m]")
        state_ax.set_title(
            f"Prior pose: σ = {fr.prior_std:.1f} m\nheading σ = {LIN_HEADING_STD:g} rad", fontsize=form.title
        )
        state_ax.legend(loc="lower left", fontsize=form.legend)
        state_ax.grid(alpha=0.3)
        _axis_fonts(state_ax, form)


def _render_linearization(fig, form=LIN_LIVE, prior_std=0.5):
    if form.stacked:
        state_ax, ax = _stacked_axes(fig, height_ratios=(1.0, 1.0), hspace=0.62, margins=form.margins)
    else:
        state_ax, ax = _two_axes(fig, width_ratios=(1.0, 1.25), wspace=0.3, margins=form.margins)
    draw_linearization_error(ax, prior_std=prior_std, state_ax=state_ax, form=form)


def linearization_error_demo() -> Demo:
    """Chapter 10 (ungraded): the linearized Gaussian drifts from the true one as the prior widens.

    Live: a prior-std slider. Static: one frame per slider value.
    """
    return Demo(
        "linearization error vs uncertainty",
        _render_linearization,
        [{"prior_std": v} for v in _values(*PRIOR_STD_SLIDER)],
        lambda show: _slider_controls(show, "prior_std", "prior std [m]", PRIOR_STD_SLIDER, 0.5),
        live=LIN_LIVE,
        book=LIN_BOOK,
        phone=LIN_PHONE,
    )
