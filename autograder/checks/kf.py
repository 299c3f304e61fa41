"""Checks of chapter 1's linear Kalman filter: the predict step, the update step, and the two run
together on a simulated target, judged by their NIS.

``kf_predict(x, P, F, Q) -> (x, P)`` and ``kf_update(x, P, z, H, R) -> (x, P)`` are compared with
:func:`ekf_ref.kf_predict` / :func:`ekf_ref.kf_update` at random inputs, and a wrong answer is
matched against the usual slips (``F P`` for ``F P Fᵀ``, a forgotten ``Q``, ``S⁻¹`` on the wrong side
of the gain, ``(I + K H)``, ...). :func:`check_kf_consistency` then tracks a constant-velocity target
over Monte Carlo runs with the learner's two functions and asks whether the innovations are as large
as the filter's own covariance says they should be.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

import ekf_ref

from .common import VISIBLE_SEED, CheckFailed, as_result, call, call_on_copies, shape_of
from .common import grading_seed as grading_seed  # hidden cells call _fresh.grading_seed()
from .mistakes import Mistake, diagnose

#: Entries pass if |yours - expected| <= ATOL + RTOL·|expected|. Right formulas agree to ~1e-15;
#: every slip diagnosed here is off by more than 1e-3 at the random inputs used.
ATOL = 1e-8
RTOL = 1e-7
#: A returned covariance counts as symmetric if |P - Pᵀ| <= SYM_TOL·max|P| in every entry.
SYM_TOL = 1e-9

# The lesson's cart on a rail: position and velocity, one step of 1 s, measured position only.
LESSON_DT = 1.0
LESSON_Q_DENSITY = 0.1
LESSON_X = np.array([2.0, 1.0])
LESSON_P = np.diag([0.5**2, 0.3**2])
LESSON_Z = np.array([3.3])
LESSON_R = np.array([[0.4**2]])

# The consistency test: a target moving in the plane, its position measured every second.
NIS_DIMS = 2
NIS_DT = 1.0
NIS_Q_DENSITY = 0.1
NIS_R_STD = 1.0
NIS_P0_STD = (2.0, 2.0, 1.0, 1.0)
NIS_RUNS = 40
NIS_STEPS = 50
#: Two-sided confidence of the NIS acceptance band used for grading. The band of
#: ekf_ref.CONFIDENCE (95 %) would fail one correct filter in twenty; at 1 - 1e-6 a correct filter
#: fails once in a million gradings, while the band, [1.79, 2.23] around the expected 2 for
#: 40 × 50 innovations, stays far narrower than the slips it must catch: a forgotten Q averages ~65,
#: R/10 in the update ~4.2, 10 R ~0.95, an update that does not shrink P ~0.07 (see the tests,
#: which also run the reference filter at 200 seeds).
GRADING_CONFIDENCE = 1.0 - 1e-6
#: Steps at the start and end whose averages the feedback quotes, to show a trend.
TREND_STEPS = 10


def _close(a, b) -> bool:
    return bool(np.all(np.abs(a - b) <= ATOL + RTOL * np.abs(b)))


def _round(a, digits=4):
    return np.round(np.asarray(a, dtype=float), digits).tolist()


# --- random inputs --------------------------------------------------------------------------------


def random_covariance(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    """A random well-conditioned symmetric positive definite (n, n) matrix."""
    A = rng.normal(size=(n, n)) * scale
    return A @ A.T + 0.05 * scale**2 * np.eye(n)


def random_predict_case(rng: np.random.Generator):
    """(x, P, F, Q) of a constant-velocity model in 1 or 2 dimensions with random dt and q."""
    dims = int(rng.integers(1, 3))
    dt, q = rng.uniform(0.1, 2.0), rng.uniform(0.05, 2.0)
    n = 2 * dims
    return rng.normal(0, 3, n), random_covariance(rng, n), ekf_ref.cv_F(dt, dims), ekf_ref.cv_Q(dt, q, dims)


def random_update_case(rng: np.random.Generator, kind: str):
    """(x, P, z, H, R): ``kind`` "cv" measures position of a 1-D or 2-D constant-velocity state;
    "square" measures two quantities of a two-element state through a random invertible H (a
    radar reading position and Doppler velocity), where S⁻¹ on the wrong side changes the numbers."""
    if kind == "cv":
        dims = int(rng.integers(1, 3))
        H = ekf_ref.cv_H(dims)
    else:
        H = np.eye(2) + rng.uniform(-0.5, 0.5, (2, 2))
    m, n = H.shape
    x = rng.normal(0, 3, n)
    P = random_covariance(rng, n)
    R = random_covariance(rng, m, 0.7)
    z = H @ x + rng.normal(0, 1.5, m)
    return x, P, z, H, R


# --- returned values ------------------------------------------------------------------------------


def _unpack(out, n: int, name: str):
    """A returned (x, P) pair as a (n,) vector and a (n, n) matrix, with the usual shape slips named."""
    if not isinstance(out, (tuple, list)) or len(out) < 2:
        what = "None: did you forget `return x, P`?" if out is None else f"{type(out).__name__}"
        raise CheckFailed(f"{name} must return the pair (x, P), got {what}")
    x_out, P_out = out[0], out[1]
    shape_x, shape_P = shape_of(x_out), shape_of(P_out)
    if shape_x == (n, n) and shape_P == (n,):
        raise CheckFailed(f"{name} returned (P, x): return them in the order (x, P)")
    if shape_x in ((n, 1), (1, n)):
        raise CheckFailed(
            f"{name} returned x with shape {shape_x}, expected ({n},): vectors are 1-D in this course "
            "(F @ x with x of shape (n,) stays 1-D; a column crept in — use .ravel() or avoid reshape(-1, 1))"
        )
    x_arr = as_result(x_out, (n,), f"{name} (x)", "vector")
    P_arr = as_result(P_out, (n, n), f"{name} (P)", "matrix")
    return x_arr, P_arr


def _symmetric(P) -> bool:
    return bool(np.max(np.abs(P - P.T)) <= SYM_TOL * max(1.0, float(np.max(np.abs(P)))))


def _call_unchanged(candidate, name, args, arg_names):
    """Call the learner's function on copies and complain if it wrote into one of its inputs."""
    try:  # copies in the caller's dtype: an integer case stays integer
        out, changed = call_on_copies(
            candidate, dict(zip(arg_names, map(np.asarray, args), strict=True)), name=name
        )
    except CheckFailed as exc:
        msg = str(exc)
        shapes = [tuple(map(int, m.split(","))) for m in re.findall(r"\((\d+,\d+)\)", msg.replace(" ", ""))]
        squares = [sh for sh in shapes if sh[0] == sh[1]]
        if "broadcast" in msg and len(squares) >= 2 and squares[0] != squares[1]:
            msg += (
                f" — a {squares[0][0]} × {squares[0][0]} and a {squares[1][0]} × {squares[1][0]} matrix meet: "
                "an identity or zeros of a fixed size (np.eye(2))? Size it from the inputs, np.eye(len(x))"
            )
        elif "broadcast" in msg:
            msg += (
                " — `*` and `/` work entry by entry and need matching shapes: products of matrices are `@`, "
                "and dividing by a matrix S means multiplying by its inverse (np.linalg.inv or "
                "np.linalg.solve)"
            )
        elif any(s in msg for s in ("matmul", "shapes", "aligned", "dimension")):
            msg += (
                " — a product with mismatched shapes: with n states and m measurements, P is n × n, H "
                "is m × n, "
                "S = H P Hᵀ + R is m × m and K = P Hᵀ S⁻¹ is n × m (S⁻¹ multiplies from the right; "
                "np.linalg.solve(S, H @ P) is Kᵀ, so add .T)"
            )
        raise CheckFailed(msg) from None
    if changed:
        arg_name = changed[0]
        raise CheckFailed(
            f"{name} changed its argument {arg_name} in place (e.g. `{arg_name} += ...` or "
            f"`{arg_name}[...] = ...`): compute new arrays and return them, leave the inputs alone"
        )
    return out


