"""Chapter 5's demo: one EKF update at a time against a movable landmark."""

from __future__ import annotations

from typing import NamedTuple

import ipywidgets as widgets
import numpy as np
from matplotlib.lines import Line2D

from ekf_ref.angles import wrap_angle
from ekf_ref.filters import ekf_predict, ekf_update, range_bearing_residual
from ekf_ref.models import range_bearing_H, range_bearing_h, unicycle_F, unicycle_f

from .. import plotting as pl
from .base import BUTTON_INTERVAL_MS, Demo
from .controls import _slider
from .drawing import N_SIGMA, _axis_fonts, _robot, _stacked_axes, _two_axes
from .forms import LEGEND_SIZE, UPDATE_FIGSIZE, Form

# --- chapter 5: the EKF update step -------------------------------------------------------------------

#: The lesson's worked example: predicted pose (2, 1, 0.3 rad), landmark at (5, 5).
UPDATE_PRIOR = (2.0, 1.0, 0.3)
UPDATE_P0_STD = (0.8, 0.8, 0.2)
#: Where the robot really is (it holds still during this demo).
UPDATE_TRUTH = (2.3, 0.75, 0.22)
#: Sensor noise std: range [m], bearing [rad] (the lesson's R = 0.01 rad² for the bearing).
UPDATE_R_STD = (0.15, 0.1)
#: Process noise std of one Predict while holding still: x, y [m], θ [rad].
UPDATE_Q_STD = (0.2, 0.2, 0.05)
UPDATE_LANDMARK = (5.0, 5.0)
#: Slider (min, max, step) for both landmark coordinates, metres.
LANDMARK_SLIDER = (-3.0, 8.0, 0.5)
UPDATE_LIMITS = ((-3.8, 8.8), (-3.8, 8.8))
#: No sighting when the landmark is closer than this to the robot or its estimate (metres).
MIN_SENSE_RANGE = 0.5
UPDATE_SEED = 5
START, PREDICT, UPDATE, SKIPPED = "start", "predict", "update", "skipped"

#: The forms (see :mod:`.base`): the map beside its numbers and legend, live and in the book; on a
#: phone the numbers and the legend under the map.
UPDATE_LIVE = Form(UPDATE_FIGSIZE, legend=LEGEND_SIZE - 1)
UPDATE_BOOK = Form((8.0, 4.5), title=10.5, legend=9.5, text=9.5, ticks=9.5, margins={"bottom": 0.11})
UPDATE_PHONE = Form(
    (4.0, 6.4),
    title=10.0,
    legend=10.0,
    text=10.0,
    ticks=10.0,
    stacked=True,
    wrap=True,
    margins={"left": 0.14, "right": 0.97, "bottom": 0.01, "top": 0.925},
)
#: The legend's names in the phone form.
SHORT_LABELS = {"expected ẑ = h(x̂⁻)": "expected ẑ", "measured z, drawn from x̂⁻": "measured z"}
ACTION_LABELS = {START: "Start", PREDICT: "Predict", UPDATE: "Sense + Update", SKIPPED: "Sense (too close)"}


class UpdateFrame(NamedTuple):
    """The state after one event: the prior and posterior, and for an update its pieces.

    action: start / predict / update / skipped; landmark: (2,) for a sensing event; x_prior, P_prior:
    before the event; x, P: after; z_pred = h(x⁻), z, y, S, K: None unless the action is an update.
    """

    action: str
    landmark: np.ndarray | None
    x_prior: np.ndarray
    P_prior: np.ndarray
    x: np.ndarray
    P: np.ndarray
    z_pred: np.ndarray | None = None
    z: np.ndarray | None = None
    y: np.ndarray | None = None
    S: np.ndarray | None = None
    K: np.ndarray | None = None


def sensor_reading(index: int, landmark) -> np.ndarray:
    """The ``index``-th noisy range-bearing reading of ``landmark`` from :data:`UPDATE_TRUTH`: (2,).

    Each reading has its own seeded noise, so replaying the same presses gives the same numbers.
    """
    noise = np.random.default_rng([UPDATE_SEED, int(index)]).standard_normal(2) * np.asarray(UPDATE_R_STD)
    z = range_bearing_h(UPDATE_TRUTH, landmark) + noise
    z[1] = wrap_angle(z[1])
    return z


