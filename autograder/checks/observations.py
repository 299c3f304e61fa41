"""Checks of a learner's conclusions about runs of the filter, against facts recomputed from the
same runs: what chapter 6's falsify sequence shows (a dict of observations), and which of chapter
9's four case files has which trap (a dict of labels).

A wrong observation is named with the question it answers; a wrong label with the fact of the case
file that rules it out (its Jacobians agree with finite differences, its residual wraps, it starts
inside its own P0, it sees several landmarks). Labels forgive spelling ("angle-wrap bug", "Trap #3").
"""

from __future__ import annotations

import functools
import re
import unicodedata
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref import estimation_error, nees
from ekf_ref.consistency import CONSISTENT, chi2_ppf
from ekf_ref.filters import range_bearing_residual
from ekf_ref.models import range_bearing_H, range_bearing_h, unicycle_F, unicycle_f

from ..errors import CheckFailed
from .harness import OBS_P0_STD
from .kit import check
from .transport import Fn

# --- the falsify sequence (chapter 6) -----------------------------------------------------------------

#: The exercise-C protocol: the four configurations of the falsify sequence are run with these.
FALSIFY_SEED = 0
FALSIFY_RUNS = 200
#: Steps at the start of a bad-init run over which its verdict is taken.
FALSIFY_WINDOW = 20
#: A run has converged once the median position error is below this and stays below it.
CONVERGED_M = 0.2
#: The single landmark of the unobservable case: the centre of the loop, always in range.
SINGLE_LANDMARK = ((0.0, 9.55),)
SINGLE_LANDMARK_RANGE = 30.0


def steps_to_converge(run: ekf_ref.Run, tol: float = CONVERGED_M) -> int | None:
    """First step from which the median (over runs) position error stays below ``tol``; None if never."""
    med = np.median(np.linalg.norm(run.error[..., :2], axis=-1), axis=0)
    below = med < tol
    for k in range(below.shape[0]):
        if below[k:].all():
            return int(k)
    return None


def falsify_facts(seed: int = FALSIFY_SEED, runs: int = FALSIFY_RUNS) -> dict:
    """What the four configurations of the falsify sequence (and the single-landmark case) show."""
    return dict(_falsify_facts(int(seed), int(runs)))


#: What the exercise's protocol (seed :data:`FALSIFY_SEED`, :data:`FALSIFY_RUNS` runs) shows:
#: ``falsify_facts()``, written down because computing it takes five 200-run localizer runs, about
#: half a second, twice per graded cell (visible and hidden check), for an answer that never changes.
#: ``tests/autograder/test_observations.py`` recomputes it (and the numbers behind it) with ekf_ref.
FALSIFY_FACTS = {
    "honest_noise_consistent": True,
    "bad_init_verdict": "over-confident",
    "q10_rescues": True,
    "steps_to_converge_bad_init": 25,
    "steps_to_converge_q10": 4,
    "single_landmark_recovers": False,
}


@functools.lru_cache(maxsize=4)
def _falsify_facts(seed: int, runs: int) -> dict:
    from .assessment import nees_verdict  # (only to recompute FALSIFY_FACTS, which the check reads)

    q3 = np.asarray(ekf_ref.scenario.DEFAULT_Q_STD) * 3
    r3 = np.asarray(ekf_ref.scenario.DEFAULT_R_STD) * 3
    honest = ekf_ref.simulate(runs=runs, seed=seed, q_std=q3, r_std=r3)
    bad = ekf_ref.simulate(runs=runs, seed=seed, bad_init=True)
    run_honest = ekf_ref.run_localizer(honest)
    run_bad = ekf_ref.run_localizer(bad)
    run_q10 = ekf_ref.run_localizer(bad, Q=10 * bad.Q)
    single = ekf_ref.simulate(
        runs=runs, seed=seed, bad_init=True, landmarks=SINGLE_LANDMARK, sensor_range=SINGLE_LANDMARK_RANGE
    )
    single_recovers = any(
        steps_to_converge(ekf_ref.run_localizer(single, Q=qf * single.Q)) is not None for qf in (1, 10)
    )
    conv_bad, conv_q10 = steps_to_converge(run_bad), steps_to_converge(run_q10)
    return {
        "honest_noise_consistent": nees_verdict(run_honest.nees[:, 1:]) == CONSISTENT,
        "bad_init_verdict": nees_verdict(run_bad.nees[:, 1 : FALSIFY_WINDOW + 1]),
        "q10_rescues": conv_q10 is not None and (conv_bad is None or conv_q10 < conv_bad),
        "steps_to_converge_bad_init": conv_bad,
        "steps_to_converge_q10": conv_q10,
        "single_landmark_recovers": single_recovers,
    }


#: Allowed disagreement, in steps, on when a run has converged (a < vs ≤, or a first crossing).
STEPS_TOL = 2

