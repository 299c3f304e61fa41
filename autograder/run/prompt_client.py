"""The kernel client the executor uses: jupyter_client's asynchronous client, ready as soon as the
kernel has answered."""

from __future__ import annotations

import time
from queue import Empty

from jupyter_client.asynchronous import AsyncKernelClient


class PromptClient(AsyncKernelClient):
    """jupyter_client's asynchronous kernel client, ready as soon as the kernel is.

    jupyter_client's ``wait_for_ready`` ends by reading iopub until it has been silent for 0.2 s,
    to drop the start-up messages: 0.2 s of every kernel start (a third of a sandboxed kernel's
    start, ``bench/README.md``). Here the messages already there are dropped and no more are waited
    for: nbclient and the judge read only the replies to their own requests (by ``msg_id``), so a
    late status message of the start-up is ignored. The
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
