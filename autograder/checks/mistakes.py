"""The grader's one idea, written once: a known mistake, and the hint it earns.

When a learner's answer is wrong, a check asks which classic mistake would have produced it. Each
mistake is data, a :class:`Mistake`: the hint the learner gets and a function of the case's inputs
giving what that mistake returns there. A check lists its mistakes and calls :func:`diagnose`, which
names the first one that reproduces the answer. The rules every check shares live here:

1. **Order.** Mistakes are tried in the order listed; the first that reproduces the answer is named,
   so a list puts the likelier (or the more telling) of two mistakes that can both match first.
2. **Not applicable, or not computable.** A mistake whose ``applies(case)`` is false, whose
   ``compute(case)`` returns None, or whose computation raises (a singular matrix in a wrong formula)
   is skipped: it cannot be what went wrong.
3. **Right here.** A mistake that gives the right answer at this input is skipped too: ``K = P Hᵀ S``
   is the right gain when S = 1, and naming it then would be a wrong diagnosis.
4. **Precision.** An answer that no mistake explains, but that is right to single precision and came
   back in a dtype other than float64 (float32, float16), gets the precision hint.

A case is any object with named fields (a NamedTuple such as ``UpdateCase(x, P, z, H, R)``), so a
catalogue, a list of Mistakes over one kind of case, serves every check of that kind of function,
and catalogues add: ``diagnose(got, want, case, GAIN_MISTAKES + COVARIANCE_MISTAKES, ...)``. A
mistake defined for another quantity is carried over with :meth:`Mistake.then` (a wrong gain gives a
wrong posterior mean: ``m.then(lambda c, K: c.x + K @ c.y)``).

Several inputs at once (``across=True``: ``got``, ``want`` and ``case`` are equal-length sequences,
one entry per input tried): a mistake explains the answers if it can be computed at every input,
applies at every input where they are wrong, reproduces them at every input where it applies, and is
wrong at one of them at least (rules 2 and 3 across the inputs; rule 4 is for one input). A check
that keeps the answers it has seen uses this to name the one formula behind all of them, not one
that happens to fit a single point.

What is not a Mistake: a *symptom* read off the answer itself, with no formula to recompute (every
result in [0, 2π), a ratio to the finite difference that is the same at every point). The check that
knows the symptom names it in its own code.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from ..kernel.calls import quiet

#: The precision hint of rule 4 (``{dtype}``: what the answer came back as).
PRECISION_HINT = "right only to single precision (it came back as {dtype}): compute in float64"
#: float32 carries about 7 significant digits: an answer within these of the right one, but not
#: within the check's own tolerance, was computed in single precision (or rounded to it).
SINGLE_RTOL = 1e-5
SINGLE_ATOL = 1e-7
_FLOAT64 = np.dtype(float)
#: What :meth:`Mistake.answer` gives for a mistake whose computation raised.
RAISED = object()


class Mistake(NamedTuple):
    """A known mistake: the ``hint`` it earns, ``compute(case)`` giving what it returns at a case
    (None where it does not apply), and an optional condition ``applies(case)``.

    ``hint`` may be a function of the case (the ``case`` given to :func:`diagnose`) where the text
    quotes a number of it. ``close``: this mistake's own comparison, for one whose answer is known
    only roughly (default: the one :func:`diagnose` is given).
    """

    hint: str | Callable[[Any], str]
    compute: Callable[[Any], Any]
    applies: Callable[[Any], bool] | None = None
    close: Callable[[Any, Any], bool] | None = None

    def text(self, case) -> str:
        """The hint at ``case``."""
        return self.hint(case) if callable(self.hint) else self.hint

    def answer(self, case):
        """What this mistake returns at ``case``: None if it does not apply there, :data:`RAISED` if
        its computation raises. A wrong formula may divide by zero: its numpy warnings are silenced
        (nothing a check computes may reach stderr)."""
        with quiet():
            return self._answer(case)

    def _answer(self, case):
        try:
            if self.applies is not None and not self.applies(case):
                return None
            return self.compute(case)
        except Exception:  # noqa: BLE001 - rule 2: a mistake that cannot be computed is not the one
            return RAISED

    def then(self, step: Callable[[Any, Any], Any], hint: str | None = None) -> Mistake:
        """The same mistake seen through a later step: ``step(case, what_it_returns)`` (a wrong gain
        K, then the mean ``x + K y`` it gives), with the same hint unless ``hint`` is given."""
        first = self.compute

        def compute(case):
            value = first(case)
            return None if value is None else step(case, value)

        return Mistake(self.hint if hint is None else hint, compute, self.applies, self.close)


def allclose(a, b) -> bool:
    """The default comparison: same shape and ``np.allclose`` (a wrongly shaped mistake never matches)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.allclose(a, b))