_EXPLAIN = {
    "honest_noise_consistent": "config (2): is the verdict on the NEES of every step 'consistent'?",
    "bad_init_verdict": f"config (3): the verdict on the NEES of steps 1–{FALSIFY_WINDOW}",
    "q10_rescues": "config (4) converges in fewer steps than config (3)?",
    "steps_to_converge_bad_init": f"config (3): first step from which the median position error stays below "
    f"{CONVERGED_M} m",
    "steps_to_converge_q10": f"config (4): first step from which the median position error stays below "
    f"{CONVERGED_M} m",
    "single_landmark_recovers": "one landmark at the centre, bad init: does it converge, with Q or 10 Q?",
}


def _verdict_key(text: str) -> str:
    """A verdict word without case, spaces, hyphens or underscores: "Over confident" is "over-confident"."""
    return "".join(ch for ch in text.lower() if ch.isalnum())


def _observations(observations, name: str) -> dict:
    """The learner's answer if it is a dict with every key and some values filled in."""
    if not isinstance(observations, dict):
        raise CheckFailed(
            f"{name} must be a dict with the keys {sorted(_EXPLAIN)}, got {type(observations).__name__}"
        )
    missing = [k for k in _EXPLAIN if k not in observations]
    if missing:
        raise CheckFailed(f"{name} is missing {missing}")
    if all(observations[k] is None for k in _EXPLAIN):
        raise CheckFailed(
            f"{name} is not implemented yet: fill in the values of the dict (they are all None)"
        )
    return observations


def _observed(got, want) -> bool:
    """Whether one observation ``got`` says what the runs show, ``want``."""
    if isinstance(want, bool):
        return isinstance(got, (bool, np.bool_)) and bool(got) == want
    if isinstance(want, str):
        return isinstance(got, str) and _verdict_key(got) == _verdict_key(want)
    if want is None:
        return got is None
    try:
        return abs(float(got) - want) <= STEPS_TOL
    except (TypeError, ValueError):
        return False


@check("check_falsify_observations", ("observations",))
def check_falsify_observations(learner, seed: int, names=("observations",)) -> str:
    """The learner's dict of what the falsify sequence showed, against :data:`FALSIFY_FACTS` (the
    answer is data: its value crosses, nothing is called; ``seed`` is not used)."""
    name = names[0]
    observations = _observations(Fn(learner, name).value(), name)
    facts = dict(FALSIFY_FACTS)
    wrong = [
        f"  {key} = {observations[key]!r} does not match what the runs show ({_EXPLAIN[key]})"
        for key, want in facts.items()
        if not _observed(observations[key], want)
    ]
    if observations.get("single_landmark_recovers") is True and not facts["single_landmark_recovers"]:
        wrong[-1] += (
            "\n    hint: with one landmark, turning the whole picture about it changes no measurement"
        )
    if wrong:
        keys = [line.split(" = ")[0].strip() for line in wrong]
        raise CheckFailed(
            f"{name}: {len(wrong)} of {len(facts)} observations disagree with the runs (seed {FALSIFY_SEED}, "
            f"{FALSIFY_RUNS} runs): {', '.join(keys)}. Rerun that configuration and read the value again "
            f"(a step count is right within {STEPS_TOL} ticks of the runs' own; the verdicts and the "
            "yes/no answers exactly).\n\n" + "\n".join(wrong)
        )
    return (
        f"✓ all {len(facts)} observations match the runs: the bad init takes "
        f"{facts['steps_to_converge_bad_init']} steps to settle with the true Q and "
        f"{facts['steps_to_converge_q10']} with 10 Q; one landmark never recovers"
    )


# --- the case files (chapter 9) -----------------------------------------------------------------------

CASE_SEED = 21
CASE_RUNS = 20
#: The four labels, and the spellings accepted for each.
TRAPS = ("jacobian", "linearization", "wrap", "observability")
_ALIASES = {
    "jacobian": ("jacobian", "wrong_jacobian", "bad_jacobian", "jacobian_bug", "trap_1", "trap1", "1"),
    "linearization": (
        "linearization",
        "linearisation",
        "bad_linearization",
        "linearization_point",
        "bad_linearization_point",
        "bad_init",
        "init",
        "initialization",
        "initialisation",
        "divergence",
        "trap_2",
        "trap2",
        "2",
    ),
    "wrap": (
        "wrap",
        "angle_wrap",
        "angle",
        "wrapping",
        "angle_wrapping",
        "wraparound",
        "trap_3",
        "trap3",
        "3",
    ),
    "observability": (
        "observability",
        "unobservable",
        "false_confidence",
        "observability_false_confidence",
        "trap_4",
        "trap4",
        "4",
    ),
}
_CANON = {alias: trap for trap, names in _ALIASES.items() for alias in names}
#: The wide-start heading error of case 4, and what its P0 claims.
CASE_HEADING_OFFSET = np.deg2rad(150.0)
CASE_CONFIDENT_P0_STD = (0.05, 0.05, 0.01)
CASE_LANDMARK = (2.0, 8.0)