# --- predict --------------------------------------------------------------------------------------


class PredictCase(NamedTuple):
    """The inputs of a linear predict: x (n,), P (n, n), F (n, n), Q (n, n)."""

    x: np.ndarray
    P: np.ndarray
    F: np.ndarray
    Q: np.ndarray


def _integer_inputs(c) -> bool:
    return any(np.asarray(v).dtype.kind in "iub" for v in c)


def _truncated(reference: Callable, part: str) -> Mistake:
    """The right ``part`` of the result, cut to whole numbers (what an integer array written into
    keeps), for cases given as integer arrays."""
    return Mistake(
        "the inputs were integer arrays here, and your result was cut to whole numbers: an array made "
        "with np.zeros_like(x) or x.copy() keeps x's integer dtype. Compute with F @ x and F @ P @ F.T + Q, "
        "or start from np.zeros(x.shape)",
        lambda c: np.trunc(getattr(reference(c), part)),
        _integer_inputs,
    )


def _kf_predicted(c: PredictCase):
    return ekf_ref.kf_predict(c.x, c.P, c.F, c.Q)


#: Ways to get the predicted mean x⁻ = F x wrong.
KF_PREDICT_MEAN_MISTAKES = [
    _truncated(_kf_predicted, "x"),
    Mistake("x @ F multiplies by Fᵀ: the mean is x⁻ = F x, `F @ x`", lambda c: c.F.T @ c.x),
    Mistake("x came back unchanged: the mean moves too, x⁻ = F x", lambda c: c.x),
]
#: Ways to get the predicted covariance P⁻ = F P Fᵀ + Q wrong.
KF_PREDICT_COVARIANCE_MISTAKES = [
    _truncated(_kf_predicted, "P"),
    Mistake("Q is missing: P⁻ = F P Fᵀ + Q (the prediction adds doubt)", lambda c: c.F @ c.P @ c.F.T),
    Mistake("this is F P (+ Q): the covariance is sandwiched, P⁻ = F P Fᵀ + Q", lambda c: c.F @ c.P + c.Q),
    Mistake("this is F P without Fᵀ and without Q: P⁻ = F P Fᵀ + Q", lambda c: c.F @ c.P),
    Mistake("this is Fᵀ P F + Q: the transpose goes on the right, F P Fᵀ", lambda c: c.F.T @ c.P @ c.F + c.Q),
    Mistake("this is F P F + Q: the second F must be transposed, F P Fᵀ", lambda c: c.F @ c.P @ c.F + c.Q),
    Mistake(
        "this is P + Q: P must also be carried through the dynamics, F P Fᵀ + Q (and if you wrote "
        "F * P * F.T: `*` multiplies entry by entry, which leaves a diagonal P as it is; use `@`)",
        lambda c: c.P + c.Q,
    ),
    Mistake(
        "`*` multiplies entry by entry: the matrix product is `@`, P⁻ = F @ P @ F.T + Q",
        lambda c: c.F * c.P * c.F.T + c.Q,
    ),
    Mistake(
        "Q is inside the sandwich, F (P + Q) Fᵀ: it is added after, P⁻ = F P Fᵀ + Q",
        lambda c: c.F @ (c.P + c.Q) @ c.F.T,
    ),
    Mistake("Q is added twice", lambda c: c.F @ c.P @ c.F.T + 2 * c.Q),
]


