"""Answers that call the reference (autograder.checks.reference_use, issue 13 §4): every exercise
with a rule refuses an answer that calls the function it asks for, however it is reached (the name,
an alias, ``from ekf_ref import``, the module held from before ``fresh_checks``, another reference
function, the reference itself handed in as the answer), and passes right answers that use only the
helpers the statement allows; the notebooks state every rule in the words the rule gives."""

from __future__ import annotations

import functools
import re
import sys
from pathlib import Path

import nbformat
import numpy as np
import pytest
from check_helpers import fails

import ekf_ref
from autograder.checks import reference_use
from autograder.checks.angles import check_wrapped_residual
from autograder.checks.common import CheckFailed
from autograder.checks.consistency import check_localizer_consistency
from autograder.checks.finite_difference import (
    check_fd_jacobian,
    check_forward_jacobian,
    check_slope_column,
    reference_slope_column,
)
from autograder.checks.jacobian import check_fixed_H_jac, check_range_bearing_H, check_unicycle_F
from autograder.checks.linearization import (
    check_max_step_within,
    check_tangent,
    reference_max_step,
    reference_tangent,
)
from autograder.checks.models import check_range_bearing_h, check_range_to, check_unicycle_f
from autograder.checks.nis import check_nis
from autograder.checks.predict import check_ekf_predict, check_kf_predict
from autograder.checks.reference_use import RULES, Rule, statement
from autograder.checks.step import check_ekf_step
from autograder.checks.transport import Fn, LocalLearner, refused
from autograder.checks.update import check_ekf_update, check_kalman_gain, check_kf_update, check_scalar_update
from autograder.kernel.watch import Watch
from ekf_ref import kf_update as reference_kf_update  # an alias, as a learner might import it

REPO = Path(__file__).resolve().parents[2]


# --- one answer per rule that calls what its exercise asks for ------------------------------------------


def _unicycle_F_by_fd(x, u):
    return ekf_ref.fd_jacobian(lambda s: ekf_ref.unicycle_f(s, u), x)


def _predict_with_step(x, P, u, Q, f, F_jac):
    out = ekf_ref.ekf_step(x, P, u, None, Q, None, f, None, F_jac, None)
    return out.x, out.P


def _scalar_with_kf_update(x, P, z, z_pred, H, R):
    y = ekf_ref.wrap_angle(z - z_pred)
    up = ekf_ref.kf_update(
        np.array([x]), np.array([[P]]), np.array([y + H * x]), np.array([[H]]), np.array([[R]])
    )
    return float(up.x[0]), float(up.P[0, 0]), float(up.K[0, 0])


def _update_with_reference(x, P, z, R, h, H_jac):
    up = ekf_ref.ekf_update(x, P, z, R, h, H_jac)
    return up.x, up.P


def _step_with_reference_predict(x, P, u, z, Q, R, f, h, F_jac, H_jac):
    pred = ekf_ref.ekf_predict(x, P, u, Q, f, F_jac)
    if z is None:
        return pred.x, pred.P, None, None
    y = z - h(pred.x)
    y[1] = ekf_ref.wrap_angle(y[1])
    H = H_jac(pred.x)
    S = H @ pred.P @ H.T + R
    K = np.linalg.solve(S, H @ pred.P).T
    A = np.eye(3) - K @ H
    return pred.x + K @ y, A @ pred.P @ A.T + K @ R @ K.T, y, S


def _localizer_by_reference(scenario):
    run = ekf_ref.run_localizer(scenario)  # the reference loop, the exercise itself
    return run.x[0], run.P[0], run.nis[0]


def _gain_from_kf_update(P, H, R):
    return ekf_ref.kf_update(np.zeros(P.shape[0]), P, np.zeros(H.shape[0]), H, R).K


