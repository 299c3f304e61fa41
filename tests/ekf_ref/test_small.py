"""The written-out 3-state/2-measurement step (ekf_ref._small) against the numpy algebra.

``ekf_step`` takes the float kernel when every input is a float64 array of the lesson's shapes;
``ekf_predict`` followed by ``ekf_update`` always runs the numpy products. Both must give the same
numbers, the same errors, and call the model functions the same way.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ekf_ref import ekf_predict, ekf_step, ekf_update, range_bearing_residual, subtract_residual


def _spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + 0.1 * np.eye(n))


def _problem(rng):
    """Model functions returning fixed random arrays: any F, H, x', z' at all."""
    F = rng.normal(size=(3, 3))
    H = rng.normal(size=(2, 3))
    xp = rng.normal(size=3)
    zp = rng.normal(size=2)
    return {
        "x": rng.normal(size=3),
        "P": _spd(rng, 3, 10.0 ** rng.uniform(-4, 2)),
        "u": rng.normal(size=2),
        "z": rng.normal(size=2),
        "Q": _spd(rng, 3, 10.0 ** rng.uniform(-6, 0)),
        "R": _spd(rng, 2, 10.0 ** rng.uniform(-6, 0)),
        "f": lambda x, u: xp,
        "h": lambda x: zp,
        "F_jac": lambda x, u: F,
        "H_jac": lambda x: H,
    }


def _both(p, residual=range_bearing_residual, validate=True):
    step = ekf_step(
        p["x"], p["P"], p["u"], p["z"], p["Q"], p["R"], p["f"], p["h"], p["F_jac"], p["H_jac"],
        residual, validate=validate,
    )  # fmt: skip
    pred = ekf_predict(p["x"], p["P"], p["u"], p["Q"], p["f"], p["F_jac"], validate=validate)
    up = ekf_update(pred.x, pred.P, p["z"], p["R"], p["h"], p["H_jac"], residual, validate=validate)
    return step, up


@pytest.mark.parametrize("validate", [True, False])
def test_kernel_equals_the_numpy_algebra_on_random_problems(validate, monkeypatch):
    import ekf_ref.filters

    used = []
    kernel = ekf_ref.filters.step_3_2
    monkeypatch.setattr(ekf_ref.filters, "step_3_2", lambda *a: (used.append(1), kernel(*a))[1])
    rng = np.random.default_rng(2026)
    worst = 0.0
    for _ in range(2000):
        step, up = _both(_problem(rng), validate=validate)
        for name, a, b in zip(step._fields, step, up, strict=True):
            assert a.shape == b.shape, name
            worst = max(worst, float(np.abs(a - b).max() / max(1.0, np.abs(b).max())))
    assert worst < 1e-9, worst
    assert len(used) == 2000  # every step went through the kernel


def test_kernel_results_are_symmetric_separate_writable_arrays():
    step, _ = _both(_problem(np.random.default_rng(1)))
    np.testing.assert_array_equal(step.P, step.P.T)
    np.testing.assert_array_equal(step.S, step.S.T)
    before = step.P.copy()
    step.x[:] = 99.0
    np.testing.assert_array_equal(step.P, before)
    assert all(a.flags.writeable for a in (step.x, step.P, step.S, step.K))


def test_a_lesson_step_matches_the_hand_written_update():
    """The chapter-5 bearing update of the seed, as a 3-state step: pose (2, 1, 0.3), landmark (5, 5)."""
    from ekf_ref import range_bearing_H, range_bearing_h, unicycle_F, unicycle_f

    lm = np.array([5.0, 5.0])
    x = np.array([2.0, 1.0, 0.3])
    P, Q, R = np.diag([0.04, 0.04, 0.01]), np.diag([1e-4, 1e-4, 1e-4]), np.diag([0.01, 0.01])
    u, z = np.array([0.0, 0.0]), np.array([5.1, 0.5])
    step = ekf_step(
        x,
        P,
        u,
        z,
        Q,
        R,
        unicycle_f,
        lambda s: range_bearing_h(s, lm),
        unicycle_F,
        lambda s: range_bearing_H(s, lm),
    )
    Pp = P + Q
    H = range_bearing_H(x, lm)
    S = H @ Pp @ H.T + R
    K = Pp @ H.T @ np.linalg.inv(S)
    y = z - range_bearing_h(x, lm)
    np.testing.assert_allclose(step.x, x + K @ y, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(step.S, S, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(step.K, K, rtol=1e-12, atol=1e-15)


def test_models_are_called_once_each_in_the_numpy_paths_order():
    calls = []
    p = _problem(np.random.default_rng(3))
    for name in ("f", "h", "F_jac", "H_jac"):
        fun = p[name]
        p[name] = lambda *a, _f=fun, _n=name: (calls.append(_n), _f(*a))[1]
    ekf_step(p["x"], p["P"], p["u"], p["z"], p["Q"], p["R"], p["f"], p["h"], p["F_jac"], p["H_jac"])
    order = list(calls)
    calls.clear()
    pred = ekf_predict(p["x"], p["P"], p["u"], p["Q"], p["f"], p["F_jac"])
    ekf_update(pred.x, pred.P, p["z"], p["R"], p["h"], p["H_jac"])
    assert order == calls == ["F_jac", "f", "h", "H_jac"]


def _error(fun):
    with pytest.raises(ValueError) as info:
        fun()
    return str(info.value)


def _bad(p, key, value):
    q = dict(p)
    q[key] = value
    return q


BAD = {
    "nan in x": ("x", np.array([0.0, np.nan, 0.0])),
    "P not symmetric": ("P", np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])),
    "P not PSD": ("P", np.diag([1.0, -1.0, 1.0])),
    "inf in P": ("P", np.diag([1.0, np.inf, 1.0])),
    "Q not PSD": ("Q", np.diag([1.0, 1.0, -1e-3])),
    "nan in z": ("z", np.array([np.nan, 0.0])),
    "R not symmetric": ("R", np.array([[1.0, 0.2], [0.0, 1.0]])),
    "F_jac returns None": ("F_jac", lambda x, u: None),
    "F_jac returns (3, 2)": ("F_jac", lambda x, u: np.zeros((3, 2))),
    "f returns inf": ("f", lambda x, u: np.array([0.0, np.inf, 0.0])),
    "h returns a string": ("h", lambda x: "r, phi"),
    "H_jac transposed": ("H_jac", lambda x: np.zeros((3, 2))),
    "H_jac returns nan": ("H_jac", lambda x: np.full((2, 3), np.nan)),
}


@pytest.mark.parametrize("case", list(BAD))
def test_the_kernels_errors_are_the_numpy_paths_errors(case):
    p = _bad(_problem(np.random.default_rng(4)), *BAD[case])
    step_error = _error(lambda: _both_step(p))
    split_error = _error(lambda: _split(p))
    assert step_error == split_error
    name = BAD[case][0]
    assert step_error.startswith(f"{name}:"), step_error


def _both_step(p):
    return ekf_step(p["x"], p["P"], p["u"], p["z"], p["Q"], p["R"], p["f"], p["h"], p["F_jac"], p["H_jac"])


def _split(p):
    pred = ekf_predict(p["x"], p["P"], p["u"], p["Q"], p["f"], p["F_jac"])
    return ekf_update(pred.x, pred.P, p["z"], p["R"], p["h"], p["H_jac"])


def test_a_singular_S_gives_what_numpy_gives():
    p = _problem(np.random.default_rng(5))
    p["H_jac"] = lambda x: np.zeros((2, 3))
    p["R"] = np.zeros((2, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        step, up = _both(p)
    for a, b in zip(step, up, strict=True):
        np.testing.assert_array_equal(a, b)  # nan where numpy has nan


def test_other_inputs_take_the_numpy_path_with_the_same_result():
    p = _problem(np.random.default_rng(6))
    F, H = p["F_jac"](None, None), p["H_jac"](None)
    variants = {
        "F_jac returns nested lists": (_bad(p, "F_jac", lambda x, u: F.tolist()), subtract_residual),
        "H_jac returns float32": (_bad(p, "H_jac", lambda x: H.astype(np.float32)), subtract_residual),
        "residual returns a list": (p, lambda z, zp: list(z - zp)),
        "x is a list": (_bad(p, "x", p["x"].tolist()), range_bearing_residual),
    }
    for label, (q, residual) in variants.items():
        step, up = _both(q, residual=residual)
        for a, b in zip(step, up, strict=True):
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-12, err_msg=label)


def test_unvalidated_step_with_a_nested_list_jacobian_still_works():
    p = _problem(np.random.default_rng(7))
    F = p["F_jac"](None, None)
    step, up = _both(_bad(p, "F_jac", lambda x, u: F.tolist()), validate=False)
    np.testing.assert_allclose(step.P, up.P, rtol=1e-12)


@pytest.mark.parametrize("name", ["Q", "R"])
def test_a_noise_covariance_changed_in_place_between_steps_is_read_and_checked_again(name):
    # The kernel remembers checked Q and R by their contents: a change must show in the numbers
    # (no stale entries) and in the checks.
    p = _problem(np.random.default_rng(8))
    C = p[name]
    _both(p)
    C *= 4.0  # still a covariance, a different one
    step, up = _both(p)
    for a, b in zip(step, up, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)
    unchanged = _both(_bad(p, name, C / 4.0))[0]
    assert not np.allclose(step.P, unchanged.P)
    C[0, 0] = -1.0
    with pytest.raises(ValueError, match=f"^{name}: covariance is not positive semi-definite"):
        _both_step(p)
