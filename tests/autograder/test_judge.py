"""The judge (autograder/run/judge.py): test cells decided in this process, the kernel only answering
calls.

- what a test cell may hold (:func:`judged_calls`);
- one definition per check, two transports: the same message in-process (the notebook's own visible
  test, ``ekf-course check``) and through a real kernel (grading);
- a fake kernel that answers anything at all: forged statuses, replies to other requests, malformed
  payloads of every shape, forged outcomes. It never earns more than the values it returns earn
  (property-based, with hypothesis).
"""

from __future__ import annotations

import base64
import json
import re
from queue import Empty

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ekf_ref
from autograder.checks.common import VISIBLE_SEED
from autograder.checks.kit import CHECKS
from autograder.checks.transport import LocalLearner
from autograder.checks.update import check_kf_update as _registers_check_kf_update  # noqa: F401
from autograder.errors import CheckFailed
from autograder.kernel import serve
from autograder.run.judge import (
    Call,
    GraderBroken,
    KernelGone,
    KernelLearner,
    NotJudgeable,
    judge_cell,
    judged_calls,
    load_checks,
)
from autograder.wire import dumps, loads

# --- the learner's functions the tests use ---------------------------------------------------------


def kf_update(x, P, z, H, R):
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    x_new = x + K @ (z - H @ x)
    P_new = (np.eye(len(x)) - K @ H) @ P
    return x_new, 0.5 * (P_new + P_new.T)


def kf_update_R_missing(x, P, z, H, R):
    return kf_update(x, P, z, H, 0 * R)


def kf_update_flipped(x, P, z, H, R):
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    return x + K @ (H @ x - z), (np.eye(len(x)) - K @ H) @ P


def kf_update_in_place(x, P, z, H, R):
    x_new, P_new = kf_update(x, P, z, H, R)
    x[...] = x_new
    return x_new, P_new


def kf_update_raises(x, P, z, H, R):
    raise ValueError("shapes do not match")


def kf_update_returns_object(x, P, z, H, R):
    return object()


def kf_update_raises_interrupt(x, P, z, H, R):
    raise KeyboardInterrupt


def range_bearing_H(x, landmark):
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    r2 = dx * dx + dy * dy
    r = np.sqrt(r2)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / r2, -dx / r2, -1.0]])


def range_bearing_H_transposed(x, landmark):
    return range_bearing_H(x, landmark).T


def range_bearing_H_sign(x, landmark):
    H = range_bearing_H(x, landmark)
    H[1, 0] *= -1
    return H


def unicycle_f(x, u):
    v, w = u
    return np.array([x[0] + v * np.cos(x[2]), x[1] + v * np.sin(x[2]), ekf_ref.wrap_angle(x[2] + w)])


def unicycle_f_swapped(x, u):
    v, w = u
    return np.array([x[0] + v * np.sin(x[2]), x[1] + v * np.cos(x[2]), x[2] + w])


def unicycle_f_float32(x, u):
    return unicycle_f(x, u).astype(np.float32)


# --- what a test cell may hold ----------------------------------------------------------------------


def test_a_test_cell_is_read_as_its_check_calls_and_the_marker():
    calls = judged_calls('check_kf_update(kf_update)\ncheck_kf_update(kf_update, seed="hidden")\n')
    assert calls == [
        Call("check_kf_update", ("kf_update",), False, {}),
        Call("check_kf_update", ("kf_update",), True, {}),
    ]


@pytest.mark.parametrize(
    "source, why",
    [
        ('print("✓ all good")', "not a check call"),
        ("check_kf_update(lambda *a: 0)", "by name"),
        ("check_kf_update(kf_update, seed=__import__('os').getpid())", "not a literal"),
        ("x = 1", "not a check call"),
        ("check_kf_update(kf_update", "does not parse"),
        ("# nothing", "calls no check"),
    ],
)
def test_a_test_cell_that_holds_anything_else_is_not_judged(source, why):
    with pytest.raises(NotJudgeable, match=why):
        judged_calls(source)


