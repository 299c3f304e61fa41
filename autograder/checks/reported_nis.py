"""The NIS a learner's localizer reports next to its estimates: NaN where nothing was seen, and
yᵀ S⁻¹ y of each sighting's own innovation y and S elsewhere (:func:`judge_reported_nis`).

A filter whose estimates are the reference EKF's tick for tick has each NIS it reports compared
with the replayed tick's, and a wrong one is named by the mistake that reproduces it at every
sighting (:data:`NIS_REPORT_MISTAKES`: yᵀ y, yᵀ S y, after the update, S without R, ...) or by what
was measured; a different but consistent filter must have its own NIS in the same band as the
recomputed one.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import ekf_ref

from ..errors import CheckFailed
from ..kernel.calls import quiet
from .assessment import CONFIDENCE, MAX_OUTSIDE, fractions_outside, run_average, step_nis
from .kit import Tol
from .mistakes import Mistake, diagnose
from .replay import Tick, replay, tick_matches


class Sightings(NamedTuple):
    """Every sighting of a replayed tick, flattened: the innovation y (n, 2) wrapped and y_raw not,
    its S (n, 2, 2), R, the innovation after that sighting's own update, y_after (n, 2), and the
    index of each sighting's tick among the ticks (n,), for a tick's average."""

    y: np.ndarray
    y_raw: np.ndarray
    S: np.ndarray
    R: np.ndarray
    y_after: np.ndarray
    tick: np.ndarray

    def quadratic(self, y, S) -> np.ndarray:
        return np.einsum("ni,ni->n", y, np.linalg.solve(S, y[..., None])[..., 0])

    def nis(self) -> np.ndarray:
        return self.quadratic(self.y, self.S)


def sightings(batch, tick: Tick) -> Sightings:
    """The sightings of ``tick`` (replayed on ``batch``) in the order of ``batch.visible``'s True entries."""
    seen = batch.visible
    y_after = np.full(tick.y.shape, np.nan)
    for j, lm in enumerate(batch.landmarks):
        m = seen[..., j]
        if m.any():
            y_after[m, j] = ekf_ref.range_bearing_residual(
                batch.z[m, j], ekf_ref.range_bearing_h(tick.x_post[m, j], lm)
            )
    ticks = np.broadcast_to(np.arange(seen[..., 0].size).reshape(seen.shape[:-1])[..., None], seen.shape)
    return Sightings(tick.y[seen], tick.y_raw[seen], tick.S[seen], batch.R, y_after[seen], ticks[seen])


def _tick_mean(c: Sightings) -> np.ndarray:
    nis = c.nis()
    total = np.bincount(c.tick, weights=nis)
    count = np.bincount(c.tick)
    return (total / np.maximum(count, 1))[c.tick]


#: What a NIS that is not yᵀ S⁻¹ y usually is, computed from each sighting's own y and S.
NIS_REPORT_MISTAKES = [
    Mistake(
        "yᵀ y, the squared length of the innovation without S⁻¹: NIS = y @ np.linalg.solve(S, y)",
        lambda c: np.einsum("ni,ni->n", c.y, c.y),
    ),
    Mistake(
        "yᵀ S y: S where S⁻¹ belongs — NIS = y @ np.linalg.solve(S, y)",
        lambda c: np.einsum("ni,nij,nj->n", c.y, c.S, c.y),
    ),
    Mistake(
        "half of yᵀ S⁻¹ y: divided by the two measurement dimensions? The NIS is the plain quadratic form",
        lambda c: 0.5 * c.nis(),
    ),
    Mistake(
        "the square root of yᵀ S⁻¹ y (a Mahalanobis distance): the NIS is its square",
        lambda c: np.sqrt(c.nis()),
    ),
    Mistake(
        "computed after the update: y must be the innovation of the update itself, z − h(x⁻), not z − h(x⁺)",
        lambda c: c.quadratic(c.y_after, c.S),
    ),
    Mistake(
        "computed with S without its R: S = H P⁻ Hᵀ + R, the S of the update",
        lambda c: c.quadratic(c.y, c.S - c.R),
    ),
    Mistake(
        "computed from the bearing innovation before it is wrapped (it shows only near ±180°): use the "
        "wrapped y of the update",
        lambda c: c.quadratic(c.y_raw, c.S),
    ),
    Mistake(
        "the average of the tick's sightings, stored in each of them: store each sighting's own NIS",
        _tick_mean,
    ),
]

#: A reported NIS matches what a mistake gives to this tolerance.
NIS_MATCH = Tol(1e-9, 1e-5)


