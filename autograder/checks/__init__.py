"""Checks called from the notebooks' test cells. Each raises CheckFailed with a learner-facing
message, or prints one line of what it verified."""

from .common import SEED_ENV, VISIBLE_SEED, CheckFailed, grading_seed
from .jacobian import check_jacobian, check_range_bearing_H, check_unicycle_F
from .update import check_ekf_update, check_forward_jacobian, check_scalar_update

__all__ = [
    "SEED_ENV",
    "VISIBLE_SEED",
    "CheckFailed",
    "check_ekf_update",
    "check_forward_jacobian",
    "check_jacobian",
    "check_range_bearing_H",
    "check_scalar_update",
    "check_unicycle_F",
    "grading_seed",
]
