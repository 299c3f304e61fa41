"""What the executor does when a cell times out: the kernel is interrupted and then asked whether it
still answers (:class:`KernelProbe`); a kernel that does not, within :data:`PROBE_SECONDS` of the
interrupt, is stopped, and the run ends there (every later test cell scores 0 with "not run")."""

from __future__ import annotations

import time
from queue import Empty

from traitlets import HasTraits, Integer

#: Seconds a kernel has, counted from the interrupt of a timed-out cell, to answer before it is
#: stopped. nbclient first waits up to its ``iopub_timeout`` (4 s) for the cell's last output; the
#: probe that follows gets what is left of these seconds, at least :data:`PROBE_MIN_SECONDS`, so a
#: kernel ignoring the interrupt costs at most these seconds more than its timeout. A kernel that
#: honours the interrupt answers in well under a second.
PROBE_SECONDS = 5
#: The shortest probe: one round trip to a kernel that is answering.
PROBE_MIN_SECONDS = 1


class KernelProbe(HasTraits):
    """The probe after a timed-out cell, mixed into the guarded executor (:mod:`autograder.run.executor`),
    whose ``_event`` and ``_stop`` record what happened."""

    probe_seconds = Integer(PROBE_SECONDS, help="seconds for a kernel to answer after an interrupt").tag(
        config=True
    )

    async def _async_handle_timeout(self, timeout, cell=None):
        self._interrupted = time.monotonic()  # the probe's seconds count from here
        return await super()._async_handle_timeout(timeout, cell)

    def _after_timeout(self, cell, index: int) -> None:
        """A cell timed out and was interrupted: its error says after how long, and a kernel that
        ignores the interrupt is stopped."""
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
