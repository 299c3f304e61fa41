"""What a learner reads when a function raises, or returns a slightly wrong type: the call in one
line (arrays by shape, functions by name, numbers as π or with 4 decimals), the error with the line
of the learner's own cell, numpy's matrix-product mismatch in plain words, an empty message said
as such (autograder.kernel.gate, autograder.kernel.calls, and the checks that read them)."""

import linecache
import math
import textwrap

import numpy as np
from check_helpers import diagnosed, fails

import ekf_ref
from autograder.checks.angles import check_wrap_angle
from autograder.checks.learner_tests import check_jacobian_test
from autograder.checks.linearization import check_max_step_within
from autograder.checks.update import check_ekf_update
from autograder.kernel.calls import Recorder
from autograder.kernel.gate import args_text, error_text, number_text, raised_message
from autograder.wire import Callback, Outcome, Raised, decode_outcomes, encode_outcomes

_CELLS = [0]


def cell(source: str, name: str):
    """The function ``name`` defined by ``source`` run as a notebook cell is (IPython's file name for
    the cell, its source in linecache)."""
    _CELLS[0] += 1
    source = textwrap.dedent(source).lstrip("\n")
    filename = f"/tmp/ipykernel_1/{_CELLS[0]}.py"
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    namespace = {"np": np, "ekf_ref": ekf_ref}
    exec(compile(source, filename, "exec"), namespace)
    return namespace[name]


EKF_UPDATE_NO_HT = """
def ekf_update(x, P, z, R, h, H_jac):
    H = H_jac(x)
    S = H @ P @ H.T + R
    K = P @ H @ np.linalg.inv(S)
    y = z - h(x)
    return x + K @ y, P - K @ H @ P
"""


def test_a_raising_function_is_quoted_in_one_line_with_its_cell_line_and_a_plain_hint():
    text = diagnosed(
        check_ekf_update,
        cell(EKF_UPDATE_NO_HT, "ekf_update"),
        "ekf_update(x (3,), P (3, 3), z (2,), R (2, 2), h, H_jac) raised ValueError at "
        "`K = P @ H @ np.linalg.inv(S)` (line 4 of the cell that defines ekf_update)",
        "a matrix product A @ B where A has 3 columns and B has 2 rows (they must be equal): is a "
        "transpose missing?",
    )
    assert "ValueError: matmul: Input operand 1 has a mismatch" in text  # numpy's own text, in the details
    assert "[[" not in text and "0.04" not in text  # no raw array repr


def test_a_number_argument_is_written_as_the_checker_writes_numbers():
    wrap = cell(
        """
        def wrap_angle(a):
            w = np.array(a, dtype=float, copy=True)
            w = w - 2 * np.pi * np.floor((w + np.pi) / (2 * np.pi))
            w[...] = np.where(w == -np.pi, np.pi, w)
            return w
        """,
        "wrap_angle",
    )
    text = fails(check_wrap_angle, wrap, "wrap_angle(π) raised TypeError at `w[...] = np.where(")
    assert "3.14159" not in text
    assert number_text(np.pi) == "π" and number_text(-np.pi / 2) == "−π/2" and number_text(3 * np.pi) == "3π"
    assert number_text(np.e) == "2.7183" and number_text(0.3) == "0.3" and number_text(2.0) == "2.0"
    assert number_text(1e-7) == "1e-07" and number_text(-0.5) == "-0.5"


def test_the_call_is_described_by_shapes_and_names():
    args = (np.zeros(3), np.eye(3), 2.5, Callback("range_bearing_h"), [1.0, 2.0], np.float64(np.pi / 2))
    assert (
        args_text(args, ("x", "P", "dt", "h", "u", "a")) == "(x (3,), P (3, 3), 2.5, h, u (a list of 2), π/2)"
    )
    assert args_text((np.ones((2, 2)), Callback("range_bearing_h"))) == "(array (2, 2), range_bearing_h)"


