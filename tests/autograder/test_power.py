"""The power analysis of the statistical checks (``autograder/checks/POWER.md``): a right filter does
not fail, and each mistake is caught at least as often as by the checks before issue 11, whose rates
were measured on main's code with ``bench/catch_rates.py --code`` at the same seeds (the independent
source: the old checks, not these). The rate runs are slow; the tests that the served (batched)
variants are the learner variants they stand for are not."""

from __future__ import annotations

import learner_variants as V
import numpy as np
import power
import pytest

import ekf_ref
from autograder.checks import consistency, harness
from autograder.checks.common import CheckFailed
from autograder.checks.transport import Fn, LocalLearner


def _step(fn) -> Fn:
    """A plain ekf_step as the step check calls a learner's (in this process, over the kit's wire)."""
    return Fn(LocalLearner({"ekf_step": fn}), "ekf_step")


CHECKS = power.checks(consistency, harness, V)
#: Seeds of the catch-rate tests (issue 11: at least 200).
SEEDS = range(200)
#: The other named mistakes, caught at stage 1 for certain: fewer seeds (each costs a full check).
NAMED_SEEDS = range(200, 220)

#: Catch rates of main's checks (before issue 11) over SEEDS, measured by ``bench/catch_rates.py
#: --code <git archive main>`` (POWER.md, section 3), for the variants these checks do not catch at
#: every seed; every other variant is held to 1.0 here, which is at least main's rate, whatever it was.
MAIN_RATES = {"kf": {"Q_x2": 0.585, "Q_half": 0.935}}

#: Over all of SEEDS: chapter 1's Q or R wrong by 2× either way (a statistical verdict, the same
#: test as before issue 11), and the chapter-6 variants whose stage-1 pass could lose power (their
#: mistake may not show on the first runs). Chapter 6's Q or R off by 2× is named at stage 1 for
#: certain, at every seed: it is among the named mistakes below.
AT_200 = [("kf", bug) for bug in ("Q_x2", "Q_half", "R_x2", "R_half")] + [
    ("step", "no_wrap"),
    ("localizer", "no_wrap"),
]


def _rate(check, bug, seeds):
    rate, crashed = power.catch_rate(CHECKS[check][1], bug, seeds, CheckFailed)
    assert crashed == 0, f"{check} crashed on {bug} at {crashed} seeds"
    return rate


@pytest.mark.slow
@pytest.mark.power
@pytest.mark.parametrize("check", ["kf", "step", "localizer"])
def test_a_right_filter_fails_at_no_seed(check):
    right = [b for b in CHECKS[check][0] if b is None or b in V.LOCALIZER_ALTERNATIVES]
    for bug in right:
        assert _rate(check, bug, SEEDS) == 0.0, bug


@pytest.mark.slow
@pytest.mark.power
@pytest.mark.parametrize(("check", "bug"), AT_200)
def test_q_or_r_off_by_two_and_the_unwrapped_bearing_are_caught_as_often_as_before(check, bug, capsys):
    before = MAIN_RATES.get(check, {}).get(bug)
    assert _rate(check, bug, SEEDS) >= (1.0 if before is None else before)


@pytest.mark.slow
@pytest.mark.power
@pytest.mark.parametrize(
    ("check", "bug"),
    [
        (check, bug)
        for check in ("kf", "step", "localizer")
        for bug in CHECKS[check][0]
        if bug is not None and bug not in V.LOCALIZER_ALTERNATIVES and (check, bug) not in AT_200
    ],
)
def test_every_named_mistake_is_caught_at_every_seed(check, bug):
    # caught at every seed: at least as often as by any earlier check, whatever its rate
    assert _rate(check, bug, NAMED_SEEDS) == 1.0


# --- the served variants are the learner variants ---------------------------------------------------------


@pytest.mark.parametrize("bug", [None, "no_wrap", "Q_half", "wrong_landmark", "joint_update", "nis_half"])
def test_the_served_localizer_returns_what_the_one_run_localizer_does(bug):
    batch = harness.subset(consistency.localizer_runs(3), range(4))
    served, one = V.served_localizer(batch, bug), V.localizer(bug)
    for i in range(4):
        run = harness.single_run(batch, i, hide_truth=True)
        for a, b in zip(served(run), one(run), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize("bug", [None, "none_keeps_prior", "R_default", "H_sign", "Q_half"])
def test_the_served_step_returns_what_the_one_run_step_does(bug):
    batch = harness.subset(consistency.step_runs(4), range(3))
    assert (~batch.visible.any(-1)).any()  # the blind ticks are part of what is compared
    served = harness.run_learner_step(_step(V.served_step(batch, bug)), batch)
    one = harness.run_learner_step(_step(V.step(bug)), batch)
    for a, b in zip(served, one, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


# --- stage 1 takes algebraically equal forms of the EKF as exact -------------------------------------------


def _right_step(form):
    def ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        F = F_jac(x, u)
        x_pred, P_pred = f(x, u), F @ P @ F.T + Q
        if z is None:
            return x_pred, P_pred, None, None
        y = z - h(x_pred)
        y[1] = ekf_ref.wrap_angle(y[1])
        H = H_jac(x_pred)
        S = H @ P_pred @ H.T + R
        K = P_pred @ H.T @ np.linalg.inv(S)
        P_new = (np.eye(3) - K @ H) @ P_pred if form == "short" else P_pred - K @ S @ K.T
        return x_pred + K @ y, 0.5 * (P_new + P_new.T), y, S

    return ekf_step


@pytest.mark.parametrize("form", ["short", "K_S_Kt"])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_right_step_in_another_algebraic_form_passes_tick_for_tick(form, seed, capsys):
    # POWER.md: a right filter's verdict does not depend on the noise, whatever form of the update
    # (inv instead of solve, (I − K H) P⁻ or P⁻ − K S Kᵀ instead of the Joseph form) it is written in
    consistency.check_ekf_step_consistency(_right_step(form), seed=seed, show=False)
    assert "reproduces the reference EKF tick for tick" in capsys.readouterr().out