def _check_events(events):
    out = []
    for i, ev in enumerate(events):
        if not (isinstance(ev, (tuple, list)) and len(ev) == 2 and ev[0] in (PREDICT, UPDATE)):
            raise ValueError(
                f"events[{i}]: expected ('{PREDICT}', None) or ('{UPDATE}', (xL, yL)), got {ev!r}"
            )
        lm = None if ev[0] == PREDICT else np.asarray(ev[1], dtype=float)
        if lm is not None and (lm.shape != (2,) or not np.all(np.isfinite(lm))):
            raise ValueError(f"events[{i}]: the landmark must be two finite numbers, got {ev[1]!r}")
        out.append((ev[0], lm))
    return out


def update_history(events=()) -> list[UpdateFrame]:
    """Replay ``events`` (``("predict", None)`` or ``("update", (xL, yL))``) from the prior.

    Returns one :class:`UpdateFrame` per event, after a first ``start`` frame. Predict holds the
    robot still (``u = 0``), so it only adds Q; each update uses a fresh seeded reading.
    """
    Q = np.diag(np.square(UPDATE_Q_STD))
    R = np.diag(np.square(UPDATE_R_STD))
    x = np.asarray(UPDATE_PRIOR, dtype=float)
    P = np.diag(np.square(UPDATE_P0_STD))
    frames = [UpdateFrame(START, None, x, P, x, P)]
    n_readings = 0
    for action, lm in _check_events(events):
        if action == PREDICT:
            pred = ekf_predict(x, P, np.zeros(2), Q, unicycle_f, unicycle_F)
            frames.append(UpdateFrame(PREDICT, None, x, P, pred.x, pred.P))
            x, P = pred.x, pred.P
            continue
        too_close = (
            min(np.hypot(*(lm - x[:2])), np.hypot(*(lm - np.asarray(UPDATE_TRUTH[:2])))) < MIN_SENSE_RANGE
        )
        if too_close:
            frames.append(UpdateFrame(SKIPPED, lm, x, P, x, P))
            continue
        z = sensor_reading(n_readings, lm)
        n_readings += 1
        up = ekf_update(
            x,
            P,
            z,
            R,
            lambda s, lm=lm: range_bearing_h(s, lm),
            lambda s, lm=lm: range_bearing_H(s, lm),
            range_bearing_residual,
        )
        frames.append(UpdateFrame(UPDATE, lm, x, P, up.x, up.P, range_bearing_h(x, lm), z, up.y, up.S, up.K))
        x, P = up.x, up.P
    return frames


def directional_std(P, x, landmark) -> tuple[float, float]:
    """Position std (m) of covariance ``P`` along the line from ``x`` to ``landmark`` and across it."""
    d = np.asarray(landmark, dtype=float) - np.asarray(x, dtype=float)[:2]
    along = d / np.linalg.norm(d)
    across = np.array([-along[1], along[0]])
    B = np.asarray(P)[:2, :2]
    return float(np.sqrt(along @ B @ along)), float(np.sqrt(across @ B @ across))


def _ray_end(pose, r, bearing):
    ang = pose[2] + bearing
    return pose[0] + r * np.cos(ang), pose[1] + r * np.sin(ang)


def _vec(v, fmt=".2f") -> str:
    return "[" + ", ".join(f"{float(a):{fmt}}" for a in v) + "]"


