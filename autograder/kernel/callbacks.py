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


def _in_order(name: str, x, u) -> None:
    """Refuse a call of the unicycle's ``name`` with the pose and the control swapped, saying the
    order (the reference's own message would only say that x has the wrong shape)."""
    try:
        swapped = np.shape(x) == (2,) and np.shape(u) == (3,)
    except Exception:  # noqa: BLE001 - not array-like: the reference says what is wrong
        return
    if swapped:
        raise TypeError(
            f"{name} is called {name}(x, u): the pose x, shape (3,), first, then the control u, "
            "shape (2,); it was given them the other way round"
        )


@kind("unicycle_f")
def _unicycle_f():
    def f(x, u):
        _in_order("f", x, u)
        return ekf_ref.unicycle_f(x, u)

    return f


@kind("unicycle_F")
def _unicycle_F():
    def F_jac(x, u):
        _in_order("F_jac", x, u)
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


# --- functions to differentiate (checks/finite_difference.py: forward_jacobian, fd_jacobian) ------------


@kind("fd_test_fun")
def _fd_test_fun(a, b, c):
    """A smooth R³ → R² function with coefficient vectors a, b, c (chapter 5's random trials)."""
    a, b, c = (np.asarray(v, dtype=float) for v in (a, b, c))

    def fun(x):
        return np.array([a @ np.sin(x) + x[0] * x[1], np.cos(b @ x) + c @ x])

    return fun


@kind("fd_wide_fun")
def _fd_wide_fun():
    """R² → R³, a shape unlike the lesson's 2 × 3."""

    def fun(x):
        return np.array([x[0] * x[1], np.sin(x[0]), x[1] ** 2])

    return fun


@kind("fd_smooth_fun")
def _fd_smooth_fun(A, B, c, d):
    """f(x) = A sin(x) + B (x ∘ x) + c exp(d·x), R^n → R^m (chapter 8's random functions)."""
    A, B, c, d = (np.asarray(v, dtype=float) for v in (A, B, c, d))

    def fun(x):
        x = np.asarray(x, dtype=float)
        return A @ np.sin(x) + B @ (x * x) + c * np.exp(d @ x)

    return fun


# --- learner_tests: the Jacobians a learner's test_jacobian is run on (chapter 8) --------------------------
# Each wrong one is a right Jacobian (``jacobian``, itself a built callback) spoiled by one classic slip;
# the judge names them, the kernel builds them, and the learner's test says pass or fail.


def _spoiled(jacobian, edit):
    """``jacobian`` with its output edited by ``edit(J, s)`` (on a float copy)."""

    def H_jac(s):
        return edit(np.array(jacobian(s), dtype=float), np.asarray(s, dtype=float))

    return H_jac


def _entry(entry) -> tuple:
    return tuple(int(i) for i in entry)


@kind("jacobian_flipped")
def _jacobian_flipped(jacobian, entry):
    """One entry with its sign flipped."""
    e = _entry(entry)

    def edit(J, s):
        J[e] = -J[e]
        return J

    return _spoiled(jacobian, edit)


@kind("jacobian_scaled")
def _jacobian_scaled(jacobian, entry, factor, point=None):
    """One entry times ``factor``; with ``point``, only there (right everywhere else)."""
    e, at = _entry(entry), None if point is None else np.asarray(point, dtype=float)

    def edit(J, s):
        if at is None or np.allclose(s, at, rtol=0, atol=1e-12):
            J[e] *= factor
        return J

    return _spoiled(jacobian, edit)


@kind("bearing_row_times_r")
def _bearing_row_times_r(jacobian, landmark):
    """The bearing row's position entries dy/r instead of dy/r² (a dropped 1/r)."""
    lm = np.asarray(landmark, dtype=float)

    def edit(J, s):
        J[1, :2] *= float(np.hypot(*(lm - s[:2])))
        return J

    return _spoiled(jacobian, edit)


@kind("heading_column_over_v")
def _heading_column_over_v(jacobian, v):
    """−sin θ instead of −v sin θ in the heading column of a motion Jacobian."""

    def edit(J, s):
        J[:2, 2] /= v
        return J

    return _spoiled(jacobian, edit)


@kind("jacobian_transposed")
def _jacobian_transposed(jacobian):
    def H_jac(s):
        return np.asarray(jacobian(s)).T

    return H_jac


@kind("jacobian_shifted")
def _jacobian_shifted(jacobian, offset):
    """Evaluated at s + offset instead of s."""
    d = np.asarray(offset, dtype=float)

    def H_jac(s):
        return jacobian(np.asarray(s, dtype=float) + d)

    return H_jac


@kind("jacobian_leading_axis")
def _jacobian_leading_axis(jacobian):
    """With an extra leading axis, (1, m, n)."""

    def H_jac(s):
        return np.asarray(jacobian(s))[None]

    return H_jac


@kind("jacobian_flat")
def _jacobian_flat(jacobian):
    """A one-row Jacobian as a flat (n,) vector."""

    def H_jac(s):
        return np.asarray(jacobian(s))[0]

    return H_jac


@kind("constant_matrix")
def _constant_matrix(matrix):
    """The same matrix everywhere (all zeros, the identity)."""
    M = np.asarray(matrix, dtype=float)

    def H_jac(s):
        return M.copy()

    return H_jac
