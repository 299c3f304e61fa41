"""Chapter 7's quizzes: right answers pass in any reasonable spelling; a wrong one is named with the
section to reread and never with the answer; the computed question recognises the usual slips."""

import itertools

import numpy as np
import pytest
from check_helpers import fails

from autograder.checks.common import CheckFailed
from autograder.checks.quiz import (
    LETTERS,
    MARKETING_QUESTIONS,
    USE_CASE_QUESTIONS,
    check_marketing_quiz,
    check_use_case_quiz,
)

# The key, from the chapter's own reasoning: q1 a distance (c), q2 fixes are blended (b), q3 fixed
# memory (a), q4 pose and landmarks (d), q5 (3 + 2·200)², q6 the GPS pseudorange (b); the marketing
# blurbs: orientation on a tiny chip (b, EKF), re-optimized trajectory (d, factor graph), a linear
# conveyor (a, KF), a kidnapped robot (c, particle filter).
QUIZ = {"q1": "c", "q2": "b", "q3": "a", "q4": "d", "q5": 403**2, "q6": "b"}
MARKETING = {"m1": "b", "m2": "d", "m3": "a", "m4": "c"}


def test_the_quiz_passes_the_key(capsys):
    check_use_case_quiz(QUIZ)
    assert "✓ answers: all 6" in capsys.readouterr().out


def test_the_marketing_quiz_passes_the_key(capsys):
    check_marketing_quiz(MARKETING)
    assert "✓ marketing: all 4" in capsys.readouterr().out


@pytest.mark.parametrize(
    "spell", [str.upper, lambda s: f" {s} ", lambda s: f"({s})", lambda s: f"{s}.", lambda s: f"{s}) because"]
)
def test_letters_are_forgiven_case_spaces_and_decoration(spell, capsys):
    check_use_case_quiz({k: (spell(v) if isinstance(v, str) else v) for k, v in QUIZ.items()})
    check_marketing_quiz({k.upper(): spell(v) for k, v in MARKETING.items()})
    assert capsys.readouterr().out.count("✓") == 2


@pytest.mark.parametrize(
    "q5",
    [162409, 162409.0, "162409", "162,409", "162 409", "162\u00a0409", "162\u202f409", "162'409", " 162409\n"]
    + [np.int64(162409), np.array([403]) ** 2, np.array(162409.0)],
)
def test_the_count_is_forgiven_its_format(q5, capsys):
    check_use_case_quiz({**QUIZ, "q5": q5})
    assert "✓" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("qid", "letter"), [(q.qid, x) for q in USE_CASE_QUESTIONS for x in LETTERS if x != QUIZ[q.qid]]
)
def test_each_wrong_letter_names_the_question_and_its_section_only(qid, letter):
    section = next(q.section for q in USE_CASE_QUESTIONS if q.qid == qid)
    msg = fails(check_use_case_quiz, {**QUIZ, qid: letter}, f"{qid} is not right", section, "5 of 6 right")
    assert f"'{QUIZ[qid]}'" not in msg and "answer is" not in msg


@pytest.mark.parametrize(
    ("qid", "letter"), [(q.qid, x) for q in MARKETING_QUESTIONS for x in LETTERS if x != MARKETING[q.qid]]
)
def test_each_wrong_marketing_letter_names_the_blurb_and_the_deciding_question(qid, letter):
    section = next(q.section for q in MARKETING_QUESTIONS if q.qid == qid)
    fails(check_marketing_quiz, {**MARKETING, qid: letter}, f"{qid} is not right", section)


def test_several_wrong_answers_are_all_listed():
    msg = fails(check_use_case_quiz, {**QUIZ, "q1": "a", "q4": "b", "q6": "d"}, "3 of 6 right")
    assert all(f"{q} is not right" in msg for q in ("q1", "q4", "q6"))


