"""Check of chapter 8's ``test_jacobian(H_jac, h, x)``, a unit test the learner writes: it must return
quietly for a right Jacobian and raise for each wrong one.

The test is run on the lesson's range-bearing Jacobian, two random poses, a range-only sensor (a
1 × 3 row, which a flat vector imitates) and two unicycle poses, each right and then spoiled by a
classic slip: a sign, a dropped factor, a transpose, a 2 % error, the wrong point, an extra axis. A
test that passes a wrong Jacobian, fails a right one, or reports by returning False is named as such.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .common import VISIBLE_SEED, CheckFailed, failure, not_implemented, quiet, refuse_tampering
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()


class _JacobianCase(NamedTuple):
    what: str
    h: Callable
    x: np.ndarray
    right: Callable
    wrong: tuple  # ((description, H_jac), ...)


def _with(fn, edit):
    """A Jacobian function whose output is edited by ``edit(J, x)`` (on a copy)."""

    def wrong(x):
        return edit(np.array(fn(x), dtype=float), np.asarray(x, dtype=float))

    return wrong


def _flip(i, j):
    def edit(J, x):
        J[i, j] = -J[i, j]
        return J

    return edit


def _scale_entry(i, j, factor):
    def edit(J, x):
        J[i, j] *= factor
        return J

    return edit


def _wrong_at(point, fn, edit):
    """A Jacobian function that is right everywhere except at ``point``, where ``edit`` spoils it: a
    test that checks some other point of its own choosing cannot see it."""

    def wrong(s):
        J = np.array(fn(s), dtype=float)
        return edit(J, point) if np.allclose(np.asarray(s, dtype=float), point, rtol=0, atol=1e-12) else J

    return wrong


def _range_bearing_case(x, L) -> _JacobianCase:
    def h(s):
        return ekf_ref.range_bearing_h(s, L)

    def H(s):
        return ekf_ref.range_bearing_H(s, L)

    def dy_over_r(J, s):
        J[1, :2] *= float(np.hypot(*(L - s[:2])))  # dy/r instead of dy/r²: a dropped 1/r
        return J

    return _JacobianCase(
        f"range_bearing_H at pose {np.round(x, 3).tolist()}, landmark {np.round(L, 3).tolist()}",
        h,
        x,
        H,
        (
            ("∂φ/∂x with its sign flipped", _with(H, _flip(1, 0))),
            ("the bearing row missing a factor 1/r (dy/r instead of dy/r²)", _with(H, dy_over_r)),
            ("∂r/∂y off by 2 %", _with(H, _scale_entry(0, 1, 0.98))),
            (
                "∂r/∂x wrong at the pose x only: test at the x you are given, not a point of your own",
                _wrong_at(x, H, _scale_entry(0, 0, 0.9)),
            ),
            ("transposed (3 × 2 instead of 2 × 3)", lambda s: H(s).T),
            ("evaluated 0.5 m away from x", lambda s: H(np.asarray(s, dtype=float) + [0.5, 0.0, 0.0])),
            ("all zeros", lambda s: np.zeros((2, 3))),
            ("with an extra leading axis, (1, 2, 3): np.allclose broadcasts it away", lambda s: H(s)[None]),
        ),
    )


def _range_only_case(x, L) -> _JacobianCase:
    """A one-output sensor: its Jacobian is a 1 × 3 row, which a flat (3,) vector imitates."""

    def h(s):
        return ekf_ref.range_bearing_h(s, L)[:1]

    def H(s):
        return ekf_ref.range_bearing_H(s, L)[:1]

    return _JacobianCase(
        f"the range-only Jacobian (1 × 3) at pose {np.round(x, 3).tolist()}, landmark {np.round(L, 3).tolist()}",
        h,
        x,
        H,
        (("a flat (3,) vector instead of a 1 × 3 row: np.allclose broadcasts it away", lambda s: H(s)[0]),),
    )


def _unicycle_case(x, u) -> _JacobianCase:
    def f(s):
        return ekf_ref.unicycle_f(s, u)

    def F(s):
        return ekf_ref.unicycle_F(s, u)

    def dropped_v(J, s):
        J[:2, 2] /= u[0]  # -sin θ instead of -v sin θ
        return J

    return _JacobianCase(
        f"unicycle_F at pose {np.round(x, 3).tolist()}, u = {np.round(u, 3).tolist()}",
        f,
        x,
        F,
        (
            ("transposed (same 3 × 3 shape, so a shape check cannot see it)", lambda s: F(s).T),
            ("missing the factor v (−sin θ instead of −v sin θ)", _with(F, dropped_v)),
            ("∂y'/∂θ with its sign flipped", _with(F, _flip(1, 2))),
            ("the identity (the heading terms forgotten)", lambda s: np.eye(3)),
        ),
    )


def jacobian_test_cases(rng: np.random.Generator) -> list[_JacobianCase]:
    """Models with a right Jacobian and several wrong ones, each a classic slip: the lesson's
    range-bearing pose, two random ones, and two unicycle poses."""
    cases = [_range_bearing_case(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0]))]
    for _ in range(2):
        x = np.array([*rng.uniform(-4, 4, 2), rng.uniform(-np.pi, np.pi)])
        # The landmark well to the side, so the bearing stays away from the ±π seam.
        ang = x[2] + rng.uniform(-1.5, 1.5)
        cases.append(
            _range_bearing_case(x, x[:2] + rng.uniform(2.0, 8.0) * np.array([np.cos(ang), np.sin(ang)]))
        )
    cases.append(_range_only_case(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0])))
    cases.append(_unicycle_case(np.array([1.0, -2.0, 2.0]), np.array([0.7, 0.1])))
    x = np.array([*rng.uniform(-4, 4, 2), rng.uniform(-3, 3)])
    cases.append(_unicycle_case(x, np.array([rng.uniform(0.3, 1.5), rng.uniform(-0.5, 0.5)])))
    return cases


def _run_learner_test(candidate, name, H_jac, h, x):
    """'pass', 'false' (returned False) or the exception the learner's test raised."""
    try:
        with quiet():
            out = candidate(H_jac, h, x.copy())
    except NotImplementedError:
        raise not_implemented(name) from None
    except SystemExit as exc:
        raise CheckFailed(
            f"{name} called sys.exit({exc.code if exc.code is not None else ''}): a test fails by raising "
            "(assert ...), never by ending the program"
        ) from None
    except Exception as exc:  # noqa: BLE001 - a failing test is what we are looking for
        out = exc
    refuse_tampering(name)
    if isinstance(out, Exception):
        return out
    return "false" if out is False else "pass"


