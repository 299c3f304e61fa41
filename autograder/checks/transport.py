"""How a check reaches a learner's functions: it never holds one. It asks a :class:`Learner` to run a
*program* (call this function on these arguments; run this loop: :mod:`autograder.kernel.programs`)
and gets back :class:`~autograder.wire.Outcome` data, what each call returned or raised. Two
transports give it that data:

- :class:`LocalLearner`: the functions of a notebook cell, called in this process (a test cell, the
  learner's ``ekf-course check``, the tests);
- :class:`autograder.run.judge.KernelLearner`: the functions of a kernel being graded, called there
  while the judge, in the trusted grading process, decides.

Both go through the same request, the same recorder (:mod:`autograder.kernel.calls`) and the same
decoding (:func:`read_answers`), so a check's verdict and message are the same either way. A check
body holds the learner's function as an :class:`Fn`; a program's result is the judge's own copy of
the program run on a :class:`Replay` of each part's outcomes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from ..errors import CheckFailed, ProtocolError
from ..kernel import gate, serve
from ..kernel.callbacks import build
from ..kernel.calls import quiet
from ..kernel.programs import PROGRAMS
from ..wire import Callback, Outcome, decode_outcomes, encode
from .reference_use import Hit, Rule, refusal, switched_off

# --- the request and the answer ----------------------------------------------------------------------------


class Part(NamedTuple):
    """A learner's function as a request names it: its ``name`` in the notebook, its ``params`` (to
    name an argument it changes), its exercise's reference-use ``rule`` and how many calls are
    watched for it (``watch``: None for all); ``value``: an answer that is data, not a function."""

    name: str
    params: tuple = ()
    rule: Rule | None = None
    watch: int | None = None
    value: bool = False

    def spec(self) -> dict:
        """What the kernel is told of it (:func:`autograder.kernel.calls.recorder_for`)."""
        forbid = list(self.rule.forbidden) if self.rule is not None else []
        return {
            "name": self.name,
            "params": list(self.params),
            "forbid": forbid,
            "watch": self.watch,
            "value": self.value,
        }


#: Why a program stopped early: the grader's timeout interrupted the kernel. Only the transport that
#: sent the interrupt says so (:func:`stopped_as_judged`), never the kernel.
INTERRUPTED = "interrupted"

#: Why a program stopped early: a KeyboardInterrupt the grader did not send (the learner's code raised it).
RAISED_INTERRUPT = "KeyboardInterrupt"


class Answers(NamedTuple):
    """What a learner's kernel answered: each part's outcomes, in order, and why it stopped early
    (:data:`INTERRUPTED`, :data:`RAISED_INTERRUPT`, the name of another exception that stopped the
    program; None: it did not)."""

    outcomes: dict[str, list[Outcome]]
    stopped: str | None = None


def request(program: str, data, parts: dict[str, Part]) -> dict:
    """The request a transport sends (see :mod:`autograder.kernel.serve`)."""
    return {
        "v": serve.VERSION,
        "program": program,
        "data": encode(data),
        "parts": {key: part.spec() for key, part in parts.items()},
    }


def read_answers(response, parts: dict[str, Part]) -> Answers:
    """The answers in a kernel's ``response``, trusting nothing of it."""
    if not isinstance(response, dict) or response.get("v") != serve.VERSION:
        raise ProtocolError("the kernel's answer is not an answer to the grader's request")
    outcomes = response.get("outcomes")
    if not isinstance(outcomes, dict) or set(outcomes) != set(parts):
        raise ProtocolError("the kernel answered for other functions than the grader asked about")
    stopped = response.get("stopped")
    if stopped is not None and not isinstance(stopped, str):
        raise ProtocolError("the kernel's answer says it stopped, but not why")
    return Answers(
        {key: decode_outcomes(outcomes[key]) for key in parts}, None if stopped is None else stopped[:60]
    )


# --- transports ----------------------------------------------------------------------------------------------


