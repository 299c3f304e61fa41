"""The course's Validate hook: nbgrader's *Validate* button shows every exercise's points.

nbgrader's Validate dialog (JupyterLab's Assignments tab and the notebook toolbar) lists the failed
test cells only, with no points, and "Success!" when none failed; its frontend cannot show a
passing cell (its ``passed`` branch reads ``changed`` and throws). So this Jupyter server extension
wraps nbgrader's validator on the server side (``nbgrader.server_extensions.validate_assignment``
looks ``Validator`` up in its module on each request): after nbgrader has run the notebook, a first
entry is put in the dialog's list, *Points per exercise*, a table of every graded test cell — the
exercise, its points out of its maximum, passed or not — and the total. nbgrader's own entries
(each failed cell, its diagnosis) follow unchanged. When the notebook had a changed locked cell
(nbgrader's "changed" answer) nothing is added: that message must stand alone.

The points are what the visible tests give in the student's own kernel, as nbgrader's validate
computes them (``nbgrader.utils.determine_grade``); grading also runs the hidden tests, which the
table's footnote says.

Enabled by ``ekf-course setup`` (``jupyter_server_config.d/ekf-course.json`` in this environment)
and by the hub's role configuration (``deploy/jupyterhub/*/jupyter_server_config.d``).
"""

from __future__ import annotations

import html

#: Hides nbgrader's "The following cell failed:" over the points entry, and wraps every diagnosis
#: to the dialog's width instead of one line that scrolls sideways (the dialog sets each entry's
#: error as HTML, and a ``<style>`` there applies to the dialog).
_STYLE = (
    "<style>#validation-message > div:first-child, #validation-message > div:nth-child(2) "
    "{ display: none; } .ekf-points td, .ekf-points th { padding: 0 0.8em 0 0; text-align: left; }"
    " #validation-message pre { white-space: pre-wrap; overflow-wrap: anywhere; }"
    "</style>"
)
TITLE = "Points per exercise"


def exercise_name(grade_id: str) -> str:
    """``ex4_ekf_update_test`` -> ``ex4_ekf_update``."""
    return grade_id[: -len("_test")] if grade_id.endswith("_test") else grade_id


def points(nb) -> list[tuple[str, float, float]]:
    """(exercise, points, max points) of every graded cell of an executed notebook, in order."""
    from nbgrader import utils

    rows = []
    for cell in nb.cells:
        if not utils.is_grade(cell):
            continue
        score, top = utils.determine_grade(cell)
        if score is None:
            continue
        rows.append((exercise_name(cell.metadata["nbgrader"]["grade_id"]), float(score), float(top)))
    return rows


def points_entry(rows) -> dict:
    """The dialog's first entry: ``source`` (shown as text) and ``error`` (shown as HTML)."""
    got = sum(r[1] for r in rows)
    top = sum(r[2] for r in rows)
    summary = f"{TITLE}: {got:g} / {top:g}"
    lines = [f"<p><b>{html.escape(summary)}</b></p>", '<table class="ekf-points">']
    lines.append("<tr><th>exercise</th><th>points</th><th></th></tr>")
    for name, score, most in rows:
        verdict = "passed" if score >= most else "failed"
        lines.append(f"<tr><td>{html.escape(name)}</td><td>{score:g} / {most:g}</td><td>{verdict}</td></tr>")
    lines.append("</table>")
    lines.append(
        "<p>Visible tests only: grading repeats every check at hidden random inputs. The failed "
        "cells and their diagnoses follow.</p>"
        if got < top
        else "<p>Visible tests only: grading repeats every check at hidden random inputs.</p>"
    )
    text = "\n".join(f"{n}: {s:g} / {m:g} {'passed' if s >= m else 'failed'}" for n, s, m in rows)
    return {"source": summary, "error": _STYLE + "".join(lines), "raw_error": f"{summary}\n{text}"}


def with_points(results: dict, nb) -> dict:
    """nbgrader's validate result with the points entry first (unchanged if a cell was changed)."""
    if nb is None or "changed" in results or "type_changed" in results:
        return results
    rows = points(nb)
    if not rows:
        return results
    out = dict(results)
    out["failed"] = [points_entry(rows), *results.get("failed", [])]
    return out


def _validator_class():
    from nbgrader.validator import Validator

    class PointsValidator(Validator):
        """nbgrader's validator, keeping the notebook it ran to add the points entry."""

        def _preprocess(self, nb):
            nb = super()._preprocess(nb)
            self._executed = nb
            return nb

        def validate(self, filename):
            self._executed = None
            return with_points(super().validate(filename), self._executed)

    return PointsValidator


def _jupyter_server_extension_points():
    return [{"module": "autograder.validate_hook"}]


def _load_jupyter_server_extension(serverapp) -> None:
    from nbgrader.server_extensions.validate_assignment import handlers

    handlers.Validator = _validator_class()
    serverapp.log.info("ekf-course: nbgrader's Validate shows the points of every exercise")


load_jupyter_server_extension = _load_jupyter_server_extension
