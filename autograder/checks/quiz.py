"""Checks of chapter 7's quizzes: multiple-choice letters and one small computation.

Answers are a dict ``{"q1": "b", ...}``, data: the kernel only returns it (the program ``value``),
and it is read here, in the judge. Letters are forgiven case, spaces and decoration
(``"B"``, ``" b "``, ``"(b)"``, ``"b) because ..."``, ``"b - EKF"``, a full-width ``"ｂ"`` all read as
``b``); an answer that names a second option (``"b) or c)"``) is refused. The key stores only salted
hashes of the right letters, so reading this file does not give them away; the computed question
is checked by redoing the computation. A wrong answer is named with the section to reread, never
with the answer.
"""

from __future__ import annotations

import hashlib
import re
import unicodedata
from typing import NamedTuple

import numpy as np

from ..errors import CheckFailed, failure
from ..kernel.gate import type_name
from ..wire import Foreign
from .kit import check
from .mistakes import Mistake, diagnose
from .transport import Fn

_SALT = "ekf-lesson7-use-cases"
LETTERS = ("a", "b", "c", "d")


def _digest(qid: str, letter: str) -> str:
    return hashlib.sha256(f"{_SALT}:{qid}:{letter}".encode()).hexdigest()[:20]


class _Question:
    def __init__(self, qid: str, section: str, digest: str):
        self.qid, self.section, self.digest = qid, section, digest


#: The use-case quiz: question id -> section to reread, salted hash of the right letter.
USE_CASE_QUESTIONS = (
    _Question("q1", "section 1, GPS/INS", "9705e4134959fec2405c"),
    _Question("q2", "section 2, aircraft and missile navigation", "e469fea4cc44e9fc8809"),
    _Question("q3", "section 6, why the EKF dominated (the memory row)", "b948f40793d54c9f8737"),
    _Question("q4", "section 5, EKF-SLAM", "44a71f6c38b2067ca698"),
    _Question(
        "q6",
        "section 6 and its figure: how far the curve bends across your uncertainty",
        "7a919bc3ac0ef8811db4",
    ),
)
#: The computed question: an EKF-SLAM state of a POSE_DIM-number pose and N_LANDMARKS landmarks of
#: LANDMARK_DIM numbers each; q5 asks how many entries its covariance matrix has.
POSE_DIM = 3
LANDMARK_DIM = 2
N_LANDMARKS = 200
Q5_SECTION = "section 5, EKF-SLAM"

#: The marketing quiz: a) linear KF, b) EKF, c) particle filter, d) factor graph / batch smoother.
MARKETING_QUESTIONS = (
    _Question("m1", "section 7: is the model curved, and how small is the computer?", "dc3c813622fd3ad081b2"),
    _Question(
        "m2",
        "section 7: does it keep only the latest estimate, or the whole history?",
        "beb18938c8f6cd54a1e8",
    ),
    _Question("m3", "section 7: is anything curved at all?", "582d3623aa0843f0756c"),
    _Question("m4", "section 7: how many places can its belief hold at once?", "09d00ae6cc0994980a93"),
)


#: Another option named after the first letter: "(c)" or "c)" anywhere, "or b" / "or maybe b"
#: (not "or a", which is English), or nothing but a letter ("b. c", "a. or b").
_OTHER_OPTION = re.compile(
    r"[\(\[]\s*([a-d])\s*[\)\]]|(?<![a-z])([a-d])\s*\)|\bor\s+(?:maybe\s+|perhaps\s+)?([b-d])\b"
    r"|^\W*(?:or\s+(?:maybe\s+|perhaps\s+)?)?([a-d])\W*$"
)


def _letter(value):
    """The letter a learner meant; None if the value is not one; ``""`` if it names several."""
    if value is None or isinstance(value, bool):
        return None
    if not isinstance(value, str):
        return None
    s = unicodedata.normalize("NFKC", value).strip().lower()  # full-width "ｂ", "（c）" too
    m = re.fullmatch(r"[\(\[\"']*\s*([a-z])\s*[\)\]\.:,\"']*", s)
    if m:
        return m.group(1)
    m = re.match(r"[\(\[]?\s*([a-z])\s*[\)\]\.:\-–—]\s*(\S.*)", s)  # "b) because …", "b - EKF"
    if m:
        named = {x for found in _OTHER_OPTION.findall(m.group(2)) for x in found if x}
        return "" if named - {m.group(1)} else m.group(1)  # "b) I chose b)" names one option
    return None


def _number(value):
    if isinstance(value, bool) or value is None:
        return None
    if isinstance(value, str):
        # thousands separators of every locale: commas, underscores, apostrophes and any space
        # (the no-break and narrow no-break spaces included)
        s = "".join(ch for ch in value if not ch.isspace() and ch not in ",_'’")
        try:
            value = float(s)
        except ValueError:
            return None
    if isinstance(value, np.ndarray) and value.size == 1:  # n**2 with n = np.array([403])
        value = value.reshape(()).item()
    try:
        v = float(value)
    except Exception:  # noqa: BLE001 - not a number, an int too large for a float, a __float__ that raises
        return None
    return v