def _update_text(fr: UpdateFrame, n_updates: int) -> str:
    """The numbers of one event, for the side panel."""
    if fr.action == START:
        return (
            f"Prior  x̂⁻ = {_vec(fr.x)}\n"
            f"std    σ  = {_vec(np.sqrt(np.diag(fr.P)))}\n"
            f"sensor σ  = {_vec(UPDATE_R_STD)}\n\n"
            "Press Sense + Update."
        )
    if fr.action == PREDICT:
        sx0, sy0 = np.sqrt(np.diag(fr.P_prior)[:2])
        sx1, sy1 = np.sqrt(np.diag(fr.P)[:2])
        return (
            "Predict, robot holding still:\n"
            "mean unchanged, P⁻ = P + Q\n\n"
            f"σx  {sx0:.2f} → {sx1:.2f} m\n"
            f"σy  {sy0:.2f} → {sy1:.2f} m"
        )
    if fr.action == SKIPPED:
        return f"Landmark within {MIN_SENSE_RANGE:g} m:\nits bearing is unreliable,\nno update."
    rows = "\n".join("  " + _vec(row, "+.2f") for row in fr.K)
    a0, c0 = directional_std(fr.P_prior, fr.x_prior, fr.landmark)
    a1, c1 = directional_std(fr.P, fr.x_prior, fr.landmark)
    return (
        f"Sense + Update #{n_updates}    [m, rad]\n"
        f"expected ẑ = h(x̂⁻)  {_vec(fr.z_pred)}\n"
        f"measured z          {_vec(fr.z)}\n"
        f"innovation y = z − ẑ {_vec(fr.y, '+.2f')}\n"
        f"gain K (rows x, y, θ):\n{rows}\n"
        f"σ toward landmark {a0:.2f} → {a1:.2f} m\n"
        f"σ across it       {c0:.2f} → {c1:.2f} m"
    )


def _update_legend_handles():
    """Always the same entries, so the legend never changes size between frames."""
    est, truth = pl.ESTIMATE_COLOR, pl.TRUTH_COLOR
    return [
        Line2D([], [], color=truth, marker="o", ls="none", label="true pose"),
        Line2D([], [], color=est, marker="o", ls="none", label="estimate x̂"),
        Line2D([], [], color=est, ls="--", label="2σ before"),
        Line2D([], [], color=est, lw=2.2, label="2σ after"),
        Line2D(
            [], [], color=pl.LANDMARK_COLOR, marker=pl.LANDMARK_MARKER, ms=11, ls="none", label="landmark"
        ),
        Line2D([], [], color=est, ls=":", lw=1.5, label="expected ẑ = h(x̂⁻)"),
        Line2D([], [], color=pl.CURVE_COLOR, lw=1.2, label="measured z, drawn from x̂⁻"),
        Line2D([], [], color=pl.ERROR_COLOR, lw=2.5, label="innovation y"),
    ]


