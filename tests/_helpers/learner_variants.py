"""Learner answers to the statistical checks, written as a learner would: plain numpy, one run at a
time, each with at most one bug. Shared by the catch-rate tests (``tests/autograder/test_power.py``)
and ``bench/catch_rates.py``, which measures the same rates on an older checkout of the checks.

Each maker takes a bug name (None: the right answer) and returns the learner's function(s):
:func:`kf_pair` → ``(kf_predict, kf_update)`` for chapter 1's consistency check, :func:`step` →
``ekf_step`` for chapter 6's loop check, :func:`localizer` → ``run_localizer`` for chapter 6's
localizer check. The bug lists say which bugs each check is measured on: the mistakes the
chapter's messages name, Q and R wrong by 2× either way, and issue 13's cases.

Nothing here imports the checks; only ``ekf_ref.wrap_angle`` (which every version of ekf_ref has).
"""

from __future__ import annotations

import numpy as np

import ekf_ref

# --- chapter 1: kf_predict and kf_update ---------------------------------------------------------------

KF_BUGS = (
    "Q_x2",  # the filter's Q twice the true one ("Q counted twice")
    "Q_half",
    "R_x2",  # "R counted twice"
    "R_half",
    "no_Q",  # "Q left out of the predict"
    "R_div10",  # "R shrunk"
    "R_x10",
    "keeps_P",  # "an update that does not shrink P"
    "grows_P",  # "(I + K H) P"
    "joseph_no_KRK",  # "P reduced too much in the update": (I − KH) P (I − KH)ᵀ without + K R Kᵀ
    "minus_Ky",  # "a mean that moves the wrong way"
)


def kf_pair(bug: str | None = None):
    """``(kf_predict, kf_update)`` with one of :data:`KF_BUGS` (None: right)."""
    q = {"Q_x2": 2.0, "Q_half": 0.5, "no_Q": 0.0}.get(bug, 1.0)
    r = {"R_x2": 2.0, "R_half": 0.5, "R_div10": 0.1, "R_x10": 10.0}.get(bug, 1.0)

    def kf_predict(x, P, F, Q):
        return F @ x, F @ P @ F.T + q * Q

    def kf_update(x, P, z, H, R):
        R = r * R
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        y = z - H @ x
        x_new = x - K @ y if bug == "minus_Ky" else x + K @ y
        A = np.eye(len(x)) - K @ H
        if bug == "keeps_P":
            P_new = P
        elif bug == "grows_P":
            P_new = (np.eye(len(x)) + K @ H) @ P
        elif bug == "joseph_no_KRK":
            P_new = A @ P @ A.T
        else:
            P_new = A @ P
        return x_new, 0.5 * (P_new + P_new.T)

    return kf_predict, kf_update