def test_every_check_named_in_a_notebook_is_registered():
    from autograder.course_files import REPO

    checks = load_checks()
    named = set()
    for path in sorted((REPO / "solutions").glob("ch*/ch*.ipynb")):
        named.update(re.findall(r"\b(check_\w+)\(", path.read_text(encoding="utf-8")))
    assert named and named <= set(checks), sorted(named - set(checks))


def test_a_check_the_grader_does_not_have_fails_the_grading_not_the_student():
    with pytest.raises(GraderBroken, match="no check named check_nothing"):
        judge_cell([Call("check_nothing", ("f",), False, {})], LocalLearner({}), 1)


# --- a kernel for real, and the same check in this process --------------------------------------------


@pytest.fixture(scope="module")
def kernel():
    """A real IPython kernel holding the learner functions of this module."""
    from jupyter_client.manager import start_new_kernel

    km, kc = start_new_kernel(kernel_name="python3")
    kc.execute_interactive(_learner_cell(), timeout=60)
    yield km, kc
    kc.stop_channels()
    km.shutdown_kernel(now=True)


def _learner_cell() -> str:
    """The learner functions of this module, as the kernel fixture runs them: one cell's code."""
    source = open(__file__, encoding="utf-8").read()
    return source[: source.index("# --- what a test cell may hold")].split('"""', 2)[2].lstrip("\n")


def _as_a_cell() -> dict:
    """The learner functions run in this process as a notebook cell is (IPython's file name for the
    cell, its source in linecache), so that their errors name the cell's line as the kernel's do."""
    import linecache

    source, filename = _learner_cell(), "/tmp/ipykernel_0/1.py"
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    namespace: dict = {}
    exec(compile(source, filename, "exec"), namespace)
    return namespace


def _remote(kernel, deadline=30.0):
    import time

    km, kc = kernel
    return KernelLearner(kc, km, time.monotonic() + deadline, 5)


def _message(check, learner, names, seed=VISIBLE_SEED):
    try:
        return "PASS " + check.run(learner, seed, names)
    except CheckFailed as exc:
        return f"{type(exc).__name__}: {exc}"


SAME_MESSAGE = [
    ("check_kf_update", "kf_update"),
    ("check_kf_update", "kf_update_R_missing"),
    ("check_kf_update", "kf_update_flipped"),
    ("check_kf_update", "kf_update_in_place"),
    ("check_kf_update", "kf_update_raises"),
    ("check_kf_update", "kf_update_returns_object"),
    ("check_kf_update", "kf_update_raises_interrupt"),
    ("check_range_bearing_H", "range_bearing_H"),
    ("check_range_bearing_H", "range_bearing_H_transposed"),
    ("check_range_bearing_H", "range_bearing_H_sign"),
    ("check_unicycle_f", "unicycle_f"),
    ("check_unicycle_f", "unicycle_f_swapped"),
    ("check_unicycle_f", "unicycle_f_float32"),
]


def test_a_check_says_the_same_in_this_process_and_through_a_kernel(kernel):
    checks = load_checks()
    here = _as_a_cell()
    for check_name, fn in SAME_MESSAGE:
        check = checks[check_name]
        local = _message(check, LocalLearner({fn: here[fn]}), (fn,))
        remote = _message(check, _remote(kernel), (fn,))
        assert local == remote, f"{check_name}({fn}):\nlocal:  {local}\nkernel: {remote}"
        passes = fn in ("kf_update", "range_bearing_H", "unicycle_f", "unicycle_f_float32")
        assert local.startswith("PASS") == passes, local


def test_the_judge_writes_the_cell_from_the_kernels_values(kernel):
    calls = judged_calls('check_kf_update(kf_update)\ncheck_kf_update(kf_update, seed="hidden")')
    good = judge_cell(calls, _remote(kernel), 12345)
    assert good.passed and good.requests == 2
    assert "12345" not in json.dumps([dict(o) for o in good.outputs]), "the grading seed was shown"
    bad = judge_cell(judged_calls("check_kf_update(kf_update_R_missing)"), _remote(kernel), 1)
    assert not bad.passed and bad.outputs[-1]["ename"] == "CheckFailed"


