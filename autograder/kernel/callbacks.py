"""The functions a check hands to a learner's function (``f``, ``F_jac``, ``h``, ``H_jac``, a function to
differentiate, a Jacobian to test), built from a :class:`~autograder.wire.Callback` description.

A check describes each callback as data (``Callback("range_bearing_h", landmark=lm)``); the kernel
builds it here from its own ``ekf_ref`` (a learner who patches ``ekf_ref`` only changes what their
own function returns, which the judge compares with the truth it computed itself), and the judge
builds the same description for its own computations (a mistake's answer, the expected value).
A built function keeps its description (``fn.description``), so it can be sent again.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

import ekf_ref

from ..wire import Callback

#: kind -> maker(**params) -> function
KINDS: dict[str, Callable] = {}


def kind(name: str):
    def register(maker):
        KINDS[name] = maker
        return maker

    return register


def build(description, params: dict | None = None):
    """The function a :class:`Callback` (or a ``kind`` and its decoded ``params``) describes."""
    if isinstance(description, Callback):
        kind_name = description.kind
        params = {k: build(v) if isinstance(v, Callback) else v for k, v in description.params.items()}
    else:
        kind_name = description
    if kind_name.startswith("tuple:"):
        return _named_tuple(kind_name[len("tuple:") :], params or {})
    try:
        maker = KINDS[kind_name]
    except KeyError:
        raise ValueError(f"unknown callback kind {kind_name!r}") from None
    fn = maker(**(params or {}))
    try:
        fn.description = description if isinstance(description, Callback) else Callback(kind_name, **params)
    except AttributeError:  # a builtin function: nothing to keep
        pass
    return fn


def _named_tuple(name: str, fields: dict):
    """The named tuples a request may hold (the judge's own data): the scenario of a localizer."""
    if name == "Scenario":
        return ekf_ref.Scenario(**{k: np.asarray(v) if isinstance(v, list) else v for k, v in fields.items()})
    raise ValueError(f"a request holds a named tuple {name!r} the kernel does not build")


# --- the lesson's models ---------------------------------------------------------------------------------


@kind("unicycle_f")
def _unicycle_f():
    def f(x, u):
        return ekf_ref.unicycle_f(x, u)

    return f


@kind("unicycle_F")
def _unicycle_F():
    def F_jac(x, u):
        return ekf_ref.unicycle_F(x, u)

    return F_jac


@kind("range_bearing_h")
def _range_bearing_h(landmark):
    lm = np.asarray(landmark, dtype=float)

    def h(s):
        return ekf_ref.range_bearing_h(s, lm)

    return h


@kind("range_bearing_H")
def _range_bearing_H(landmark):
    lm = np.asarray(landmark, dtype=float)

    def H_jac(s):
        return ekf_ref.range_bearing_H(s, lm)

    return H_jac


@kind("range_h")
def _range_h(landmark):
    """The range alone, a one-output sensor."""
    lm = np.asarray(landmark, dtype=float)

    def h(s):
        return ekf_ref.range_bearing_h(s, lm)[:1]

    return h


@kind("range_H")
def _range_H(landmark):
    lm = np.asarray(landmark, dtype=float)

    def H_jac(s):
        return ekf_ref.range_bearing_H(s, lm)[:1]

    return H_jac


@kind("unicycle_f_at")
def _unicycle_f_at(u):
    """The unicycle at a fixed control: a function of the state alone."""
    u = np.asarray(u, dtype=float)

    def f(s):
        return ekf_ref.unicycle_f(s, u)

    return f


@kind("unicycle_F_at")
def _unicycle_F_at(u):
    u = np.asarray(u, dtype=float)

    def F_jac(s):
        return ekf_ref.unicycle_F(s, u)

    return F_jac


# --- made-up models, so that an answer that hard-codes the lesson's is seen -------------------------------


@kind("smooth_f")
def _smooth_f(a, b):
    """A nonlinear 3-state motion model with coefficients a, b."""

    def f(x, u):
        return np.array(
            [x[0] + a * np.sin(x[1]) * u[0], x[1] + b * x[0] * x[2] * u[0], x[2] + u[1] * np.cos(x[0])]
        )

    return f


@kind("smooth_F")
def _smooth_F(a, b):
    def F_jac(x, u):
        return np.array(
            [
                [1.0, a * np.cos(x[1]) * u[0], 0.0],
                [b * x[2] * u[0], 1.0, b * x[0] * u[0]],
                [-u[1] * np.sin(x[0]), 0.0, 1.0],
            ]
        )

    return F_jac


@kind("linear_f")
def _linear_f(F):
    F = np.asarray(F, dtype=float)

    def f(x, u):
        return F @ x

    return f


@kind("linear_F")
def _linear_F(F):
    F = np.asarray(F, dtype=float)

    def F_jac(x, u):
        return F

    return F_jac


@kind("generic_h")
def _generic_h():
    """A smooth measurement of a 3-state with no angle in it."""

    def h(s):
        return np.array([s[0] ** 2 + s[1], np.sin(s[2]) + s[0] * s[1]])

    return h


@kind("generic_H")
def _generic_H():
    def H_jac(s):
        return np.array([[2 * s[0], 1.0, 0.0], [s[1], s[0], np.cos(s[2])]])

    return H_jac