def within(tol: float) -> Callable[[Any, Any], bool]:
    """A comparison of two numbers: ``|a − b| < tol``."""
    return lambda a, b: abs(a - b) < tol


def single_precision(got, want) -> bool:
    """Right to about 7 significant digits: what float32 arithmetic gives."""
    return bool(np.allclose(got, want, rtol=SINGLE_RTOL, atol=SINGLE_ATOL))


def diagnose(
    got,
    want,
    case,
    mistakes: Sequence[Mistake],
    *,
    close: Callable[[Any, Any], bool] = allclose,
    right: Callable[[Any, Any], bool] | None = None,
    dtype: np.dtype | None = None,
    precision: str = PRECISION_HINT,
    single: Callable[[Any, Any], bool] = single_precision,
    across: bool = False,
) -> str | None:
    """The hint of the first of ``mistakes`` that explains the answer ``got`` (``want``: the right
    answer at ``case``), or the precision hint, or None.

    ``close(answer, alternative)``: does the answer reproduce what a mistake returns. ``right(answer,
    want)``: the check's own verdict, used to skip a mistake that is right at this input (default
    ``close``). ``dtype``: of what the learner returned, for the precision hint (None: no such hint;
    ``single(got, want)`` says whether the answer is right to single precision). ``across``: ``got``,
    ``want`` and ``case`` are sequences, one entry per input tried (see the module's docstring).
    """
    right = close if right is None else right
    with quiet():  # a wrong formula may warn (1/0): nothing a check computes may reach stderr
        if across:
            seen = list(zip(got, want, case, strict=True))
            for mistake in mistakes:
                if _explains_all(mistake, seen, mistake.close or close, right):
                    return mistake.text(case)
            return None
        for mistake in mistakes:
            alt = mistake._answer(case)
            if alt is None or alt is RAISED or _safely(right, alt, want):
                continue  # rules 2 and 3
            if _safely(mistake.close or close, got, alt):
                return mistake.text(case)
        if dtype is not None and dtype != _FLOAT64 and _safely(single, got, want):
            return precision.format(dtype=dtype)
    return None


def _safely(compare, a, b) -> bool:
    """A comparison that cannot raise: an answer that cannot be compared does not match."""
    try:
        return bool(compare(a, b))
    except Exception:  # noqa: BLE001 - a ragged or odd value simply does not match
        return False


def _explains_all(mistake: Mistake, seen, close, right) -> bool:
    """Whether ``mistake`` explains every (got, want, case) seen: it can be computed at every input,
    applies wherever the answer is wrong, reproduces the answer wherever it applies, and is wrong
    somewhere."""
    wrong_somewhere = False
    for got, want, case in seen:
        alt = mistake._answer(case)
        if alt is RAISED:
            return False  # the learner's code returned something here: it is not this formula
        if alt is None:
            if not _safely(right, got, want):
                return False  # wrong here, and this mistake says nothing about here
            continue
        if not _safely(close, got, alt):
            return False
        wrong_somewhere = wrong_somewhere or not _safely(right, alt, want)
    return wrong_somewhere