class Learner:
    """A learner's functions, reached through a transport (subclasses say how)."""

    def call(self, program: str, data, parts: dict[str, Part]) -> Answers:
        raise NotImplementedError

    def run(self, program: str, data, parts: dict[str, Part], *, judge_data=None):
        """Run ``program`` on the learner's functions and return what the judge's own copy of it
        computes from their outcomes (see :mod:`autograder.kernel.programs`). ``judge_data``: what
        the judge's copy runs on, when the kernel gets less of it (a scenario without its truth)."""
        answers = self.call(program, data, parts)
        replays = {key: Replay(answers.outcomes[key], part, answers.stopped) for key, part in parts.items()}
        return PROGRAMS[program](_built(data if judge_data is None else judge_data), **replays)

    def show(self, draw: Callable[[], Any]) -> None:
        """A figure for the learner (a check's NIS and NEES plots): ``draw()`` makes it. Nothing here:
        the judge draws no figure (it is no part of a grade, and the learner never sees the judge's
        outputs but the verdict); :class:`LocalLearner` displays it in the learner's notebook."""


class LocalLearner(Learner):
    """The functions of ``namespace`` (name -> function or value), called in this process."""

    def __init__(self, namespace: dict):
        self.namespace = namespace

    def call(self, program: str, data, parts: dict[str, Part]) -> Answers:
        response = serve.roundtrip(
            serve.respond(serve.roundtrip(request(program, data, parts)), self.namespace)
        )
        answers = read_answers(response, parts)
        return answers._replace(stopped=stopped_as_judged(answers.stopped, interrupted=False))

    def show(self, draw: Callable[[], Any]) -> None:
        """Draw the figure and display it in the cell's output, when this runs in IPython (a test
        cell); elsewhere (a script, ``ekf-course check``, the tests) nothing is drawn. Nothing goes to
        stderr (nbgrader scores a test cell that writes there as 0)."""
        try:
            from IPython import get_ipython
            from IPython.display import display
        except ImportError:  # pragma: no cover - IPython is a dependency of the course
            return
        if get_ipython() is None:
            return
        import matplotlib.pyplot as plt

        with quiet():
            fig = draw()
            display(fig)
            plt.close(fig)


def _built(data):
    """``data`` with every :class:`Callback` made into its function (the judge's own copy)."""
    if isinstance(data, Callback):
        return build(data)
    if isinstance(data, tuple) and hasattr(data, "_fields"):
        return type(data)(*(_built(v) for v in data))
    if isinstance(data, (list, tuple)):
        return type(data)(_built(v) for v in data)
    if isinstance(data, dict):
        return {k: _built(v) for k, v in data.items()}
    return data


def stopped_as_judged(said: str | None, interrupted: bool) -> str | None:
    """Why a kernel's program stopped early, as the transport states it: :data:`INTERRUPTED` when
    the transport itself interrupted the kernel (its timeout), whatever the kernel ``said``;
    otherwise what the kernel said, where a claim of :data:`INTERRUPTED` (no interrupt was sent)
    reads as :data:`RAISED_INTERRUPT`. Only a failure's wording depends on it."""
    if interrupted:
        return INTERRUPTED
    return RAISED_INTERRUPT if said == INTERRUPTED else said


def cut_short(name: str, calls: int, stopped: str | None) -> CheckFailed:
    """The failure of a kernel that answered only ``calls`` calls of ``name``."""
    if stopped == INTERRUPTED:
        return CheckFailed(
            f"{name} did not return in time: the grader's timeout stopped it during call "
            f"{calls + 1} of this check (an endless loop?)"
        )
    if stopped == RAISED_INTERRUPT:
        return CheckFailed(
            f"{name} raised KeyboardInterrupt itself during call {calls + 1} of this check (the "
            "grader's timeout did not stop it): a function must return its answer, not interrupt the check"
        )
    return ProtocolError(
        f"the kernel gave no answer for call {calls + 1} of {name}"
        + (f" (it stopped: {stopped})" if stopped else "")
    )


