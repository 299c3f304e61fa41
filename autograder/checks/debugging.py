"""Checks of chapter 9's debugging lab: the NIS and its chi-squared band, four case files to
diagnose, and the fixes of the four traps.

- ``nis(y, S)``: ``yᵀ S⁻¹ y`` over any leading axes; ``chi2_bounds(dof, n, confidence)``: the
  two-sided band of the average of ``n`` chi²(dof) values, compared with scipy.
- :func:`case_files` hands out four filters, each with exactly one of the traps (a wrong Jacobian,
  a bad linearization point, an angle-wrap bug, an unobservable direction); :func:`check_diagnosis`
  grades the learner's labels and, for a wrong one, says which fact rules it out.
- The fixes are graded by what they are (finite differences, random residuals, a null space) and
  then by consistency: the trap's filter is run again with the fix over Monte Carlo runs at fixed
  seeds, by :func:`run_filter`, and its NIS (or its start and convergence) must be healthy.
"""

from __future__ import annotations

import contextlib
import io
import re
import unicodedata
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref import Run, estimation_error, nees
from ekf_ref import nis as ref_nis
from ekf_ref.consistency import chi2_ppf
from ekf_ref.filters import range_bearing_residual
from ekf_ref.models import range_bearing_H, range_bearing_h, unicycle_F, unicycle_f
from ekf_ref.scenario import DEFAULT_SPEED, DEFAULT_STEPS

from .. import guard as _guard
from .common import (
    VISIBLE_SEED,
    CheckFailed,
    NisSummary,
    as_result,
    call,
    dtype_of,
    fmt,
    grading_seed,  # noqa: F401 - hidden test cells call _fresh.grading_seed()
    nis_summary,
    quiet,
)
from .jacobian import check_range_bearing_H
from .mistakes import Mistake, diagnose

# --- running a filter with swappable parts ------------------------------------------------------------


def run_filter(
    scenario: ekf_ref.Scenario,
    F_jac: Callable = unicycle_F,
    H_jac: Callable = range_bearing_H,
    residual: Callable = range_bearing_residual,
    x0=None,
    P0=None,
    Q=None,
    R=None,
) -> Run:
    """The chapter 6 localizer with every part replaceable, vectorized over the scenario's runs.

    ``F_jac(x, u)``, ``H_jac(x, landmark)`` and ``residual(z, z_pred)`` must accept stacks (N, ...)
    as the ekf_ref models do (wrap single-pose functions with :func:`per_pose`). x0 (N, 3) or (3,),
    P0, Q, R default to the scenario's. Returns an :class:`ekf_ref.Run`.
    """
    truth = scenario.truth if scenario.truth.ndim == 3 else scenario.truth[None]
    z = scenario.z if scenario.z.ndim == 4 else scenario.z[None]
    visible = scenario.visible if scenario.visible.ndim == 3 else scenario.visible[None]
    N, T, L = truth.shape[0], scenario.controls.shape[0], scenario.landmarks.shape[0]
    x = np.broadcast_to(np.asarray(scenario.x0 if x0 is None else x0, dtype=float), (N, 3)).copy()
    P = np.broadcast_to(np.asarray(scenario.P0 if P0 is None else P0, dtype=float), (N, 3, 3)).copy()
    Q = scenario.Q if Q is None else np.asarray(Q, dtype=float)
    R = scenario.R if R is None else np.asarray(R, dtype=float)
    xs, Ps = np.empty((N, T + 1, 3)), np.empty((N, T + 1, 3, 3))
    nis_all = np.full((N, T, L), np.nan)
    xs[:, 0], Ps[:, 0] = x, P
    with quiet():
        for k in range(T):
            x, P = ekf_ref.ekf_predict_batch(x, P, scenario.controls[k], Q, unicycle_f, F_jac, validate=False)
            for j in range(L):
                seen = visible[:, k, j]
                if not seen.any():
                    continue
                lm = scenario.landmarks[j]
                # Update only the runs that see the landmark (fewer calls of a learner's function).
                idx = np.flatnonzero(seen)
                up = ekf_ref.ekf_update_batch(
                    x[idx],
                    P[idx],
                    z[idx, k, j],
                    R,
                    lambda s, lm=lm: range_bearing_h(s, lm),
                    lambda s, lm=lm: H_jac(s, lm),
                    residual,
                    validate=False,
                )
                nis_all[idx, k, j] = _safe_nis(up.y, up.S)
                x, P = x.copy(), P.copy()
                x[idx], P[idx] = up.x, up.P
            xs[:, k + 1], Ps[:, k + 1] = x, P
        err = estimation_error(truth, xs)
        nees_all = _safe_nees(err, Ps)
    return Run(xs, Ps, nis_all, nees_all, err)


