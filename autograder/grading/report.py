"""What the batch hands back: ``grades.csv`` (nbgrader's export), ``report.csv`` and
``report.json`` (with status and reason), the LMS export and the summary table.

The three CSVs are opened in spreadsheets, and a cell that starts with ``=``, ``+``, ``-``, ``@``, a
tab or a carriage return is a formula there (OWASP's "CSV injection"). Students choose some of the
text in them: file and folder names (a reason quoting ``=HYPERLINK(...).ipynb``, the ``file``
column), what their code raises or prints (reasons), their student id (a folder name, kept to
letters, digits, ``_``, ``.`` and ``-`` by :mod:`.collect`, so it may start with ``-``; or whatever
formgrader's gradebook holds, names and emails included, for ``ekf-course export``). So every cell
is written through :func:`spreadsheet_cell`, column by column:

- *number columns* (:data:`NUMBER_COLUMNS`: ``raw_score``, ``late_submission_penalty``, ``score``,
  ``max_score``, ``seed``; in ``lms.csv`` every chapter and the total) hold numbers the grader
  formats. A number, a negative one included, is written as it is; anything else in them is text.
- *text columns*, all the others (``student_id``, names, ``email``, ``assignment``, the dates,
  ``status``, ``reason``, ``flags``, ``file``, ``feedback``; ``Student`` and ``SIS Login ID``) get a
  leading ``'`` when they start with one of :data:`FORMULA_START`. A student id is text too: an id
  starting with ``-`` or ``@`` then reads ``'-bob`` in every CSV, and an LMS import does not match it,
  which the instructor sees, rather than a formula running in the instructor's spreadsheet.

``grades.csv`` is nbgrader's ``CsvExportPlugin`` output, written again through the same rule (the
same columns and values, each line ending in a line feed as nbgrader's do). ``report.json`` is not
a spreadsheet's input: it keeps every string as it is.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

from ..console import printable
from .collect import Submission, _rel
from .job import COURSE_ID, UNPROTECTED, _ensure_path

STATUSES = ("graded", "rejected", "failed", "stopped", "missing")

_RANK = {"graded": 0, "failed": 1, "stopped": 2, "rejected": 3, "missing": 4, "pending": 5}

#: The first characters that make a spreadsheet read a cell as a formula (OWASP, "CSV Injection").
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")

#: The columns of grades.csv and report.csv that hold numbers (lms.csv: all but the two ids).
NUMBER_COLUMNS = frozenset({"raw_score", "late_submission_penalty", "score", "max_score", "seed"})

_NUMBER = re.compile(r"-?\d+(\.\d*)?([eE][-+]?\d+)?")


def spreadsheet_cell(value, number: bool = False) -> str:
    """``value`` as a CSV cell no spreadsheet evaluates: text that starts with one of
    :data:`FORMULA_START` gets a leading ``'``. In a number column (``number``) a number
    (``-0.5``, ``7``, ``1e+06``) is kept as it is; anything else there is treated as text."""
    text = "" if value is None else printable(value)
    if number and _NUMBER.fullmatch(text):
        return text
    return "'" + text if text.startswith(FORMULA_START) else text


def _write_csv(path: Path, fields: list[str], rows, numbers=NUMBER_COLUMNS, **dialect) -> None:
    """``rows`` (dicts over ``fields``) as a CSV with a header, every cell through
    :func:`spreadsheet_cell` (``numbers``: the number columns)."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, **dialect)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: spreadsheet_cell(v, k in numbers) for k, v in row.items()})


def _primary(subs: list[Submission]) -> tuple[dict, list[Submission]]:
    """The submission that speaks for each (student, chapter), and the others (extra report rows)."""
    primary: dict = {}
    for sub in sorted(subs, key=lambda s: (_RANK.get(s.status, 9), _rel(s))):
        if sub.assignment and sub.student != "(none)":
            primary.setdefault((sub.student, sub.assignment), sub)
    chosen = {id(s) for s in primary.values()}
    return primary, [s for s in subs if id(s) not in chosen]


