"""Check of chapter 8's ``test_jacobian(H_jac, h, x)``, a unit test the learner writes: it must return
quietly for a right Jacobian and raise for each wrong one.

The test is run on the lesson's range-bearing Jacobian, two random poses, a range-only sensor (a
1 × 3 row, which a flat vector imitates) and two unicycle poses, each right and then spoiled by a
classic slip: a sign, a dropped factor, a transpose, a 2 % error, the wrong point, an extra axis. A
test that passes a wrong Jacobian, fails a right one, or reports by returning False is named as such.

The Jacobians (right and spoiled) and the models are sent to the kernel as descriptions
(:class:`~autograder.wire.Callback`, built there by :mod:`autograder.kernel.callbacks`); the kernel
only says what the learner's test did with each (returned, returned False, or raised), and the
verdict is drawn here from those outcomes.
"""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np

from ..errors import CheckFailed, failure
from ..kernel.gate import error_text, raised_message
from ..wire import Callback, Outcome
from .kit import check
from .transport import Fn, Replay


class JacobianCase(NamedTuple):
    """A model ``h`` at ``x`` with its ``right`` Jacobian and the ``wrong`` ones, ((description,
    Jacobian), ...), every function a Callback description."""

    what: str
    h: Callback
    x: np.ndarray
    right: Callback
    wrong: tuple


def _at(x, lm) -> str:
    return f"pose {np.round(x, 3).tolist()}, landmark {np.round(lm, 3).tolist()}"


def _range_bearing_case(x, L) -> JacobianCase:
    H = Callback("range_bearing_H", landmark=L)
    return JacobianCase(
        f"range_bearing_H at {_at(x, L)}",
        Callback("range_bearing_h", landmark=L),
        x,
        H,
        (
            ("∂φ/∂x with its sign flipped", Callback("jacobian_flipped", jacobian=H, entry=(1, 0))),
            (
                "the bearing row missing a factor 1/r (dy/r instead of dy/r²)",
                Callback("bearing_row_times_r", jacobian=H, landmark=L),
            ),
            ("∂r/∂y off by 2 %", Callback("jacobian_scaled", jacobian=H, entry=(0, 1), factor=0.98)),
            (
                "∂r/∂x wrong at the pose x only: test at the x you are given, not a point of your own",
                Callback("jacobian_scaled", jacobian=H, entry=(0, 0), factor=0.9, point=x),
            ),
            ("transposed (3 × 2 instead of 2 × 3)", Callback("jacobian_transposed", jacobian=H)),
            (
                "evaluated 0.5 m away from x",
                Callback("jacobian_shifted", jacobian=H, offset=np.array([0.5, 0, 0])),
            ),
            ("all zeros", Callback("constant_matrix", matrix=np.zeros((2, 3)))),
            (
                "an extra leading axis, (1, 2, 3): np.allclose broadcasts it away",
                Callback("jacobian_leading_axis", jacobian=H),
            ),
        ),
    )


def _range_only_case(x, L) -> JacobianCase:
    """A one-output sensor: its Jacobian is a 1 × 3 row, which a flat (3,) vector imitates."""
    H = Callback("range_H", landmark=L)
    flat = Callback("jacobian_flat", jacobian=H)
    return JacobianCase(
        f"the range-only Jacobian (1 × 3) at {_at(x, L)}",
        Callback("range_h", landmark=L),
        x,
        H,
        (("a flat (3,) vector instead of a 1 × 3 row: np.allclose broadcasts it away", flat),),
    )


def _unicycle_case(x, u) -> JacobianCase:
    F = Callback("unicycle_F_at", u=u)
    return JacobianCase(
        f"unicycle_F at pose {np.round(x, 3).tolist()}, u = {np.round(u, 3).tolist()}",
        Callback("unicycle_f_at", u=u),
        x,
        F,
        (
            (
                "transposed (same 3 × 3 shape, so a shape check cannot see it)",
                Callback("jacobian_transposed", jacobian=F),
            ),
            (
                "missing the factor v (−sin θ instead of −v sin θ)",
                Callback("heading_column_over_v", jacobian=F, v=float(u[0])),
            ),
            ("∂y'/∂θ with its sign flipped", Callback("jacobian_flipped", jacobian=F, entry=(1, 2))),
            ("the identity (the heading terms forgotten)", Callback("constant_matrix", matrix=np.eye(3))),
        ),
    )


