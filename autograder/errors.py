"""What can go wrong, as types every room of the grader shares (this module imports nothing of ours).

- :class:`CheckFailed`: a learner's answer is wrong; the message says how, in the course's shape:
  first the *diagnosis* (what is wrong and the likely cause), then, after a blank line, the numbers
  (:func:`failure` builds it).
- :class:`ProtocolError`: what came back from a learner's kernel cannot be read (malformed, too big,
  too deep, not an answer to what was asked). The judge turns it into that exercise's failure.
- :class:`NotebookProblem`: a notebook file cannot be read, or is over one of its caps; the message
  says why.
- :class:`GradeError`: the batch cannot go on as asked (bad arguments, no sandbox); ``ekf-course
  grade`` prints it and exits with status 1.
"""

from __future__ import annotations


class CheckFailed(AssertionError):
    """A learner's answer is wrong; the message says how (in the shape :func:`failure` builds)."""


class ProtocolError(CheckFailed):
    """What a kernel sent back is not a readable answer; the message says what is wrong with it."""


class NotebookProblem(Exception):
    """A notebook file cannot be checked or graded; the message says why, for the learner or instructor."""


class GradeError(Exception):
    """The batch cannot run as asked; the message says why and what to do."""


def sentence(text: str) -> str:
    """``text`` ending as a sentence does: with a full stop unless it ends with ? or ! already."""
    text = text.strip()
    return text if text.endswith(("?", "!")) else text.rstrip(".") + "."


def failure(diagnosis: str, *details: str) -> CheckFailed:
    """A :class:`CheckFailed` in the course's message shape: first the ``diagnosis``, a paragraph
    that says what is wrong and its likely cause (or the candidates, most likely first) in
    sentences that stand alone; then, after a blank line, the ``details``: the numbers, the inputs,
    a table (empty ones are left out). A display may fold the details away, never the diagnosis."""
    body = "\n".join(d for d in details if d)
    return CheckFailed(sentence(diagnosis) + (f"\n\n{body}" if body else ""))


def diagnosis_of(message: str) -> str:
    """The diagnosis of a message in that shape: everything before the first blank line."""
    return message.split("\n\n", 1)[0]
