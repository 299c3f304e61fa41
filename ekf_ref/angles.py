"""Angle wrapping."""

from __future__ import annotations

# Bound at import: a cell that reassigns math's attributes cannot move the references (SECURITY.md).
from math import pi

import numpy as np

_TWO_PI = 2.0 * pi


def wrap_angle(a):
    """Wrap angle(s) in radians into the half-open interval (-π, π].

    Works on scalars (returns a float) and arrays (returns an array of the same shape).
    ``wrap_angle(np.pi) == wrap_angle(-np.pi) == wrap_angle(3 * np.pi) == np.pi``.
    """
    if type(a) is float or type(a) is np.float64:
        return wrap_float(float(a))
    arr = np.asarray(a, dtype=float)
    # np.mod lands in [0, 2π); shifting by π maps that onto [-π, π), and the sign flip of both
    # shifts moves the open end so that -π goes to +π.
    wrapped = np.pi - np.mod(np.pi - arr, 2.0 * np.pi)
    # For an input a hair above π (+2πk), np.mod rounds its tiny negative argument up to exactly 2π,
    # which would give -π: fold that back onto the closed end.
    if wrapped.ndim == 0:
        w = float(wrapped)
        return np.pi if w == -np.pi else w
    wrapped[wrapped == -np.pi] = np.pi
    return wrapped


def wrap_float(a: float) -> float:
    """:func:`wrap_angle` of one Python float, on floats: numpy's call overhead dwarfs one angle.

    Python's ``%`` on floats is the same operation as ``np.mod`` (fmod, then the divisor's sign).
    """
    wrapped = pi - (pi - a) % _TWO_PI
    return pi if wrapped == -pi else wrapped