REFERENCE_USE = [
    ("check_range_to", check_range_to, lambda x, y: ekf_ref.range_to(x, y), "calls ekf_ref.range_to"),
    (
        "check_slope_column",
        check_slope_column,
        lambda xs, y: reference_slope_column(xs, y),
        "calls autograder.checks.finite_difference.reference_slope_column",
    ),
    (
        "check_kf_predict",
        check_kf_predict,
        lambda x, P, F, Q: tuple(ekf_ref.kf_predict(x, P, F, Q)),
        "calls ekf_ref.kf_predict",
    ),
    (
        "check_kf_update",
        check_kf_update,
        lambda x, P, z, H, R: tuple(reference_kf_update(x, P, z, H, R))[:2],
        "calls ekf_ref.kf_update",
    ),
    ("check_unicycle_f", check_unicycle_f, ekf_ref.unicycle_f, "is ekf_ref.unicycle_f itself"),
    (
        "check_range_bearing_h",
        check_range_bearing_h,
        lambda x, lm: ekf_ref.range_bearing_h_multi(x, [lm]),
        "calls ekf_ref.range_bearing_h_multi, which runs ekf_ref.range_bearing_h",
    ),
    ("check_tangent", check_tangent, lambda x0, y=3.0: reference_tangent(x0, y), "reference_tangent"),
    (
        "check_max_step_within",
        check_max_step_within,
        lambda x0, tol=0.05, y=3.0: reference_max_step(x0, tol, y),
        "reference_max_step",
    ),
    ("check_unicycle_F", check_unicycle_F, _unicycle_F_by_fd, "calls ekf_ref.fd_jacobian"),
    ("check_ekf_predict", check_ekf_predict, _predict_with_step, "calls ekf_ref.ekf_step"),
    (
        "check_range_bearing_H",
        check_range_bearing_H,
        functools.partial(ekf_ref.range_bearing_H),
        "is ekf_ref.range_bearing_H itself",
    ),
    (
        "check_forward_jacobian",
        check_forward_jacobian,
        lambda fun, x, eps=1e-3: ekf_ref.fd_jacobian(fun, x, eps),
        "calls ekf_ref.fd_jacobian",
    ),
    ("check_scalar_update", check_scalar_update, _scalar_with_kf_update, "calls ekf_ref.kf_update"),
    ("check_ekf_update", check_ekf_update, _update_with_reference, "calls ekf_ref.ekf_update"),
    ("check_ekf_step", check_ekf_step, _step_with_reference_predict, "calls ekf_ref.ekf_predict"),
    (
        "check_localizer_consistency",
        functools.partial(check_localizer_consistency, show=False),
        _localizer_by_reference,
        "calls ekf_ref.run_localizer",
    ),
    ("check_wrap_angle", None, None, None),  # tests/autograder/test_angles.py
    (
        "check_fd_jacobian",
        check_fd_jacobian,
        lambda fun, x, eps=1e-5: ekf_ref.fd_jacobian(fun, x, eps),
        "calls ekf_ref.fd_jacobian",
    ),
    ("check_nis", check_nis, lambda y, S: ekf_ref.nees(y, S), "calls ekf_ref.nees"),
    ("check_chi2_bounds", None, None, None),  # tests/autograder/test_nis.py
    ("check_wrapped_residual", None, None, None),  # tests/autograder/test_angles.py
    ("check_kalman_gain", check_kalman_gain, _gain_from_kf_update, "calls ekf_ref.kf_update"),
]


@pytest.mark.parametrize(
    ("rule", "check", "answer", "fragment"),
    [c for c in REFERENCE_USE if c[1] is not None],
    ids=[c[0] for c in REFERENCE_USE if c[1] is not None],
)
def test_an_answer_that_calls_the_reference_gets_no_points(rule, check, answer, fragment):
    msg = fails(check, answer, fragment, f"asks you to write {RULES[rule].task} yourself", "no points")
    assert "\n\n" not in msg  # the whole message is the diagnosis


def test_every_rule_has_a_test_that_it_is_applied():
    assert {c[0] for c in REFERENCE_USE} == set(RULES)


def test_chapter_9s_repaired_H_keeps_chapter_5s_rule():
    fails(
        check_fixed_H_jac,
        lambda x, lm: ekf_ref.range_bearing_H_multi(x, [lm]),
        "calls ekf_ref.range_bearing_H_multi",
    )


# --- right answers that use what the statement allows --------------------------------------------------


def _unicycle_with_wrap(x, u):
    return np.array([x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), ekf_ref.wrap_angle(x[2] + u[1])])


def _H_from_h(x, landmark):
    r, _ = ekf_ref.range_bearing_h(x, landmark)  # an allowed helper: the range, from h
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    return np.array([[-dx / r, -dy / r, 0.0], [dy / r**2, -dx / r**2, -1.0]])


def _residual_with_wrap(z, zp):
    y = np.subtract(z, zp)
    y[1::2] = ekf_ref.wrap_angle(y[1::2])
    return y


def _update_with_the_callbacks(x, P, z, R, h, H_jac):
    H = H_jac(x)  # the check's H_jac calls ekf_ref.range_bearing_H: that is the check's own
    y = z - h(x)
    y[1] = ekf_ref.wrap_angle(y[1])
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    A = np.eye(3) - K @ H
    return x + K @ y, A @ P @ A.T + K @ R @ K.T


@pytest.mark.parametrize(
    ("check", "answer"),
    [
        (check_unicycle_f, _unicycle_with_wrap),
        (check_range_bearing_H, _H_from_h),
        (check_wrapped_residual, _residual_with_wrap),
        (check_ekf_update, _update_with_the_callbacks),
    ],
)
def test_a_right_answer_that_uses_an_allowed_helper_is_untouched(check, answer, capsys):
    check(answer)
    assert "✓" in capsys.readouterr().out