@pytest.mark.parametrize(
    ("q5", "fragment"),
    [
        (403, "length of the state vector"),
        (400**2, "the pose is part of the state"),
        (403 * 404 // 2, "distinct entries"),
        (9 + 200 * 4, "block-diagonal"),
        (12345, "reread section 5"),
        ("lots", "not a number"),
    ],
)
def test_the_count_recognises_the_usual_slips(q5, fragment):
    fails(check_use_case_quiz, {**QUIZ, "q5": q5}, "q5", fragment)


@pytest.mark.parametrize(
    ("answers", "fragment"),
    [
        (None, "not implemented yet"),
        (dict.fromkeys(QUIZ), "not implemented yet"),
        ({**QUIZ, "q3": None}, "q3 not answered yet"),
        ({**QUIZ, "q7": "a"}, "unknown question id"),
        ({**QUIZ, "q2": "e"}, "one of a, b, c, d"),
        ({**QUIZ, "q2": "because it is a distance"}, "answer with one letter"),
        ({**QUIZ, "q2": 2}, "answer with one letter"),
        (["c", "b"], "must be a dict"),
    ],
)
def test_the_quiz_gates_its_input(answers, fragment):
    fails(check_use_case_quiz, answers, fragment)


def test_no_other_combination_of_letters_passes():
    # The key is stored as hashes; make sure exactly one combination of the five letters passes.
    passing = 0
    letter_ids = [q.qid for q in USE_CASE_QUESTIONS]
    for combo in itertools.product(LETTERS, repeat=len(letter_ids)):
        try:
            check_use_case_quiz({**QUIZ, **dict(zip(letter_ids, combo, strict=True))})
        except CheckFailed:
            continue
        passing += 1
    assert passing == 1


@pytest.mark.parametrize(
    "spell", [lambda s: f"{s} - the EKF", lambda s: f"{s} — because", lambda s: s.translate(_FULL_WIDTH)]
)
def test_dashes_and_full_width_letters_read_as_the_letter(spell, capsys):
    check_marketing_quiz({k: spell(v) for k, v in MARKETING.items()})
    assert "✓" in capsys.readouterr().out


_FULL_WIDTH = {ord(c): ord(c) - ord("a") + ord("ａ") for c in "abcd"}


@pytest.mark.parametrize(
    "hedge", ["{0}) {1})", "{0}) or {1})", "({0}) ({1})", "{0}. {1}", "{0}. or {1}", "{0}: or maybe {1}"]
)
def test_an_answer_naming_two_options_is_refused_even_when_the_first_is_right(hedge):
    # the right letter first, then another: reading only the first would give the hedge the points
    for q in MARKETING_QUESTIONS:
        other = next(x for x in "dcba" if x != MARKETING[q.qid] and x != "a")
        answer = hedge.format(MARKETING[q.qid], other)
        fails(check_marketing_quiz, {**MARKETING, q.qid: answer}, "names more than one option", q.qid)


@pytest.mark.parametrize(
    "answer", ["b) because a particle filter would be overkill on that chip", "b) I chose b) for the chip"]
)
def test_an_explanation_after_the_letter_is_not_a_hedge(answer, capsys):
    check_marketing_quiz({**MARKETING, "m1": answer})
    assert "✓" in capsys.readouterr().out


@pytest.mark.parametrize("q5", [10**400, "1" * 400])
def test_a_count_too_large_for_a_float_is_named_not_a_crash(q5):
    msg = fails(check_use_case_quiz, {**QUIZ, "q5": q5}, "q5")
    assert len(msg) < 400


# --- the answers are data the kernel returns (issue 20) --------------------------------------------------


def test_answers_that_are_no_dict_are_named_by_their_type():
    fails(check_use_case_quiz, {"c", "b"}, "must be a dict", "got set")


def test_an_answer_that_is_an_object_is_quoted_by_its_text():
    class Choice:
        def __str__(self):
            return "my choice"

    fails(check_marketing_quiz, {**MARKETING, "m2": Choice()}, "m2", "'my choice'", "answer with one letter")