def test_the_dot_mismatch_names_both_shapes():
    out = Outcome(
        raised=Raised("error", "ValueError", "shapes (3,3) and (2,3) not aligned: 3 (dim 1) != 2 (dim 0)")
    )
    text = str(raised_message("kalman_gain", out, (np.eye(3),), ("P",)))
    assert text.startswith(
        "kalman_gain(P (3, 3)) raised ValueError: a matrix product of a (3, 3) and a (2, 3): is a transpose missing?"
    )


def test_an_error_without_a_message_says_so():
    assert error_text(Raised("error", "AssertionError", "")) == "AssertionError (no message)"
    assert error_text(Raised("error", "AssertionError", "", "`assert a` (line 2 of a cell)")) == (
        "AssertionError at `assert a` (line 2 of a cell) (no message)"
    )
    too_tight = cell(
        """
        def test_jacobian(H_jac, h, x):
            assert np.array_equal(H_jac(x), ekf_ref.fd_jacobian(h, x))
        """,
        "test_jacobian",
    )
    text = fails(
        check_jacobian_test, too_tight, "It raised AssertionError at `assert np.array_equal(", "(no message)"
    )
    assert "AssertionError:" not in text


def test_the_cell_line_crosses_the_wire_and_a_file_outside_a_cell_gives_none():
    def outside(x):
        raise KeyError("k")

    inside = cell("def inside(x):\n    y = x + 1\n    return y[5]\n", "inside")
    outs = [
        Recorder(outside, "outside", ("x",))(np.zeros(2)),
        Recorder(inside, "inside", ("x",))(np.zeros(2)),
    ]
    assert outs[0].raised.line == ""
    assert outs[1].raised.line == "`return y[5]` (line 3 of the cell that defines inside)"
    assert decode_outcomes(encode_outcomes(outs)) == outs


def test_a_list_returned_by_fd_jacobian_is_named_in_the_test_that_calls_shape():
    fd_lists = cell(
        """
        def fd_jacobian(fun, x, eps=1e-6):
            cols = []
            for j in range(len(x)):
                s = np.zeros(len(x))
                s[j] = eps
                cols.append((np.asarray(fun(x + s)) - np.asarray(fun(x - s))) / (2 * eps))
            return [list(r) for r in zip(*cols)]
        """,
        "fd_jacobian",
    )

    def test_jacobian(H_jac, h, x):
        J, N = np.asarray(H_jac(x)), fd_lists(h, x)
        assert J.shape == N.shape
        assert np.allclose(J, N, atol=1e-6)

    text = diagnosed(
        check_jacobian_test,
        test_jacobian,
        "it uses a list as an array ('list' object has no attribute)",
        "the list is most likely what your fd_jacobian (exercise 2) returns: test_jacobian needs an array, "
        "so wrap it, np.asarray(fd_jacobian(h, x))",
    )
    assert "still wrong" not in text


def test_a_test_that_lets_an_extra_axis_through_is_told_so_in_one_with():
    def no_shape_check(H_jac, h, x):
        assert np.max(np.abs(np.asarray(H_jac(x)) - ekf_ref.fd_jacobian(h, x))) < 1e-6

    text = fails(check_jacobian_test, no_shape_check, "range_bearing_H with an extra leading axis, (1, 2, 3)")
    assert "with with" not in text


def max_step(x0, tol=0.05, y=3.0):
    """The reach in closed form: the positive root of (1 − s²) d² − 2 s tol d − (2 r0 tol + tol²)."""
    r0 = math.hypot(x0, y)
    s = x0 / r0
    a, b, c = 1 - s * s, -2 * s * tol, -(2 * r0 * tol + tol * tol)
    return (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)


def test_a_reach_in_an_array_of_one_is_told_to_return_a_number():
    text = fails(
        check_max_step_within,
        lambda x0, tol=0.05, y=3.0: np.array([max_step(x0, tol, y)]),
        "max_step_within(3.0) returned shape (1,), expected (): return a number: float(d)",
    )
    assert "reshape" not in text
