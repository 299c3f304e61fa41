"""The merge: each job's outcome checked against its notebook's own test outputs, then its rows put
into the main gradebook and its files into the course directory; before the export, the main
gradebook checked once more."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from .collect import Submission

#: Characters of each failed exercise's diagnosis kept in report.csv.
REASON_CHARS = 1200


def _write_grades(dst, assignment: str, student: str, rows: dict) -> None:
    """Put a job's rows into the main gradebook (``dst``, open), field by field."""
    dst.update_or_create_student(student)
    kwargs = {"timestamp": rows["timestamp"]} if rows["timestamp"] is not None else {}
    dst.update_or_create_submission(assignment, student, **kwargs)
    for nb in rows["notebooks"]:
        target = dst.find_submission_notebook(nb["name"], assignment, student)
        target.flagged = nb["flagged"]
        target.late_submission_penalty = nb["late_submission_penalty"]
        for name, auto, manual, extra, needs in nb["grades"]:
            t = dst.find_grade(name, nb["name"], assignment, student)
            t.auto_score, t.manual_score, t.extra_credit, t.needs_manual_grade = auto, manual, extra, needs
        for name, auto, manual in nb["comments"]:
            t = dst.find_comment(name, nb["name"], assignment, student)
            t.auto_comment, t.manual_comment = auto, manual
    dst.db.commit()


def _describe(sub: Submission, exercises: list[dict], problems: list[str]) -> str:
    failed = [e for e in exercises if e["points"] < e["max_points"]]
    parts = list(problems)
    for e in failed:
        parts.append(f"{e['grade_id']}: {' '.join(e['message'].split())[:REASON_CHARS]}")
    if not parts:
        parts.append("all tests pass")
    return " | ".join(parts)


#: The last line of a Python traceback: ``module.path.Name: message``.
_RAISED = re.compile(r"^\s*((?:[A-Za-z_]\w*\.)*[A-Z]\w*): (.+)$")
#: nbgrader's words for a graded cell the assignment does not have, and what they mean for a reader.
_NO_SUCH_CELL = re.compile(r"No such (grade|solution|source|task) cell: [^/\s]+/[^/\s]+/(\S+)")


def _nbgrader_error(result: dict) -> str:
    """The exception that made nbgrader give up on a submission, from its log: the last traceback's
    own line (not nbgrader's "see the above traceback"), said plainly where nbgrader's words are its
    database's (a cell the assignment does not know)."""
    text = (result.get("log") or "") + "\n" + (result.get("error") or "")
    found = [
        m for m in map(_RAISED.match, text.splitlines()) if m and not m.group(1).endswith("NbGraderException")
    ]
    if found:
        name, message = found[-1].group(1).rsplit(".", 1)[-1], found[-1].group(2).strip()
        cell = _NO_SUCH_CELL.search(message)
        if cell:
            kind = {"grade": "graded"}.get(cell.group(1), cell.group(1))
            return (
                f"the nbgrader metadata of cell {cell.group(2)} was changed: it claims to be a {kind} "
                "cell, which the chapter's cell of that name is not"
            )
        return f"{name}: {message}"[:300]
    errors = [line for line in text.splitlines() if "ERROR" in line]
    return errors[-1].split("]", 1)[-1].strip()[:300] if errors else "no details"


def _disagreement(rows: dict, exercises: list[dict]) -> str:
    """Where the grades a job's gradebook holds differ from the points its autograded notebook's test
    cells earn (``nbgrader.utils.determine_grade`` of each output, as ``SaveAutoGrades`` scores
    them); empty when they agree."""
    book = {}
    for nb in rows["notebooks"]:
        for name, auto, manual, extra, _needs in nb["grades"]:
            book[name] = float(auto or 0) + float(manual or 0) + float(extra or 0)
    own = {e["grade_id"]: float(e["points"]) for e in exercises}
    wrong = [
        f"{gid}: gradebook {book.get(gid, 0.0):g}, notebook {own.get(gid, 0.0):g}"
        for gid in sorted(set(book) | set(own))
        if abs(book.get(gid, 0.0) - own.get(gid, 0.0)) > 1e-9
    ]
    return "; ".join(wrong)


