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
:func:`run_problems` (and :func:`autograder.run.notebooks.outcomes` for the scores). The parts, one
module each: the test cells (:mod:`autograder.run.graded_cells`), the probe of a timed-out kernel
(:mod:`autograder.run.kernel_probe`), the output and wall-clock caps (:mod:`autograder.run.run_caps`)
and the kernel client (:mod:`autograder.run.prompt_client`).
"""

from __future__ import annotations

import os
import subprocess
import time

import nbformat
from nbclient.exceptions import CellTimeoutError, DeadKernelError
from nbconvert.preprocessors import ExecutePreprocessor
from traitlets import Any, Bool, Dict, Enum, TraitError, Unicode

from .graded_cells import GradedCells, error_output
from .judge import SEED_ENV
from .kernel_probe import KernelProbe
from .notebooks import UNDER_CHECKER_ENV, _first_line, is_grade
from .run_caps import RunCaps

METADATA_KEY = "ekf_grading"


class Listener:
    """What the self-check hears while a notebook runs (:attr:`_Guard.listener`); the executor calls
    these from the thread that runs the notebook. Every method does nothing here."""

    def cell_started(self, index: int, cell) -> None:
        """Code cell ``index`` is about to be sent to the kernel."""

    def cell_done(self, index: int, cell) -> None:
        """Code cell ``index`` is finished (run, timed out, not run): its outputs are final."""


class _Guard(RunCaps, KernelProbe, GradedCells):
    """The hardening of the module docstring, on top of an execute preprocessor: nbgrader's
    ``Execute`` for grading (:data:`GuardedExecute`), nbconvert's for the self-check
    (:class:`SelfCheckExecute`)."""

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
        self._start_judging(resources)
        self._reply = None
        self._chars = 0
        self._cut = False
        self._done: set[int] = set()
        self._interrupted: float | None = None
        self._start_run_caps()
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
        self.km.client_class = "autograder.run.prompt_client.PromptClient"
        try:
            return await super().async_start_new_kernel_client()
        finally:
            self.timings["kernel"] += time.perf_counter() - started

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
        self._check_run_time(index)  # past run_seconds, this and every later cell is not run
        if self._stopped is not None:
            if is_grade(cell):
                cell.outputs = [error_output("NotRun", f"this test was not run: {self._stopped}")]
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
            self._kernel_died(cell, index)
            return cell, resources
        except CellTimeoutError as exc:
            self._reply = {"content": {"status": "error", "ename": "CellTimeoutError", "evalue": str(exc)}}
            cell.outputs.append(error_output("CellTimeoutError", f"timed out after {self.timeout} s"))
        content = (self._reply or {}).get("content", {})
        if content.get("ename") == "CellTimeoutError":
            self._after_timeout(cell, index)
        if grade:
            self._settle_graded(cell, index, content)
        self._note_outcome(cell, index, content, grade)
        return cell, resources

    def _kernel_died(self, cell, index: int) -> None:
        """The kernel died while cell ``index`` ran: the run stops here, saying why if a limit ended it."""
        limit = getattr(self.km, "exit_reason", lambda: None)()
        if limit:
            self._stop(index, f"the kernel was stopped in cell {index + 1}: it {limit}")
            text = f"the kernel was stopped while running this cell: it {limit}"
        else:
            why = "(os._exit, a crash, or out of memory)"
            self._stop(index, f"the kernel died while running cell {index + 1} {why}")
            text = f"the kernel died while running this cell {why}"
        cell.outputs.append(error_output("DeadKernelError", text))

    def _note_outcome(self, cell, index: int, content: dict, grade: bool) -> None:
        """A sandbox limit the cell hit, or the error of a cell that is not a test, as an event."""
        limit = self._limit_hit(cell, content)
        if limit:
            self._event(index, "limit", f"cell {index + 1} stopped: it {limit}")
        elif (
            not grade
            and content.get("status") == "error"
            and content.get("ename") not in (None, "CellTimeoutError")
        ):
            why = _first_line(content.get("evalue"))
            self._event(
                index,
                "error",
                f"cell {index + 1} (not a test) raised {content.get('ename')}" + (f": {why}" if why else ""),
            )

    def on_cell_executed(self, **kwargs):
        self._reply = kwargs.get("execute_reply")
        # nbgrader's Execute has this method; on nbconvert's preprocessor the name is an unset
        # hook (None).
        try:
            parent = super().on_cell_executed
        except TraitError:
            parent = None
        return parent(**kwargs) if callable(parent) else None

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