def _safe_nis(y, S):
    """NIS that survives a filter that has blown up (inf instead of an exception)."""
    try:
        return ref_nis(y, S)
    except ValueError:
        return np.full(y.shape[:-1], np.inf)


def _safe_nees(e, P):
    try:
        return nees(e, P)
    except ValueError:
        return np.full(e.shape[:-1], np.inf)


def _raw_call(fn, args, name: str):
    """Call learner code inside a filter rerun: errors become CheckFailed, but the (costly) tampering
    check runs once after the whole rerun (:func:`_rerun`) instead of after each of its many calls."""
    try:
        return fn(*args)
    except NotImplementedError:
        raise CheckFailed(
            f"{name} is not implemented yet: replace `raise NotImplementedError()` with your code"
        ) from None
    except CheckFailed:
        raise
    except Exception as exc:  # noqa: BLE001 - any learner error becomes feedback
        raise CheckFailed(
            f"{name} raised {type(exc).__name__}: {exc} (while the filter was rerun with it)"
        ) from None


def per_pose(fn: Callable, name: str, out_shape: tuple) -> Callable:
    """Lift a learner's single-pose ``fn(x, *rest)`` to stacks of poses (N, 3), gating each output."""

    def one(x, rest):
        return as_result(_raw_call(fn, (x.copy(), *rest), name), out_shape, name)

    def lifted(x, *rest):
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return one(x, rest)
        return np.stack([one(xi, rest) for xi in x])

    return lifted


def per_row(fn: Callable, name: str) -> Callable:
    """Lift a learner's ``residual(z, z_pred)`` on (m,) vectors to stacks (N, m)."""

    def one(a, b):
        return as_result(_raw_call(fn, (a.copy(), b.copy()), name), a.shape, name, "vector")

    def lifted(z, z_pred):
        z, z_pred = np.asarray(z, dtype=float), np.asarray(z_pred, dtype=float)
        if z.ndim == 1:
            return one(z, z_pred)
        return np.stack([one(a, b) for a, b in zip(z, z_pred, strict=True)])

    return lifted


def _rerun(name: str, scenario: ekf_ref.Scenario, **parts) -> Run:
    """:func:`run_filter` with learner parts, then one tampering check for all the calls it made."""
    run = run_filter(scenario, **parts)
    problems = _guard.protected_tampering()
    if problems:
        raise CheckFailed(
            f"tampering detected while {name} ran: {'; '.join(problems[:3])}. The checks compare your answer "
            "with the original numpy and checker; remove the code that replaces them."
        )
    return run


def _nis_text(s: NisSummary) -> str:
    return f"average NIS {s.average:.3g} over {s.count} sightings (95 % band [{s.low:.2f}, {s.high:.2f}])"


def _call(fn, args, name: str, what: str):
    """``common.call``, but quoting a short description of the inputs instead of the arrays."""
    try:
        return call(fn, *args, name=name)
    except CheckFailed as exc:
        text = str(exc)
        if " raised " not in text or "not implemented yet" in text:
            raise
        raise CheckFailed(f"{name} on {what} raised {text.split(' raised ', 1)[1]}") from None


# --- the lesson's trap scenarios -------------------------------------------------------------------

#: Chapter 9's scenarios: TRAP_RUNS Monte Carlo runs of the chapter 6 loop at TRAP_SEED.
TRAP_SEED = 3
TRAP_RUNS = 20
#: The radius of the chapter 6 loop; its centre is (0, LOOP_RADIUS).
LOOP_RADIUS = DEFAULT_SPEED * DEFAULT_STEPS / (2 * np.pi)
#: Trap 4: one landmark at the loop's centre, and an honest but wide start.
OBS_P0_STD = (2.0, 2.0, 0.5)


#: Runs of the trap scenario used to grade a fix (a right fix reproduces the reference filter
#: exactly, so fewer runs than the lesson's figures suffice).
FIX_RUNS = 10


def trap_scenario(bad_init: bool = False, runs: int = TRAP_RUNS) -> ekf_ref.Scenario:
    """The default loop (six landmarks), as the lesson's traps 1-3 run it; ``bad_init`` for trap 2."""
    return ekf_ref.simulate(seed=TRAP_SEED, runs=runs, bad_init=bad_init)


def single_landmark_scenario(landmark=(0.0, LOOP_RADIUS), seed: int = TRAP_SEED) -> ekf_ref.Scenario:
    """Trap 4: the same loop around a single landmark that is always in view, honest wide start."""
    return ekf_ref.simulate(
        seed=seed, runs=TRAP_RUNS, landmarks=np.array([landmark]), sensor_range=1e3, p0_std=OBS_P0_STD
    )


# --- exercise: nis ------------------------------------------------------------------------------------

NIS_RTOL = 1e-8
NIS_ATOL = 1e-10


def _random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n)) * scale
    return A @ A.T + 0.2 * scale**2 * np.eye(n)


