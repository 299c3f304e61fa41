"""ekf_ref: the reference extended Kalman filter of the course.

Pure functions on numpy arrays. Plotting lives in :mod:`ekf_display.plotting` and the interactive demos
in :mod:`ekf_display.demos`; the numerics imported here never import either.
"""

from .angles import wrap_angle
from .consistency import CONFIDENCE, chi2_bounds, nees, nis, verdict
from .filters import (
    Prediction,
    Update,
    ekf_predict,
    ekf_predict_batch,
    ekf_step,
    ekf_step_batch,
    ekf_update,
    ekf_update_batch,
    kf_predict,
    kf_update,
    range_bearing_residual,
    subtract_residual,
)
from .jacobian import FD_EPS, fd_jacobian
from .localizer import Run, estimation_error, run_localizer
from .models import (
    cv_F,
    cv_H,
    cv_Q,
    range_bearing_H,
    range_bearing_h,
    range_bearing_H_multi,
    range_bearing_h_multi,
    range_to,
    unicycle_F,
    unicycle_f,
)
from .scenario import Scenario, simulate

__all__ = [
    "CONFIDENCE",
    "FD_EPS",
    "Prediction",
    "Run",
    "Scenario",
    "Update",
    "chi2_bounds",
    "cv_F",
    "cv_H",
    "cv_Q",
    "ekf_predict",
    "ekf_predict_batch",
    "ekf_step",
    "ekf_step_batch",
    "ekf_update",
    "ekf_update_batch",
    "estimation_error",
    "fd_jacobian",
    "kf_predict",
    "kf_update",
    "nees",
    "nis",
    "range_bearing_H",
    "range_bearing_H_multi",
    "range_bearing_h",
    "range_bearing_h_multi",
    "range_bearing_residual",
    "range_to",
    "run_localizer",
    "simulate",
    "subtract_residual",
    "unicycle_F",
    "unicycle_f",
    "verdict",
    "wrap_angle",
]
