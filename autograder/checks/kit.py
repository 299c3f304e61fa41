"""The check kit: the one engine every check runs on, whoever calls the learner's functions (the
transports: :mod:`.transport`).

Most checks are declarations: :class:`FunctionCheck` is a function's cases, its reference, the gate
of its answer, the tolerance and the mistakes that explain a wrong part, and the conditions a right
answer must also meet; :func:`check` registers one (or a body of code for the checks that run loops)
under the name the test cells call. The tolerance policy (:class:`Tol`, :data:`SINGLE_RTOL`) and
the way a wrong number is shown (:func:`shown`) are the same for every check.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from ..errors import CheckFailed, failure
from ..wire import Outcome
from .common import VISIBLE_SEED
from .mistakes import Mistake, diagnose
from .reference_use import Rule
from .transport import Fn, Learner, LocalLearner

#: ``ekf-course check --seed N`` sets this in the learner's kernel: the visible checks use N.
CHECK_SEED_ENV = "EKF_CHECK_SEED"

# --- tolerances ------------------------------------------------------------------------------------------------

#: Single precision: float32 keeps about 7 significant digits. An answer that comes back as float32
#: or float16 is compared at this relative tolerance (and an absolute one of the same size times the
#: answer's scale), not the float64 one: a right formula computed in single precision is right.
SINGLE_RTOL = 2e-5
_FLOAT64 = np.dtype(float)


class Tol(NamedTuple):
    """``|yours − expected| <= atol + rtol·|expected|``, entry by entry; the entries listed in
    ``angles`` compared modulo a turn (a heading may be wrapped or not)."""

    atol: float = 1e-9
    rtol: float = 1e-9
    angles: tuple = ()

    def close(self, got, want, dtype=None) -> bool:
        """Whether ``got`` is ``want`` to this tolerance (to single precision for a float32 answer)."""
        try:
            g, w = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
        except (TypeError, ValueError):
            return False
        if g.shape != w.shape:
            return False
        atol, rtol = self.atol, self.rtol
        if dtype is not None and dtype != _FLOAT64 and np.dtype(dtype).kind == "f":
            scale = float(np.max(np.abs(w))) if w.size else 1.0
            rtol, atol = max(rtol, SINGLE_RTOL), max(atol, SINGLE_RTOL * max(scale, 1e-3))
        d = g - w
        if self.angles and d.ndim == 0:
            d = np.mod(d + np.pi, 2 * np.pi) - np.pi
        elif self.angles:
            d = np.array(d, copy=True)
            idx = list(self.angles)
            d[..., idx] = np.mod(d[..., idx] + np.pi, 2 * np.pi) - np.pi
        with np.errstate(invalid="ignore"):
            return bool(np.all(np.abs(d) <= atol + rtol * np.abs(w)))


def shown(got, want, digits: int = 4, *, signed: bool = False) -> tuple[str, str]:
    """``got`` and ``want`` as text with enough decimals to tell them apart (at least ``digits``, at
    most 12; ``signed``: with a + before a positive number, the way entries are quoted)."""
    g, w = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    for d in range(digits, 13):
        a, b = _text(g, d, signed), _text(w, d, signed)
        if a != b:
            return a, b
    return _text(g, digits, signed), _text(w, digits, signed)


def _text(a: np.ndarray, digits: int, signed: bool) -> str:
    if a.ndim == 0:
        return f"{float(a):{'+' if signed else ''}.{digits}f}"
    return "[" + ", ".join(_text(row, digits, signed) for row in a) + "]"


# --- a function checked at cases: the declaration and its engine ------------------------------------------------


class Case(NamedTuple):
    """One input a check tries: ``label`` for the messages ("the lesson's cart"), the ``args`` in the
    function's parameter order (values or :class:`~autograder.wire.Callback`), and ``data``, what the
    reference and the mistakes read (a named tuple with fields; default: the args)."""

    label: str
    args: tuple
    data: Any = None

    @property
    def of(self):
        return self.args if self.data is None else self.data


class Answer(NamedTuple):
    """A gated answer: its parts as arrays (or numbers), and the float dtype it came back in."""

    parts: tuple
    dtype: np.dtype = _FLOAT64


@dataclass(frozen=True)
class Compare:
    """One part of an answer, compared with the reference's and explained when wrong.

    ``index``: the part in :attr:`Answer.parts` and in the reference's tuple; ``label``: its name in
    messages ("P", "K"; empty for a function with one output); ``mistakes``: what explains it, tried
    across every case answered (:func:`~.mistakes.diagnose`); ``otherwise``: what to say when none
    does (text, or a function of the wrong values ``(got, want)``; None: say nothing here, and let
    the next parts name what is wrong: a part that only a mistake of the whole answer explains, such
    as two outputs swapped)."""

    index: int = 0
    label: str = ""
    tol: Tol = Tol()
    mistakes: Sequence[Mistake] = ()
    otherwise: str | Callable = ""
    #: the mistakes' own comparison (default: this part's tolerance)
    matches: Callable | None = None
    #: the details line, ``detail(got, want, name) -> str`` (default: yours and expected, in full)
    detail: Callable | None = None


@dataclass(frozen=True)
class Condition:
    """Something a right answer must also be (a symmetric P, a wrapped heading): ``holds(answer, case)``,
    else the message ``text`` (a function of the case's label)."""

    holds: Callable[[Answer, Case], bool]
    text: Callable[[str, str], str]  # (name, label) -> message


@dataclass(frozen=True)
class FunctionCheck:
    """A learner's function checked at cases, as data. The engine (:meth:`run`):

    1. calls the function on every case (one request);
    2. in case order, reads each outcome: an error, a refused reference call or an argument changed
       in place is reported at once, unless a wrong answer came before it (which is then reported,
       explained from the answers so far); then ``output`` gates the value (type, shape,
       finiteness) into an :class:`Answer`;
    3. for each part in ``compare`` order (the first wrong part's cause explains the rest: K before
       x before P), the first case where it is wrong is reported, with the mistake that reproduces
       the answers at every case (``diagnose(..., across=True)``) or the part's ``otherwise``;
    4. every ``condition`` must hold at every case;
    5. returns the ✓ line, ``success`` formatted with ``name``, ``seed``, ``n`` (cases) and ``more``
       (n − 1: the cases after the lesson's).
    """

    function: str
    params: tuple
    cases: Callable[[int], list[Case]]
    reference: Callable[[Any], tuple]
    output: Callable[[Any, Case, str], Answer]
    compare: tuple
    success: str
    rule: Rule | None = None
    conditions: tuple = ()
    #: per argument, a hint for the in-place message
    in_place: dict = field(default_factory=dict)
    #: (name, message, case) -> a better CheckFailed for an error, or None
    on_error: Callable | None = None
    #: "first": report the first wrong part (its cause explains the rest); "all": every wrong part's
    #: diagnosis in one message (parts that are independent, as a range and a bearing)
    report: str = "first"

    def run(self, learner: Learner, seed: int, names: Sequence[str] = ()) -> str:
        name = names[0] if names else self.function
        fn = Fn(learner, name, self.params, self.rule)
        cases = self.cases(seed)
        outcomes = fn.each([c.args for c in cases])
        seen: list[tuple[Case, Answer, tuple]] = []
        wrong = False
        for case, out in zip(cases, outcomes, strict=True):
            try:
                answer = self._gate(fn, case, out)
            except CheckFailed:
                if wrong:
                    break  # a wrong answer came first: report it, explained by the answers so far
                raise
            ref = tuple(self.reference(case.of))
            seen.append((case, answer, ref))
            wrong = wrong or not all(self._right(c, answer, ref) for c in self.compare)
        found = []
        for c in self.compare:
            wrong_part = self._verdict(name, c, seen)
            if wrong_part is not None:
                found.append(wrong_part)
                if self.report == "first":
                    break
        if found:
            label = found[0][0].label
            what = " and ".join(f"a wrong {c.label}" if c.label else "a wrong answer" for _, c, _, _ in found)
            hints = "; ".join(h for _, _, h, _ in found if h)
            raise failure(
                f"{name} returns {what} on {label}" + (f": {hints}" if hints else ""), *(d for *_, d in found)
            )
        for cond in self.conditions:
            for case, answer, _ in seen:
                if not cond.holds(answer, case):
                    raise CheckFailed(cond.text(name, case.label))
        return "✓ " + self.success.format(name=name, seed=seed, n=len(cases), more=len(cases) - 1)

    def _gate(self, fn: Fn, case: Case, out: Outcome) -> Answer:
        on_error = None if self.on_error is None else (lambda msg: self.on_error(fn.name, msg, case))
        value = fn.answer(out, case.args, f" (on {case.label})", self.in_place, on_error=on_error)
        return self.output(value, case, fn.name)

    @staticmethod
    def _right(c: Compare, answer: Answer, ref: tuple) -> bool:
        return c.tol.close(answer.parts[c.index], ref[c.index], answer.dtype)

    def _verdict(self, name: str, c: Compare, seen):
        """``(case, part, hint, detail)`` of part ``c`` where it is first wrong, or None if it is
        right everywhere (or wrong without a mistake to say so, when it has no ``otherwise``)."""
        bad = [k for k, (_, a, r) in enumerate(seen) if not self._right(c, a, r)]
        if not bad:
            return None
        case, answer, ref = seen[bad[0]]
        got, want = answer.parts[c.index], ref[c.index]
        hint = diagnose(
            [a.parts[c.index] for _, a, _ in seen],
            [r[c.index] for _, _, r in seen],
            [k.of for k, _, _ in seen],
            c.mistakes,
            close=c.matches or c.tol.close,
            right=c.tol.close,
            across=True,
        )
        if hint is None and c.otherwise is None:
            return None
        if hint is None and answer.dtype != _FLOAT64:
            hint = (
                f"right only to about {_digits(got, want)} digits in {answer.dtype}, not to single precision"
            )
        if hint is None:
            hint = c.otherwise(got, want) if callable(c.otherwise) else c.otherwise
        if c.detail is not None:
            detail = c.detail(got, want, name)
        else:
            yours, expected = shown(got, want)
            detail = f"{c.label or name} = {yours}, expected {expected}"
        return case, c, hint, detail


def _digits(got, want) -> int:
    err = float(np.max(np.abs(np.asarray(got, float) - np.asarray(want, float))))
    scale = float(np.max(np.abs(np.asarray(want, float)))) or 1.0
    return max(0, int(-np.log10(max(err / scale, 1e-17))))


# --- the checks the test cells call ------------------------------------------------------------------------------

#: Every check, by the name test cells call it (``check_kf_update``): what the judge runs.
CHECKS: dict[str, Check] = {}

#: What a hidden test computed in the learner's kernel says (stock nbgrader, without the course's
#: configuration: there is no judge).
UNPROTECTED = (
    "(graded inside your own kernel: nbgrader ran without this course's configuration, so no judge "
    "checked this answer from outside; with the course's nbgrader_config.py the grade is decided by "
    "the grading process, not by the kernel)"
)


def conceal(text: str, seed: int) -> str:
    """A message about hidden inputs, without their seed (a learner who knew it could compute them)."""
    return text.replace(f"seed {seed}", "hidden inputs").replace(str(seed), "…")


class Check:
    """A check as test cells call it: ``check_x(fn, ..., seed=None, name=None)``.

    ``run(learner, seed, names, **options)`` returns the ✓ line or raises :class:`CheckFailed`;
    ``functions``: the learner's functions it takes, by their names in the notebook. Called with
    functions (or values) it checks them in this process at ``seed`` (the visible seed by default,
    ``$EKF_CHECK_SEED`` when set; ``seed="hidden"``: fresh hidden inputs, as a hidden test cell asks
    for when no judge runs it) and prints the ✓ line.
    """

    def __init__(self, name: str, run: Callable, functions: tuple[str, ...], doc: str = ""):
        self.__name__ = self.__qualname__ = name
        self.__doc__ = doc
        self.run = run
        self.functions = functions

    def __repr__(self) -> str:
        return f"<check {self.__name__}>"

    def __call__(
        self, *candidates, seed: int | str | None = None, name: str | None = None, **options
    ) -> None:
        names = list(self.functions)
        if name is not None:
            names[0] = name
        if len(candidates) != len(names):
            raise TypeError(f"{self.__name__} takes {len(names)} argument(s): {', '.join(names)}")
        learner = LocalLearner(dict(zip(names, candidates, strict=True)))
        if seed == "hidden":
            hidden = secrets.randbelow(2**31)
            try:
                text = self.run(learner, hidden, tuple(names), **options)
            except CheckFailed as exc:
                raise type(exc)(conceal(str(exc), hidden) + "\n\n" + UNPROTECTED) from None
            print(conceal(text, hidden) + " " + UNPROTECTED)
            return
        if seed is None:
            seed = int(os.environ.get(CHECK_SEED_ENV, "").strip() or VISIBLE_SEED)
        print(self.run(learner, int(seed), tuple(names), **options))


def check(name: str, functions: tuple[str, ...] = ()):
    """Register a check: decorates a body ``(learner, seed, names, **options) -> str``, or takes a
    :class:`FunctionCheck` (``check("check_kf_update")(KF_UPDATE)``)."""

    def register(body) -> Check:
        if isinstance(body, FunctionCheck):
            made = Check(name, body.run, (body.function,), f"Check {body.function}: {body.success}")
        else:
            made = Check(name, body, functions, body.__doc__ or "")
        CHECKS[name] = made
        return made

    return register
