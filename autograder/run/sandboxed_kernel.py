"""The kernel manager of a sandboxed kernel: :class:`SandboxedKernelManager` starts each kernel in
its own bubblewrap sandbox and reaches it over the kernel's own Unix sockets.

- **Interrupts** go as a message on the control channel (``interrupt_mode="message"``): a signal to the
  bwrap process would not reach the kernel in its own session.
- **The kernel is the grader's own Python** (``sys.executable -m ipykernel_launcher``), whatever kernel
  the notebook's metadata names: it is the environment that has the course installed and that is bound.
- A limit that ended the kernel (its CPU time, a file too large) is told in words
  (:meth:`SandboxedKernelManager.exit_reason`), and what the sandbox wrote to stderr explains a
  sandbox that did not start (:meth:`SandboxedKernelManager.sandbox_problem`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import weakref

from jupyter_client.kernelspec import KernelSpec
from jupyter_client.manager import AsyncKernelManager
from traitlets import Integer, Unicode, default

from .bwrap import Sandbox
from .inside import CONNECTION_FILE, IPC, kernel_uid
from .kernel_sockets import KernelSockets
from .limits import Limits, exit_kind, parse_size
from .sandbox import SandboxUnavailable, bwrap_path, check

#: Seconds between checks that a killed sandbox is gone.
KILL_POLL_SECONDS = 0.01
#: Bytes of the sandbox's stderr kept to explain a failure.
STDERR_KEEP = 8000


class _StderrTail(threading.Thread):
    """Keeps the first bytes a sandbox writes to stderr (bwrap's own errors), drains the rest."""

    def __init__(self, fd: int):
        super().__init__(daemon=True)
        self.fd = fd
        self.head = b""

    def run(self):
        try:
            while chunk := os.read(self.fd, 65536):
                if len(self.head) < STDERR_KEEP:
                    self.head += chunk[: STDERR_KEEP - len(self.head)]
        except OSError:
            pass
        finally:
            os.close(self.fd)


class SandboxedKernelManager(AsyncKernelManager):
    """A kernel manager whose kernel runs in a bubblewrap sandbox, reached over IPC sockets.

    Configurable like any traitlets class (``c.SandboxedKernelManager.memory = "4GiB"``); see the
    module docstring for what the sandbox holds.
    """

    memory = Unicode("2GiB", help="address space of each kernel process").tag(config=True)
    max_procs = Integer(Limits.procs, help="processes and threads of a kernel").tag(config=True)
    max_file_size = Unicode("64MiB", help="largest file a kernel may write").tag(config=True)
    cpu_time = Integer(Limits.cpu_time, help="CPU seconds of a kernel process").tag(config=True)
    scratch = Unicode("256MiB", help="size of a kernel's writable scratch (memory-backed)").tag(config=True)

    @default("transport")
    def _transport_default(self):
        return "ipc"

    @default("ip")
    def _ip_default(self):
        return IPC

    @property
    def limits(self) -> Limits:
        return Limits(
            memory=parse_size(self.memory, "memory"),
            procs=int(self.max_procs),
            file_size=parse_size(self.max_file_size, "max_file_size"),
            cpu_time=int(self.cpu_time),
            scratch=parse_size(self.scratch, "scratch"),
        )

    @property
    def kernel_spec(self):
        if getattr(self, "_sandbox_spec", None) is None:
            self._sandbox_spec = KernelSpec(
                argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                display_name="Python 3 (sandboxed)",
                language="python",
                interrupt_mode="message",
                metadata={},
            )
        return self._sandbox_spec

    async def _async_launch_kernel(self, kernel_cmd, **kw):
        check(self.limits)
        self._sandbox_process = None
        info = self.get_connection_info()
        inner = {k: v.decode() if isinstance(v, bytes) else v for k, v in info.items()}
        inner["ip"] = IPC
        host_file = os.path.realpath(self.connection_file)
        argv = [CONNECTION_FILE if arg in (self.connection_file, host_file) else arg for arg in kernel_cmd]
        env = kw.pop("env", None) or dict(os.environ)
        cwd = kw.pop("cwd", None)
        launch = Sandbox(bwrap_path(), self.limits).launch(
            argv, env=env, cwd=cwd, files={CONNECTION_FILE: json.dumps(inner).encode()}
        )
        err_r, err_w = os.pipe()
        kw.update(stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err_w, cwd="/")
        kw["pass_fds"] = launch.pass_fds
        try:
            await self.provisioner.launch_kernel(launch.argv, **kw)
        finally:
            launch.close()
            os.close(err_w)
        self._stderr = _StderrTail(err_r)
        self._stderr.start()
        self._sandbox_process = self.provisioner.process
        pid = launch.child_pid()
        if pid is None:
            self._stderr.join(2)
            raise SandboxUnavailable(f"the sandbox did not start: {self.sandbox_problem() or 'no report'}")
        # The kernel binds its sockets inside; this side reaches them through the sandbox's root, each
        # only as the kernel's own socket (KernelSockets).
        if getattr(self, "_sockets", None) is not None:
            self._sockets.close()  # a restarted kernel: the old sandbox's sockets are gone
        self._sockets = KernelSockets(pid, kernel_uid(), alive=lambda: self._sandbox_process.poll() is None)
        weakref.finalize(self, self._sockets.close)
        self.ip = f"/proc/{pid}/root{IPC}"
        self.provisioner.connection_info = self.get_connection_info()
        self._connection_file_written = False
        self.write_connection_file()

    async def _async_wait(self, pollinterval: float = 0.1) -> None:
        # jupyter_client polls a killed kernel's process every 0.1 s until it is gone; one SIGKILL
        # to bwrap takes the whole sandbox down within milliseconds, so poll more often (else each
        # kill would wait up to 0.1 s more than it has to).
        await super()._async_wait(pollinterval=min(pollinterval, KILL_POLL_SECONDS))

    def cleanup_ipc_files(self):
        """The sockets live in the sandbox's tmpfs and vanish with it."""

    def _make_url(self, channel: str) -> str:
        """Every channel's address (this manager's control socket and, through :meth:`client`, the
        client's) is the kernel's own socket held open (:class:`KernelSockets`), never its path."""
        sockets = getattr(self, "_sockets", None)
        if sockets is None or self.transport != "ipc":
            return super()._make_url(channel)
        port = getattr(self, f"{channel}_port")
        return f"ipc://{sockets.path(f'{os.path.basename(IPC)}-{port}')}"

    def client(self, **kwargs):
        kc = super().client(**kwargs)
        kc._make_url = self._make_url  # the client's channels go through the same checked sockets
        return kc

    def exit_reason(self) -> str | None:
        """Why the kernel ended, if a limit ended it (its CPU time, a file too large)."""
        proc = getattr(self, "_sandbox_process", None)
        code = proc.poll() if proc is not None else None
        kind = exit_kind(code)
        return self.limits.message(kind) if kind else None

    def sandbox_problem(self) -> str:
        """What the sandbox wrote to stderr (bwrap's errors, the kernel's start-up failure)."""
        tail = getattr(self, "_stderr", None)
        if tail is None:
            return ""
        return " ".join(tail.head.decode(errors="replace").split())[-1000:]