def jacobian_test_cases(rng: np.random.Generator) -> list[JacobianCase]:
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


def _result(name: str, out: Outcome):
    """What the learner's test did: "pass", "false" (returned False) or what it raised."""
    r = out.raised
    if r is None:
        return "false" if out.value is False else "pass"
    if r.kind == "exit":
        raise CheckFailed(
            f"{name} called sys.exit({r.message}): a test fails by raising (assert ...), never by ending "
            "the program"
        )
    if r.kind != "error":
        raise raised_message(name, out)
    return r  # a failing test is what a wrong Jacobian should get


#: What numpy-style code raises when it is handed a list: ``.shape`` of a list, a list indexed by a
#: pair, a list subtracted from an array's list.
_LIST_AS_ARRAY = re.compile(
    r"'(list|tuple)' object has no attribute|list indices must be integers or slices, not tuple"
    r"|unsupported operand type\(s\) for [-+*/@]+: '(list|tuple)' and '(list|tuple)'"
)


def _list_used_as_array(res) -> str:
    """The words of the error a test raised on a right Jacobian that show array code handed a list
    (empty if it is another error)."""
    m = None if isinstance(res, str) else _LIST_AS_ARRAY.search(res.message)
    return m[0] if m else ""


def _judged(name: str, case: JacobianCase, what: str | None, res) -> None:
    """Raise if the test's result ``res`` on ``case``'s right Jacobian (``what`` None) or on the
    wrong one ``what`` describes is not what a test that can fail gives."""
    kind, _, where = case.what.partition(" at ")
    at = f"At {where}." if where else ""
    if what is None and res == "false":
        raise failure(
            f"{name} returned False for a correct {kind}: a test reports failure by raising "
            "(assert ...), and success by returning quietly. pytest ignores return values.",
            at,
        )
    if what is None and res != "pass" and _list_used_as_array(res):
        raise failure(
            f"{name} fails on a correct Jacobian ({kind}): it uses a list as an array ({_list_used_as_array(res)}). "
            "The Jacobian it is given is an array, so the list is most likely what your fd_jacobian "
            "(exercise 2) returns: test_jacobian needs an array, so wrap it, np.asarray(fd_jacobian(h, x)), "
            "or return an array from fd_jacobian.",
            at,
            f"It raised {error_text(res)}",
        )
    if what is None and res != "pass":
        raise failure(
            f"{name} fails on a correct Jacobian ({kind}). A central difference agrees with the "
            "true slope to ~1e-9; is your tolerance tighter than that, or is your fd_jacobian (exercise "
            "2) still wrong?",
            at,
            f"It raised {error_text(res)}",
        )
    if what is not None and res == "false":
        raise failure(
            f"{name} returned False for {kind} with {what}, instead of raising: a test must fail "
            "loudly (assert), or nobody will notice. pytest ignores a returned False.",
            at,
        )
    if what is not None and res == "pass":
        raise failure(
            f"{name} passed a wrong Jacobian: {kind} with {what}. A test that cannot fail is a "
            "defect: compare every entry with a finite difference, with a tolerance that a real mistake "
            "cannot hide in (1e-6 or so), and check the shape first.",
            at,
        )


@check("check_jacobian_test", ("test_jacobian",))
def check_jacobian_test(learner, seed: int, names=("test_jacobian",)) -> str:
    """A learner's unit test ``test_jacobian(H_jac, h, x)``: it must pass right Jacobians and fail
    wrong ones. All of them go in one request; the outcomes are read in order, the first wrong verdict
    is reported."""
    fn = Fn(learner, names[0], ("H_jac", "h", "x"))
    cases = jacobian_test_cases(np.random.default_rng(seed))
    runs = [(case, what, H) for case in cases for what, H in ((None, case.right), *case.wrong)]
    answers = learner.call("each", [(H, case.h, case.x) for case, _, H in runs], {"fn": fn.part()})
    replay = Replay(answers.outcomes["fn"], fn.part(), answers.stopped)
    for case, what, _ in runs:
        _judged(fn.name, case, what, _result(fn.name, replay()))
    return (
        f"✓ {fn.name} passes {len(cases)} correct Jacobians and fails all {len(runs) - len(cases)} wrong ones "
        f"(sign flips, a dropped factor, transposes, a 2 % error, the wrong point) (seed {seed})"
    )
