"""The widget rows of the chapters' live demos: sliders, the values a slider can take, a finite
parameter, and the "Run" row that plays a step slider."""

from __future__ import annotations

import ipywidgets as widgets
import numpy as np


def _slider(kind, description, lo, hi, step, value, **kw):
    return kind(
        value=value,
        min=lo,
        max=hi,
        step=step,
        description=description,
        style={"description_width": "initial"},
        **kw,
    )


def _values(lo, hi, step) -> list[float]:
    """The values a slider ``(lo, hi, step)`` can take, rounded against float drift."""
    n = int(round((hi - lo) / step))
    return [round(lo + i * step, 10) for i in range(n + 1)]


def _finite(name, value) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return v


def _slider_controls(show, param: str, description: str, spec, value):
    lo, hi, step = spec
    s = _slider(widgets.FloatSlider, description, lo, hi, step, value, readout_format=".1f")
    s.observe(lambda change: show(**{param: change["new"]}), names="value")
    show(**{param: s.value})
    return [s]


def _run_row(show_step, n_steps: int, interval_ms: int, value: int):
    """A "Run" toggle that plays a step slider; returns (row, step slider).

    The playing is ipywidgets' ``Play``, linked to the slider in the browser, so the steps come at
    the browser's pace. Its own buttons are icons with no name (a screen reader hears "button"
    three times), so it is hidden and driven by a toggle that says Run: Tab reaches it, Space or
    Enter starts it and pauses it, and it springs back when the last step is reached.
    """
    step = widgets.IntSlider(value=value, min=0, max=n_steps, description="step", continuous_update=True)
    play = widgets.Play(
        value=value,
        min=0,
        max=n_steps,
        step=1,
        interval=interval_ms,
        description="Run",
        layout=widgets.Layout(display="none"),
    )
    run = widgets.ToggleButton(
        value=False, description="Run", icon="play", tooltip="Play the steps one by one; press again to pause"
    )
    widgets.jslink((play, "value"), (step, "value"))
    widgets.jslink((run, "value"), (play, "playing"))
    step.observe(lambda change: show_step(), names="value")
    return widgets.HBox([run, step, play]), step