def update_inv(x, P, z, H, R):
    """A right ``kf_update`` written another way: the gain through ``inv`` and the short form of P."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (z - H @ x), (np.eye(len(x)) - K @ H) @ P


def update_joseph(x, P, z, H, R):
    """A right ``kf_update`` in Joseph form, symmetrized."""
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    A = np.eye(len(x)) - K @ H
    P_new = A @ P @ A.T + K @ R @ K.T
    return x + K @ (z - H @ x), 0.5 * (P_new + P_new.T)


# --- chapter 6: ekf_step in the localizer loop -----------------------------------------------------------

STEP_BUGS = (
    "Q_x2",
    "Q_half",
    "Q_div10",
    "R_x2",
    "R_half",
    "no_Q",
    "R_x10",
    "no_wrap",
    "no_update",
    "H_sign",  # the bearing row's x and y entries
    "F_at_pred",
    "lin_at_prior",  # h and H at the estimate before the move
    "no_R",  # S = H P⁻ Hᵀ: R ignored (issue 13: "a step that ignores R")
    "none_keeps_prior",  # z is None: returns the estimate before the move, not the prediction
    "none_no_Q",  # z is None: predicts without Q
    "R_default",  # the lesson's R typed in, whatever R the step is given (issue 13: "where R matters")
    "Q_default",
)

#: The lesson's noise covariances, as a learner who types them in instead of using the arguments has them.
_DEFAULT_Q = np.diag(np.asarray(ekf_ref.scenario.DEFAULT_Q_STD) ** 2)
_DEFAULT_R = np.diag(np.asarray(ekf_ref.scenario.DEFAULT_R_STD) ** 2)


def step(bug: str | None = None):
    """``ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac)`` with one of :data:`STEP_BUGS`."""
    q = {"Q_x2": 2.0, "Q_half": 0.5, "Q_div10": 0.1, "no_Q": 0.0}.get(bug, 1.0)
    r = {"R_x2": 2.0, "R_half": 0.5, "R_x10": 10.0, "no_R": 0.0}.get(bug, 1.0)

    def ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        if bug == "R_default":
            R = _DEFAULT_R
        if bug == "Q_default" and np.any(Q):  # (the still steps of the loop pass Q = 0)
            Q = _DEFAULT_Q
        if z is None and bug == "none_keeps_prior":
            return x, P, None, None
        x_pred = f(x, u)
        F = F_jac(x_pred if bug == "F_at_pred" else x, u)
        qz = 0.0 if (z is None and bug == "none_no_Q") else q
        P_pred = F @ P @ F.T + qz * Q
        if z is None or bug == "no_update":
            return x_pred, P_pred, None, None
        at = x if bug == "lin_at_prior" else x_pred
        y = z - h(at)
        if bug != "no_wrap":
            y[1] = ekf_ref.wrap_angle(y[1])
        H = H_jac(at)
        if bug == "H_sign":
            H = H * np.array([[1.0, 1.0, 1.0], [-1.0, -1.0, 1.0]])
        S = H @ P_pred @ H.T + r * R
        K = np.linalg.solve(S, H @ P_pred).T
        A = np.eye(3) - K @ H
        P_new = A @ P_pred @ A.T + K @ (r * R) @ K.T
        return x_pred + K @ y, 0.5 * (P_new + P_new.T), y, S

    return ekf_step


# --- chapter 6: the whole localizer ----------------------------------------------------------------------

#: Bugs of the estimates (the verdict and the replayed probes see them).
LOCALIZER_BUGS = (
    "Q_x2",
    "Q_half",
    "Q_div10",  # issue 13: passes the NIS test alone
    "R_x2",
    "R_half",
    "no_Q",
    "R_x10",
    "R_div10",
    "no_wrap",
    "H_sign",
    "no_update",
    "wrong_landmark",
    "stores_prior",
    "last_only",
    "first_only",
    "F_at_pred",
    "lin_at_prior",
)
#: Bugs of the NIS the localizer reports (its estimates are right).
NIS_BUGS = (
    "nis_after_update",
    "nis_without_S",  # yᵀ y
    "nis_S_not_inverse",  # yᵀ S y
    "nis_half",  # NIS / 2
    "nis_tick_mean",  # the mean of the tick's sightings stored in every visible slot
    "nis_unwrapped",  # the NIS of the unwrapped residual (the update itself wraps)
    "nis_no_R",  # S without R in the NIS only
    "no_nis",
    "nis_zeros",
)
#: Right answers written differently from the reference.
LOCALIZER_ALTERNATIVES = ("reversed_order", "joint_update")


def _h(s, lm):
    dx, dy = lm[0] - s[0], lm[1] - s[1]
    return np.array([np.hypot(dx, dy), ekf_ref.wrap_angle(np.arctan2(dy, dx) - s[2])])


def _H(s, lm):
    dx, dy = lm[0] - s[0], lm[1] - s[1]
    r2 = dx * dx + dy * dy
    r = np.sqrt(r2)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / r2, -dx / r2, -1.0]])


def localizer(bug: str | None = None):
    """``run_localizer(scenario)`` with one of :data:`LOCALIZER_BUGS`, :data:`NIS_BUGS` or
    :data:`LOCALIZER_ALTERNATIVES` (None: right)."""
    q = {"Q_x2": 2.0, "Q_half": 0.5, "Q_div10": 0.1, "no_Q": 0.0}.get(bug, 1.0)
    r = {"R_x2": 2.0, "R_half": 0.5, "R_x10": 10.0, "R_div10": 0.1}.get(bug, 1.0)

    def run_localizer(scn):
        T, L = len(scn.controls), len(scn.landmarks)
        x, P = np.array(scn.x0, dtype=float), np.array(scn.P0, dtype=float)
        Q, R = q * scn.Q, r * scn.R
        xs, Ps, nis = [x], [P], np.full((T, L), np.nan)
        for k in range(T):
            u = scn.controls[k]
            x_before = x
            x = np.array(
                [x[0] + u[0] * np.cos(x[2]), x[1] + u[0] * np.sin(x[2]), ekf_ref.wrap_angle(x[2] + u[1])]
            )
            F_at = x if bug == "F_at_pred" else x_before
            F = np.array([[1, 0, -u[0] * np.sin(F_at[2])], [0, 1, u[0] * np.cos(F_at[2])], [0, 0, 1.0]])
            P = F @ P @ F.T + Q
            if bug == "stores_prior":  # the append sits between the predict and the updates
                xs.append(x)
                Ps.append(P)
            order = np.flatnonzero(scn.visible[k])
            if bug == "reversed_order":
                order = order[::-1]
            if bug == "joint_update" and len(order):
                lms = scn.landmarks[order]
                y = np.concatenate([scn.z[k, j] - _h(x, lm) for j, lm in zip(order, lms)])
                y[1::2] = ekf_ref.wrap_angle(y[1::2])
                H = np.vstack([_H(x, lm) for lm in lms])
                Rs = np.kron(np.eye(len(order)), R)
                S = H @ P @ H.T + Rs
                K = np.linalg.solve(S, H @ P).T
                x = x + K @ y
                A = np.eye(3) - K @ H
                P = A @ P @ A.T + K @ Rs @ K.T
                for i, j in enumerate(order):  # each sighting's NIS from the prior alone: a fair variant
                    Sj = S[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]
                    nis[k, j] = y[2 * i : 2 * i + 2] @ np.linalg.solve(Sj, y[2 * i : 2 * i + 2])
                order = []
            prior = (x, P)
            first_update = True
            for j in [] if bug == "no_update" else order:
                if bug == "last_only":  # x, P = ... after the loop: each update starts from the prior
                    x, P = prior
                lm = scn.landmarks[(j + 1) % L if bug == "wrong_landmark" else j]
                at = x_before if (bug == "lin_at_prior" and first_update) else x
                first_update = False
                y_raw = scn.z[k, j] - _h(at, lm)
                y = y_raw.copy()
                if bug != "no_wrap":
                    y[1] = ekf_ref.wrap_angle(y[1])
                H = _H(at, lm)
                if bug == "H_sign":
                    H[1, :2] *= -1
                S = H @ P @ H.T + R
                K = np.linalg.solve(S, H @ P).T
                x = x + K @ y
                A = np.eye(3) - K @ H
                P = A @ P @ A.T + K @ R @ K.T
                P = 0.5 * (P + P.T)
                nis[k, j] = _reported_nis(bug, y, y_raw, S, H, P, R, scn.z[k, j], x, lm)
                if bug == "first_only":
                    break
            if bug == "nis_tick_mean" and len(order):
                nis[k, order] = np.mean(nis[k, order])
            if bug != "stores_prior":
                xs.append(x)
                Ps.append(P)
        if bug == "no_nis":
            nis[:] = np.nan
        if bug == "nis_zeros":
            nis = np.nan_to_num(nis)
        return np.array(xs), np.array(Ps), nis

    return run_localizer


def _reported_nis(bug, y, y_raw, S, H, P_post, R, z, x_post, lm):
    """What a localizer with ``bug`` stores as the NIS of one sighting."""
    if bug == "nis_after_update":
        y_after = z - _h(x_post, lm)
        y_after[1] = ekf_ref.wrap_angle(y_after[1])
        return y_after @ np.linalg.solve(S, y_after)
    if bug == "nis_without_S":
        return y @ y
    if bug == "nis_S_not_inverse":
        return y @ S @ y
    if bug == "nis_half":
        return 0.5 * (y @ np.linalg.solve(S, y))
    if bug == "nis_unwrapped":
        return y_raw @ np.linalg.solve(S, y_raw)
    if bug == "nis_no_R":
        S0 = S - R
        return y @ np.linalg.solve(S0, y)
    return y @ np.linalg.solve(S, y)


def aliasing_localizer():
    """A right localizer whose estimate *is* the scenario's x0 array, updated in place
    (``x = scenario.x0; x += ...``): every row it appends is the same array, which ends as the
    last estimate (issue 13: a check blamed the landmarks, H or the wrap for it)."""
    right = localizer()

    def run_localizer(scn):
        xs, Ps, nis = right(scn)
        x = scn.x0  # the alias
        rows = []
        for row in xs:
            x[:] = row  # the in-place update a learner writes (x += K @ y)
            rows.append(x)
        return np.array(rows), Ps, nis

    return run_localizer


# --- the same answers for all runs at once, served run by run (for the catch-rate measurements) -----------
#
# A check's verdict depends only on what the learner's function returns, so a measurement over 200
# seeds may compute those returns for all runs at once (the same formulas, on stacks) and hand them
# out run by run. ``tests/autograder/test_power.py`` checks that these equal the one-run versions.


def _stack_h(x, lm):
    """range_bearing_h for poses (N, 3) and landmarks (N, 2)."""
    dx, dy = lm[:, 0] - x[:, 0], lm[:, 1] - x[:, 1]
    return np.stack([np.hypot(dx, dy), ekf_ref.wrap_angle(np.arctan2(dy, dx) - x[:, 2])], axis=-1)


def _stack_H(x, lm):
    dx, dy = lm[:, 0] - x[:, 0], lm[:, 1] - x[:, 1]
    r2 = dx * dx + dy * dy
    r = np.sqrt(r2)
    H = np.zeros((x.shape[0], 2, 3))
    H[:, 0, 0], H[:, 0, 1] = -dx / r, -dy / r
    H[:, 1, 0], H[:, 1, 1], H[:, 1, 2] = dy / r2, -dx / r2, -1.0
    return H


def _stack_move(x, u):
    return np.stack(
        [
            x[:, 0] + u[0] * np.cos(x[:, 2]),
            x[:, 1] + u[0] * np.sin(x[:, 2]),
            ekf_ref.wrap_angle(x[:, 2] + u[1]),
        ],
        axis=-1,
    )


def _stack_F(x, u):
    F = np.broadcast_to(np.eye(3), (x.shape[0], 3, 3)).copy()
    F[:, 0, 2] = -u[0] * np.sin(x[:, 2])
    F[:, 1, 2] = u[0] * np.cos(x[:, 2])
    return F


def _T(A):
    return np.swapaxes(A, -1, -2)


def _solve(S, b):
    return np.linalg.solve(S, b[..., None])[..., 0]


def _stack_update(x, P, z, lm, R, *, wrap=True, H_sign=None):
    """One update per row: returns x, P, y (wrapped unless not ``wrap``), y_raw, S, H."""
    y_raw = z - _stack_h(x, lm)
    y = y_raw.copy()
    if wrap:
        y[:, 1] = ekf_ref.wrap_angle(y[:, 1])
    H = _stack_H(x, lm)
    if H_sign is not None:
        H = H * H_sign
    S = H @ P @ _T(H) + R
    K = _T(np.linalg.solve(S, H @ P))
    A = np.eye(3) - K @ H
    P_new = A @ P @ _T(A) + K @ R @ _T(K)
    return x + (K @ y[..., None])[..., 0], 0.5 * (P_new + _T(P_new)), y, y_raw, S


def localizer_batch(batch, bug: str | None = None):
    """What :func:`localizer` ``(bug)`` returns for every run of a batched scenario: (N, T+1, 3),
    (N, T+1, 3, 3), (N, T, L)."""
    q = {"Q_x2": 2.0, "Q_half": 0.5, "Q_div10": 0.1, "no_Q": 0.0}.get(bug, 1.0)
    r = {"R_x2": 2.0, "R_half": 0.5, "R_x10": 10.0, "R_div10": 0.1}.get(bug, 1.0)
    N, T1 = batch.truth.shape[:2]
    T, L = T1 - 1, batch.landmarks.shape[0]
    Q, R = q * batch.Q, r * batch.R
    x = np.array(batch.x0, dtype=float)
    P = np.broadcast_to(np.asarray(batch.P0, dtype=float), (N, 3, 3)).copy()
    xs, Ps = [x], [P]
    nis = np.full((N, T, L), np.nan)
    sign = np.array([[1.0, 1.0, 1.0], [-1.0, -1.0, 1.0]]) if bug == "H_sign" else None
    for k in range(T):
        u = batch.controls[k]
        x_before = x
        x = _stack_move(x, u)
        F = _stack_F(x if bug == "F_at_pred" else x_before, u)
        P = F @ P @ _T(F) + Q
        stored = (x, P)
        vis = batch.visible[:, k]
        if bug == "joint_update":
            x, P = _joint_update(x, P, batch.z[:, k], vis, batch.landmarks, R, nis[:, k])
        elif bug != "no_update":
            prior = (x, P)
            first, done = np.ones(N, bool), np.zeros(N, bool)
            order = range(L - 1, -1, -1) if bug == "reversed_order" else range(L)
            for j in order:
                seen = vis[:, j] & ~done
                if not seen.any():
                    continue
                lm = np.broadcast_to(batch.landmarks[(j + 1) % L if bug == "wrong_landmark" else j], (N, 2))
                base_x, base_P = prior if bug == "last_only" else (x, P)
                at = np.where((first & (bug == "lin_at_prior"))[:, None], x_before, base_x)
                # h and H at `at`, the update itself from base: only lin_at_prior makes them differ
                y_raw = batch.z[:, k, j] - _stack_h(at, lm)
                y = y_raw.copy()
                if bug != "no_wrap":
                    y[:, 1] = ekf_ref.wrap_angle(y[:, 1])
                H = _stack_H(at, lm) * (1.0 if sign is None else sign)
                S = H @ base_P @ _T(H) + R
                K = _T(np.linalg.solve(S, H @ base_P))
                A = np.eye(3) - K @ H
                P_new = A @ base_P @ _T(A) + K @ R @ _T(K)
                P_new = 0.5 * (P_new + _T(P_new))
                x_new = base_x + (K @ y[..., None])[..., 0]
                value = _stack_reported_nis(bug, y, y_raw, S, R, batch.z[:, k, j], x_new, lm)
                nis[seen, k, j] = value[seen]
                x = np.where(seen[:, None], x_new, x)
                P = np.where(seen[:, None, None], P_new, P)
                first &= ~seen
                if bug == "first_only":
                    done |= seen
        if bug == "nis_tick_mean":
            count = vis.sum(-1)
            mean = np.where(vis, nis[:, k], 0.0).sum(-1) / np.maximum(count, 1)
            nis[:, k] = np.where(vis, mean[:, None], np.nan)
        xs.append(stored[0] if bug == "stores_prior" else x)
        Ps.append(stored[1] if bug == "stores_prior" else P)
    if bug == "no_nis":
        nis[:] = np.nan
    if bug == "nis_zeros":
        nis = np.nan_to_num(nis)
    return np.stack(xs, axis=1), np.stack(Ps, axis=1), nis


def _stack_reported_nis(bug, y, y_raw, S, R, z, x_post, lm):
    if bug == "nis_after_update":
        y_after = z - _stack_h(x_post, lm)
        y_after[:, 1] = ekf_ref.wrap_angle(y_after[:, 1])
        return np.einsum("ni,ni->n", y_after, _solve(S, y_after))
    if bug == "nis_without_S":
        return np.einsum("ni,ni->n", y, y)
    if bug == "nis_S_not_inverse":
        return np.einsum("ni,nij,nj->n", y, S, y)
    if bug == "nis_half":
        return 0.5 * np.einsum("ni,ni->n", y, _solve(S, y))
    if bug == "nis_unwrapped":
        return np.einsum("ni,ni->n", y_raw, _solve(S, y_raw))
    if bug == "nis_no_R":
        return np.einsum("ni,ni->n", y, _solve(S - R, y))
    return np.einsum("ni,ni->n", y, _solve(S, y))


def _joint_update(x, P, z, vis, landmarks, R, nis_k):
    """Every sighting of the tick in one stacked update, row by row (rows differ in what they see)."""
    x, P = x.copy(), P.copy()
    for i in np.flatnonzero(vis.any(-1)):
        order = np.flatnonzero(vis[i])
        lms = landmarks[order]
        y = np.concatenate([z[i, j] - _h(x[i], lm) for j, lm in zip(order, lms)])
        y[1::2] = ekf_ref.wrap_angle(y[1::2])
        H = np.vstack([_H(x[i], lm) for lm in lms])
        Rs = np.kron(np.eye(len(order)), R)
        S = H @ P[i] @ H.T + Rs
        K = np.linalg.solve(S, H @ P[i]).T
        for n, j in enumerate(order):
            Sj = S[2 * n : 2 * n + 2, 2 * n : 2 * n + 2]
            nis_k[i, j] = y[2 * n : 2 * n + 2] @ np.linalg.solve(Sj, y[2 * n : 2 * n + 2])
        A = np.eye(3) - K @ H
        x[i] = x[i] + K @ y
        P[i] = A @ P[i] @ A.T + K @ Rs @ K.T
    return x, P


def served_localizer(batch, bug: str | None = None):
    """A ``run_localizer(scenario)`` that hands out :func:`localizer_batch`'s rows for the run of
    ``batch`` whose x0 it is given (the checks call a localizer once per run, on a copy); a
    scenario that is not one of the batch's runs gets the one-run :func:`localizer`."""
    xs, Ps, nis = localizer_batch(batch, bug)
    rows = {np.asarray(x0, dtype=float).tobytes(): i for i, x0 in enumerate(batch.x0)}
    one_run = localizer(bug)

    def run_localizer(scn):
        i = rows.get(np.asarray(scn.x0, dtype=float).tobytes())
        if i is None or scn.z.shape != batch.z.shape[1:] or not np.array_equal(scn.z, batch.z[i]):
            return one_run(scn)
        return xs[i].copy(), Ps[i].copy(), nis[i].copy()

    return run_localizer