class Suspect(NamedTuple):
    """A filter under suspicion: its scenario (truth included) and its parts, ready for
    ``ekf_ref.run_localizer(**suspect._asdict())``."""

    scenario: ekf_ref.Scenario
    F_jac: Callable
    H_jac: Callable
    residual: Callable
    x0: np.ndarray
    P0: np.ndarray


def _residual_mod(z, z_pred):
    """Bearings 'wrapped' with np.mod: into [0, 2π)."""
    y = np.subtract(z, z_pred)
    y[..., 1::2] = np.mod(y[..., 1::2], 2 * np.pi)
    return y


def _F_transposed(x, u):
    return np.swapaxes(unicycle_F(x, u), -1, -2)


def case_files() -> dict[str, Suspect]:
    """Four filters, each with exactly one of the four traps; which is which is the exercise."""
    base = ekf_ref.simulate(seed=CASE_SEED, runs=CASE_RUNS)
    lone = ekf_ref.simulate(
        seed=CASE_SEED,
        runs=CASE_RUNS,
        landmarks=np.array([CASE_LANDMARK]),
        sensor_range=1e3,
        p0_std=OBS_P0_STD,
    )
    x0_turned = base.x0.copy()
    x0_turned[:, 2] = ekf_ref.wrap_angle(x0_turned[:, 2] + CASE_HEADING_OFFSET)
    confident = np.diag(np.asarray(CASE_CONFIDENT_P0_STD) ** 2)
    return {
        "case_1": Suspect(base, unicycle_F, range_bearing_H, _residual_mod, base.x0, base.P0),
        "case_2": Suspect(lone, unicycle_F, range_bearing_H, range_bearing_residual, lone.x0, lone.P0),
        "case_3": Suspect(base, _F_transposed, range_bearing_H, range_bearing_residual, base.x0, base.P0),
        "case_4": Suspect(base, unicycle_F, range_bearing_H, range_bearing_residual, x0_turned, confident),
    }


_ANSWERS = {"case_1": "wrap", "case_2": "observability", "case_3": "jacobian", "case_4": "linearization"}

#: Words that name one trap inside a longer label ("unobservable direction", "angle-wrap bug",
#: "trap #3"): a label that names exactly one trap this way is read as that trap.
_KEYWORDS = {
    "jacobian": re.compile(r"jacobian"),
    "linearization": re.compile(r"lineari[sz]|initiali[sz]|bad_init|diverg"),
    "wrap": re.compile(r"wrap"),
    "observability": re.compile(r"observ"),
}
_TRAP_NUMBER = re.compile(r"(?<![0-9])([1-4])(?![0-9])")  # in a label that says "trap" or "#"


def _label_traps(value) -> set:
    """The traps a learner's label names: one for a readable label, none or several otherwise."""
    if isinstance(value, (bool, np.bool_)) or value is None:
        return set()
    if isinstance(value, (float, np.floating)) and float(value).is_integer() and abs(value) < 10:
        value = int(value)  # 3.0
    if isinstance(value, (int, np.integer)):
        value = str(int(value))
    if not isinstance(value, str):
        return set()
    key = unicodedata.normalize("NFKC", value).strip().lower().strip("()[].'\" ")
    key = re.sub(r"[\s\-]+", "_", key)
    while "__" in key:
        key = key.replace("__", "_")
    if key in _CANON:
        return {_CANON[key]}
    named = {trap for trap, words in _KEYWORDS.items() if words.search(key)}
    if "trap" in key or key.startswith("#"):
        named |= {TRAPS[int(m) - 1] for m in _TRAP_NUMBER.findall(key)}
    return named


def _jacobians_agree(s: Suspect, rng) -> bool:
    for _ in range(5):
        x = np.array([*rng.uniform(-8, 8, 2), rng.uniform(-3, 3)])
        u = np.array([rng.uniform(0.2, 1.0), rng.uniform(-0.3, 0.3)])
        lm = x[:2] + rng.uniform(2, 8) * np.array([np.cos(x[2] + 0.5), np.sin(x[2] + 0.5)])
        F_fd = ekf_ref.fd_jacobian(lambda v, u=u: unicycle_f(v, u), x)
        H_fd = ekf_ref.fd_jacobian(lambda v, lm=lm: range_bearing_h(v, lm), x)
        if not (np.allclose(s.F_jac(x, u), F_fd, atol=1e-6) and np.allclose(s.H_jac(x, lm), H_fd, atol=1e-6)):
            return False
    return True