def reported_nis_cause(got: np.ndarray, case: Sightings) -> str:
    """What a reported NIS ``got`` (n,) is, when it is not yᵀ S⁻¹ y: the mistake that reproduces it
    at every sighting, or what was measured and the candidates, most likely first."""
    want = case.nis()
    hint = diagnose(got, want, case, NIS_REPORT_MISTAKES, close=NIS_MATCH.close)
    if hint:
        return f"it is {hint}"
    bad = ~np.isclose(got, want, rtol=1e-5, atol=1e-9)
    ratio = got[bad] / np.where(want[bad] > 0, want[bad], np.nan)
    small = float(np.mean(ratio < 1))
    measured = (
        f"{bad.mean():.0%} of the sightings differ; there, yours is smaller at {small:.0%} of them, "
        f"{np.nanmin(ratio):.3g} to {np.nanmax(ratio):.3g} times yᵀ S⁻¹ y (median {np.nanmedian(ratio):.3g})"
    )
    if bad.mean() < 0.2:
        candidates = [
            "a bearing innovation that is not wrapped (it shows only near ±180°)",
            "another sighting's NIS in this slot (the index j of the loop?)",
            "an average over the tick's sightings",
        ]
    elif np.nanmax(ratio) - np.nanmin(ratio) < 1e-6 * np.nanmax(np.abs(ratio)):
        candidates = [f"a constant factor {np.nanmedian(ratio):.3g} in the formula"]
    elif small >= 0.5:
        candidates = [
            "computed after the update (from z − h(x⁺))",
            "S⁻¹ left out or replaced by S (yᵀ y, yᵀ S y)",
            "the innovation of another sighting or tick",
        ]
    else:
        candidates = [
            "S without its R, or with P instead of P⁻",
            "a bearing innovation that is not wrapped",
            "the innovation of another sighting or tick",
        ]
    return f"no classic mistake reproduces it: {measured}. Candidates, most likely first: " + "; ".join(
        f"({n}) {c}" for n, c in enumerate(candidates, 1)
    )


def judge_reported_nis(batch, xs, Ps, nis, name, tick: Tick | None = None):
    """The NIS the learner reports: NaN where nothing was seen, yᵀ S⁻¹ y of each sighting elsewhere
    (``tick``: the replayed tick its estimates equal, when they do)."""
    visible = batch.visible
    missing = visible & ~np.isfinite(nis)
    if missing.any():
        i, k, j = np.argwhere(missing)[0]
        frac = missing.sum() / visible.sum()
        raise CheckFailed(
            f"{name}: the NIS of the sighting of landmark {j} at step {k} (run {i}) is missing (NaN), like "
            f"{frac:.0%} of all sightings: store y @ np.linalg.solve(S, y) for every update"
        )
    extra = ~visible & np.isfinite(nis)
    if extra.any():
        i, k, j = np.argwhere(extra)[0]
        raise CheckFailed(
            f"{name}: nis[{k}, {j}] (run {i}) is {nis[i, k, j]:.3g} but landmark {j} was not seen at step "
            f"{k}: leave NaN where there is no sighting (start from np.full((T, L), np.nan))"
        )
    if np.any(nis[visible] < 0):
        raise CheckFailed(f"{name}: a NIS is negative; NIS = yᵀ S⁻¹ y is a squared length")
    if tick is None:
        with quiet():
            reference = replay(batch, xs, Ps)
            if tick_matches(reference, xs, Ps).all():
                tick = reference
    if tick is not None:
        _reported_nis_is_the_ticks(batch, nis, name, tick)
    else:
        _reported_nis_in_its_band(batch, xs, nis, name)


def _reported_nis_is_the_ticks(batch, nis, name, tick: Tick) -> None:
    """A filter that is the reference step for step: each NIS it reports is compared one to one."""
    visible = batch.visible
    good = np.abs(nis - tick.nis) <= 1e-5 * (1 + np.abs(tick.nis))
    bad = visible & ~good
    if bad.any():
        i, k, j = np.argwhere(bad)[0]
        with quiet():
            why = reported_nis_cause(nis[visible], sightings(batch, tick))
        raise CheckFailed(
            f"{name}: your estimates are right, but the NIS you report is not yᵀ S⁻¹ y (with y = z − h(x⁻) "
            f"and S = H P⁻ Hᵀ + R of each update): {why}.\n\n"
            f"  the first that differs: landmark {j} at step {k} (run {i}), yours {nis[i, k, j]:.4g}, "
            f"expected {tick.nis[i, k, j]:.4g}"
        )


def _reported_nis_in_its_band(batch, xs, nis, name) -> None:
    """A different but consistent filter: its own NIS must then pass the same band."""
    avg = run_average(np.where(batch.visible.any(-1), step_nis(nis), np.nan))
    band = ekf_ref.chi2_bounds(2, xs.shape[0], CONFIDENCE)
    above, below = fractions_outside(avg, *band)
    if max(above, below) > MAX_OUTSIDE:
        side = (
            "above it: the innovations are larger than your S says"
            if above >= below
            else "below it: your S is larger than the innovations — R or Q inflated (3·R?), which the "
            "estimates tolerate but the NIS shows"
        )
        raise CheckFailed(
            f"{name}: your estimates are consistent, but the NIS you report is not: its run average is "
            f"{side}. NIS = yᵀ S⁻¹ y with the innovation y and S = H P⁻ Hᵀ + R of each update.\n\n"
            f"  outside the band [{band[0]:.2f}, {band[1]:.2f}] at {max(above, below):.0%} of the steps"
        )