def _nis_cases(rng):
    """(description, y, S): the lesson's bearing update, single vectors, and stacks."""
    cases = [
        (
            "the lesson's bearing innovation y = [−0.127], S = [[0.05]]",
            np.array([-0.127]),
            np.array([[0.05]]),
        ),
        (
            "a range-bearing innovation y = [0.3, −0.05], S = diag(0.15², 0.03²) + 0.002",
            np.array([0.3, -0.05]),
            np.diag([0.15**2, 0.03**2]) + 0.002,
        ),
    ]
    for m in (2, 3):
        S = _random_spd(rng, m)
        cases.append(
            (f"a random {m}-D innovation with a correlated S", rng.multivariate_normal(np.zeros(m), S), S)
        )
    for shape in ((50,), (4, 6)):
        m = int(rng.integers(1, 4))
        S = np.array([_random_spd(rng, m) for _ in range(int(np.prod(shape)))]).reshape(shape + (m, m))
        y = rng.normal(size=shape + (m,)) * 1.5
        cases.append((f"a stack of innovations y {shape + (m,)}, S {shape + (m, m)}", y, S))
    return cases


class Innovation(NamedTuple):
    """Innovations y (..., m) and their covariances S (..., m, m)."""

    y: np.ndarray
    S: np.ndarray

    def quadratic(self, M) -> np.ndarray:
        return np.einsum("...i,...ij,...j->...", self.y, M, self.y)


#: Ways to get yᵀ S⁻¹ y wrong.
NIS_MISTAKES = [
    Mistake("you multiplied by S instead of S⁻¹ (yᵀ S y)", lambda c: c.quadratic(c.S)),
    Mistake(
        "that is the square root of the NIS (a Mahalanobis distance); NIS is its square",
        lambda c: np.sqrt(c.quadratic(np.linalg.inv(c.S))),
    ),
    Mistake(
        "you used only the diagonal of S, ignoring its correlations",
        lambda c: np.sum(c.y**2 / np.diagonal(c.S, axis1=-2, axis2=-1), axis=-1),
    ),
    Mistake(
        "you divided by the dimension m: NIS is the plain quadratic form, averaging comes later",
        lambda c: c.quadratic(np.linalg.inv(c.S)) / c.y.shape[-1],
    ),
]


def _nis_close(rtol: float, atol: float):
    return lambda a, b: np.shape(a) == np.shape(b) and bool(np.allclose(a, b, rtol=rtol, atol=atol))


def _nis_hints(y, S, got, shape, dtype) -> str:
    """Name the slip ``got`` matches (``dtype``: of what the learner returned)."""
    hint = diagnose(
        got,
        ref_nis(y, S),
        Innovation(y, S),
        NIS_MISTAKES,
        close=_nis_close(1e-6, 1e-9),
        right=_nis_close(NIS_RTOL, NIS_ATOL),
        dtype=dtype,
    )
    return f" — {hint}" if hint else ""