def _stack_step(bug, x, P, u, z, Q, R, lm):
    """:func:`step` ``(bug)`` for every row at once; z (N, 2) or None, lm (N, 2) or None."""
    q = {"Q_x2": 2.0, "Q_half": 0.5, "Q_div10": 0.1, "no_Q": 0.0}.get(bug, 1.0)
    r = {"R_x2": 2.0, "R_half": 0.5, "R_x10": 10.0, "no_R": 0.0}.get(bug, 1.0)
    if bug == "R_default":
        R = _DEFAULT_R
    if bug == "Q_default" and np.any(Q):
        Q = _DEFAULT_Q
    if z is None and bug == "none_keeps_prior":
        return x, P
    x_pred = _stack_move(x, u)
    F = _stack_F(x_pred if bug == "F_at_pred" else x, u)
    qz = 0.0 if (z is None and bug == "none_no_Q") else q
    P_pred = F @ P @ _T(F) + qz * Q
    if z is None or bug == "no_update":
        return x_pred, P_pred
    at = x if bug == "lin_at_prior" else x_pred
    y = z - _stack_h(at, lm)
    if bug != "no_wrap":
        y[:, 1] = ekf_ref.wrap_angle(y[:, 1])
    H = _stack_H(at, lm)
    if bug == "H_sign":
        H = H * np.array([[1.0, 1.0, 1.0], [-1.0, -1.0, 1.0]])
    S = H @ P_pred @ _T(H) + r * R
    K = _T(np.linalg.solve(S, H @ P_pred))
    A = np.eye(3) - K @ H
    P_new = A @ P_pred @ _T(A) + K @ (r * R) @ _T(K)
    return x_pred + (K @ y[..., None])[..., 0], 0.5 * (P_new + _T(P_new))


