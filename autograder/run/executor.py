"""The executor: nbgrader's ``Execute`` preprocessor made safe for hostile notebooks.

:class:`GuardedExecute` runs a notebook's cells in a fresh kernel. Classroom grading and the
repository's ``nbgrader_config.py`` configure nbgrader's autograde with it (:mod:`autograder.run.pipeline`),
with ``sandbox = True``: then the kernel is started by :class:`autograder.run.sandboxed_kernel.SandboxedKernelManager`.
The self-check (:mod:`autograder.selfcheck`) runs :class:`SelfCheckExecute`, the same hardening on
nbconvert's execute preprocessor (nbgrader is not imported), and listens to each cell as it ends
(:class:`Listener`) to print each exercise's line as soon as its test has run.

- with ``judge = True`` (grading: :func:`autograder.run.pipeline.configure` sets it) a test cell is not run
  in the kernel: the judge (:mod:`autograder.run.judge`) decides it in this process from the cell's
  source as the gradebook recorded it, asks the kernel only for what the learner's functions return,
  and writes the cell's outputs; a failure of the grader itself fails the submission loudly
  (:class:`~autograder.run.judge.GraderBroken`), it never leaves a test cell without outputs (which
  nbgrader would score full);
- without the judge (the self-check), a test cell whose execution reply says "error" scores 0 even
  when no error output reached the notebook (``showtraceback`` disabled);
- a *passing* test cell's stderr is kept as stdout, so a learner's warning or debug print cannot
  cost the points (nbgrader scores any stderr as 0);
- a cell that times out is interrupted; if the kernel then does not answer within
  ``probe_seconds`` of the interrupt, it is stopped, and every later test cell scores 0 with
  "not run" — an unexecuted test cell never gets full marks;
- a kernel that dies (``os._exit``, a segfault, memory, the sandbox's CPU limit) ends the run the same
  way instead of losing the submission, and tests that ran before keep their points;
- a cell that hits a sandbox limit (memory, processes, file size, scratch space, CPU time) is reported
  in plain words ("cell 7 stopped: it exceeded the 2 GiB memory limit");
- output beyond ``max_output_chars`` per cell is cut (a cell printing 100 MB);
- a test's error is kept as ``Name: message`` (the diagnosis), without the traceback that would
  quote the hidden test lines and the checker's internals;
- the kernel gets ``EKF_UNDER_CHECKER=1``; the grading seed (``EKF_GRADING_SEED``) is taken out of
  its environment: it stays in this process, where the judge draws the hidden inputs.

What happened is written to the notebook's metadata (``ekf_grading``) and summarised by
:func:`run_problems` (and :func:`autograder.run.notebooks.outcomes` for the scores).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from queue import Empty

import nbformat
from jupyter_client.asynchronous import AsyncKernelClient
from nbclient.exceptions import CellTimeoutError, DeadKernelError
from nbconvert.preprocessors import ExecutePreprocessor
from nbformat.notebooknode import NotebookNode
from traitlets import Any, Bool, Dict, Enum, HasTraits, Integer, TraitError, Unicode

from .judge import SEED_ENV, hidden_seed
from .notebooks import UNDER_CHECKER_ENV, _first_line, is_grade

#: Characters of output kept per cell; the rest is replaced by a note.
MAX_OUTPUT_CHARS = 200_000
#: Seconds a kernel has, counted from the interrupt of a timed-out cell, to answer before it is
#: stopped. nbclient first waits up to its ``iopub_timeout`` (4 s) for the cell's last output; the
#: probe that follows gets what is left of these seconds, at least :data:`PROBE_MIN_SECONDS`. (The
#: probe used to get its 5 s after that wait: a kernel ignoring the interrupt cost 9 s more than its
#: timeout.) A kernel that honours the interrupt answers in well under a second.
PROBE_SECONDS = 5
#: The shortest probe: one round trip to a kernel that is answering.
PROBE_MIN_SECONDS = 1
METADATA_KEY = "ekf_grading"


def _error_output(ename: str, evalue: str) -> NotebookNode:
    return nbformat.v4.new_output("error", ename=ename, evalue=evalue, traceback=[f"{ename}: {evalue}"])


class Listener:
    """What the self-check hears while a notebook runs (:attr:`_Guard.listener`); the executor calls
    these from the thread that runs the notebook. Every method does nothing here."""

    def cell_started(self, index: int, cell) -> None:
        """Code cell ``index`` is about to be sent to the kernel."""

    def cell_done(self, index: int, cell) -> None:
        """Code cell ``index`` is finished (run, timed out, not run): its outputs are final."""


class PromptClient(AsyncKernelClient):
    """jupyter_client's asynchronous kernel client, ready as soon as the kernel is.

    jupyter_client's ``wait_for_ready`` ends by reading iopub until it has been silent for 0.2 s,
    to drop the start-up messages; every kernel start paid those 0.2 s (a third of a sandboxed
    kernel's start, ``bench/README.md``). Here the messages already there are dropped and no more
    are waited for: nbclient and the judge read only the replies to their own requests (by
    ``msg_id``), so a late status message of the start-up is ignored as it always was. The
    handshake itself is jupyter_client's: a ``kernel_info_reply`` on shell and a message on iopub
    (the subscription is connected)."""

    async def _async_wait_for_ready(self, timeout: float | None = None) -> None:
        from jupyter_core.utils import ensure_async

        deadline = time.monotonic() + (float("inf") if timeout is None else timeout)
        while True:
            self.kernel_info()
            try:
                msg = await ensure_async(self.shell_channel.get_msg(timeout=1))
            except Empty:
                pass
            else:
                if msg["msg_type"] == "kernel_info_reply":
                    try:
                        await ensure_async(self.iopub_channel.get_msg(timeout=0.2))
                    except Empty:
                        pass  # iopub not connected yet: ask again
                    else:
                        self._handle_kernel_info_reply(msg)
                        break
            if not await self._async_is_alive():
                raise RuntimeError("Kernel died before replying to kernel_info")
            if time.monotonic() > deadline:
                raise RuntimeError(f"Kernel didn't respond in {timeout:.0f} seconds")
        while True:  # drop what the start-up left on iopub, without waiting for more
            try:
                await ensure_async(self.iopub_channel.get_msg(timeout=0))
            except Empty:
                break

    wait_for_ready = _async_wait_for_ready


class _Guard(HasTraits):
    """The hardening of the module docstring, on top of an execute preprocessor: nbgrader's
    ``Execute`` for grading (:data:`GuardedExecute`), nbconvert's for the self-check
    (:class:`SelfCheckExecute`)."""

    max_output_chars = Integer(MAX_OUTPUT_CHARS, help="characters of output kept per cell").tag(config=True)
    probe_seconds = Integer(PROBE_SECONDS, help="seconds for a kernel to answer after an interrupt").tag(
        config=True
    )
    kernel_env = Dict({}, help="extra environment variables of the kernel").tag(config=True)
    sandbox = Bool(
        False, help="start each kernel in a bubblewrap sandbox (autograder.run.sandbox); refuse if none"
    ).tag(config=True)
    judge = Bool(
        False,
        help="decide every test cell in this process (autograder.run.judge) instead of running it in "
        "the kernel",
    ).tag(config=True)
    #: A :class:`Listener` told when each code cell starts and ends (the self-check's streaming).
    listener = Any(None, allow_none=True)
    # --- issue 22: caps of the whole notebook (see "caps of the whole run" below) ---
    max_notebook_output_chars = Integer(
        0, help="characters of output (data and metadata) kept in the whole notebook; 0: no cap"
    ).tag(config=True)
    run_seconds = Integer(
        0, help="seconds the notebook's cells may run in all (from the kernel's start); 0: no limit"
    ).tag(config=True)

    # --- the run ------------------------------------------------------------------------------------

    def create_kernel_manager(self):
        if self.sandbox:
            from .sandboxed_kernel import SandboxedKernelManager

            self.kernel_manager_class = SandboxedKernelManager
        elif os.environ.get("NBGRADER_EXECUTION") == "autograde":  # grading, not the self-check
            self.log.warning(
                "grading WITHOUT a sandbox: learner code runs as %s with its files, network and environment",
                os.environ.get("USER") or os.getuid(),
            )
        return super().create_kernel_manager()

    def preprocess(self, nb, resources=None, km=None):
        self._events: list[dict] = []
        self._stopped: str | None = None
        self._sources = _recorded_sources(resources)
        self._seed = hidden_seed(os.environ.get(SEED_ENV)) if self.judge else None
        self._reply = None
        self._chars = 0
        self._cut = False
        self._done: set[int] = set()
        self._interrupted: float | None = None
        self._start_run_caps()  # issue 22
        #: Seconds spent, by part: ``kernel`` (start and ready), ``cells`` and ``tests`` (running
        #: them; judging them), ``calls`` (of the judge's time, waiting for the kernel's answers),
        #: ``shutdown``, ``total`` (the whole preprocess).
        self.timings = dict.fromkeys(("kernel", "cells", "tests", "calls", "shutdown", "total"), 0.0)
        started = time.perf_counter()
        from .judge import GraderBroken
        from .sandbox import SandboxUnavailable

        try:
            nb, resources = super().preprocess(nb, resources, km)
        except (SandboxUnavailable, GraderBroken):
            raise  # never run unprotected, never score by default: nbgrader reports the error
        except Exception as exc:  # noqa: BLE001 - a kernel that cannot start or be shut down
            if self.sandbox and not self._done:
                # No cell ran: the sandboxed kernel never started. That is the grader's problem, not
                # the submission's zero: fail it with what the sandbox said.
                problem = getattr(self.km, "sandbox_problem", lambda: "")() or "no output"
                raise SandboxUnavailable(
                    f"the sandbox could not start the kernel ({type(exc).__name__}: {_first_line(exc)}); "
                    f"it said: {problem}"
                ) from exc
            if self._stopped is None:
                self._stop(None, f"the notebook could not be run: {type(exc).__name__}: {_first_line(exc)}")
            self._mark_unexecuted(nb)
        nb.metadata[METADATA_KEY] = {"events": self._events, "stopped": self._stopped}
        self.timings["total"] = time.perf_counter() - started
        return nb, resources

    async def async_start_new_kernel(self, **kwargs):
        env = dict(kwargs.pop("env", None) or os.environ)
        env.pop(SEED_ENV, None)  # the grading seed stays in the grading process
        env.update(
            {UNDER_CHECKER_ENV: "1", "MPLBACKEND": "agg", "PYTHONWARNINGS": "ignore::DeprecationWarning"}
        )
        env.update(self.kernel_env)
        # The kernel's own stderr (ipykernel's start-up warnings) is not the notebook's output.
        kwargs.setdefault("stderr", subprocess.DEVNULL)
        started = time.perf_counter()
        await super().async_start_new_kernel(env=env, **kwargs)
        self.timings["kernel"] += time.perf_counter() - started

    async def async_start_new_kernel_client(self):
        started = time.perf_counter()
        self.km.client_class = f"{__name__}.PromptClient"
        try:
            return await super().async_start_new_kernel_client()
        finally:
            self.timings["kernel"] += time.perf_counter() - started

    async def _async_handle_timeout(self, timeout, cell=None):
        self._interrupted = time.monotonic()  # the probe's seconds count from here
        return await super()._async_handle_timeout(timeout, cell)

    async def _async_cleanup_kernel(self):
        started = time.perf_counter()
        try:
            return await super()._async_cleanup_kernel()
        finally:
            self.timings["shutdown"] += time.perf_counter() - started

    # nbclient binds the sync names to its own coroutines; route them through the overrides.
    def start_new_kernel(self, **kwargs):
        from jupyter_core.utils import run_sync

        return run_sync(self.async_start_new_kernel)(**kwargs)

    def start_new_kernel_client(self):
        from jupyter_core.utils import run_sync

        return run_sync(self.async_start_new_kernel_client)()

    def _cleanup_kernel(self):
        from jupyter_core.utils import run_sync

        return run_sync(self._async_cleanup_kernel)()

    def preprocess_cell(self, cell, resources, index):
        if cell.cell_type != "code":
            return cell, resources
        listener = self.listener
        if listener is not None and self._stopped is None:
            listener.cell_started(index, cell)
        started = time.perf_counter()
        try:
            return self._preprocess_cell(cell, resources, index)
        finally:
            self.timings["tests" if is_grade(cell) else "cells"] += time.perf_counter() - started
            if listener is not None:
                listener.cell_done(index, cell)

    def _preprocess_cell(self, cell, resources, index):
        self._check_run_time(index)  # issue 22: past run_seconds, this and every later cell is not run
        if self._stopped is not None:
            if is_grade(cell):
                cell.outputs = [_error_output("NotRun", f"this test was not run: {self._stopped}")]
            return cell, resources
        grade = is_grade(cell)
        if grade and self.judge:
            cell = self._judge(cell, index)
            self._done.add(index)  # only once judged: a cell left without outputs would score full
            return cell, resources
        self._reply = None
        self._chars, self._cut = 0, False
        self._done.add(index)
        try:
            cell, resources = super().preprocess_cell(cell, resources, index)
        except DeadKernelError:
            limit = getattr(self.km, "exit_reason", lambda: None)()
            if limit:
                self._stop(index, f"the kernel was stopped in cell {index + 1}: it {limit}")
                text = f"the kernel was stopped while running this cell: it {limit}"
            else:
                why = "(os._exit, a crash, or out of memory)"
                self._stop(index, f"the kernel died while running cell {index + 1} {why}")
                text = f"the kernel died while running this cell {why}"
            cell.outputs.append(_error_output("DeadKernelError", text))
            return cell, resources
        except CellTimeoutError as exc:
            self._reply = {"content": {"status": "error", "ename": "CellTimeoutError", "evalue": str(exc)}}
            cell.outputs.append(_error_output("CellTimeoutError", f"timed out after {self.timeout} s"))
        content = (self._reply or {}).get("content", {})
        status = content.get("status")
        if content.get("ename") == "CellTimeoutError":
            for out in cell.outputs:
                if (
                    out.get("output_type") == "error"
                    and out.get("ename") == "CellTimeoutError"
                    and not out.get("evalue")
                ):
                    out["evalue"] = f"timed out after {self.timeout} s"
            self._event(
                index, "timeout", f"cell {index + 1} timed out after {self.timeout} s and was interrupted"
            )
            if not self._responds(self._probe_left()):
                self._stop(
                    index,
                    f"cell {index + 1} timed out after {self.timeout} s and the kernel ignored the interrupt",
                )
                self._kill()
        if grade and status == "ok":
            for out in cell.outputs:
                if out.get("output_type") == "stream" and out.get("name") == "stderr":
                    out["name"] = "stdout"
                    self._event(index, "stderr", "stderr of a passing test kept as stdout")
        if grade and status is None and not any(o.get("output_type") == "error" for o in cell.outputs):
            # No reply at all: an unexecuted test must not get nbgrader's "no output, full marks".
            cell.outputs.append(_error_output("NotRun", "this test produced no execution reply"))
        elif grade and status == "error" and not any(o.get("output_type") == "error" for o in cell.outputs):
            cell.outputs.append(_error_output(content.get("ename", "Error"), content.get("evalue", "")))
        if grade:
            self._shorten_tracebacks(cell)
        limit = self._limit_hit(cell, content)
        if limit:
            self._event(index, "limit", f"cell {index + 1} stopped: it {limit}")
        elif not grade and status == "error" and content.get("ename") not in (None, "CellTimeoutError"):
            why = _first_line(content.get("evalue"))
            self._event(
                index,
                "error",
                f"cell {index + 1} (not a test) raised {content.get('ename')}" + (f": {why}" if why else ""),
            )
        return cell, resources

    def _judge(self, cell, index: int):
        """The test cell's outputs, decided by the judge (:mod:`autograder.run.judge`): the kernel only
        answers the calls of the learner's functions that the checks make."""
        from .judge import KernelGone, KernelLearner, NotJudgeable, judge_cell, judged_calls

        gid = cell.metadata.get("nbgrader", {}).get("grade_id")
        source = self._sources.get(gid, cell.source) if self._sources is not None else cell.source
        if self._sources is not None and gid not in self._sources:
            cell.outputs = [
                _error_output("JudgeError", "this test cell is not one of the assignment's: it scores 0")
            ]
            self._event(index, "judge", f"cell {index + 1}: a test cell the gradebook does not know ({gid})")
            return cell
        try:
            calls = judged_calls(source)
        except NotJudgeable as exc:
            cell.outputs = [_error_output("JudgeError", f"the grader cannot judge this test cell: {exc}")]
            self._event(index, "judge", f"cell {index + 1}: {exc}")
            return cell
        learner = KernelLearner(self.kc, self.km, time.monotonic() + self.timeout, self.probe_seconds)
        try:
            verdict = judge_cell(calls, learner, self._seed)
        except KernelGone as exc:
            if exc.dead:
                limit = getattr(self.km, "exit_reason", lambda: None)()
                why = f"it {limit}" if limit else "(os._exit, a crash, or out of memory)"
                self._stop(index, f"the kernel died while cell {index + 1} was judged {why}")
                cell.outputs = [
                    _error_output("DeadKernelError", f"the kernel died while this test ran {why}")
                ]
            else:
                self._stop(
                    index,
                    f"cell {index + 1} timed out after {self.timeout} s and the kernel ignored the interrupt",
                )
                self._kill()
                cell.outputs = [_error_output("CellTimeoutError", f"timed out after {self.timeout} s")]
            return cell
        finally:
            self.timings["calls"] += learner.seconds
        cell.outputs = verdict.outputs
        return cell

    def on_cell_executed(self, **kwargs):
        self._reply = kwargs.get("execute_reply")
        # nbgrader's Execute has this method; on nbconvert's preprocessor the name is an unset
        # hook (None).
        try:
            parent = super().on_cell_executed
        except TraitError:
            parent = None
        return parent(**kwargs) if callable(parent) else None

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
        if self._over_notebook_output(outs, out, size, cell_index):  # issue 22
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

    @staticmethod
    def _shorten_tracebacks(cell):
        """A test's error shows as ``Name: message`` only: the diagnosis is in the message, and the
        full traceback would quote the hidden test lines and the checker's internals."""
        for out in cell.outputs:
            if out.get("output_type") == "error":
                out["traceback"] = [f"\x1b[0;31m{out.get('ename', 'Error')}\x1b[0m: {out.get('evalue', '')}"]

    # --- caps of the whole run (issue 22) --------------------------------------------------------------
    # The per-cell output cut above counted each cell on its own and only outputs' data; a notebook of
    # 300 cells printing 190,000 characters each, or one display with 50 MB of metadata, went through
    # whole. Here every output's data *and* metadata counts towards one budget per notebook, and so do
    # the two ways nbclient writes outputs without calling output(): a display updated by id (it
    # rewrites every output with that id, in any cell) and a widget's state (saved in the notebook's
    # metadata). Past the budget they are dropped, noted once per notebook. The run's wall clock: no cell
    # starts after run_seconds, and none runs past it (nbclient's per-cell timeout is cut to what is
    # left), so a job ends before its hard limit kills it and the tests that ran keep their points.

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

    # --- helpers ------------------------------------------------------------------------------------

    def _limit_hit(self, cell, content) -> str | None:
        """The sandbox limit an error of this cell points to, in words (only for a sandboxed kernel)."""
        limits = getattr(self.km, "limits", None)
        if limits is None:
            return None
        from .limits import limit_hit

        errors = [(o.get("ename"), o.get("evalue")) for o in cell.outputs if o.get("output_type") == "error"]
        if content.get("status") == "error":
            errors.append((content.get("ename"), content.get("evalue")))
        for ename, evalue in errors:
            kind = limit_hit(ename, evalue)
            if kind:
                return limits.message(kind)
        return None

    def _event(self, index, kind, text):
        self._events.append({"cell": index, "kind": kind, "text": text})

    def _stop(self, index, reason):
        self._stopped = reason
        self._event(index, "stopped", reason)

    def _mark_unexecuted(self, nb):
        for index, cell in enumerate(nb.cells):
            if is_grade(cell) and index not in self._done:
                cell.outputs = [_error_output("NotRun", f"this test was not run: {self._stopped}")]

    def _silent(self, expression: str):
        """Evaluate ``expression`` in the kernel without touching the notebook; its repr, or None."""
        from jupyter_core.utils import ensure_async, run_sync

        async def go():
            msg_id = await ensure_async(
                self.kc.execute("", silent=True, store_history=False, user_expressions={"r": expression})
            )
            reply = await self._wait_shell(msg_id, self.probe_seconds)
            if reply is None:
                return None
            result = reply["content"].get("user_expressions", {}).get("r", {})
            return result.get("data", {}).get("text/plain") if result.get("status") == "ok" else None

        try:
            return run_sync(go)()
        except Exception:  # noqa: BLE001 - a broken kernel is reported by the next cell
            return None

    async def _wait_shell(self, msg_id, seconds):
        from jupyter_core.utils import ensure_async

        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = await ensure_async(self.kc.shell_channel.get_msg(timeout=left))
            except Empty:
                return None
            if msg["parent_header"].get("msg_id") == msg_id:
                return msg
        return None

    def _probe_left(self) -> float:
        """Seconds the kernel still has to answer after the last interrupt (:data:`PROBE_SECONDS`)."""
        spent = time.monotonic() - self._interrupted if self._interrupted is not None else 0.0
        return max(float(PROBE_MIN_SECONDS), self.probe_seconds - spent)

    def _responds(self, seconds: float | None = None) -> bool:
        from jupyter_core.utils import ensure_async, run_sync

        async def go():
            msg_id = await ensure_async(self.kc.kernel_info())
            wait = self.probe_seconds if seconds is None else seconds
            return await self._wait_shell(msg_id, wait) is not None

        try:
            return run_sync(go)()
        except Exception:  # noqa: BLE001
            return False

    def _kill(self):
        from jupyter_core.utils import ensure_async, run_sync

        async def go():
            await ensure_async(self.km.shutdown_kernel(now=True))

        try:
            run_sync(go)()
        except Exception:  # noqa: BLE001 - already dead
            pass


class SelfCheckExecute(_Guard, ExecutePreprocessor):
    """The guarded executor on nbconvert's ``ExecutePreprocessor``, for the self-check.

    It behaves as nbgrader's ``Execute`` does in :data:`GuardedExecute` (errors allowed, the timeout
    interrupts, a reply's error recorded when no output carried it) without importing nbgrader,
    whose package loads its Jupyter server extensions on import: about 0.8 s of CPU before the first
    cell, which is a seventh of a short chapter's whole check (``bench/bench_check.py``)."""

    allow_errors = Bool(True)
    interrupt_on_timeout = Bool(True)
    raise_on_iopub_timeout = Bool(False)
    kernel_manager_class = Any(default_value=None, allow_none=True)
    kernel_name = Unicode("python3")
    error_on_timeout = Dict(
        default_value={
            "ename": "CellTimeoutError",
            "evalue": "",
            "traceback": ["\x1b[0;31mCellTimeoutError\x1b[0m: No reply from kernel before timeout"],
        }
    )

    def __init__(self, *args, **kwargs):
        from jupyter_client.manager import AsyncKernelManager

        kwargs.setdefault("kernel_manager_class", AsyncKernelManager)
        super().__init__(*args, **kwargs)

    def on_cell_executed(self, **kwargs):
        # nbgrader's Execute.on_cell_executed: an error reply whose error no output carried (a
        # timeout) becomes an error output, so the cell scores 0.
        cell, reply = kwargs["cell"], kwargs["execute_reply"]
        content = reply["content"]
        if content["status"] == "error" and not any(
            o.output_type == "error" and o.get("ename") == content.get("ename") for o in cell.outputs
        ):
            cell.outputs.append(
                nbformat.v4.new_output(
                    "error",
                    ename=content.get("ename", ""),
                    evalue=content.get("evalue", ""),
                    traceback=content.get("traceback")
                    or ["ERROR: An error occurred while showtraceback was disabled"],
                )
            )
        return super().on_cell_executed(**kwargs)


def _guarded_execute():
    from nbgrader.preprocessors import Execute

    class GuardedExecute(_Guard, Execute):
        """nbgrader's Execute preprocessor, hardened against what a submission can do (module
        docstring).

        After the last cell the kernel is killed (``shutdown_kernel = "immediate"``), not asked to
        shut down: every cell's outputs are in by then (nbclient waits for each cell's idle
        message), and a graceful shutdown gave the learner's code (``atexit``, a SIGTERM handler)
        up to 5 s more to run (jupyter_client's ``shutdown_wait_time``) while it cost each
        submission 0.4-1.0 s of waiting (``bench/README.md``)."""

        shutdown_kernel = Enum(["graceful", "immediate"], default_value="immediate").tag(config=True)

    GuardedExecute.__module__ = __name__
    GuardedExecute.__qualname__ = "GuardedExecute"
    return GuardedExecute


def __getattr__(name):
    # GuardedExecute is built on first use: importing nbgrader costs the self-check, which uses
    # SelfCheckExecute, most of a second.
    if name == "GuardedExecute":
        cls = globals()["GuardedExecute"] = _guarded_execute()
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


def _size(out) -> int:
    if out.get("output_type") == "stream":
        return len(out.get("text", ""))
    if out.get("output_type") == "error":
        return len(out.get("evalue", "")) + sum(map(len, out.get("traceback", [])))
    data = sum(len(v) if isinstance(v, str) else len(json.dumps(v)) for v in out.get("data", {}).values())
    meta = out.get("metadata") or {}
    return data + (len(json.dumps(meta, default=str)) if meta else 0)  # issue 22: metadata counts too


def run_problems(nb) -> list[str]:
    """What went wrong outside the test cells (stopped run, timeouts, cut output, undone tampering)."""
    events = nb.metadata.get(METADATA_KEY, {}).get("events", [])
    stopped = {ev["cell"] for ev in events if ev["kind"] == "stopped"}
    seen, out = set(), []
    for ev in events:
        if ev["kind"] == "stderr" or (ev["kind"] == "timeout" and ev["cell"] in stopped):
            continue
        if ev["text"] not in seen:
            seen.add(ev["text"])
            out.append(ev["text"])
    return out
