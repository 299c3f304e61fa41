"""The lesson's demos, each either live (ipywidgets) or static (a scrubbable animation).

Every demo has three layers:

- a *frame* function: pure numerics saying what to draw for given parameter values (testable
  without a display), e.g. :func:`tangent_frame`;
- a ``draw_*`` function drawing one frame on an ``ax``, e.g. :func:`draw_tangent`;
- a :class:`Demo` returned by the chapter's demo function (e.g. :func:`tangent_demo`) with
  :meth:`Demo.live` (widgets that redraw a figure into an ``Output``) and :meth:`Demo.static`
  (an HTML animation over the slider's range or a scripted sequence of button presses).

Displaying a :class:`Demo` picks the form from the environment variable ``EKF_DEMO_MODE``:
``static`` when the book is built (the page has no kernel, so a slider would be dead), ``live`` or
unset for a learner running the notebook.

Figures are :class:`matplotlib.figure.Figure` objects made without pyplot: none is registered with
pyplot, so none leaks and the notebook's inline backend never shows one a second time.

Each :class:`Demo` draws its frames in the :class:`Form` of where they are shown: live in Jupyter,
in the book, and for a two-panel demo also on a phone, panels stacked (why, and the sizes: the
docstring of :mod:`.forms`).

Layout: the shared machinery is :mod:`.base` (the modes, :class:`Demo`), :mod:`.forms` (:class:`Form`
and the sizes), :mod:`.render` (the compact figure, the frames of the static form), :mod:`.drawing`
(axes, titles, the robot) and :mod:`.controls` (sliders, the Run row); each chapter's demo has its
own module (:mod:`.range_curve` for chapter 0, :mod:`.unicycle` 2, :mod:`.tangent` 3, :mod:`.predict`
4, :mod:`.update` 5, :mod:`.localizer` 6, :mod:`.linearization` 10). Every name is also available here, as ``ekf_display.demos.update_demo``.
"""

from __future__ import annotations

from .base import (  # noqa: F401
    BUTTON_INTERVAL_MS,
    DEMO_MODE_ENV,
    LIVE,
    SLIDER_INTERVAL_MS,
    STATIC,
    Demo,
    demo_mode,
)
from .drawing import MARGINS, N_SIGMA  # noqa: F401
from .forms import (  # noqa: F401
    DESKTOP_COLUMN_PX,
    FIGSIZE,
    LEGEND_SIZE,
    LEGIBLE_PX,
    NARROW_BREAKPOINT_PX,
    ONE_PANEL_BOOK,
    ONE_PANEL_LIVE,
    ONE_PANEL_PHONE,
    PHONE_COLUMN_PX,
    TEXT_SIZE,
    TITLE_SIZE,
    UPDATE_FIGSIZE,
    WIDE_FIGSIZE,
    Form,
    shown_text_px,
)
from .linearization import (  # noqa: F401
    LIN_BOOK,
    LIN_DOTS,
    LIN_HEADING_STD,
    LIN_LANDMARK,
    LIN_LIVE,
    LIN_MEAN,
    LIN_PHONE,
    LIN_SAMPLES,
    LIN_SEED,
    PRIOR_STD_SLIDER,
    LinearizationFrame,
    draw_linearization_error,
    linearization_error_demo,
    linearization_frame,
)
from .localizer import (  # noqa: F401
    LOCALIZER_BOOK,
    LOCALIZER_ELLIPSE_EVERY,
    LOCALIZER_ELLIPSE_SCALE,
    LOCALIZER_LIVE,
    LOCALIZER_MAP_PAD,
    LOCALIZER_PHONE,
    LOCALIZER_STATIC_STEPS,
    NOISE_SCALE_SLIDER,
    LocalizerFrame,
    draw_localizer,
    localizer_demo,
    localizer_frame,
)
from .predict import (  # noqa: F401
    PREDICT_CONTROL,
    PREDICT_MAX_STEPS,
    PREDICT_NOISE_STD,
    PREDICT_P0_STD,
    PREDICT_START,
    PredictFrame,
    along_track_Q,
    draw_predict,
    predict_demo,
    predict_frame,
)
from .range_curve import (  # noqa: F401
    CURVE_POINTS,
    ERROR_BAR_X,
    FAR_ANCHOR_X,
    FAR_OFFSET,
    NEIGHBOURHOOD,
    POSITION_SLIDER,
    RANGE_R_LIM,
    RANGE_X_LIM,
    RANGE_Y,
    RangeCurveFrame,
    draw_range_curve,
    range_curve_demo,
    range_curve_frame,
    range_slope,
    range_tangent,
    true_range,
)
from .render import EMBED_LIMIT_MB, LIVE_DPI, MAX_FRAMES, PNG_COLORS, STATIC_DPI  # noqa: F401
from .tangent import (  # noqa: F401
    TangentFrame,
    draw_tangent,
    tangent_demo,
    tangent_frame,
)
from .unicycle import (  # noqa: F401
    TURN_RATE_SLIDER,
    UNICYCLE_SPEED,
    UNICYCLE_START,
    UNICYCLE_STEPS,
    UNICYCLE_TURN,
    UnicycleFrame,
    draw_unicycle,
    frozen_linear_path,
    unicycle_demo,
    unicycle_frame,
)
from .update import (  # noqa: F401
    ACTION_LABELS,
    LANDMARK_SLIDER,
    MIN_SENSE_RANGE,
    PREDICT,
    SKIPPED,
    START,
    UPDATE,
    UPDATE_BOOK,
    UPDATE_LANDMARK,
    UPDATE_LIMITS,
    UPDATE_LIVE,
    UPDATE_P0_STD,
    UPDATE_PHONE,
    UPDATE_PRIOR,
    UPDATE_Q_STD,
    UPDATE_R_STD,
    UPDATE_SCRIPT,
    UPDATE_SEED,
    UPDATE_TRUTH,
    UpdateFrame,
    directional_std,
    draw_update,
    sensor_reading,
    update_demo,
    update_history,
)

#: Every demo of the lesson, by chapter.
DEMOS = {
    0: range_curve_demo,
    2: unicycle_demo,
    3: tangent_demo,
    4: predict_demo,
    5: update_demo,
    6: localizer_demo,
    10: linearization_error_demo,
}

__all__ = [
    "DEMOS",
    "DEMO_MODE_ENV",
    "Demo",
    "Form",
    "demo_mode",
    "draw_linearization_error",
    "draw_localizer",
    "draw_predict",
    "draw_range_curve",
    "draw_tangent",
    "draw_unicycle",
    "draw_update",
    "linearization_error_demo",
    "linearization_frame",
    "localizer_demo",
    "localizer_frame",
    "predict_demo",
    "predict_frame",
    "range_curve_demo",
    "range_curve_frame",
    "tangent_demo",
    "tangent_frame",
    "unicycle_demo",
    "unicycle_frame",
    "update_demo",
    "update_history",
]