def check_nis(candidate: Callable, *, seed: int | None = None, name: str = "nis") -> None:
    """A learner's ``nis(y, S)``: the lesson's numbers, correlated S, and stacks with leading axes."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    for what, y, S in _nis_cases(rng):
        shape = y.shape[:-1]
        y_in, S_in = y.copy(), S.copy()
        try:
            out = _call(candidate, (y_in, S_in), name, what)
        except CheckFailed as exc:
            if shape and len(shape) >= 1:
                raise CheckFailed(
                    f"{exc}\nFor stacks, np.linalg.solve(S, y[..., None])[..., 0] and "
                    "np.einsum('...i,...i->...', y, that) work at any number of leading axes."
                ) from None
            raise
        changed = [k for k, a, b in (("y", y_in, y), ("S", S_in, S)) if not np.array_equal(a, b)]
        if changed:
            raise CheckFailed(
                f"{name} changed its argument {' and '.join(changed)} in place on {what}: the caller's "
                "innovation and covariance are not the function's to change — compute into new arrays"
            )
        got = as_result(out, shape, f"{name} on {what}", "number" if shape == () else "array")
        want = ref_nis(y, S)
        if not np.allclose(got, want, rtol=NIS_RTOL, atol=NIS_ATOL):
            k = np.unravel_index(np.argmax(np.abs(got - want)), shape) if shape else ()
            raise CheckFailed(
                f"{name} on {what}: {'entry ' + str(tuple(int(i) for i in k)) + ' is ' if shape else ''}"
                f"{float(np.asarray(got)[k]):.6g}, expected yᵀ S⁻¹ y = {float(np.asarray(want)[k]):.6g}"
                + _nis_hints(y, S, got, shape, dtype_of(out))
            )
    print(f"✓ {name} gives 0.323 for the lesson's innovation and matches yᵀ S⁻¹ y on stacks (seed {seed})")


# --- exercise: chi2_bounds ----------------------------------------------------------------------------

BOUNDS_RTOL = 1e-6


class Band(NamedTuple):
    """The band asked for: ``dof`` degrees of freedom per value, ``n`` values averaged, at ``confidence``."""

    dof: int
    n: int
    confidence: float

    @property
    def alpha(self) -> float:
        return 1 - self.confidence

    def ppf(self, q: float, k: float | None = None) -> float:
        """The chi² quantile at ``q`` with ``k`` degrees of freedom (default n·dof), divided by n."""
        return chi2_ppf(q, self.dof * self.n if k is None else k) / self.n


#: Ways to get the two-sided band of an average of n chi²(dof) values wrong, as (low, high).
BOUNDS_MISTAKES = [
    Mistake("α went into each tail instead of α/2", lambda b: (b.ppf(b.alpha), b.ppf(1 - b.alpha))),
    Mistake(
        "those are bounds of the sum: divide by n",
        lambda b: (chi2_ppf(b.alpha / 2, b.dof * b.n), chi2_ppf(1 - b.alpha / 2, b.dof * b.n)),
    ),
    Mistake(
        "n times the average is chi² with n·dof degrees of freedom, not dof",
        lambda b: (b.ppf(b.alpha / 2, b.dof), b.ppf(1 - b.alpha / 2, b.dof)),
    ),
    Mistake(
        "that is the band of a single value: the average of n values is chi²(n·dof) / n",
        lambda b: (chi2_ppf(b.alpha / 2, b.dof), chi2_ppf(1 - b.alpha / 2, b.dof)),
    ),
    Mistake(
        "the confidence argument is ignored (these are the 95 % bounds)",
        lambda b: (b.ppf(0.025), b.ppf(0.975)),
    ),
    Mistake(
        "low and high are swapped: return (low, high)", lambda b: (b.ppf(1 - b.alpha / 2), b.ppf(b.alpha / 2))
    ),
    Mistake(
        "that is a one-sided band: too small an average NIS is a failure too, so put α/2 in each tail",
        lambda b: (0.0, b.ppf(b.confidence)),
    ),
]


def _bounds_close(a, b) -> bool:
    return bool(np.allclose(a, b, rtol=BOUNDS_RTOL))


def check_chi2_bounds(candidate: Callable, *, seed: int | None = None, name: str = "chi2_bounds") -> None:
    """A learner's ``chi2_bounds(dof, n, confidence=0.95) -> (low, high)`` against scipy."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    cases = [(2, 1, None), (2, 50, None), (3, 1, None), (2, 20, 0.99)]
    for _ in range(6):
        cases.append(
            (int(rng.integers(1, 7)), int(rng.integers(1, 300)), float(rng.choice([0.9, 0.95, 0.99])))
        )
    for dof, n, conf in cases:
        args = (dof, n) if conf is None else (dof, n, conf)
        out = call(candidate, *args, name=name)
        try:
            items = list(out) if isinstance(out, (tuple, list, np.ndarray)) else None
        except Exception:  # noqa: BLE001 - a sequence that cannot be iterated is no pair either
            items = None
        if items is None or len(items) != 2:
            raise CheckFailed(
                f"{name}{args} must return two numbers (low, high), got {type(out).__name__} {out!r:.60}"
            )
        lo, hi = (float(as_result(v, (), f"{name}{args} (item {i})", "number")) for i, v in enumerate(items))
        want = ekf_ref.chi2_bounds(dof, n, 0.95 if conf is None else conf)
        if not np.allclose([lo, hi], want, rtol=BOUNDS_RTOL):
            raise CheckFailed(
                f"{name}{args} = ({lo:.4f}, {hi:.4f}), expected ({want[0]:.4f}, {want[1]:.4f})"
                + _hint_text(
                    diagnose(
                        [lo, hi],
                        want,
                        Band(dof, n, 0.95 if conf is None else conf),
                        BOUNDS_MISTAKES,
                        close=_bounds_close,
                    )
                )
            )
    print(
        f"✓ {name} matches scipy: one NIS of a range-bearing sighting lies in "
        f"[{ekf_ref.chi2_bounds(2)[0]:.3f}, {ekf_ref.chi2_bounds(2)[1]:.2f}], the average of 50 in "
        f"[{ekf_ref.chi2_bounds(2, 50)[0]:.2f}, {ekf_ref.chi2_bounds(2, 50)[1]:.2f}] (and {len(cases) - 2} more, seed {seed})"
    )


