"""Checks of a learner's choice of noise: chapter 8's ``q_scale`` (a number that makes the
localizer's NIS consistent on :func:`q_tuning_scenario`) and chapter 9's honest ``P0`` for the bad
start (it must cover the start error by 3σ, keep the first innovations plausible and let the filter
converge).

Both answers are data: the kernel only returns the learner's value (the program ``value``). The
scenarios, their truth and every filter run are the judge's own (the reference localizer with the
learner's number or matrix), so nothing of the simulated truth enters the kernel.
"""

from __future__ import annotations

import numpy as np

import ekf_ref
from ekf_ref import estimation_error
from ekf_ref.scenario import DEFAULT_Q_STD

from ..errors import CheckFailed, failure
from ..kernel.calls import quiet
from ..kernel.gate import as_result, type_name
from ..wire import Foreign
from .common import NisSummary, first_not_spd, nis_summary
from .harness import trap_scenario
from .kit import check
from .transport import Fn

# --- Q tuning by NIS (chapter 8) ----------------------------------------------------------------------

#: The tuning scenario: the chapter 6 loop, whose true process noise is QTUNE_TRUE_FACTOR times the
#: nominal standard deviations (ekf_ref.scenario.DEFAULT_Q_STD) the filter was designed with.
QTUNE_SEED = 8
QTUNE_RUNS = 8
QTUNE_TRUE_FACTOR = 2.0
#: Q given to the filter is q_scale times this nominal matrix.
NOMINAL_Q = np.diag(np.asarray(DEFAULT_Q_STD) ** 2)
NIS_DOF = 2


def q_tuning_scenario() -> ekf_ref.Scenario:
    """The graded scenario: QTUNE_RUNS runs of the chapter 6 loop with QTUNE_TRUE_FACTOR × the nominal noise."""
    return ekf_ref.simulate(
        seed=QTUNE_SEED, runs=QTUNE_RUNS, q_std=QTUNE_TRUE_FACTOR * np.asarray(DEFAULT_Q_STD)
    )


def tuned_nis(q_scale: float, scenario: ekf_ref.Scenario | None = None) -> NisSummary:
    """Run the localizer with Q = q_scale × NOMINAL_Q on the tuning scenario and summarize its NIS."""
    scn = q_tuning_scenario() if scenario is None else scenario
    return nis_summary(ekf_ref.run_localizer(scn, Q=q_scale * NOMINAL_Q).nis)


def _as_positive_number(value, name: str) -> float:
    if value is None:
        raise CheckFailed(
            f"{name} is not implemented yet: assign it a number, e.g. {name} = 2.0 (it is still None)"
        )
    if isinstance(value, (bool, np.bool_)):
        raise CheckFailed(f"{name} is {value}, a bool: it must be a number")
    if isinstance(value, (str, bytes)):
        raise CheckFailed(f"{name} is the text {value!r}: it must be a number, without quotes")
    if isinstance(value, Foreign):  # an object the kernel could only describe
        raise CheckFailed(f"{name} is a {value.type_name}, not a number")
    try:
        arr = np.asarray(value, dtype=float)
    except OverflowError:
        raise CheckFailed(
            f"{name} = {value!r:.40} is too large for a float: a sensible scale is near 1"
        ) from None
    except (TypeError, ValueError):
        raise CheckFailed(f"{name} is a {type_name(value)}, not a number") from None
    if arr.size != 1:
        raise CheckFailed(f"{name} must be one number that scales the whole Q, got shape {arr.shape}")
    v = float(arr.ravel()[0])
    if not np.isfinite(v) or v <= 0:
        raise CheckFailed(f"{name} = {v}: a covariance scale must be a finite number > 0")
    return v


@check("check_q_scale", ("q_scale",))
def check_q_scale(learner, seed: int, names=("q_scale",)) -> str:
    """The learner's ``q_scale``: the localizer with ``q_scale × NOMINAL_Q`` must have a consistent NIS."""
    name = names[0]
    s = _as_positive_number(Fn(learner, name).value(), name)
    out = tuned_nis(s)
    band = f"[{out.low:.3f}, {out.high:.3f}]"
    said = (
        f"with Q = {s:g} × nominal, the NIS averages {out.average:.3f} over {out.count} sightings "
        f"({QTUNE_RUNS} runs), and the 95 % band for that many is {band} around the expected {NIS_DOF}"
    )
    if out.verdict == "over-confident":
        raise failure(
            f"{name} = {s:g}: the innovations are larger than the filter expects: it is over-confident, "
            f"its Q is smaller than the real process noise. Increase {name}.",
            f"Measured: {said}.",
        )
    if out.verdict == "under-confident":
        raise failure(
            f"{name} = {s:g}: the innovations are smaller than the filter expects: it is under-confident. "
            f"A little extra Q is humility, this much throws information away. Decrease {name}.",
            f"Measured: {said}.",
        )
    return f"✓ {name}: {said}: consistent"


# --- an honest P0 (chapter 9) -------------------------------------------------------------------------