def refused(name: str, out: Outcome, rule: Rule | None) -> CheckFailed | None:
    """The refusal of an answer that called a reference function its exercise forbids (or switched
    the watch off), or None."""
    if rule is None:
        return None
    if out.hit is not None and out.hit[0] in rule.forbidden:  # (a name the rule does not know: ignored)
        return CheckFailed(refusal(name, rule, Hit(*out.hit)))
    if out.watch_off:
        return CheckFailed(switched_off(name))
    return None


class Replay:
    """A part in the judge's copy of a program: the kernel's outcomes, one per call, in order. A call
    whose outcome its rule refuses raises the refusal (an answer that called the reference is told
    about that before anything else)."""

    def __init__(self, outcomes: list[Outcome], part: Part, stopped: str | None):
        self.outcomes, self.name, self.rule, self.stopped = outcomes, part.name, part.rule, stopped
        self.calls = 0

    def __call__(self, *args) -> Outcome:
        if self.calls >= len(self.outcomes):
            raise cut_short(self.name, self.calls, self.stopped)
        out = self.outcomes[self.calls]
        self.calls += 1
        refusal = refused(self.name, out, self.rule)
        if refusal is not None:
            raise refusal
        return out


# --- the learner's function, as a check body uses it ---------------------------------------------------------


def in_place(name: str, arg: str, where: str = "", hint: str = "") -> CheckFailed:
    """The one message for a function that wrote into an argument the caller still needs."""
    default = (
        f"`{arg} += ...` and `{arg}[...] = ...` write into the caller's {arg}, which is not yours to change: "
        "compute new arrays and return them"
    )
    return CheckFailed(f"{name} changed its argument {arg} in place{where}: {hint or default}")


@dataclass
class Fn:
    """A learner's function for a check: ``learner``'s function called ``name``, with its parameter
    names and its exercise's reference-use ``rule``."""

    learner: Learner
    name: str
    params: tuple = ()
    rule: Rule | None = None
    watch: int | None = None

    def part(self, **kw) -> Part:
        return Part(self.name, tuple(self.params), self.rule, self.watch, **kw)

    def each(self, cases: Sequence[tuple]) -> list[Outcome]:
        """The outcome of a call on each argument tuple (all sent at once): exactly one per call."""
        answers = self.learner.call("each", [tuple(c) for c in cases], {"fn": self.part()})
        outcomes = answers.outcomes["fn"]
        if len(outcomes) < len(cases):
            raise cut_short(self.name, len(outcomes), answers.stopped)
        if len(outcomes) > len(cases):
            raise ProtocolError(f"the kernel answered {len(outcomes)} calls of {self.name}, not {len(cases)}")
        return outcomes

    def value(self):
        """An answer that is data: its value."""
        answers = self.learner.call("value", None, {"answer": Part(self.name, value=True)})
        out = answers.outcomes["answer"]
        if not out:
            raise cut_short(self.name, 0, answers.stopped)
        return gate.returned(self.name, out[0])

    def returned(self, out: Outcome, args=(), *, on_error=None):
        """What a call returned; CheckFailed if it called a reference function its rule forbids, or
        raised (:func:`autograder.kernel.gate.returned`, with ``on_error``)."""
        refusal = refused(self.name, out, self.rule)
        if refusal is not None:
            raise refusal
        return gate.returned(self.name, out, args, on_error=on_error, params=self.params)

    def answer(self, out: Outcome, args=(), where: str = "", hint: str | dict = "", *, on_error=None):
        """:meth:`returned`, refused also if the call changed an argument in place (``where``: the
        case, for the message; ``hint``: what to do instead, or per argument a dict of them)."""
        value = self.returned(out, args, on_error=on_error)
        if out.changed:
            arg = out.changed[0]
            fix = hint.get(arg.split(".")[0], "") if isinstance(hint, dict) else hint
            raise in_place(self.name, arg, where, fix)
        return value