def _predict_hint(c: PredictCase, wrong: str, got, want) -> str:
    """What to say about the wrong part (``wrong``: "x" or "P") of a learner's predict."""
    if wrong == "x":
        return (
            diagnose(got, want, c, KF_PREDICT_MEAN_MISTAKES, close=_close) or "the predicted mean is x⁻ = F x"
        )
    hint = diagnose(got, want, c, KF_PREDICT_COVARIANCE_MISTAKES, close=_close)
    if hint is None and not _symmetric(got):
        return "P⁻ is not symmetric, and a covariance always is: F P Fᵀ + Q is symmetric when P and Q are"
    return hint or "P⁻ = F P Fᵀ + Q"


def check_kf_predict(candidate: Callable, *, seed: int | None = None, name: str = "kf_predict") -> None:
    """A learner's ``kf_predict(x, P, F, Q) -> (x, P)``: the lesson's cart, then random CV models."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    F0, Q0 = ekf_ref.cv_F(LESSON_DT), ekf_ref.cv_Q(LESSON_DT, LESSON_Q_DENSITY)
    cases = [("the lesson's cart", (LESSON_X, LESSON_P, F0, Q0))]
    cases += [(f"random case {k} (seed {seed})", random_predict_case(rng)) for k in range(1, 13)]
    # x, P and F typed as whole numbers, as a learner might: the result must not be truncated
    ints = (np.array([0, 1]), np.array([[2, 1], [1, 1]]), np.array([[1, 1], [0, 1]]), Q0)
    cases.append(("integer inputs (x, P and F given as int arrays)", ints))
    for label, (x, P, F, Q) in cases:
        out = _call_unchanged(candidate, name, (x, P, F, Q), ("x", "P", "F", "Q"))
        x_new, P_new = _unpack(out, x.shape[0], name)
        ref = ekf_ref.kf_predict(x, P, F, Q)
        if not (_close(x_new, ref.x) and _close(P_new, ref.P)):
            wrong = "x" if not _close(x_new, ref.x) else "P"
            got, want = (x_new, ref.x) if wrong == "x" else (P_new, ref.P)
            hint = _predict_hint(PredictCase(x, P, F, Q), wrong, got, want)
            raise CheckFailed(f"{name} on {label}: {wrong} = {_round(got)}, expected {_round(want)} — {hint}")
        if not _symmetric(P_new):
            raise CheckFailed(f"{name} on {label}: P is not symmetric")
    print(
        f"✓ {name} matches x⁻ = F x, P⁻ = F P Fᵀ + Q on the lesson's cart, 12 random models and integer inputs (seed {seed})"
    )


# --- update ---------------------------------------------------------------------------------------


class UpdateCase(NamedTuple):
    """The inputs of a linear update, x (n,), P (n, n), z (m,), H (m, n), R (m, m), and what the
    right update derives from them: the innovation y, its covariance S and the gain K. (A gain alone
    has no x or z: they are None there.)"""

    x: np.ndarray | None
    P: np.ndarray
    z: np.ndarray | None
    H: np.ndarray
    R: np.ndarray

    @property
    def y(self) -> np.ndarray:
        return self.z - self.H @ self.x

    @property
    def S(self) -> np.ndarray:
        return self.H @ self.P @ self.H.T + self.R

    @property
    def K(self) -> np.ndarray:
        return self.P @ self.H.T @ np.linalg.inv(self.S)

    @property
    def eye(self) -> np.ndarray:
        return np.eye(self.H.shape[1])


def _square(c: UpdateCase) -> bool:
    """As many measurements as states: only then can S⁻¹ stand on the wrong side of the gain."""
    return c.H.shape[0] == c.H.shape[1]


#: Ways to get the gain K = P Hᵀ S⁻¹ wrong, as chapter 1 names them.
KF_GAIN_MISTAKES = [
    Mistake("K = P Hᵀ S: S must be inverted, K = P Hᵀ S⁻¹", lambda c: c.P @ c.H.T @ c.S),
    Mistake("R is missing from S: S = H P Hᵀ + R", lambda c: c.P @ c.H.T @ np.linalg.inv(c.H @ c.P @ c.H.T)),
    Mistake("the gain has no P: K = P Hᵀ S⁻¹", lambda c: c.H.T @ np.linalg.inv(c.S)),
    Mistake(
        "this gain is S⁻¹ H P, which is Kᵀ: S⁻¹ goes on the right, K = P Hᵀ S⁻¹ "
        "(with np.linalg.solve(S, H @ P), don't forget the final .T)",
        lambda c: np.linalg.inv(c.S) @ c.H @ c.P,
        _square,
    ),
    Mistake(
        "this gain is S⁻¹ P Hᵀ: S⁻¹ goes on the right, K = P Hᵀ S⁻¹",
        lambda c: np.linalg.inv(c.S) @ c.P @ c.H.T,
        _square,
    ),
    Mistake(
        "P Hᵀ / S divides entry by entry; a matrix is inverted with np.linalg.solve or inv",
        lambda c: c.P @ c.H.T / c.S,
        _square,
    ),
]
#: Ways to get the posterior mean x̂ = x̂⁻ + K (z − H x̂⁻) wrong: every wrong gain, then the rest.
KF_UPDATE_MEAN_MISTAKES = [m.then(lambda c, K: c.x + K @ c.y) for m in KF_GAIN_MISTAKES] + [
    Mistake("the correction has the wrong sign: x̂ = x̂⁻ + K (z − H x̂⁻)", lambda c: c.x - c.K @ c.y),
    Mistake(
        "the innovation is z − H x̂⁻, measurement minus predicted measurement, not z alone",
        lambda c: c.x + c.K @ c.z,
    ),
    Mistake("x came back unchanged: the update moves the estimate by K y", lambda c: c.x),
]
#: Ways to get the posterior covariance P = (I − K H) P⁻ wrong.
KF_UPDATE_COVARIANCE_MISTAKES = [
    Mistake(
        "this is (I + K H) P: the update removes uncertainty, P = (I − K H) P⁻",
        lambda c: (c.eye + c.K @ c.H) @ c.P,
    ),
    Mistake("P came back unchanged: a measurement shrinks the uncertainty, P = (I − K H) P⁻", lambda c: c.P),
    Mistake("this is P (I − K H): the order matters, P = (I − K H) P⁻", lambda c: c.P @ (c.eye - c.K @ c.H)),
    Mistake(
        "this is (I − K H) P (I − K H)ᵀ without the + K R Kᵀ of the Joseph form",
        lambda c: (c.eye - c.K @ c.H) @ c.P @ (c.eye - c.K @ c.H).T,
    ),
    Mistake("this is P − K H: the covariance is (I − K H) P⁻, P − K H P⁻", lambda c: c.P - c.K @ c.H),
    Mistake(
        "this is twice the answer: symmetrizing is (P + Pᵀ) / 2, with the halving",
        lambda c: 2 * (c.eye - c.K @ c.H) @ c.P,
    ),
]


def _update_hint(c: UpdateCase, wrong: str, got, want) -> str:
    """What to say about the wrong part (``wrong``: "x" or "P") of a learner's update."""
    if wrong == "x":
        return diagnose(got, want, c, KF_UPDATE_MEAN_MISTAKES, close=_close) or (
            "x̂ = x̂⁻ + K (z − H x̂⁻) with K = P Hᵀ S⁻¹ and S = H P Hᵀ + R"
        )
    hint = diagnose(got, want, c, KF_UPDATE_COVARIANCE_MISTAKES, close=_close)
    if hint is None and not _symmetric(got):
        return "P is not symmetric: use (I − K H) P⁻ with the right K, or the Joseph form, and symmetrize"
    return hint or "P = (I − K H) P⁻"