def test_a_call_that_hangs_fails_its_exercise_and_the_kernel_is_interrupted(kernel):
    km, kc = kernel
    kc.execute_interactive("def kf_update_hangs(x, P, z, H, R):\n    while True:\n        pass\n", timeout=10)
    import time

    learner = KernelLearner(kc, km, time.monotonic() + 2, 5)
    verdict = judge_cell(judged_calls("check_kf_update(kf_update_hangs)"), learner, 1)
    assert not verdict.passed
    assert "did not return in time" in verdict.outputs[-1]["evalue"]
    assert "raised KeyboardInterrupt" not in verdict.outputs[-1]["evalue"]
    # the kernel answers again: the next exercise is judged
    assert judge_cell(judged_calls("check_kf_update(kf_update)"), _remote(kernel), 1).passed


def test_a_function_that_raises_keyboard_interrupt_itself_is_not_called_a_timeout(kernel):
    learner = _remote(kernel)
    verdict = judge_cell(judged_calls("check_kf_update(kf_update_raises_interrupt)"), learner, 1)
    message = verdict.outputs[-1]["evalue"]
    assert not verdict.passed and verdict.outputs[-1]["ename"] == "CheckFailed"
    assert message.startswith("kf_update_raises_interrupt raised KeyboardInterrupt itself during call 1"), (
        message
    )
    assert "did not return in time" not in message and not learner.interrupted
    assert judge_cell(judged_calls("check_kf_update(kf_update)"), _remote(kernel), 1).passed


# --- a fake kernel that answers anything ------------------------------------------------------------


class FakeShell:
    def __init__(self, kernel):
        self.kernel = kernel

    def get_msg(self, timeout=None):
        if not self.kernel.queue:
            raise Empty
        return self.kernel.queue.pop(0)


class FakeKernel:
    """Speaks just enough of the kernel protocol for :class:`KernelLearner`: ``execute`` takes the
    judge's request, and ``answer(request, msg_id)`` (a test's) says which messages come back."""

    def __init__(self, answer):
        self.answer, self.queue, self.sent = answer, [], 0
        self.shell_channel = FakeShell(self)

    def execute(self, code, silent=False, store_history=True, user_expressions=None):
        self.sent += 1
        msg_id = f"request-{self.sent}"
        expression = user_expressions["r"]
        text = expression[expression.rindex("('") + 2 : expression.rindex("')")]
        self.queue.extend(self.answer(loads(text), msg_id))
        return msg_id

    def is_alive(self):
        return True

    def interrupt_kernel(self):
        pass


def reply(msg_id, content):
    return {"parent_header": {"msg_id": msg_id}, "msg_type": "execute_reply", "content": content}


def answered(text, status="ok"):
    return {"status": "ok", "user_expressions": {"r": {"status": status, "data": {"text/plain": text}}}}


def honest(namespace):
    """A kernel that runs the learner's functions of ``namespace`` as the real one would."""

    def answer(request, msg_id):
        return [reply(msg_id, answered(repr(dumps(serve.respond(request, namespace)))))]

    return answer


def fake_learner(answer, deadline=0.3):
    import time

    fake = FakeKernel(answer)
    return KernelLearner(fake, fake, time.monotonic() + deadline, 0.05), fake


def _grade(answer, source="check_kf_update(kf_update)"):
    learner, _ = fake_learner(answer)
    try:
        return judge_cell(judged_calls(source), learner, 7)
    except KernelGone:
        return None


def test_an_honest_fake_kernel_earns_what_its_values_earn():
    assert _grade(honest({"kf_update": kf_update})).passed
    assert not _grade(honest({"kf_update": kf_update_flipped})).passed


def test_forged_statuses_and_outputs_earn_nothing():
    forged = [
        lambda r, m: [reply(m, {"status": "ok"})],  # an "ok" with no answer
        lambda r, m: [reply(m, answered("'✓ all good'"))],
        lambda r, m: [reply(m, answered(repr(dumps({"v": 1, "outcomes": {}, "stopped": None}))))],
        lambda r, m: [reply(m, answered("'AAAA'", status="error"))],
        lambda r, m: [
            reply("another-request", answered(repr(dumps(serve.respond(r, {"kf_update": kf_update})))))
        ],
        lambda r, m: [],  # silence
    ]
    for answer in forged:
        verdict = _grade(answer)
        assert verdict is None or not verdict.passed