#: Innovation pairs (z, z_pred) a residual must get right: small both ways, and across ±π.
WRAP_AUDIT = (
    (np.array([4.0, 0.10]), np.array([4.2, 0.20])),
    (np.array([4.0, 0.20]), np.array([4.2, 0.10])),
    (np.array([4.0, -3.13]), np.array([4.2, 3.13])),
    (np.array([4.0, 3.13]), np.array([4.2, -3.13])),
)


def _residual_ok(s: Suspect) -> bool:
    return all(np.allclose(s.residual(z, zp), range_bearing_residual(z, zp)) for z, zp in WRAP_AUDIT)


def _initial_nees(s: Suspect) -> np.ndarray:
    truth0 = s.scenario.truth[:, 0]
    e = estimation_error(truth0, s.x0)
    return nees(e, np.broadcast_to(s.P0, e.shape + (3,)))


#: A start whose NEES is above this 99.9 % point of chi²(3) is not covered by its P0.
INIT_NEES_BOUND = float(chi2_ppf(0.999, 3))


def _case_facts(cases: dict[str, Suspect]) -> dict[str, dict]:
    rng = np.random.default_rng(0)
    facts = {}
    for key, s in cases.items():
        facts[key] = {
            "jacobian": _jacobians_agree(s, rng),
            "wrap": _residual_ok(s),
            "linearization": float(np.max(_initial_nees(s))),
            "observability": int(s.scenario.landmarks.shape[0]),
        }
    return facts


def _rule_out(key: str, label: str, fact) -> str:
    if label == "jacobian" and fact:
        return f"{key}'s F_jac and H_jac agree with finite differences at every pose tried — its Jacobians are right"
    if label == "wrap" and fact:
        return f"{key}'s residual wraps small innovations of either sign and ones across ±π correctly"
    if label == "linearization" and fact <= INIT_NEES_BOUND:
        return (
            f"{key} starts inside its own P0 (initial NEES at most {fact:.1f}, under the 99.9 % bound "
            f"{INIT_NEES_BOUND:.1f}) — its linearization point is fine"
        )
    if label == "observability" and fact > 1:
        return (
            f"{key} drives among {fact} landmarks and often sees two at once, so every direction is measured"
        )
    return f"{key}: not {label!r} — run the checklist on it again"


def _labels(labels, name: str) -> dict:
    """The learner's labels as {case: trap}, if it is a dict that names one trap for every case."""
    if labels is None:
        raise CheckFailed(
            f"{name} is not implemented yet: it should be a dict like {{'case_1': 'wrap', ...}}"
        )
    if not isinstance(labels, dict):
        raise CheckFailed(f"{name} must be a dict from case name to trap, got {type(labels).__name__}")
    given = {str(k).strip().lower(): v for k, v in labels.items()}
    unknown = sorted(set(given) - set(_ANSWERS))
    if unknown:
        raise CheckFailed(f"{name} has unknown case(s) {unknown}: the cases are {sorted(_ANSWERS)}")
    missing = [k for k in sorted(_ANSWERS) if given.get(k) is None]
    if len(missing) == len(_ANSWERS):
        raise CheckFailed(f"{name} is not implemented yet: put one trap name in each of the four cases")
    if missing:
        raise CheckFailed(f"{name}: {', '.join(missing)} not labelled yet")
    canon = {}
    for k in sorted(_ANSWERS):
        named = _label_traps(given[k])
        if len(named) > 1:
            raise CheckFailed(
                f"{name}[{k!r}] = {given[k]!r:.80} names more than one trap "
                f"({', '.join(t for t in TRAPS if t in named)}): each case has exactly one, choose it"
            )
        if len(named) != 1:
            raise CheckFailed(
                f"{name}[{k!r}] = {given[k]!r:.80} is not one of the traps: use one of {list(TRAPS)}"
            )
        canon[k] = next(iter(named))
    return canon


@check("check_diagnosis", ("diagnosis",))
def check_diagnosis(learner, seed: int, names=("diagnosis",)) -> str:
    """The learner's ``{"case_1": label, ...}``: one trap per case, spellings forgiven (data: its value
    crosses; the facts that rule out a wrong label are computed here)."""
    name = names[0]
    canon = _labels(Fn(learner, name).value(), name)
    wrong = [k for k in sorted(_ANSWERS) if canon[k] != _ANSWERS[k]]
    if wrong:
        facts = _case_facts(case_files())
        lines = [f"  {_rule_out(k, canon[k], facts[k][canon[k]])}" for k in wrong]
        raise CheckFailed(
            f"{name}: {len(wrong)} of 4 cases mislabelled ({', '.join(wrong)}): a fact of each of those case "
            "files rules out the label you gave it, and each trap appears exactly once.\n\n"
            + "\n".join(lines)
        )
    return f"✓ {name}: all four case files diagnosed correctly"