def check_kf_update(candidate: Callable, *, seed: int | None = None, name: str = "kf_update") -> None:
    """A learner's ``kf_update(x, P, z, H, R) -> (x, P)``: the lesson's cart, then random updates."""
    seed = VISIBLE_SEED if seed is None else seed
    rng = np.random.default_rng(seed)
    x0, P0 = ekf_ref.kf_predict(
        LESSON_X, LESSON_P, ekf_ref.cv_F(LESSON_DT), ekf_ref.cv_Q(LESSON_DT, LESSON_Q_DENSITY)
    )
    cases = [("the lesson's cart", (x0, P0, LESSON_Z, ekf_ref.cv_H(), LESSON_R))]
    for k in range(1, 13):
        kind = "square" if k % 3 == 0 else "cv"
        what = "a position-and-velocity sensor" if kind == "square" else "a position sensor"
        cases.append((f"random case {k}, {what} (seed {seed})", random_update_case(rng, kind)))
    for label, (x, P, z, H, R) in cases:
        out = _call_unchanged(candidate, name, (x, P, z, H, R), ("x", "P", "z", "H", "R"))
        x_new, P_new = _unpack(out, x.shape[0], name)
        ref = ekf_ref.kf_update(x, P, z, H, R)
        if not (_close(x_new, ref.x) and _close(P_new, ref.P)):
            wrong = "x" if not _close(x_new, ref.x) else "P"
            got, want = (x_new, ref.x) if wrong == "x" else (P_new, ref.P)
            raise CheckFailed(
                f"{name} on {label}: {wrong} = {_round(got)}, expected {_round(want)} — "
                f"{_update_hint(UpdateCase(x, P, z, H, R), wrong, got, want)}"
            )
        if not _symmetric(P_new):
            raise CheckFailed(
                f"{name} on {label}: P is not symmetric (symmetrize it, or use the Joseph form)"
            )
    print(f"✓ {name} matches the Kalman update on the lesson's cart and 12 random ones (seed {seed})")