def _export(out: Path, subs: list[Submission], maxima: dict, sandbox: bool = True) -> None:
    """grades.csv through nbgrader's exporter (then written again, safe for a spreadsheet: the module
    docstring); report.csv = its rows plus status and reason, then a row for every file that speaks
    for no (student, chapter) of the gradebook; report.json, every submission in full. Without a
    sandbox every reason starts with :data:`.job.UNPROTECTED`."""
    from nbgrader.api import Gradebook
    from nbgrader.plugins.export import CsvExportPlugin

    with Gradebook(f"sqlite:///{out / 'gradebook.db'}", COURSE_ID) as gb:
        CsvExportPlugin(to=str(out / "grades.csv")).export(gb)
    export_lms(out / "gradebook.db", out / LMS_CSV)
    with open(out / "grades.csv", newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    fields = list(reader.fieldnames or ["assignment", "student_id", "raw_score", "score", "max_score"])
    _write_csv(out / "grades.csv", fields, rows, lineterminator="\n")
    mark = "" if sandbox else f"{UNPROTECTED} | "
    _write_csv(out / "report.csv", fields + REPORT_COLUMNS, _report_rows(rows, fields, subs, maxima, mark))
    report = [_report_entry(s) for s in sorted(subs, key=_order)]
    (out / "report.json").write_text(json.dumps(report, indent=1, ensure_ascii=False), encoding="utf-8")


#: The columns report.csv adds to nbgrader's grades.csv.
REPORT_COLUMNS = ["status", "reason", "flags", "seed", "file", "feedback"]


def _order(sub: Submission) -> tuple:
    return (sub.student, sub.assignment or "", _rel(sub))


def _columns(status: str, reason: str, flags="", seed="", file="", feedback="") -> dict:
    return dict(status=status, reason=reason, flags=flags, seed=seed, file=file, feedback=feedback)


def _report_rows(rows: list[dict], fields: list[str], subs: list[Submission], maxima: dict, mark: str):
    """grades.csv's rows, each with what became of its submission (``mark`` before every reason),
    then a zero row for each submission the gradebook has no row for."""
    primary, others = _primary(subs)
    folder_rejected = {s.student: s for s in subs if s.whole}
    listed, said = set(), set()  # said: folder rejections already given as a chapter's row
    for row in rows:
        key = (row["student_id"], row["assignment"])
        listed.add(key)
        sub, whole = primary.get(key), folder_rejected.get(row["student_id"])
        if sub is None and whole is not None:  # the student's folder was refused as a whole
            said.add(id(whole))
            row.update(_columns("rejected", mark + whole.reason, file=_rel(whole)))
        elif sub is None:
            row.update(_columns("missing", mark + "no notebook for this chapter"))
        else:
            flags, seed = " | ".join(sub.flags), sub.seed or ""
            row.update(_columns(sub.status, mark + sub.reason, flags, seed, _rel(sub), sub.feedback))
        yield row
    unlisted = [s for k, s in primary.items() if k not in listed]
    for sub in sorted(unlisted + [s for s in others if id(s) not in said], key=_order):
        row = dict.fromkeys(fields, "")
        row.update(assignment=sub.assignment or "(unknown)", student_id=sub.student, raw_score="0.0")
        row.update(score="0.0", max_score=str(maxima.get(sub.assignment, "")))
        row.update(_columns(sub.status, mark + sub.reason, " | ".join(sub.flags), file=_rel(sub)))
        yield row


def _report_entry(s: Submission) -> dict:
    """One submission as report.json gives it."""
    return {
        "student": s.student,
        "folder": s.folder,
        "assignment": s.assignment,
        "status": s.status,
        "reason": s.reason,
        "flags": s.flags,
        "seed": s.seed,
        "score": s.score,
        "max_score": s.max_score,
        "exercises": s.exercises,
        "file": _rel(s),
        "feedback": s.feedback,
        "seconds": round(s.seconds, 2),
    }


#: The LMS gradebook export: Canvas's gradebook import matches students by this column, Moodle's
#: CSV import lets the instructor map it to the username (deploy/jupyterhub/README.md, "Grades into
#: an LMS").
LMS_ID = "SIS Login ID"

LMS_CSV = "lms.csv"


def export_lms(db: Path, path: Path, course_id: str = COURSE_ID) -> list[dict]:
    """The gradebook as the CSV an LMS imports: the student id, one column per chapter (points, the
    chapter's maximum in the column's name), ``Total``; one row per student of the gradebook, a
    chapter not submitted counting 0. The ids are text cells, the points numbers (module
    docstring). Returns the rows, as the gradebook gives them."""
    from nbgrader.api import Gradebook, MissingEntry

    _ensure_path()  # a gradebook without its alembic_version table runs alembic when opened
    with Gradebook(f"sqlite:///{db}", course_id) as gb:
        assignments = sorted(gb.assignments, key=lambda a: a.name)
        names = [a.name for a in assignments]
        maxima = {a.name: a.max_score for a in assignments}
        heads = {a: f"{a} ({maxima[a]:g})" for a in names}
        rows = []
        for student in sorted(gb.students, key=lambda s: s.id):
            row = {"Student": student.id, LMS_ID: student.id}
            total = 0.0
            for name in names:
                try:
                    score = gb.find_submission(name, student.id).score
                except MissingEntry:
                    score = 0.0
                row[heads[name]] = f"{score:g}"
                total += score
            row[f"Total ({sum(maxima.values()):g})"] = f"{total:g}"
            rows.append(row)
    fields = ["Student", LMS_ID, *heads.values(), f"Total ({sum(maxima.values()):g})"]
    _write_csv(path, fields, rows, numbers=frozenset(fields[2:]))
    return rows


def summary(subs: list[Submission], maxima: dict) -> str:
    """The students × chapters table, then every file that was not simply graded."""
    primary, others = _primary(subs)
    students = sorted({s.student for s in subs if s.student != "(none)"})
    chapters = sorted({a for (_, a) in primary if a in maxima})
    width = max([len(x) for x in students] + [7])
    head = f"{'student':<{width}}  " + "  ".join(f"{c[:16]:>16}" for c in chapters) + f"  {'total':>11}"
    lines = [head, "-" * len(head)]
    marks = {"graded": "", "rejected": " ✗", "failed": " !", "stopped": " ⧗", "missing": " -"}
    for st in students:
        got = top = 0.0
        row = []
        for c in chapters:
            s = primary.get((st, c))
            top += maxima[c]
            if s is None:
                row.append(f"{'-':>16}")
                continue
            got += s.score
            mark = marks.get(s.status, "") or (" ~" if s.flags else "")
            row.append(f"{f'{s.score:g}/{maxima[c]:g}{mark}':>16}")
        lines.append(f"{st:<{width}}  " + "  ".join(row) + f"  {f'{got:g}/{top:g}':>11}")
    lines.append("")
    lines.append(
        "✗ rejected  ! grader failed  ⧗ stopped (time limit)  - missing  ~ flagged code (see report.csv)"
    )
    odd = [s for s in subs if s.status != "graded"]
    if odd:
        lines.append("")
        for s in sorted(odd, key=lambda s: (s.student, s.assignment or "", _rel(s))):
            lines.append(
                f"{s.student} {s.assignment or '(unknown)'} [{_rel(s)}]: {s.status} — {s.reason[:200]}"
            )
    return "\n".join(lines)