#: What the installer promises about the hand-placed start (the nominal start is the filter's x0).
INSTALL_POS_BOUND = 3.0
INSTALL_HEADING_BOUND = np.deg2rad(90.0)
#: Every start error must be within this many of P0's standard deviations (the 3σ rule).
INIT_SIGMAS = 3.0
#: The widest honest σ_θ: half a turn already says "any heading at all" (a uniform heading has σ = 104°).
HEADING_STD_MAX = np.pi
#: Average NIS of the first EARLY_STEPS steps must stay below EARLY_NIS_LIMIT: an honest P0 gives
#: ~3.5 there (the first updates still linearize at a poor estimate), the confident P0 ~310 and a
#: P0 of 30 m ~26.
EARLY_STEPS = 10
EARLY_NIS_LIMIT = 6.0
#: After CONVERGED_STEP the mean position error must be below CONVERGED_ERROR (honest: ~0.08 m).
CONVERGED_STEP = 20
CONVERGED_ERROR = 0.3


def _as_covariance(value, name) -> np.ndarray:
    if value is None:
        raise CheckFailed(
            f"{name} is not implemented yet: assign it a 3 × 3 covariance matrix (it is still None)"
        )
    P0 = as_result(value, (3, 3), name, "matrix")
    fault = first_not_spd(P0)
    if fault is not None and fault[1] == "symmetric":
        raise CheckFailed(f"{name} is not symmetric: a covariance equals its transpose")
    if fault is not None:
        raise CheckFailed(
            f"{name} has an eigenvalue {fault[2]:.3g} ≤ 0: it claims no (or negative) uncertainty in some "
            "direction. Use variances (σ², not σ) on the diagonal, all > 0"
        )
    return P0


@check("check_honest_P0", ("P0_honest",))
def check_honest_P0(learner, seed: int, names=("P0_honest",)) -> str:
    """The learner's P0 for the bad-init start: it must cover the start (3σ), keep the first
    innovations plausible and let the filter converge."""
    name = names[0]
    P0 = _as_covariance(Fn(learner, name).value(), name)
    scn = trap_scenario(bad_init=True)
    worst = _covers_the_start(name, P0, scn)
    with quiet():
        run = ekf_ref.run_localizer(scn, P0=P0)
    early = nis_summary(run.nis[:, :EARLY_STEPS])
    if early.average > EARLY_NIS_LIMIT:
        std = np.sqrt(np.diag(P0))
        too_big = std[0] > 3 * INSTALL_POS_BOUND or std[1] > 3 * INSTALL_POS_BOUND
        why = (
            "Your P0 is much larger than the installer's promise: the first update then linearizes h over a "
            "region tens of metres wide, lands in the wrong place and the next ones are over-confident."
            if too_big
            else "The first updates are far more surprised than the filter expects."
        )
        raise failure(
            f"{name}: over the first {EARLY_STEPS} steps the NIS is far above the expected 2. {why}",
            f"It averages {early.average:.3g} over {early.count} sightings (limit {EARLY_NIS_LIMIT:g}).",
        )
    pos_err = np.linalg.norm(run.error[:, CONVERGED_STEP:, :2], axis=-1)
    if not np.all(np.isfinite(pos_err)) or pos_err.mean() > CONVERGED_ERROR:
        raise failure(
            f"{name}: the filter does not settle with this P0",
            f"After step {CONVERGED_STEP} the position error averages {pos_err.mean():.2f} m "
            f"(limit {CONVERGED_ERROR} m).",
        )
    return (
        f"✓ {name}: every start within {INIT_SIGMAS:g} σ (worst {worst:.1f} σ), first {EARLY_STEPS} steps' "
        f"NIS {early.average:.2f}, position error {pos_err.mean():.2f} m after step {CONVERGED_STEP}"
    )


def _covers_the_start(name: str, P0: np.ndarray, scn: ekf_ref.Scenario) -> float:
    """The largest start error in P0's standard deviations; CheckFailed if it is over the 3σ rule or
    σ_θ claims more than half a turn."""
    e0 = estimation_error(scn.truth[:, 0], scn.x0)
    std = np.sqrt(np.diag(P0))
    z_scores = np.abs(e0) / std
    worst = np.unravel_index(np.argmax(z_scores), z_scores.shape)
    if z_scores[worst] > INIT_SIGMAS:
        run_k, comp = worst
        label = ("x", "y", "θ")[comp]
        unit = lambda v: f"{np.degrees(v):.0f}°" if comp == 2 else f"{v:.2f} m"  # noqa: E731
        raise failure(
            f"{name} is too sure of {label}: a start error should be within {INIT_SIGMAS:g} σ, and one run "
            f"starts {z_scores[worst]:.1f} σ off. Make σ_{label} larger (and remember the diagonal holds σ²).",
            f"Run {run_k} starts {unit(abs(e0[worst]))} off in {label}, and your σ_{label} is {unit(std[comp])}; "
            f"the installer allows {INSTALL_POS_BOUND:g} m and {np.degrees(INSTALL_HEADING_BOUND):.0f}°.",
        )
    if std[2] > HEADING_STD_MAX:
        degrees = " — a σ in degrees? P0 holds radians squared" if std[2] > 2 * np.pi else ""
        raise CheckFailed(
            f"{name}: σ_θ = {std[2]:.3g} rad ({np.degrees(std[2]):.0f}°) is more than half a turn: a "
            f"heading cannot be off by more than 180°, so this claims more doubt than knowing nothing"
            f"{degrees}. Cover the installer's {np.degrees(INSTALL_HEADING_BOUND):.0f}° with "
            f"{INIT_SIGMAS:g} σ, and do not overdo it."
        )
    return float(z_scores[worst])