# --- the two together: NIS on a simulated target ------------------------------------------------------


class Tracks(NamedTuple):
    """Simulated constant-velocity targets: truth (runs, T+1, n), measurements z (runs, T, m), the
    filter's model F, Q, H, R and its initial estimate x0 (n,), P0 (n, n); the truth starts at a draw
    from N(x0, P0), so the initial covariance is honest."""

    truth: np.ndarray
    z: np.ndarray
    F: np.ndarray
    Q: np.ndarray
    H: np.ndarray
    R: np.ndarray
    x0: np.ndarray
    P0: np.ndarray


def simulate_tracks(
    seed: int,
    runs: int = NIS_RUNS,
    steps: int = NIS_STEPS,
    *,
    dims: int = NIS_DIMS,
    dt: float = NIS_DT,
    q: float = NIS_Q_DENSITY,
    r_std: float = NIS_R_STD,
) -> Tracks:
    """Targets that move by exactly the model the filter is given: x' = F x + w, z = H x + v."""
    rng = np.random.default_rng(seed)
    F, Q, H = ekf_ref.cv_F(dt, dims), ekf_ref.cv_Q(dt, q, dims), ekf_ref.cv_H(dims)
    R = r_std**2 * np.eye(dims)
    n = 2 * dims
    p0_std = np.resize(np.asarray(NIS_P0_STD, dtype=float), n)
    x0, P0 = np.zeros(n), np.diag(p0_std**2)
    LQ = np.linalg.cholesky(Q)
    truth = np.zeros((runs, steps + 1, n))
    truth[:, 0] = x0 + rng.standard_normal((runs, n)) * p0_std
    z = np.zeros((runs, steps, dims))
    for k in range(steps):
        truth[:, k + 1] = truth[:, k] @ F.T + rng.standard_normal((runs, n)) @ LQ.T
        z[:, k] = truth[:, k + 1] @ H.T + r_std * rng.standard_normal((runs, dims))
    return Tracks(truth, z, F, Q, H, R, x0, P0)


