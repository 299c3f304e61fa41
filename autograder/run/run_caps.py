"""The caps of one run of a notebook (:class:`RunCaps`): the output kept per cell and in the whole
notebook, and the run's wall clock.

Output beyond ``max_output_chars`` in one cell is cut, with a note (a cell printing 100 MB). Every
output's data *and* metadata also counts towards one budget per notebook
(``max_notebook_output_chars``), and so do the two ways nbclient writes outputs without calling
``output()``: a display updated by id (it rewrites every output with that id, in any cell) and a
widget's state (saved in the notebook's metadata); so 300 cells printing just under the per-cell cap,
or one display with 50 MB of metadata, do not go through whole. Past the budget they are dropped,
noted once per notebook. The run's wall clock: no cell starts after ``run_seconds``, and none runs
past it (nbclient's per-cell timeout is cut to what is left), so a job ends before its hard limit
kills it and the tests that ran keep their points.
"""

from __future__ import annotations

import json
import time

import nbformat
from traitlets import HasTraits, Integer

#: Characters of output kept per cell; the rest is replaced by a note.
MAX_OUTPUT_CHARS = 200_000


class RunCaps(HasTraits):
    """The caps, mixed into the guarded executor (:mod:`autograder.run.executor`): it resets
    ``_chars`` and ``_cut`` before each cell and records with ``_event`` and ``_stop``."""

    max_output_chars = Integer(MAX_OUTPUT_CHARS, help="characters of output kept per cell").tag(config=True)
    max_notebook_output_chars = Integer(
        0, help="characters of output (data and metadata) kept in the whole notebook; 0: no cap"
    ).tag(config=True)
    run_seconds = Integer(
        0, help="seconds the notebook's cells may run in all (from the kernel's start); 0: no limit"
    ).tag(config=True)

    def output(self, outs, msg, display_id, cell_index):
        if self._cut and not self.output_hook_stack[msg["parent_header"].get("msg_id")]:
            # Past the cut every output of the cell is dropped: drop it before nbclient builds and
            # validates an output node for it (for a cell printing 100 MB, most of the grader's
            # CPU while the cell runs). An output widget's capture (a hook) goes on as before.
            return None
        out = super().output(outs, msg, display_id, cell_index)
        if out is None:
            return out
        size = _size(out)
        self._chars += size
        if self._over_notebook_output(outs, out, size, cell_index):
            return None
        if self._chars <= self.max_output_chars:
            return out
        if outs and outs[-1] is out:
            outs.pop()
        if not self._cut:
            self._cut = True
            keep = max(0, self.max_output_chars - (self._chars - size))
            if out.get("output_type") == "stream":
                out["text"] = out["text"][:keep]
                outs.append(out)
            note = nbformat.v4.new_output(
                "stream",
                name="stdout",
                text=f"\n[output cut by the grader after {self.max_output_chars:,} characters]\n",
            )
            outs.append(note)
            self._event(
                cell_index,
                "output",
                f"cell {cell_index + 1}: output cut after {self.max_output_chars:,} characters",
            )
        return None

    def _start_run_caps(self) -> None:
        self._run_started = time.monotonic()
        self._notebook_chars = 0
        self._notebook_cut_cells: set = set()

    def _notebook_budget_spent(self, size: int, cell_index) -> bool:
        """Count ``size`` characters against the notebook's budget; True (and a note, the first time)
        if they do not fit."""
        cap = self.max_notebook_output_chars
        if not cap:
            return False
        if self._notebook_chars + size <= cap:
            self._notebook_chars += size
            return False
        if not self._notebook_cut_cells:  # said once: 300 flooding cells are one problem
            where = f"cell {cell_index + 1}" if isinstance(cell_index, int) else "a display update"
            self._event(
                cell_index,
                "output",
                f"output dropped from {where} on: the notebook's output reached the cap of {cap:,} "
                "characters (--max-output)",
            )
        self._notebook_cut_cells.add(cell_index)
        return True

    def _over_notebook_output(self, outs, out, size: int, cell_index: int) -> bool:
        if not self._notebook_budget_spent(size, cell_index):
            return False
        if outs and outs[-1] is out:
            outs.pop()
        if not self._cut:
            self._cut = True  # the cell's later outputs are dropped before nbclient builds them
            outs.append(
                nbformat.v4.new_output(
                    "stream",
                    name="stdout",
                    text=f"\n[output dropped by the grader: the notebook's output reached "
                    f"{self.max_notebook_output_chars:,} characters]\n",
                )
            )
        return True

    def _update_display_id(self, display_id, msg):
        targets = sum(len(v) for v in self._display_id_map.get(display_id, {}).values())
        content = msg.get("content", {})
        size = _size({"data": content.get("data", {}), "metadata": content.get("metadata", {})})
        if targets and self._notebook_budget_spent(size * targets, "update"):
            return None
        return super()._update_display_id(display_id, msg)

    def handle_comm_msg(self, outs, msg, cell_index):
        content = msg.get("content", {})
        size = len(json.dumps(content.get("data", {}), default=str)) + sum(
            len(b) for b in msg.get("buffers") or []
        )
        if self._notebook_budget_spent(size, cell_index):
            return None
        return super().handle_comm_msg(outs, msg, cell_index)

    def _run_left(self) -> float | None:
        if not self.run_seconds:
            return None
        return self.run_seconds - (time.monotonic() - self._run_started)

    def _check_run_time(self, index: int) -> None:
        left = self._run_left()
        if self._stopped is None and left is not None and left <= 0:
            self._stop(
                index,
                f"the notebook ran longer than {self.run_seconds} s in all: cell {index + 1} and "
                "every later cell were not run (--job-timeout)",
            )

    def _get_timeout(self, cell):
        timeout = super()._get_timeout(cell)
        left = self._run_left()
        if left is None:
            return timeout
        left = max(1, int(left + 0.999))
        return left if timeout is None else min(timeout, left)


def _size(out) -> int:
    if out.get("output_type") == "stream":
        return len(out.get("text", ""))
    if out.get("output_type") == "error":
        return len(out.get("evalue", "")) + sum(map(len, out.get("traceback", [])))
    data = sum(len(v) if isinstance(v, str) else len(json.dumps(v)) for v in out.get("data", {}).values())
    meta = out.get("metadata") or {}
    return data + (len(json.dumps(meta, default=str)) if meta else 0)  # metadata counts too
