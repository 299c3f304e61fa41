"""What the judge can ask a kernel to run: a *program* calls a learner's functions (its *parts*) on data
the judge sent, in a fixed order.

A program runs twice. In the kernel, each part is a :class:`~autograder.kernel.calls.Recorder` around
the learner's function, and the outcomes it records are all that is sent back (what the program
computes there is thrown away). In the judge, the same program runs again with each part replaced by
a replay of those outcomes, in order, and the judge's own copy of the program computes the result
the verdict rests on. So the kernel's copy of the loop can be changed at will: what reaches the
verdict is the judge's loop fed with the values the learner's functions returned, which is exactly
what an honest run gives. A program therefore only calls parts and computes from what they return;
it never reads anything else of the kernel.
"""

from __future__ import annotations

from collections.abc import Callable

#: name -> program(data, **parts)
PROGRAMS: dict[str, Callable] = {}


def program(fn):
    PROGRAMS[fn.__name__] = fn
    return fn


@program
def each(cases, fn):
    """Call ``fn`` on every argument tuple of ``cases``, whatever each call gives."""
    return [fn(*args) for args in cases]


@program
def value(data, answer):
    """The value of an answer that is data (a dict, a number, a matrix)."""
    return answer()
