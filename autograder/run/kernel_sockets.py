"""The sandboxed kernel's Unix sockets, reached from the grader only as the kernel's own.

The kernel binds its sockets (``jupyter_client``'s ``transport="ipc"``) inside its own memory-backed
home; the grader connects to them from outside through ``/proc/<sandbox pid>/root/...``. A new network
namespace cuts TCP loopback, but a path-based Unix socket is reachable across it, and nothing the
kernel can write is on the grader's disk (a bind-mounted socket folder would be one the kernel could
fill). The grader must be allowed to read ``/proc/<pid>/root`` of the sandbox: true for root, and for
the same user.
"""

from __future__ import annotations

import os
import time

from .bwrap import START_SECONDS
from .inside import HOME, IPC


class ForeignSocket(RuntimeError):
    """A path where the kernel's socket should be is not the kernel's own socket (a link, another
    kind of file, another owner or file system): the grader does not connect to it."""


class KernelSockets:
    """The sandboxed kernel's Unix sockets as this side connects to them: each opened once, with
    ``O_PATH | O_NOFOLLOW`` from the sandbox's root down (no component of the path is followed), checked
    to be a socket owned by the kernel's uid on the sandbox's own home tmpfs, and connected to through
    ``/proc/self/fd/N`` — the inode this descriptor holds, whatever the path names later.

    Why: the folder and the socket are the kernel's to change, and a symbolic link in a path such as
    ``/proc/<pid>/root/home/learner/.ipc/kernel-N`` is resolved against the *grader's* root, so a
    kernel that swapped its heartbeat socket for a link to a host socket would make the grading
    process, as root, connect to that host socket (ZeroMQ reconnects by path, about 10 times a
    second). Checking the path's inode and owner and then connecting by path would leave the window
    between the check and every reconnect; a descriptor closes it, and each reconnect reaches the same
    inode (or is refused once the kernel is gone). See autograder/SECURITY.md."""

    def __init__(self, pid: int, uid: int, alive=None, wait: float = START_SECONDS):
        self.pid, self.uid, self.alive, self.wait = pid, uid, alive, wait
        self.fds: dict[str, int] = {}
        self._dir: int | None = None
        self._dev: int | None = None

    def _folder(self) -> int | None:
        """``/proc/<pid>/root`` (that magic link is followed: it is the sandbox's root), then each
        folder of :data:`IPC` without following anything; the home tmpfs's device is remembered.
        None while the sandbox is still being set up: bwrap reports its child's pid before the child
        has moved into its new root, so for a moment ``/proc/<pid>/root`` is the host's root, then a
        root without ``/home/learner``."""
        if self._dir is not None:
            return self._dir
        fd = os.open(f"/proc/{self.pid}/root", os.O_PATH | os.O_DIRECTORY | os.O_CLOEXEC)
        try:
            root = os.fstat(fd)
            host = os.stat("/")
            if (root.st_dev, root.st_ino) == (host.st_dev, host.st_ino):
                os.close(fd)
                return None
            parts = os.path.dirname(IPC).strip("/").split("/")
            for i, name in enumerate(parts):
                try:
                    new = os.open(name, os.O_PATH | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=fd)
                except FileNotFoundError:
                    os.close(fd)
                    return None
                except OSError as exc:  # ENOTDIR, ELOOP: a link or a file where a folder should be
                    raise ForeignSocket(
                        f"the kernel's socket folder is not a plain folder at {name!r} ({exc.strerror}): "
                        "not connected"
                    ) from None
                os.close(fd)
                fd = new
                if "/" + "/".join(parts[: i + 1]) == HOME:
                    self._dev = os.fstat(fd).st_dev
        except BaseException:
            try:
                os.close(fd)
            except OSError:
                pass
            raise
        self._dir = fd
        return fd

    def path(self, name: str) -> str:
        """``/proc/self/fd/N`` for the kernel's socket ``name`` (e.g. ``kernel-3``), opened and checked
        on first use (waiting up to ``wait`` seconds for the sandbox to start and the kernel to bind it)."""
        if name not in self.fds:
            self.fds[name] = self._open(name)
        return f"/proc/self/fd/{self.fds[name]}"

    def _open(self, name: str) -> int:
        import stat

        deadline = time.monotonic() + self.wait
        while True:
            folder = self._folder()
            if folder is not None:
                try:
                    fd = os.open(name, os.O_PATH | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=folder)
                    break
                except FileNotFoundError:
                    pass
            if time.monotonic() > deadline or (self.alive is not None and not self.alive()):
                raise ForeignSocket(f"the kernel never made its socket {name}")
            time.sleep(0.01)
        st = os.fstat(fd)
        why = None
        if stat.S_ISLNK(st.st_mode):
            why = "it is a symbolic link"
        elif not stat.S_ISSOCK(st.st_mode):
            why = "it is not a socket"
        elif st.st_uid != self.uid:
            why = f"it belongs to uid {st.st_uid}, not the kernel's {self.uid}"
        elif self._dev is not None and st.st_dev != self._dev:
            why = "it is not on the sandbox's own scratch space"
        if why:
            os.close(fd)
            raise ForeignSocket(f"the kernel's socket {name} is not its own ({why}): not connected")
        return fd

    def close(self) -> None:
        for fd in list(self.fds.values()) + ([self._dir] if self._dir is not None else []):
            try:
                os.close(fd)
            except OSError:
                pass
        self.fds, self._dir = {}, None