def check_jacobian_test(candidate: Callable, *, seed: int | None = None, name: str = "test_jacobian") -> None:
    """A learner's unit test ``test_jacobian(H_jac, h, x)``: it must pass right Jacobians and fail wrong ones."""
    seed = VISIBLE_SEED if seed is None else seed
    if not callable(candidate):
        raise CheckFailed(f"{name} is not a function (got {type(candidate).__name__})")
    cases = jacobian_test_cases(np.random.default_rng(seed))
    n_wrong = 0
    for case in cases:
        res = _run_learner_test(candidate, name, case.right, case.h, case.x)
        kind, _, where = case.what.partition(" at ")
        at = f"At {where}." if where else ""
        if res == "false":
            raise failure(
                f"{name} returned False for a correct {kind}: a test reports failure by raising "
                "(assert ...), and success by returning quietly. pytest ignores return values.",
                at,
            )
        if res != "pass":
            raise failure(
                f"{name} fails on a correct Jacobian ({kind}). A central difference agrees with the "
                "true slope to ~1e-9; is your tolerance tighter than that, or is your fd_jacobian (exercise "
                "2) still wrong?",
                at,
                f"It raised {type(res).__name__}: {res}",
            )
        for what, wrong in case.wrong:
            res = _run_learner_test(candidate, name, wrong, case.h, case.x)
            n_wrong += 1
            if res == "false":
                raise failure(
                    f"{name} returned False for {kind} with {what}, instead of raising: a test must fail "
                    "loudly (assert), or nobody will notice. pytest ignores a returned False.",
                    at,
                )
            if res == "pass":
                raise failure(
                    f"{name} passed a wrong Jacobian: {kind} with {what}. A test that cannot fail is a "
                    "defect: compare every entry with a finite difference, with a tolerance that a real mistake "
                    "cannot hide in (1e-6 or so), and check the shape first.",
                    at,
                )
    print(
        f"✓ {name} passes {len(cases)} correct Jacobians and fails all {n_wrong} wrong ones "
        f"(sign flips, a dropped factor, transposes, a 2 % error, the wrong point) (seed {seed})"
    )