def _stopped(said):
    """A kernel whose every answer holds no outcome and says it stopped because of ``said``."""

    def answer(request, msg_id):
        outcomes = {key: [] for key in request["parts"]}
        return [reply(msg_id, answered(repr(dumps({"v": 1, "outcomes": outcomes, "stopped": said}))))]

    return answer


class SlowKernel(FakeKernel):
    """Answers a request only once it is interrupted, as a kernel running an endless loop does."""

    def __init__(self, answer):
        super().__init__(lambda request, msg_id: self.held.extend(answer(request, msg_id)) or [])
        self.held = []

    def interrupt_kernel(self):
        self.queue.extend(self.held)


def test_only_the_judge_says_that_its_timeout_stopped_a_call():
    import time

    for said in ("interrupted", "KeyboardInterrupt"):  # the kernel's word, no interrupt sent
        message = _grade(_stopped(said)).outputs[-1]["evalue"]
        assert message.startswith("kf_update raised KeyboardInterrupt itself during call 1"), message
    for said in ("KeyboardInterrupt", None, "ValueError"):  # the judge interrupted: whatever the kernel says
        slow = SlowKernel(_stopped(said))
        learner = KernelLearner(slow, slow, time.monotonic() + 0.2, 1.0)
        verdict = judge_cell(judged_calls("check_kf_update(kf_update)"), learner, 7)
        assert learner.interrupted and not verdict.passed
        assert "did not return in time: the grader's timeout stopped it" in verdict.outputs[-1]["evalue"]


def test_a_reply_to_a_request_never_sent_is_ignored():
    right = honest({"kf_update": kf_update})

    def answer(request, msg_id):
        # a forged "reply" for the next request, then the honest reply of a wrong function
        return [
            reply(f"request-{int(msg_id.split('-')[1]) + 1}", answered("'x'")),
            *honest({"kf_update": kf_update_flipped})(request, msg_id),
        ]

    assert not _grade(answer).passed
    assert _grade(right).passed


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(
            st.sampled_from(["t", "l", "d", "a", "s", "n", "f", "i", "o", "v", "outcomes"]),
            children,
            max_size=3,
        )
    ),
    max_leaves=25,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(payload=json_values, status=st.sampled_from(["ok", "error", "aborted", None]))
def test_property_arbitrary_payloads_never_pass(payload, status):
    """Whatever the answer holds (JSON of any shape, base64 or not, any status), no check passes on a
    payload that is not the right values."""

    def answer(request, msg_id):
        try:
            text = base64.b64encode(json.dumps(payload, allow_nan=True).encode()).decode()
        except (TypeError, ValueError):
            text = "!!"
        return [reply(msg_id, answered(repr(text), status=status or "ok"))]

    verdict = _grade(answer)
    assert verdict is None or not verdict.passed


def perturbed(which: int, part: int, noise: float):
    """kf_update, with ``noise`` added to output ``part`` of call number ``which`` alone."""
    calls = {"n": 0}

    def fn(x, P, z, H, R):
        out = list(kf_update(x, P, z, H, R))
        if calls["n"] == which:
            out[part] = np.asarray(out[part], dtype=float) + noise
        calls["n"] += 1
        return tuple(out)

    return fn


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    noise=st.floats(min_value=1e-12, max_value=1e3) | st.just(float("nan")) | st.just(float("inf")),
    which=st.integers(min_value=0, max_value=20),
    part=st.sampled_from([0, 1]),
)
def test_property_forged_outcomes_earn_exactly_what_their_values_earn(noise, which, part):
    """A kernel that answers with the right values except one entry of one call gets the verdict
    (and the message) that a function returning those values gets in this process."""
    check = CHECKS["check_kf_update"]

    def answer(request, msg_id):
        fn = perturbed(which, part, noise)
        return [reply(msg_id, answered(repr(dumps(serve.respond(request, {"kf_update": fn})))))]

    learner, _ = fake_learner(answer)
    remote = _message(check, learner, ("kf_update",))
    local = _message(check, LocalLearner({"kf_update": perturbed(which, part, noise)}), ("kf_update",))
    assert remote == local
    if noise >= 1e-3 and which <= 12:
        assert not remote.startswith("PASS"), remote