# --- the case files -------------------------------------------------------------------------------------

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
    ``run_filter(**suspect._asdict())``."""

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


def _normalize_label(value):
    named = _label_traps(value)
    return next(iter(named)) if len(named) == 1 else None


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


def check_diagnosis(labels, *, name: str = "diagnosis") -> None:
    """The learner's ``{"case_1": label, ...}``: one trap per case, spellings forgiven."""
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
        c = _normalize_label(given[k])
        if c is None:
            raise CheckFailed(
                f"{name}[{k!r}] = {given[k]!r:.80} is not one of the traps: use one of {list(TRAPS)}"
            )
        canon[k] = c
    wrong = [k for k in sorted(_ANSWERS) if canon[k] != _ANSWERS[k]]
    if wrong:
        facts = _case_facts(case_files())
        lines = [f"  {_rule_out(k, canon[k], facts[k][canon[k]])}" for k in wrong]
        raise CheckFailed(
            f"{name}: {len(wrong)} of 4 cases mislabelled:\n"
            + "\n".join(lines)
            + "\n(Each trap appears exactly once.)"
        )
    print(f"✓ {name}: all four case files diagnosed correctly")


# --- fix 1: the Jacobian ------------------------------------------------------------------------------


def check_fixed_H_jac(candidate: Callable, *, seed: int | None = None, name: str = "fixed_H_jac") -> None:
    """The repaired range-bearing Jacobian: entry by entry against finite differences, then the
    trap 1 filter rerun with it must be consistent."""
    seed = VISIBLE_SEED if seed is None else seed
    with contextlib.redirect_stdout(io.StringIO()):
        check_range_bearing_H(candidate, seed=seed, name=name)
    run = _rerun(name, trap_scenario(runs=FIX_RUNS), H_jac=per_pose(candidate, name, (2, 3)))
    s = nis_summary(run.nis)
    if s.verdict != "consistent":
        raise CheckFailed(f"{name}: the trap 1 filter rerun with it is {s.verdict}: {_nis_text(s)}")
    print(
        f"✓ {name} matches finite differences in all 6 entries at 26 poses (seed {seed}), and the trap 1 "
        f"filter rerun with it is consistent: {_nis_text(s)}"
    )


# --- fix 2: an honest P0 ------------------------------------------------------------------------------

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
    if not np.allclose(P0, P0.T, atol=1e-12, rtol=1e-9):
        raise CheckFailed(f"{name} is not symmetric: a covariance equals its transpose")
    eig = np.linalg.eigvalsh(P0)
    if eig.min() <= 0:
        raise CheckFailed(
            f"{name} has an eigenvalue {eig.min():.3g} ≤ 0: it claims no (or negative) uncertainty in some "
            "direction. Use variances (σ², not σ) on the diagonal, all > 0"
        )
    return P0


def check_honest_P0(P0, *, name: str = "P0_honest") -> None:
    """The learner's P0 for the bad-init start: it must cover the start (3σ), keep the first
    innovations plausible and let the filter converge."""
    P0 = _as_covariance(P0, name)
    scn = trap_scenario(bad_init=True)
    e0 = estimation_error(scn.truth[:, 0], scn.x0)
    std = np.sqrt(np.diag(P0))
    z_scores = np.abs(e0) / std
    worst = np.unravel_index(np.argmax(z_scores), z_scores.shape)
    if z_scores[worst] > INIT_SIGMAS:
        run_k, comp = worst
        label = ("x", "y", "θ")[comp]
        unit = lambda v: f"{np.degrees(v):.0f}°" if comp == 2 else f"{v:.2f} m"  # noqa: E731
        raise CheckFailed(
            f"{name}: run {run_k} starts {unit(abs(e0[worst]))} off in {label}, which your P0 calls "
            f"{z_scores[worst]:.1f} σ (σ_{label} = {unit(std[comp])}). The installer allows "
            f"{INSTALL_POS_BOUND:g} m and {np.degrees(INSTALL_HEADING_BOUND):.0f}°: a start error should be "
            f"within {INIT_SIGMAS:g} σ. Make σ_{label} larger (and remember the diagonal holds σ²)."
        )
    if std[2] > HEADING_STD_MAX:
        degrees = " — a σ in degrees? P0 holds radians squared" if std[2] > 2 * np.pi else ""
        raise CheckFailed(
            f"{name}: σ_θ = {std[2]:.3g} rad ({np.degrees(std[2]):.0f}°) is more than half a turn: a "
            f"heading cannot be off by more than 180°, so this claims more doubt than knowing nothing"
            f"{degrees}. Cover the installer's {np.degrees(INSTALL_HEADING_BOUND):.0f}° with "
            f"{INIT_SIGMAS:g} σ, and do not overdo it."
        )
    run = run_filter(scn, P0=P0)
    early = nis_summary(run.nis[:, :EARLY_STEPS])
    if early.average > EARLY_NIS_LIMIT:
        too_big = std[0] > 3 * INSTALL_POS_BOUND or std[1] > 3 * INSTALL_POS_BOUND
        why = (
            "Your P0 is much larger than the installer's promise: the first update then linearizes h over a "
            "region tens of metres wide, lands in the wrong place and the next ones are over-confident."
            if too_big
            else "The first updates are far more surprised than the filter expects."
        )
        raise CheckFailed(
            f"{name}: over the first {EARLY_STEPS} steps the NIS averages {early.average:.3g} ({early.count} sightings), "
            f"far above the expected 2 (limit {EARLY_NIS_LIMIT:g}). {why}"
        )
    pos_err = np.linalg.norm(run.error[:, CONVERGED_STEP:, :2], axis=-1)
    if not np.all(np.isfinite(pos_err)) or pos_err.mean() > CONVERGED_ERROR:
        raise CheckFailed(
            f"{name}: the filter does not settle: after step {CONVERGED_STEP} the position error averages "
            f"{pos_err.mean():.2f} m (limit {CONVERGED_ERROR} m)"
        )
    print(
        f"✓ {name}: every start within {INIT_SIGMAS:g} σ (worst {z_scores[worst]:.1f} σ), first {EARLY_STEPS} steps' "
        f"NIS {early.average:.2f}, position error {pos_err.mean():.2f} m after step {CONVERGED_STEP}"
    )