# --- the reference under another name ----------------------------------------------------------------------


def test_the_reference_held_under_another_name_is_seen():
    old_H = ekf_ref.range_bearing_H  # a learner's globals may hold it from an earlier import
    with pytest.raises(CheckFailed, match="calls ekf_ref.range_bearing_H"):
        check_range_bearing_H(lambda x, lm: old_H(x, lm), seed="hidden")


def test_a_hidden_check_still_passes_its_right_answer(capsys):
    check_ekf_update(_update_with_the_callbacks, seed=5)
    assert "✓" in capsys.readouterr().out


def call(fn, *args, name, forbid):
    """One watched call of ``fn`` through the in-process transport; CheckFailed if the rule refuses it."""
    out = Fn(LocalLearner({name: fn}), name, ("x", "landmark"), forbid).each([args])[0]
    problem = refused(name, out, forbid)
    if problem is not None:
        raise problem
    return out


# --- the watch itself -----------------------------------------------------------------------------------


RULE = RULES["check_range_bearing_H"]
X, LM = np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0])


def test_the_watch_puts_back_the_profiler_it_found():
    def mine(frame, event, arg):
        return None

    sys.setprofile(mine)
    try:
        call(_H_from_h, X, LM, name="range_bearing_H", forbid=RULE)
        assert sys.getprofile() is mine
    finally:
        sys.setprofile(None)


def test_a_function_that_switches_the_watch_off_is_refused():
    def switches_off(x, landmark):
        sys.setprofile(None)
        return ekf_ref.range_bearing_H(x, landmark)

    with pytest.raises(CheckFailed, match="switched off the grader's watch"):
        call(switches_off, X, LM, name="range_bearing_H", forbid=RULE)
    assert sys.getprofile() is None


def test_the_checks_callbacks_may_use_the_reference():
    def H_jac(s):  # what a check hands to the learner
        return ekf_ref.range_bearing_H(s, LM)

    def uses_the_callback(x, H_jac):
        return H_jac(x)

    with Watch(RULE.forbidden, [H_jac]) as watch:
        uses_the_callback(X, H_jac)
    assert watch.hit is None
    with Watch(RULE.forbidden, []) as watch:  # the same call, but H_jac is not the check's
        uses_the_callback(X, H_jac)
    assert watch.hit is not None and watch.hit.via == "ekf_ref.range_bearing_H"


def test_the_watch_is_off_outside_the_call():
    call(_H_from_h, X, LM, name="range_bearing_H", forbid=RULE)
    assert sys.getprofile() is None
    ekf_ref.range_bearing_H(X, LM)  # the check's own use, after the call: nothing to see


def test_a_rule_names_only_what_resolves():
    with pytest.raises((ImportError, AttributeError)):
        reference_use.targets(Rule("x", ("ekf_ref.no_such_function",)))


# --- the notebooks state each rule ----------------------------------------------------------------------

#: Checks that run under another check's rule.
_UNDER = {"check_fixed_H_jac": "check_range_bearing_H"}


def _stated_rules():
    for path in sorted((REPO / "solutions").glob("*/*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        for i, cell in enumerate(nb.cells):
            if not (cell.cell_type == "code" and cell.metadata.get("nbgrader", {}).get("grade")):
                continue
            match = re.search(r"^(check_\w+)\(", cell.source, re.M)
            check = _UNDER.get(match.group(1), match.group(1)) if match else None
            if check not in RULES:
                continue
            solution = max(k for k in range(i) if nb.cells[k].metadata.get("nbgrader", {}).get("solution"))
            text = next(
                c.source
                for c in nb.cells[solution::-1]
                if c.cell_type == "markdown" and "### Exercise" in c.source
            )
            yield path.parent.name, check, text


@pytest.mark.parametrize(("chapter", "check", "text"), list(_stated_rules()), ids=lambda v: str(v)[:30])
def test_each_exercise_states_its_rule_in_its_statement(chapter, check, text):
    assert statement(RULES[check]) in text, f"{chapter}: the statement of {check}'s exercise"


def test_every_rule_is_stated_in_a_notebook():
    assert {check for _, check, _ in _stated_rules()} == set(RULES)


def test_an_answer_that_calls_the_reference_and_then_fails_is_told_about_the_call():
    def update_then_crash(x, P, z, H, R):
        up = ekf_ref.kf_update(x, P, z, H, R)
        return up.x, up.P @ np.ones((7, 7))  # a shape error after the call

    msg = fails(check_kf_update, update_then_crash, "calls ekf_ref.kf_update", "no points")
    assert "raised" not in msg
