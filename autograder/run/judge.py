"""The judge: the verdict of every graded test cell, decided in the grading process, outside the
learner's kernel (and outside its sandbox).

A test cell of the course holds calls of checks: the visible one, and the hidden one that grading
adds (``check_kf_update(kf_update, seed="hidden")``, the *marker*). When the course's executor
(:class:`autograder.run.executor.GuardedExecute`) reaches a test cell, it does not run it in the kernel.
The judge reads the calls from the cell as the gradebook recorded it (:func:`judged_calls`), runs
each check here, the visible ones at the visible seed and the marker at the grading seed (which
never enters the kernel), and writes the cell's outputs itself: the ✓ lines, or the failure.
nbgrader's score follows from those outputs, so whatever the kernel prints or replies for the cell
counts for nothing.

The checks reach the learner's functions through :class:`KernelLearner`: a request (what to call,
with what; the functions the learner's code needs, ``h``, ``F_jac``..., as descriptions the kernel
builds) is evaluated in the kernel by :func:`autograder.kernel.serve.answer`, and its answer, the
data the learner's functions returned, is read as untrusted data (:mod:`autograder.wire`): JSON,
never pickle or eval, size and depth capped, every part checked. A call that hangs is interrupted
at the cell's timeout and fails its exercise; a kernel that stops answering ends the run (every
later test "not run"). Expected values, the truth of a simulation, the mistakes and the messages
are computed here with the trusted ``ekf_ref``.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
import re
import secrets
import time
from queue import Empty
from typing import NamedTuple

import nbformat

from ..checks.common import VISIBLE_SEED
from ..checks.kit import CHECKS, conceal
from ..checks.transport import Answers, Learner, read_answers, request, stopped_as_judged
from ..errors import CheckFailed, ProtocolError
from ..wire import LIMITS, dumps, loads

#: The answer of the kernel's ``answer(...)``: the repr of a base64 text (nothing to unescape).
_QUOTED_B64 = re.compile(r"'[A-Za-z0-9+/=]*'\Z")
_SERVE = "__import__('autograder.kernel.serve', fromlist=['answer']).answer"
#: Seconds between two looks at whether a kernel that has not answered yet is still alive.
ALIVE_POLL = 0.5
#: The marker keyword of a hidden test: ``check_x(fn, seed="hidden")``.
HIDDEN = "hidden"
#: The grading process's seed of the hidden inputs (``ekf-course grade`` sets one per student and
#: batch); it reproduces a grade, and never enters the kernel.
SEED_ENV = "EKF_GRADING_SEED"


class KernelGone(Exception):
    """The kernel no longer answers: it died (``dead``), or ignored the interrupt after the timeout.
    Nothing more can be judged."""

    def __init__(self, why: str, dead: bool):
        super().__init__(why)
        self.dead = dead


class Call(NamedTuple):
    """A check call of a test cell: the check's name, the learner's functions (names of the
    notebook) it is given, whether it is the hidden one, and its other keyword arguments."""

    check: str
    names: tuple
    hidden: bool
    options: dict


class GraderBroken(RuntimeError):
    """The grader itself cannot judge (its checks do not import, a check is missing): the grading of
    this submission fails loudly ("failed" in the report), it never scores by default."""


class NotJudgeable(Exception):
    """A test cell the judge cannot decide (it holds code other than check calls)."""


def judged_calls(source: str) -> list[Call]:
    """The check calls of a test cell's source, in order; NotJudgeable if it holds anything else
    than check calls, comments and imports (the course's cells hold nothing else)."""
    try:
        tree = ast.parse(source)
    except SyntaxError as exc:
        raise NotJudgeable(f"the test cell does not parse: {exc.msg}") from None
    calls = []
    for stmt in tree.body:
        if isinstance(stmt, (ast.Import, ast.ImportFrom)):
            continue
        call = stmt.value if isinstance(stmt, ast.Expr) else None
        if not (
            isinstance(call, ast.Call)
            and isinstance(call.func, ast.Name)
            and call.func.id.startswith("check_")
        ):
            raise NotJudgeable(f"line {stmt.lineno} of the test cell is not a check call")
        if not all(isinstance(a, ast.Name) for a in call.args):
            raise NotJudgeable(f"line {stmt.lineno}: a check is given the learner's functions by name")
        options = {}
        for kw in call.keywords:
            try:
                options[kw.arg] = ast.literal_eval(kw.value)
            except ValueError:
                raise NotJudgeable(f"line {stmt.lineno}: {kw.arg}= is not a literal") from None
        hidden = options.pop("seed", None) == HIDDEN
        calls.append(Call(call.func.id, tuple(a.id for a in call.args), hidden, options))
    if not calls:
        raise NotJudgeable("the test cell calls no check")
    return calls


def load_checks() -> dict:
    """Every check of the course, by name (importing every module of :mod:`autograder.checks`)."""
    import autograder.checks as package

    for info in pkgutil.iter_modules(package.__path__):
        try:
            importlib.import_module(f"{package.__name__}.{info.name}")
        except Exception as exc:  # noqa: BLE001 - the grader's own code is broken: say which module
            raise GraderBroken(
                f"the grader's checks do not load ({package.__name__}.{info.name}: "
                f"{type(exc).__name__}: {exc})"
            ) from exc
    return CHECKS


def hidden_seed(value: str | None) -> int:
    """The grading seed: ``value`` (the grader's ``EKF_GRADING_SEED``) or fresh randomness."""
    text = (value or "").strip()
    if not text:
        return secrets.randbelow(2**31)
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"EKF_GRADING_SEED must be an integer, got {text!r}") from None