def served_step(batch, bug: str | None = None):
    """An ``ekf_step`` that looks its answer up in a table computed for every run of ``batch`` at
    once, following the loop the step check builds (one step per tick with the odometry and the
    first sighting, or z=None; a step with u = (0, 0), Q = 0 for each further sighting). An input
    not in the table (another loop, or after a singular S) gets the one-run :func:`step`."""
    table = {}
    N, T1 = batch.truth.shape[:2]
    x = np.array(batch.x0, dtype=float)
    P = np.broadcast_to(np.asarray(batch.P0, dtype=float), (N, 3, 3)).copy()
    still, no_q = np.zeros(2), np.zeros((3, 3))
    Q, R = np.asarray(batch.Q, dtype=float), np.asarray(batch.R, dtype=float)

    def record(rows, u, z, Qk, x_new, P_new):
        for n, i in enumerate(rows):
            key = (
                x[i].tobytes(),
                P[i].tobytes(),
                None if z is None else z[n].tobytes(),
                u.tobytes(),
                Qk.tobytes(),
            )
            table[key] = (x_new[n], P_new[n])

    try:
        for k in range(T1 - 1):
            vis = batch.visible[:, k]
            order = [np.flatnonzero(v) for v in vis]
            u = np.asarray(batch.controls[k], dtype=float)
            blind = np.flatnonzero(vis.sum(-1) == 0)
            if blind.size:
                xb, Pb = _stack_step(bug, x[blind], P[blind], u, None, Q, R, None)
                record(blind, u, None, Q, xb, Pb)
                x[blind], P[blind] = xb, Pb
            for slot in range(int(vis.sum(-1).max(initial=0))):
                rows = np.array([i for i in range(N) if len(order[i]) > slot], dtype=int)
                js = np.array([order[i][slot] for i in rows], dtype=int)
                z = batch.z[rows, k, js]
                uk, Qk = (u, Q) if slot == 0 else (still, no_q)
                xr, Pr = _stack_step(bug, x[rows], P[rows], uk, z, Qk, R, batch.landmarks[js])
                record(rows, uk, z, Qk, xr, Pr)
                x[rows], P[rows] = xr, Pr
    except np.linalg.LinAlgError:
        pass  # the rest is computed by the one-run step, which raises where the learner's would
    one = step(bug)

    def ekf_step(x, P, u, z, Q, R, f, h, F_jac, H_jac):
        key = (
            np.asarray(x, dtype=float).tobytes(),
            np.asarray(P, dtype=float).tobytes(),
            None if z is None else np.asarray(z, dtype=float).tobytes(),
            np.asarray(u, dtype=float).tobytes(),
            np.asarray(Q, dtype=float).tobytes(),
        )
        hit = table.get(key)
        if hit is None:
            return one(x, P, u, z, Q, R, f, h, F_jac, H_jac)
        return hit[0].copy(), hit[1].copy(), None, None

    return ekf_step