# --- fix 3: the wrapped residual -----------------------------------------------------------------------

RESID_ATOL = 1e-9
# a landmark at +90° and at −90°: their bearing differences are exactly ±π
_UP, _DOWN = np.array([5.0, np.pi / 2]), np.array([5.0, -np.pi / 2])


def _residual_cases(rng):
    cases = [
        (
            "the lesson's bearings: measured −179°, predicted +179°",
            np.array([5.0, np.deg2rad(-179.0)]),
            np.array([5.1, np.deg2rad(179.0)]),
        ),
        (
            "a small negative surprise (bearing 0.10 measured, 0.20 predicted)",
            np.array([4.0, 0.1]),
            np.array([4.2, 0.2]),
        ),
        # The lesson's mirror image: a wrap written for one side of ±π fails one of the two. (After
        # the small negative surprise, so that np.mod's [0, 2π) is named as such.)
        (
            "the lesson's bearings mirrored: measured +179°, predicted −179°",
            np.array([5.0, np.deg2rad(179.0)]),
            np.array([5.1, np.deg2rad(-179.0)]),
        ),
        (
            "a range difference larger than π (12 m measured, 4 m predicted)",
            np.array([12.0, 0.3]),
            np.array([4.0, 0.2]),
        ),
        # exactly half a turn, both ways: (−π, π] keeps +π and sends −π there
        ("a surprise of exactly half a turn (+90° measured, −90° predicted)", _UP, _DOWN),
        ("a surprise of exactly minus half a turn (−90° measured, +90° predicted)", _DOWN, _UP),
    ]
    for k in (1, 2, 3):
        for _ in range(2):
            r = rng.uniform(1, 15, k)
            phi = rng.uniform(-np.pi, np.pi, k)
            # Half of the bearings straddle the ±π seam.
            seam = rng.random(k) < 0.5
            phi_pred = np.where(
                seam, -np.sign(phi) * (np.pi - rng.uniform(0, 0.1, k)), phi + rng.normal(0, 0.2, k)
            )
            phi = np.where(seam, np.sign(phi) * (np.pi - rng.uniform(0, 0.1, k)), phi)
            z = np.column_stack([r, ekf_ref.wrap_angle(phi)]).ravel()
            zp = np.column_stack([r + rng.normal(0, 5.0, k), ekf_ref.wrap_angle(phi_pred)]).ravel()
            cases.append((f"{k} landmark(s) stacked [r0, φ0, …]", z, zp))
    return cases


LOWER_ONLY = "the bearings were wrapped below −π only: one above +π must lose 2π as well"
UPPER_ONLY = "the bearings were wrapped above +π only: one below −π must gain 2π as well"


def _sides(z, zp) -> set:
    """Which ends of (−π, π] the raw bearing differences of this case cross."""
    b = (np.asarray(z) - np.asarray(zp))[1::2]
    return {
        side for side, crossed in (("below", np.any(b < -np.pi)), ("above", np.any(b > np.pi))) if crossed
    }


def _mirror_sides(candidate, z, zp, name) -> set:
    """The sides of ±π the learner handles on the mirror image of this case (bearings negated):
    a residual that is right there but wrong here wraps one side only."""
    mz, mzp = z.copy(), zp.copy()
    mz[1::2], mzp[1::2] = -mz[1::2], -mzp[1::2]
    try:
        got = np.asarray(call(candidate, mz.copy(), mzp.copy(), name=name), dtype=float)
        right = got.shape == mz.shape and np.allclose(got, range_bearing_residual(mz, mzp), atol=RESID_ATOL)
    except Exception:  # noqa: BLE001 - only a hint: any failure means "not handled"
        right = False
    return _sides(mz, mzp) if right else set()