class KernelLearner(Learner):
    """The learner's functions in a running kernel, reached through its client ``kc`` (nbclient's
    asynchronous client) and manager ``km``; every call must end by ``deadline`` (monotonic seconds),
    after which the kernel is interrupted and has ``probe`` seconds to answer. Whether a request
    was cut short by that interrupt is this side's knowledge (``interrupted``), not the kernel's
    word: a KeyboardInterrupt it did not send was raised by the learner's code."""

    def __init__(self, kc, km, deadline: float, probe: float, limits=LIMITS):
        self.kc, self.km, self.deadline, self.probe, self.limits = kc, km, deadline, probe, limits
        self.requests = 0
        self.seconds = 0.0
        self.interrupted = False  # whether the last request's deadline passed and the kernel was interrupted

    def call(self, program: str, data, parts) -> Answers:
        started = time.perf_counter()
        self.requests += 1
        self.interrupted = False
        try:
            text = self._answer(f"{_SERVE}({dumps(request(program, data, parts))!r})")
            answers = read_answers(loads(text, self.limits), parts)
            return answers._replace(stopped=stopped_as_judged(answers.stopped, self.interrupted))
        finally:
            self.seconds += time.perf_counter() - started

    def _answer(self, expression: str) -> str:
        from jupyter_core.utils import run_sync

        return run_sync(self._async_answer)(expression)

    async def _async_answer(self, expression: str) -> str:
        from jupyter_core.utils import ensure_async

        msg_id = await ensure_async(
            self.kc.execute("", silent=True, store_history=False, user_expressions={"r": expression})
        )
        reply = await self._reply(msg_id, self.deadline - time.monotonic())
        if reply is None:  # the cell's time is up: interrupt, then give it the probe's seconds
            self.interrupted = True
            await ensure_async(self.km.interrupt_kernel())
            reply = await self._reply(msg_id, self.probe)
            if reply is None:
                raise KernelGone("the kernel ignored the interrupt", dead=False)
        content = reply.get("content") if isinstance(reply, dict) else None
        result = content.get("user_expressions", {}).get("r") if isinstance(content, dict) else None
        if not isinstance(result, dict):
            raise ProtocolError("the kernel's reply holds no answer to the grader's call")
        if result.get("status") != "ok":
            ename = str(result.get("ename", "an error"))[:80]
            raise ProtocolError(
                f"the kernel could not run the grader's call ({ename}: was the course package changed?)"
            )
        plain = result.get("data", {}).get("text/plain") if isinstance(result.get("data"), dict) else None
        if not isinstance(plain, str) or len(plain) > self.limits.bytes + 2 or not _QUOTED_B64.match(plain):
            raise ProtocolError("the kernel's answer is not in the grader's format")
        return plain[1:-1]

    async def _reply(self, msg_id: str, seconds: float):
        """The shell reply to ``msg_id``, or None after ``seconds`` (replies to anything else are
        dropped); KernelGone as soon as the kernel is found dead (it is asked every half second)."""
        from jupyter_core.utils import ensure_async

        deadline = time.monotonic() + max(0.0, seconds)
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = await ensure_async(self.kc.shell_channel.get_msg(timeout=min(left, ALIVE_POLL)))
            except Empty:
                if not await ensure_async(self.km.is_alive()):
                    raise KernelGone("the kernel died", dead=True) from None
                continue
            parent = msg.get("parent_header") if isinstance(msg, dict) else None
            if isinstance(parent, dict) and parent.get("msg_id") == msg_id:
                return msg
        return None


def _stream(text: str):
    return nbformat.v4.new_output("stream", name="stdout", text=text)


def _error(ename: str, evalue: str):
    return nbformat.v4.new_output(
        "error", ename=ename, evalue=evalue, traceback=[f"\x1b[0;31m{ename}\x1b[0m: {evalue}"]
    )


class Verdict(NamedTuple):
    """What the judge wrote for a test cell, and what it cost."""

    outputs: list
    passed: bool
    requests: int
    seconds: float


def judge_cell(calls: list[Call], learner: KernelLearner, seed: int) -> Verdict:
    """Run a test cell's check calls on ``learner``'s functions; the cell's outputs. KernelGone
    propagates (the run ends); every other failure is this cell's only."""
    checks = load_checks()
    lines, outputs = [], []
    for call in calls:
        check = checks.get(call.check)
        if check is None:
            raise GraderBroken(f"the grader has no check named {call.check}")
        at = seed if call.hidden else VISIBLE_SEED
        try:
            text = check.run(learner, at, call.names, **call.options)
        except KernelGone:
            raise
        except CheckFailed as exc:
            message = conceal(str(exc), at) if call.hidden else str(exc)
            outputs.append(
                _error(type(exc).__name__ if isinstance(exc, ProtocolError) else "CheckFailed", message)
            )
            break
        except Exception as exc:  # noqa: BLE001 - a value no check foresaw: this exercise fails, the rest go on
            outputs.append(
                _error(
                    "JudgeError",
                    f"the grader could not judge this answer ({type(exc).__name__}); it scores 0",
                )
            )
            break
        lines.append(conceal(text, at) if call.hidden else text)
    if lines:
        outputs.insert(0, _stream("\n".join(lines) + "\n"))
    return Verdict(
        outputs, not any(o.output_type == "error" for o in outputs), learner.requests, learner.seconds
    )