def _gate(answers, name: str, ids) -> dict:
    if answers is None:
        raise CheckFailed(f"{name} is not implemented yet: it should be a dict like {{'{ids[0]}': 'a', ...}}")
    if not isinstance(answers, dict):
        raise CheckFailed(f"{name} must be a dict from question id to answer, got {type_name(answers)}")
    given = {str(k).strip().lower(): v for k, v in answers.items()}
    unknown = sorted(set(given) - set(ids))
    if unknown:
        raise CheckFailed(f"{name} has unknown question id(s) {unknown}: the questions are {list(ids)}")
    unanswered = [q for q in ids if given.get(q) is None]
    if len(unanswered) == len(ids):
        raise CheckFailed(f"{name} is not implemented yet: replace each None with your answer")
    if unanswered:
        raise CheckFailed(f"{name}: {', '.join(unanswered)} not answered yet (still None)")
    return given


def _grade_letters(given: dict, questions, name: str) -> list[str]:
    wrong = []
    for q in questions:
        letter = _letter(given[q.qid])
        if letter == "":
            raise CheckFailed(
                f"{name}[{q.qid!r}] = {_quoted(given[q.qid])} names more than one option: "
                "choose one and answer with its letter alone"
            )
        if letter is None or letter not in LETTERS:
            raise CheckFailed(
                f"{name}[{q.qid!r}] = {_quoted(given[q.qid])}: answer with one letter, one of {', '.join(LETTERS)}"
            )
        if _digest(q.qid, letter) != q.digest:
            wrong.append(f"  {q.qid} is not right — reread {q.section}")
    return wrong


class Slam(NamedTuple):
    """An EKF-SLAM state: a pose of ``pose`` numbers and ``landmarks`` landmarks of ``per_landmark``."""

    pose: int
    per_landmark: int
    landmarks: int

    @property
    def n(self) -> int:
        return self.pose + self.per_landmark * self.landmarks


Q5 = Slam(POSE_DIM, LANDMARK_DIM, N_LANDMARKS)
#: What q5 counts instead of the n² entries of the covariance, when it is a recognisable slip.
Q5_MISTAKES = [
    Mistake(
        "that is the length of the state vector; the covariance has a row and a column for every entry of it",
        lambda c: c.n,
    ),
    Mistake("the pose is part of the state too", lambda c: (c.per_landmark * c.landmarks) ** 2),
    Mistake(
        "that counts the distinct entries of a symmetric matrix; the question asks for all of them",
        lambda c: c.n * (c.n + 1) // 2,
    ),
    Mistake(
        "that is a block-diagonal matrix, but every landmark is correlated with the pose and the others",
        lambda c: c.pose**2 + c.landmarks * c.per_landmark**2,
    ),
]


def _q5_feedback(value) -> str | None:
    """None if right, else what to reread and, where the slip is recognisable, what it counted."""
    v = _number(value)
    if v is None:
        return f"  q5 = {_quoted(value):.60} is not a number — reread {Q5_SECTION}"
    if v == Q5.n * Q5.n:
        return None
    hint = diagnose(v, Q5.n * Q5.n, Q5, Q5_MISTAKES, close=lambda a, b: a == b)
    return f"  q5 is not right — {hint}" if hint else f"  q5 is not right — reread {Q5_SECTION}"


def _quoted(value) -> str:
    """An answer as the messages quote it (an object the kernel could only describe: its text)."""
    return repr(value.text if isinstance(value, Foreign) else value)


@check("check_use_case_quiz", ("answers",))
def check_use_case_quiz(learner, seed: int, names=("answers",)) -> str:
    """The use-case quiz: five letters (q1-q4, q6) and one count (q5)."""
    name = names[0]
    ids = ("q1", "q2", "q3", "q4", "q5", "q6")
    given = _gate(Fn(learner, name).value(), name, ids)
    wrong = _grade_letters(given, USE_CASE_QUESTIONS, name)
    q5 = _q5_feedback(given["q5"])
    if q5:
        wrong.append(q5)
    wrong.sort()
    if wrong:
        raise _wrong_answers(name, len(ids), wrong)
    return f"✓ {name}: all {len(ids)} use-case questions right"


def _wrong_answers(name: str, n: int, wrong: list[str]) -> CheckFailed:
    """The quiz's verdict: how many are right and, for up to two wrong ones, which section to
    reread (more go after the blank line)."""
    summary = f"{name}: {n - len(wrong)} of {n} right"
    if len(wrong) <= 2:
        return failure(summary + "; " + "; ".join(w.strip() for w in wrong))
    return failure(summary + ": the section each wrong answer is about is named below", *wrong)


@check("check_marketing_quiz", ("marketing",))
def check_marketing_quiz(learner, seed: int, names=("marketing",)) -> str:
    """The reverse-engineering quiz: one letter (a KF, b EKF, c particle filter, d factor graph) per blurb."""
    name = names[0]
    ids = tuple(q.qid for q in MARKETING_QUESTIONS)
    wrong = _grade_letters(_gate(Fn(learner, name).value(), name, ids), MARKETING_QUESTIONS, name)
    if wrong:
        raise _wrong_answers(name, len(ids), wrong)
    return f"✓ {name}: all {len(ids)} products reverse-engineered correctly"