class Residual(NamedTuple):
    """Stacked measurements z, z_pred [r0, φ0, r1, φ1, …], and the sides of ±π that earlier cases
    crossed and the learner got right."""

    z: np.ndarray
    z_pred: np.ndarray
    wrapped_before: frozenset

    @property
    def y(self) -> np.ndarray:
        return self.z - self.z_pred

    @property
    def bearings(self) -> np.ndarray:
        return self.y[1::2]

    @property
    def handles_both(self) -> bool:
        return {"below", "above"} <= self.wrapped_before


def _with_bearings(c: Residual, bearings) -> np.ndarray:
    y = c.y
    y[1::2] = bearings
    return y


def _closed_at_minus_pi(c: Residual) -> np.ndarray:
    """Wrapped into [−π, π) instead of (−π, π]."""
    closed = range_bearing_residual(c.z, c.z_pred)
    closed[1::2] = np.where(closed[1::2] == np.pi, -np.pi, closed[1::2])
    return closed


def _lower_only(c: Residual) -> np.ndarray:
    b = c.bearings
    return _with_bearings(c, np.where(b < -np.pi, b + 2 * np.pi, b))


def _upper_only(c: Residual) -> np.ndarray:
    b = c.bearings
    return _with_bearings(c, np.where(b > np.pi, b - 2 * np.pi, b))


def _one_side_named(c: Residual, wrapped: np.ndarray, side: str, other_crossed: bool) -> bool:
    """A wrap written for one side of ±π only is named when it wrapped something here, or when this
    case crosses the other side from one that an earlier case showed is handled (not when earlier
    cases showed both sides handled: then it is this case's shape that is not)."""
    return not c.handles_both and (
        not np.allclose(wrapped, c.y) or (side in c.wrapped_before and other_crossed)
    )


def _first_bearing_only(c: Residual) -> np.ndarray:
    first = c.y
    first[1] = ekf_ref.wrap_angle(first[1])
    return first


#: Ways to get the stacked residual wrong ("[0, 2π)" last: "not wrapped" gives −π too).
RESIDUAL_MISTAKES = [
    Mistake(
        "half a turn came back as −π, but (−π, π] is open there: send −π to +π (ekf_ref.wrap_angle does)",
        _closed_at_minus_pi,
    ),
    Mistake(
        LOWER_ONLY,
        _lower_only,
        lambda c: _one_side_named(c, _lower_only(c), "below", bool(np.any(c.bearings > np.pi))),
    ),
    Mistake(
        UPPER_ONLY,
        _upper_only,
        lambda c: _one_side_named(c, _upper_only(c), "above", bool(np.any(c.bearings < -np.pi))),
    ),
    Mistake(
        "this stack's bearings were not wrapped at all, though single ones were: wrap every odd entry, y[1::2]",
        lambda c: c.y,
        lambda c: c.handles_both and c.y.size > 2,
    ),
    Mistake("the bearings were not wrapped at all (z − z_pred)", lambda c: c.y),
    Mistake(
        "the ranges were wrapped too: only the odd entries (the bearings) are angles",
        lambda c: ekf_ref.wrap_angle(c.y),
    ),
    Mistake("only the first bearing was wrapped: wrap every odd entry, y[1::2]", _first_bearing_only),
    Mistake(
        "bearings land in [0, 2π) (np.mod): a small negative surprise became almost 2π",
        lambda c: _with_bearings(c, np.mod(c.bearings, 2 * np.pi)),
    ),
]


def _residual_close(a, b) -> bool:
    return bool(np.allclose(a, b, atol=RESID_ATOL))


def _hint_text(hint: str | None) -> str:
    return f" — {hint}" if hint else ""


def check_wrapped_residual(
    candidate: Callable, *, seed: int | None = None, name: str = "wrapped_residual"
) -> None:
    """The repaired residual ``wrapped_residual(z, z_pred)`` on stacked measurements, then the trap 3
    filter rerun with it must be consistent."""
    seed = VISIBLE_SEED if seed is None else seed
    check_residual_values(candidate, seed=seed, name=name)
    run = _rerun(name, trap_scenario(runs=FIX_RUNS), residual=per_row(candidate, name))
    s = nis_summary(run.nis)
    if s.verdict != "consistent":
        raise CheckFailed(f"{name}: the trap 3 filter rerun with it is {s.verdict}: {_nis_text(s)}")
    print(
        f"✓ {name}: −179° vs +179° gives +2°, ranges untouched, stacks of 1-3 landmarks right (seed {seed}); "
        f"the trap 3 filter rerun with it: {_nis_text(s)}"
    )


