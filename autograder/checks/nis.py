"""Checks of chapter 9's consistency statistics: ``nis(y, S)``, the quadratic form ``yᵀ S⁻¹ y`` over any
leading axes, and ``chi2_bounds(dof, n, confidence=0.95)``, the two-sided band of the average of ``n``
chi²(dof) values, compared with scipy. A wrong value is matched against ``yᵀ S y``, the square root,
a diagonal-only S and a division by m; a wrong band against one-sided tails, the bounds of the sum,
the wrong degrees of freedom, an ignored confidence and swapped ends. Both are declarations
(:class:`~.kit.FunctionCheck`): the kernel returns what the learner's function gave at the cases,
the expected values are computed here.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import ekf_ref
from ekf_ref import nis as ref_nis
from ekf_ref.consistency import chi2_ppf

from ..errors import CheckFailed, failure
from ..kernel.gate import as_items, as_result
from .common import lowest_dtype, random_spd, worst_entry
from .kit import Answer, Case, Compare, FunctionCheck, Tol, check
from .mistakes import Mistake
from .reference_use import RULES

# --- nis ----------------------------------------------------------------------------------------------

NIS_RTOL = 1e-8
NIS_ATOL = 1e-10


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
        "S⁻¹ is missing: yᵀ y is the innovation's squared length; the NIS weighs it by S⁻¹, "
        "y @ np.linalg.solve(S, y)",
        lambda c: np.sum(c.y * c.y, axis=-1),
    ),
    Mistake(
        "the sign is flipped: the NIS is a sum of squares weighed by S⁻¹, never negative",
        lambda c: -c.quadratic(np.linalg.inv(c.S)),
    ),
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


def nis_cases(seed: int) -> list[Case]:
    """The lesson's bearing update, single vectors, and stacks."""
    rng = np.random.default_rng(seed)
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
    return [Case(label, (y, S), Innovation(y, S)) for label, y, S in cases]


def _nis_answer(value, case: Case, name: str) -> Answer:
    shape = case.data.y.shape[:-1]
    got = as_result(value, shape, f"{name} on {case.label}", "number" if shape == () else "array")
    return Answer((got,), lowest_dtype(value))


def _nis_error(name: str, msg: str, case: Case) -> CheckFailed:
    """An error, quoting the case's description instead of its arrays; on a stack, the leading axes."""
    raised = f"{name} on {case.label} raised {msg.split(' raised ', 1)[-1]}"
    if case.data.y.ndim == 1:
        return CheckFailed(raised)
    return failure(
        f"{name} fails on a stack ({case.label}): it must work for any number of leading axes. "
        "np.linalg.solve(S, y[..., None])[..., 0] and np.einsum('...i,...i->...', y, that) do",
        raised,
    )


def _nis_detail(got, want, name: str) -> str:
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    if want.ndim == 0:
        return f"It is {float(got):.6g}, expected yᵀ S⁻¹ y = {float(want):.6g}"
    k = worst_entry(got, want)
    return f"Entry {k} is {float(got[k]):.6g}, expected yᵀ S⁻¹ y = {float(want[k]):.6g}"


def _same_shape_close(rtol: float, atol: float):
    return lambda a, b: np.shape(a) == np.shape(b) and bool(np.allclose(a, b, rtol=rtol, atol=atol))


NIS = FunctionCheck(
    function="nis",
    params=("y", "S"),
    cases=nis_cases,
    reference=lambda c: (ref_nis(c.y, c.S),),
    output=_nis_answer,
    compare=(
        Compare(
            0,
            "",
            Tol(NIS_ATOL, NIS_RTOL),
            NIS_MISTAKES,
            "the NIS is yᵀ S⁻¹ y",
            _same_shape_close(1e-6, 1e-9),
            _nis_detail,
        ),
    ),
    rule=RULES["check_nis"],
    on_error=_nis_error,
    in_place=dict.fromkeys(
        ("y", "S"),
        "the caller's innovation and covariance are not the function's to change — compute into new arrays",
    ),
    success="{name} gives 0.323 for the lesson's innovation and matches yᵀ S⁻¹ y on stacks (seed {seed})",
)
check_nis = check("check_nis")(NIS)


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


def chi2_bounds_cases(seed: int) -> list[Case]:
    """One sighting and the average of 50 at the default 95 %, then others, some at 90 % or 99 %."""
    rng = np.random.default_rng(seed)
    cases = [(2, 1, None), (2, 50, None), (3, 1, None), (2, 20, 0.99)]
    for _ in range(6):
        cases.append(
            (int(rng.integers(1, 7)), int(rng.integers(1, 300)), float(rng.choice([0.9, 0.95, 0.99])))
        )
    return [
        Case(
            f"dof = {dof}, n = {n}" + ("" if conf is None else f", confidence = {conf:g}"),
            (dof, n) if conf is None else (dof, n, conf),
            Band(dof, n, 0.95 if conf is None else conf),
        )
        for dof, n, conf in cases
    ]


def _band_answer(value, case: Case, name: str) -> Answer:
    call, names = f"{name}{case.args}", ("low", "high")
    items = as_items(value, names, call, items="two numbers", arrays=True)
    band = [float(as_result(v, (), f"{call} ({end})", "number")) for end, v in zip(names, items, strict=True)]
    return Answer((np.array(band),), lowest_dtype(items))


def _band_detail(got, want, name: str) -> str:
    return f"{name} = ({got[0]:.4f}, {got[1]:.4f}), expected ({want[0]:.4f}, {want[1]:.4f})"


_ONE, _FIFTY = ekf_ref.chi2_bounds(2), ekf_ref.chi2_bounds(2, 50)

CHI2_BOUNDS = FunctionCheck(
    function="chi2_bounds",
    params=("dof", "n", "confidence"),
    cases=chi2_bounds_cases,
    reference=lambda b: (np.array(ekf_ref.chi2_bounds(b.dof, b.n, b.confidence)),),
    output=_band_answer,
    compare=(
        Compare(
            0,
            "band",
            Tol(1e-8, BOUNDS_RTOL),
            BOUNDS_MISTAKES,
            "the band is (χ²(α/2, n·dof), χ²(1 − α/2, n·dof)) / n with α = 1 − confidence",
            lambda a, b: bool(np.allclose(a, b, rtol=BOUNDS_RTOL)),
            _band_detail,
        ),
    ),
    rule=RULES["check_chi2_bounds"],
    success=f"{{name}} matches scipy: one NIS of a range-bearing sighting lies in [{_ONE[0]:.3f}, "
    f"{_ONE[1]:.2f}], the average of 50 in [{_FIFTY[0]:.2f}, {_FIFTY[1]:.2f}] (and 8 more, seed {{seed}})",
)
check_chi2_bounds = check("check_chi2_bounds")(CHI2_BOUNDS)
