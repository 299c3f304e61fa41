"""Angle wrapping."""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap angle(s) in radians into the half-open interval (-π, π]: ``π - ((π - a) mod 2π)``.

    Works on scalars (returns a float) and arrays (returns an array of the same shape).
    ``wrap_angle(np.pi) == wrap_angle(-np.pi) == wrap_angle(3 * np.pi) == np.pi``; an infinite or
    NaN angle gives NaN, quietly (a warning would be stderr in a notebook).
    """
    arr = np.asarray(a, dtype=float)
    # np.mod lands in [0, 2π); shifting by π maps that onto [-π, π), and the sign flip of both
    # shifts moves the open end so that -π goes to +π.
    with np.errstate(invalid="ignore"):
        wrapped = np.pi - np.mod(np.pi - arr, 2.0 * np.pi)
    # For an input a hair above π (+2πk), np.mod rounds its tiny negative argument up to exactly 2π,
    # which would give -π: fold that back onto the closed end.
    if wrapped.ndim == 0:
        w = float(wrapped)
        return np.pi if w == -np.pi else w
    wrapped[wrapped == -np.pi] = np.pi
    return wrapped
