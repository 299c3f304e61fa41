"""The test cells of a guarded run (:class:`GradedCells`): what their outputs say, so that a test cell
never gets nbgrader's "no output, full marks" unless it passed.

- with the judge (grading), a test cell is decided in this process (:mod:`autograder.run.judge`) from
  its source as the gradebook recorded it, and the kernel only answers the calls of the learner's
  functions; a cell the gradebook does not know, or one the judge cannot read, scores 0;
- without the judge (the self-check), a test cell that ran in the kernel is settled from its execution
  reply: a passing cell's stderr is kept as stdout, an error reply no output carried becomes an error
  output, no reply at all is "not run", and an error shows as ``Name: message`` only;
- a test cell the run never reached scores 0 with "not run".
"""

from __future__ import annotations

import os
import time

import nbformat
from nbformat.notebooknode import NotebookNode
from traitlets import HasTraits

from .judge import SEED_ENV, hidden_seed
from .notebooks import is_grade


def error_output(ename: str, evalue: str) -> NotebookNode:
    return nbformat.v4.new_output("error", ename=ename, evalue=evalue, traceback=[f"{ename}: {evalue}"])


class GradedCells(HasTraits):
    """The test cells' handling, mixed into the guarded executor (:mod:`autograder.run.executor`),
    whose ``judge`` says whether the judge decides them and whose ``_event``, ``_stop`` and ``_kill``
    record and end the run."""

    def _start_judging(self, resources) -> None:
        """The gradebook's test cells and, with the judge, the hidden seed, for the run about to start."""
        self._sources = _recorded_sources(resources)
        self._seed = hidden_seed(os.environ.get(SEED_ENV)) if self.judge else None

    def _judge(self, cell, index: int):
        """The test cell's outputs, decided by the judge (:mod:`autograder.run.judge`): the kernel only
        answers the calls of the learner's functions that the checks make."""
        from .judge import KernelGone, KernelLearner, NotJudgeable, judge_cell, judged_calls

        gid = cell.metadata.get("nbgrader", {}).get("grade_id")
        source = self._sources.get(gid, cell.source) if self._sources is not None else cell.source
        if self._sources is not None and gid not in self._sources:
            cell.outputs = [
                error_output("JudgeError", "this test cell is not one of the assignment's: it scores 0")
            ]
            self._event(index, "judge", f"cell {index + 1}: a test cell the gradebook does not know ({gid})")
            return cell
        try:
            calls = judged_calls(source)
        except NotJudgeable as exc:
            cell.outputs = [error_output("JudgeError", f"the grader cannot judge this test cell: {exc}")]
            self._event(index, "judge", f"cell {index + 1}: {exc}")
            return cell
        learner = KernelLearner(self.kc, self.km, time.monotonic() + self.timeout, self.probe_seconds)
        try:
            verdict = judge_cell(calls, learner, self._seed)
        except KernelGone as exc:
            self._judge_lost(cell, index, dead=exc.dead)
            return cell
        finally:
            self.timings["calls"] += learner.seconds
        cell.outputs = verdict.outputs
        return cell

    def _judge_lost(self, cell, index: int, dead: bool) -> None:
        """The kernel died, or stopped answering, while the judge called it: the run stops here."""
        if dead:
            limit = getattr(self.km, "exit_reason", lambda: None)()
            why = f"it {limit}" if limit else "(os._exit, a crash, or out of memory)"
            self._stop(index, f"the kernel died while cell {index + 1} was judged {why}")
            cell.outputs = [error_output("DeadKernelError", f"the kernel died while this test ran {why}")]
        else:
            self._stop(
                index,
                f"cell {index + 1} timed out after {self.timeout} s and the kernel ignored the interrupt",
            )
            self._kill()
            cell.outputs = [error_output("CellTimeoutError", f"timed out after {self.timeout} s")]

    def _settle_graded(self, cell, index: int, content: dict) -> None:
        """A test cell that ran in the kernel, after its execution reply (``content``)."""
        status = content.get("status")
        if status == "ok":
            for out in cell.outputs:
                if out.get("output_type") == "stream" and out.get("name") == "stderr":
                    out["name"] = "stdout"
                    self._event(index, "stderr", "stderr of a passing test kept as stdout")
        if status is None and not any(o.get("output_type") == "error" for o in cell.outputs):
            # No reply at all: an unexecuted test must not get nbgrader's "no output, full marks".
            cell.outputs.append(error_output("NotRun", "this test produced no execution reply"))
        elif status == "error" and not any(o.get("output_type") == "error" for o in cell.outputs):
            cell.outputs.append(error_output(content.get("ename", "Error"), content.get("evalue", "")))
        self._shorten_tracebacks(cell)

    @staticmethod
    def _shorten_tracebacks(cell):
        """A test's error shows as ``Name: message`` only: the diagnosis is in the message, and the
        full traceback would quote the hidden test lines and the checker's internals."""
        for out in cell.outputs:
            if out.get("output_type") == "error":
                out["traceback"] = [f"\x1b[0;31m{out.get('ename', 'Error')}\x1b[0m: {out.get('evalue', '')}"]

    def _mark_unexecuted(self, nb):
        for index, cell in enumerate(nb.cells):
            if is_grade(cell) and index not in self._done:
                cell.outputs = [error_output("NotRun", f"this test was not run: {self._stopped}")]


def _recorded_sources(resources) -> dict | None:
    """The sources of the assignment's test cells as the gradebook recorded them (hidden tests
    included), by grade id; None when the notebook is not run by nbgrader's autograde."""
    info = (resources or {}).get("nbgrader") or {}
    if not info.get("db_url") or not info.get("notebook") or not info.get("assignment"):
        return None
    from nbgrader.api import Gradebook, MissingEntry

    with Gradebook(info["db_url"]) as gb:
        try:
            notebook = gb.find_notebook(info["notebook"], info["assignment"])
        except MissingEntry:
            return {}
        return {c.name: c.source for c in notebook.source_cells if c.cell_type == "code"}
