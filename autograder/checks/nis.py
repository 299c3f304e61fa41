"""Checks of chapter 9's consistency statistics: ``nis(y, S)``, the quadratic form ``yᵀ S⁻¹ y`` over any
leading axes, and ``chi2_bounds(dof, n, confidence=0.95)``, the two-sided band of the average of ``n``
chi²(dof) values, compared with scipy. A wrong value is matched against ``yᵀ S y``, the square root,
a diagonal-only S and a division by m; a wrong band against one-sided tails, the bounds of the sum,
the wrong degrees of freedom, an ignored confidence and swapped ends.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref import nis as ref_nis
from ekf_ref.consistency import chi2_ppf

from .common import VISIBLE_SEED, CheckFailed, as_result, call, dtype_of, failure, random_spd
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .mistakes import Mistake, diagnose
from .reference_use import RULES

# --- nis ----------------------------------------------------------------------------------------------

NIS_RTOL = 1e-8
NIS_ATOL = 1e-10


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
        S = random_spd(rng, m, ridge=0.2)
        cases.append(
            (f"a random {m}-D innovation with a correlated S", rng.multivariate_normal(np.zeros(m), S), S)
        )
    for shape in ((50,), (4, 6)):
        m = int(rng.integers(1, 4))
        S = np.array([random_spd(rng, m, ridge=0.2) for _ in range(int(np.prod(shape)))]).reshape(
            shape + (m, m)
        )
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


def _nis_hints(y, S, got, shape, dtype) -> str | None:
    """Name the slip ``got`` matches (``dtype``: of what the learner returned)."""
    return diagnose(
        got,
        ref_nis(y, S),
        Innovation(y, S),
        NIS_MISTAKES,
        close=_nis_close(1e-6, 1e-9),
        right=_nis_close(NIS_RTOL, NIS_ATOL),
        dtype=dtype,
    )


def _call(fn, args, name: str, what: str):
    """``common.call``, but quoting a short description of the inputs instead of the arrays."""
    try:
        return call(fn, *args, name=name, forbid=RULES["check_nis"])
    except CheckFailed as exc:
        text = str(exc)
        if " raised " not in text or "not implemented yet" in text or "tampering" in text:
            raise
        raise CheckFailed(f"{name} on {what} raised {text.split(' raised ', 1)[1]}") from None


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
            if shape and len(shape) >= 1 and " raised " in str(exc):
                raise failure(
                    f"{name} fails on a stack ({what}): it must work for any number of leading axes. "
                    "np.linalg.solve(S, y[..., None])[..., 0] and np.einsum('...i,...i->...', y, that) do",
                    str(exc),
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
            hint = _nis_hints(y, S, got, shape, dtype_of(out)) or "the NIS is yᵀ S⁻¹ y"
            label, given = (what.split(" y = ", 1) + [""])[:2]  # the case's name; its numbers go below
            raise failure(
                f"{name} is wrong on {label}: {hint}",
                f"On {label}{' with y = ' + given if given else ''}: "
                f"{'entry ' + str(tuple(int(i) for i in k)) + ' is ' if shape else 'it is '}"
                f"{float(np.asarray(got)[k]):.6g}, expected yᵀ S⁻¹ y = {float(np.asarray(want)[k]):.6g}",
            )
    print(f"✓ {name} gives 0.323 for the lesson's innovation and matches yᵀ S⁻¹ y on stacks (seed {seed})")


# --- chi2_bounds --------------------------------------------------------------------------------------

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
        out = call(candidate, *args, name=name, forbid=RULES["check_chi2_bounds"])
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
            hint = diagnose(
                [lo, hi],
                want,
                Band(dof, n, 0.95 if conf is None else conf),
                BOUNDS_MISTAKES,
                close=_bounds_close,
            )
            raise failure(
                f"{name}{args} is wrong: "
                + (hint or "the band is (χ²(α/2, n·dof), χ²(1 − α/2, n·dof)) / n with α = 1 − confidence"),
                f"{name}{args} = ({lo:.4f}, {hi:.4f}), expected ({want[0]:.4f}, {want[1]:.4f})",
            )
    print(
        f"✓ {name} matches scipy: one NIS of a range-bearing sighting lies in "
        f"[{ekf_ref.chi2_bounds(2)[0]:.3f}, {ekf_ref.chi2_bounds(2)[1]:.2f}], the average of 50 in "
        f"[{ekf_ref.chi2_bounds(2, 50)[0]:.2f}, {ekf_ref.chi2_bounds(2, 50)[1]:.2f}] (and {len(cases) - 2} more, seed {seed})"
    )