def filter_nis(predict: Callable, update: Callable, tracks: Tracks, *, names=("kf_predict", "kf_update")):
    """Run ``predict`` and ``update`` over every simulated run; return the NIS of every innovation
    (runs, T), computed from the filter's own prediction: ``y = z - H x⁻``, ``S = H P⁻ Hᵀ + R``."""
    F, Q, H, R = tracks.F, tracks.Q, tracks.H, tracks.R
    runs, steps, _ = tracks.z.shape
    n = tracks.x0.shape[0]
    out = np.zeros((runs, steps))
    for i in range(runs):
        x, P = tracks.x0.copy(), tracks.P0.copy()
        for k in range(steps):
            where = f" (run {i}, step {k})"
            x, P = _unpack(call(predict, x, P, F.copy(), Q.copy(), name=names[0]), n, names[0] + where)
            z = tracks.z[i, k]
            y = z - H @ x
            S = H @ P @ H.T + R
            try:
                out[i, k] = float(ekf_ref.nis(y, S))
            except ValueError:
                raise CheckFailed(
                    f"{names[0]}{where}: S = H P⁻ Hᵀ + R is singular, P⁻ = {_round(P, 3)}"
                ) from None
            x, P = _unpack(
                call(update, x, P, z.copy(), H.copy(), R.copy(), name=names[1]), n, names[1] + where
            )
    return out


def nis_verdict(values, m: int):
    """``(average, low, high, verdict)`` of NIS values (runs, T) of m-dimensional innovations, with
    the band of all ``runs × T`` values at :data:`GRADING_CONFIDENCE`."""
    values = np.asarray(values, dtype=float)
    avg = float(values.mean())
    low, high = ekf_ref.chi2_bounds(m, values.size, GRADING_CONFIDENCE)
    return avg, low, high, ekf_ref.verdict(avg, m, values.size, GRADING_CONFIDENCE)


def check_kf_consistency(
    predict: Callable, update: Callable, *, seed: int | None = None, name: str = "your filter"
) -> None:
    """Track simulated targets with the learner's ``kf_predict`` and ``kf_update`` and test the
    average NIS against its chi² band at :data:`GRADING_CONFIDENCE`."""
    seed = VISIBLE_SEED if seed is None else seed
    tracks = simulate_tracks(seed)
    values = filter_nis(predict, update, tracks)
    runs, steps = values.shape
    m = tracks.H.shape[0]
    avg, low, high, verdict = nis_verdict(values, m)
    summary = (
        f"averaged over {runs} runs × {steps} steps, the NIS of {name} is {avg:.2f}; an honest filter "
        f"averages {m} (it lands between {low:.2f} and {high:.2f} in {GRADING_CONFIDENCE:.4%} of gradings)"
    )
    if verdict == "consistent":
        print(f"✓ {name} is consistent: {summary} (seed {seed})")
        return
    trend = (
        f" The average over the first {TREND_STEPS} steps is {values[:, :TREND_STEPS].mean():.2f}, "
        f"over the last {TREND_STEPS} {values[:, -TREND_STEPS:].mean():.2f}."
    )
    if verdict == "over-confident":
        why = (
            "The innovations are larger than the filter's S says: its covariance is too small "
            "(over-confident). "
            "Usual causes: Q left out of the predict (the NIS then grows step after step), R shrunk, P "
            "reduced too "
            "much in the update, or a mean that moves the wrong way."
        )
    else:
        why = (
            "The innovations are smaller than the filter's S says: its covariance is too large "
            "(under-confident). "
            "Usual causes: an update that does not shrink P (or grows it, as (I + K H) P does), or Q or R "
            "counted twice."
        )
    raise CheckFailed(f"{name} is {verdict}: {summary}.{trend} {why} (seed {seed})")