def check_residual_values(candidate: Callable, *, seed: int, name: str = "wrapped_residual") -> None:
    """The value part of :func:`check_wrapped_residual`: the lesson's ±179°, ranges, random stacks."""
    rng = np.random.default_rng(seed)
    wrapped_before: set = set()
    for what, z, zp in _residual_cases(rng):
        z_in, zp_in = z.copy(), zp.copy()
        got = as_result(call(candidate, z_in, zp_in, name=name), z.shape, f"{name} on {what}", "vector")
        if not (np.array_equal(z_in, z) and np.array_equal(zp_in, zp)):
            raise CheckFailed(
                f"{name} changed its inputs in place on {what}: compute y = z − z_pred into a new array"
            )
        want = range_bearing_residual(z, zp)
        if not np.allclose(got, want, atol=RESID_ATOL):
            i = int(np.argmax(np.abs(got - want)))
            raise CheckFailed(
                f"{name} on {what}: z = {np.round(z, 4).tolist()}, z_pred = {np.round(zp, 4).tolist()}: entry {i} is "
                f"{fmt(got[i])}, expected {fmt(want[i])}"
                + _hint_text(
                    diagnose(
                        got,
                        want,
                        Residual(z, zp, frozenset(wrapped_before | _mirror_sides(candidate, z, zp, name))),
                        RESIDUAL_MISTAKES,
                        close=_residual_close,
                    )
                )
            )
        wrapped_before |= _sides(z, zp)


# --- trap 4: the unobservable direction -----------------------------------------------------------------

NULL_TOL = 1e-8
UNIT_TOL = 1e-6


def check_unobservable_direction(
    candidate: Callable, *, seed: int | None = None, name: str = "unobservable_direction"
) -> None:
    """A learner's ``unobservable_direction(x, landmark)``: a unit (3,) vector n with H(x) n = 0."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    points = [(np.array([2.0, 1.0, 0.3]), np.array([5.0, 5.0]))]
    for _ in range(12):
        x = np.array([*rng.uniform(-10, 10, 2), rng.uniform(-np.pi, np.pi)])
        ang = rng.uniform(-np.pi, np.pi)
        points.append((x, x[:2] + rng.uniform(1, 15) * np.array([np.cos(ang), np.sin(ang)])))
    for x, lm in points:
        where = f"pose {np.round(x, 3).tolist()}, landmark {np.round(lm, 3).tolist()}"
        out = call(candidate, x.copy(), lm.copy(), name=name)
        n = as_result(out, (3,), f"{name} at {where}", "vector")
        norm = float(np.linalg.norm(n))
        if norm < 1e-12:
            raise CheckFailed(
                f"{name} at {where} returned the zero vector: H·0 = 0 says nothing; return a unit vector"
            )
        if abs(norm - 1) > UNIT_TOL:
            raise CheckFailed(
                f"{name} at {where} has length {norm:.4g}: divide it by its norm (a unit vector)"
            )
        H = range_bearing_H(x, lm)
        Hn = H @ n
        if np.max(np.abs(Hn)) > NULL_TOL:
            single = diagnose(
                Hn,
                np.zeros(2),
                None,
                [],
                dtype=dtype_of(out),
                single=lambda g, w: np.max(np.abs(g - w)) < 1e-5,
                precision=f"{name} at {where}: n = {np.round(n, 4).tolist()} is the right direction only to "
                f"single precision (it came back as {{dtype}}, H n = [{Hn[0]:.1e}, {Hn[1]:.1e}]): compute in float64",
            )
            if single:
                raise CheckFailed(single)
            dx, dy = lm - x[:2]
            rot = np.array([dy, -dx, 1.0]) / np.sqrt(dx * dx + dy * dy + 1)
            hint = ""
            if abs(Hn[0]) <= NULL_TOL:
                if abs(n[2]) < 1e-9:
                    hint = (
                        " — the range is unchanged, but the bearing moves: circling the landmark by an angle α "
                        "also turns the robot by α, so the heading component is not 0"
                    )
                elif (
                    np.allclose(np.abs(n[:2]), np.abs(rot[:2]), atol=1e-6) and abs(abs(n[2]) - rot[2]) < 1e-6
                ):
                    hint = " — the heading turns the wrong way: circling counter-clockwise turns the robot counter-clockwise"
                else:
                    hint = " — the range is unchanged but the bearing is not: check the heading component"
            elif abs(Hn[1]) <= NULL_TOL:
                hint = " — the bearing is unchanged but the range is not: the position part must be perpendicular to the line to the landmark"
            raise CheckFailed(
                f"{name} at {where}: n = {np.round(n, 4).tolist()}, but H n = [{fmt(Hn[0])}, {fmt(Hn[1])}]: moving along "
                f"n changes what the sensor sees{hint}"
            )
    print(
        f"✓ {name}: H n = 0 with |n| = 1 at the lesson's pose and {len(points) - 1} random ones (seed {seed})"
    )