def draw_update(ax, events=(), landmark=UPDATE_LANDMARK, text_ax=None, form: Form = UPDATE_LIVE):
    """Draw chapter 5's frame after ``events``; ``landmark`` is where the landmark marker sits now.

    If the last event sensed this landmark, the expected and measured rays and the innovation are
    drawn. With ``text_ax``, the numbers (ẑ, z, y, K) and the legend go there.
    """
    history = update_history(events)
    fr = history[-1]
    n_updates = sum(h.action == UPDATE for h in history)
    lm = np.asarray(landmark, dtype=float)
    _robot(ax, UPDATE_TRUTH, pl.TRUTH_COLOR, 0.8)
    pl.cov_ellipse(ax, fr.x_prior, fr.P_prior, N_SIGMA, ls="--", lw=1.2)
    pl.cov_ellipse(ax, fr.x, fr.P, N_SIGMA, lw=2.2)
    _robot(ax, fr.x, pl.ESTIMATE_COLOR, 0.8)
    ax.scatter(*lm, marker=pl.LANDMARK_MARKER, s=pl.LANDMARK_SIZE, color=pl.LANDMARK_COLOR, zorder=6)
    if fr.action == UPDATE and np.allclose(fr.landmark, lm):
        p = fr.x_prior
        ax.plot([p[0], lm[0]], [p[1], lm[1]], color=pl.ESTIMATE_COLOR, ls=":", lw=1.5)
        mx, my = _ray_end(p, fr.z[0], fr.z[1])
        ax.plot([p[0], mx], [p[1], my], color=pl.CURVE_COLOR, lw=1.2)
        ax.plot([lm[0], mx], [lm[1], my], color=pl.ERROR_COLOR, lw=2.5)
    ax.set_xlim(*UPDATE_LIMITS[0])
    ax.set_ylim(*UPDATE_LIMITS[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    where = f" at ({fr.landmark[0]:.1f}, {fr.landmark[1]:.1f})" if fr.landmark is not None else ""
    area = np.pi * N_SIGMA**2 * np.sqrt(max(np.linalg.det(fr.P[:2, :2]), 0.0))
    ax.set_title(
        f"Event {len(history) - 1}: {ACTION_LABELS[fr.action]}{where}\n2σ ellipse area {area:.2f} m²",
        fontsize=form.title,
    )
    ax.grid(alpha=0.3)
    _axis_fonts(ax, form)
    handles = _update_legend_handles()
    if text_ax is None:
        ax.legend(handles=handles, loc="lower left", fontsize=form.legend, ncol=2)
        return
    text_ax.axis("off")
    text_ax.text(
        0.0, 1.0, _update_text(fr, n_updates), va="top", ha="left", family="monospace", fontsize=form.text
    )
    if form.stacked:
        # Two columns of a phone's width hold the short names only (the numbers above say what
        # ẑ and z are).
        for handle in handles:
            handle.set_label(SHORT_LABELS.get(handle.get_label(), handle.get_label()))
    text_ax.legend(handles=handles, loc="lower left", fontsize=form.legend, ncol=2, borderaxespad=0.0)


def _render_update(fig, form=UPDATE_LIVE, events=(), landmark=UPDATE_LANDMARK):
    if form.stacked:
        ax, text_ax = _stacked_axes(fig, height_ratios=(0.9, 1.0), hspace=0.2, margins=form.margins)
    else:
        margins = {"left": 0.07, "right": 0.99, **(form.margins or {})}
        ax, text_ax = _two_axes(fig, width_ratios=(1.0, 1.05), wspace=0.08, margins=margins)
    draw_update(ax, events=events, landmark=landmark, text_ax=text_ax, form=form)


#: The static animation's presses: sense the first landmark, predict, sense again, move the landmark
#: to the perpendicular side and sense it there.
_LM_A, _LM_B = UPDATE_LANDMARK, (-2.0, 4.0)
UPDATE_SCRIPT = (
    (UPDATE, _LM_A),
    (UPDATE, _LM_A),
    (PREDICT, None),
    (PREDICT, None),
    (UPDATE, _LM_A),
    (UPDATE, _LM_A),
    (UPDATE, _LM_B),
    (UPDATE, _LM_B),
    (PREDICT, None),
    (UPDATE, _LM_B),
    (UPDATE, _LM_A),
    (PREDICT, None),
    (PREDICT, None),
    (UPDATE, _LM_A),
)


def _script_frames():
    frames = [{"events": (), "landmark": _LM_A}]
    last_lm = _LM_A
    for i, ev in enumerate(UPDATE_SCRIPT):
        last_lm = ev[1] if ev[1] is not None else last_lm
        frames.append({"events": UPDATE_SCRIPT[: i + 1], "landmark": last_lm})
    return frames


def _update_controls(show):
    events: list = []
    lo, hi, st = LANDMARK_SLIDER
    lx = _slider(widgets.FloatSlider, "landmark x [m]", lo, hi, st, UPDATE_LANDMARK[0], readout_format=".1f")
    ly = _slider(widgets.FloatSlider, "landmark y [m]", lo, hi, st, UPDATE_LANDMARK[1], readout_format=".1f")
    sense = widgets.Button(description="Sense + Update", button_style="primary")
    predict = widgets.Button(description="Predict")
    reset = widgets.Button(description="Reset")

    def redraw():
        show(events=tuple(events), landmark=(lx.value, ly.value))

    def add(ev):
        events.append(ev)
        redraw()

    sense.on_click(lambda _: add((UPDATE, (lx.value, ly.value))))
    predict.on_click(lambda _: add((PREDICT, None)))
    reset.on_click(lambda _: (events.clear(), redraw()))
    lx.observe(lambda change: redraw(), names="value")
    ly.observe(lambda change: redraw(), names="value")
    redraw()
    return [widgets.HBox([sense, predict, reset]), widgets.HBox([lx, ly])]


def update_demo() -> Demo:
    """Chapter 5: one EKF update at a time against a movable landmark.

    Shows the ellipse before and after, the expected and measured readings, the innovation and the
    gain. Live: Sense + Update, Predict and Reset buttons; landmark x and y sliders. Static: the
    presses of :data:`UPDATE_SCRIPT`, the landmark moving once to the perpendicular side.
    """
    return Demo(
        "EKF update",
        _render_update,
        _script_frames(),
        _update_controls,
        live=UPDATE_LIVE,
        book=UPDATE_BOOK,
        phone=UPDATE_PHONE,
        interval=BUTTON_INTERVAL_MS,
    )