def _finish(sub: Submission, outcome: dict, out: Path, gb) -> None:
    """Record one job's outcome: the submission's status and reason, its rows in the main gradebook,
    its autograded/ and feedback/ files (from the outcome's data) in the course directory."""
    a, s = sub.assignment, sub.student
    sub.seconds = outcome.get("seconds", 0.0)
    if outcome.get("job_log") is not None:  # a job that ran elsewhere: keep its log as a local one is
        (out / ".work" / sub.key).mkdir(parents=True, exist_ok=True)
        (out / ".work" / sub.key / "job.log").write_text(outcome["job_log"], encoding="utf-8")
    if "stopped" in outcome:
        sub.status, sub.reason = "stopped", outcome["stopped"]
        return
    if "rejected" in outcome:
        sub.status, sub.reason = "rejected", outcome["rejected"]
        return
    if "crash" in outcome:
        sub.status, sub.reason = "failed", f"the grader crashed: {outcome['crash']}"
        return
    ag = outcome.get("autograde") or {}
    if not ag.get("success") or not outcome.get("grades") or "exercises" not in outcome:
        sub.status = "failed"
        sub.reason = f"nbgrader could not grade it: {_nbgrader_error(ag)}"
        return
    disagree = _disagreement(outcome["grades"], outcome["exercises"])
    if disagree:
        sub.status = "failed"
        sub.reason = (
            f"the job's gradebook disagrees with the notebook's own test outputs ({disagree}): "
            "not exported; look at this submission and grade it again"
        )
        return
    _write_grades(gb, a, s, outcome["grades"])
    sub.grades = outcome["grades"]
    sub.exercises = outcome["exercises"]
    sub.status = "graded"
    sub.reason = _describe(sub, sub.exercises, outcome["problems"]) + (
        f" | {sub.reason}" if sub.reason else ""
    )
    for folder in ("autograded", "feedback"):
        shutil.rmtree(out / folder / s / a, ignore_errors=True)
    own = [out / folder / s / a for folder in ("autograded", "feedback")]
    for rel, data in sorted((outcome.get("files") or {}).items()):
        target = (out / rel).resolve()
        if any(target.is_relative_to(folder) for folder in own):  # the job's own folders only
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
    sub.feedback = _feedback_problem(outcome, s, a)
    if sub.feedback != "ok":
        sub.reason += f" | no feedback page: {sub.feedback}"


def _feedback_problem(outcome: dict, student: str, assignment: str) -> str:
    """ "ok" when the job made the submission's feedback page, else why not (nbgrader's error)."""
    page = f"feedback/{student}/{assignment}/{assignment}.html"
    made = (outcome.get("feedback") or {}).get("success")
    if made and page in (outcome.get("files") or {}):
        return "ok"
    log = (outcome.get("feedback") or {}).get("log") or ""
    if made:
        return "nbgrader reported success but wrote no page"
    return (
        f"generate_feedback failed ({_nbgrader_error({'log': log})})" if log else "generate_feedback failed"
    )


def _main_rows(gb, assignment: str, student: str) -> dict:
    """A submission's grade rows in the main gradebook, shaped like :func:`.job._read_grades`'s."""
    sub = gb.find_submission(assignment, student)
    return {
        "notebooks": [
            {
                "name": nb.name,
                "grades": [
                    [g.name, g.auto_score, g.manual_score, g.extra_credit, g.needs_manual_grade]
                    for g in nb.grades
                ],
            }
            for nb in sub.notebooks
        ]
    }


def _verify_main(subs: list[Submission], gb) -> None:
    """Before the export: every graded submission's rows in the main gradebook must still give the
    points its notebook's test cells earned. Rows changed while the batch ran (only possible from
    outside the sandbox) are put back from the job's checked rows, and the reason says so."""
    from nbgrader.api import MissingEntry

    gb.db.expire_all()  # read what is on disk now, not what this session cached
    for sub in subs:
        if sub.status != "graded" or sub.grades is None:
            continue
        try:
            changed = _disagreement(_main_rows(gb, sub.assignment, sub.student), sub.exercises)
        except MissingEntry:
            changed = "its rows were deleted"
        if changed:
            _write_grades(gb, sub.assignment, sub.student, sub.grades)
            sub.reason += (
                f" | the main gradebook was changed while the batch ran ({changed}): "
                "restored from this submission's own results"
            )


def _fill_scores(subs: list[Submission], gb, maxima: dict) -> None:
    from nbgrader.api import MissingEntry

    for sub in subs:
        sub.max_score = float(maxima.get(sub.assignment, 0.0))
        if sub.status != "graded":
            sub.score = 0.0
            continue
        try:
            s = gb.find_submission(sub.assignment, sub.student)
            sub.score = max(0.0, float(s.score) - float(s.late_submission_penalty or 0))
        except MissingEntry:
            sub.score = 0.0
