"""The bubblewrap command line of one sandboxed kernel: its namespaces, its mounts, and the pipes
bwrap reads its data from.

- **What the kernel sees**: read-only, ``/usr`` (and ``/bin``, ``/lib``... as on the host), a few files
  of ``/etc`` (the loader cache, time zone, fonts) and a generated ``/etc/passwd``; the Python
  environment (``sys.prefix`` and the base interpreter's prefix); the folders the course packages were
  imported from (for an editable install the repository's ``autograder/``, ``ekf_ref/``,
  ``ekf_display/`` and ``ekf_course/`` only, never ``solutions/``), which is where the notebook's
  imports come from. Writable: the two scratch tmpfs of :mod:`autograder.run.inside`. Fresh ``/proc``
  and ``/dev``. Nothing else: no gradebook, no other submission, no course folder, no grader home.
- **Namespaces**: new PID, network, IPC, UTS and mount namespaces; ``--die-with-parent`` and the PID
  namespace mean nothing started in the kernel outlives it (a double-forked daemon dies with it).
  Nested user namespaces are disabled (one could mount an unlimited tmpfs).
- **As root** bwrap runs privileged (it can bind the Python environment even when it sits in root's
  ``0700`` home, as pyenv's does) with only the capabilities the shim needs to drop to the kernel's
  uid; **not as root** it runs unprivileged in a user namespace (``--unshare-user --disable-userns``).
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from dataclasses import dataclass, field
from functools import lru_cache

from .inside import (
    CONNECTION_FILE,
    HOME,
    IPC,
    LEARNER_UID,
    MPLCONFIGDIR,
    SHIM,
    SUBMISSION,
    TMPDIR,
    inside_env,
    package_dirs,
    sandbox_uid,
)
from .limits import Limits

#: Files of /etc the kernel may read (if they exist): the loader, time zone, fonts, MIME types.
ETC = (
    "/etc/ld.so.cache", "/etc/ld.so.conf", "/etc/ld.so.conf.d", "/etc/localtime", "/etc/fonts",
    "/etc/alternatives", "/etc/mime.types",
)  # fmt: skip
#: The top-level folders that are symlinks into /usr on a merged-/usr system, or bound as they are.
SYSTEM = ("/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32")
#: Seconds to wait for bwrap to report its sandbox.
START_SECONDS = 30


def _under(path: str, folders) -> bool:
    return any(path == f or path.startswith(f.rstrip("/") + "/") for f in folders)


def readonly_paths() -> list[str]:
    """Host folders bound read-only into every sandbox (besides the system's), outermost first."""
    candidates = [sys.prefix, sys.exec_prefix, sys.base_prefix, sys.base_exec_prefix]
    candidates.append(os.path.dirname(os.path.dirname(os.path.realpath(sys.executable))))
    candidates += list(package_dirs().values())
    out: list[str] = []
    for path in sorted({os.path.realpath(p) for p in candidates if p}, key=len):
        if path in ("/", "") or _under(path, ["/usr"] + out) or not os.path.isdir(path):
            continue
        out.append(path)
    return out


@lru_cache(maxsize=1)
def font_cache() -> str | None:
    """The grader's matplotlib font list (built now if missing), bound read-only into every sandbox
    so that no kernel spends 0.2 s rebuilding it in its fresh home; None if there is none."""
    code = (
        "import os, matplotlib as mpl, matplotlib.font_manager as fm; "
        "print(os.path.join(mpl.get_cachedir(), f'fontlist-v{fm.FontManager.__version__}.json'))"
    )
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return None
    path = proc.stdout.strip().splitlines()[-1] if proc.returncode == 0 and proc.stdout.strip() else ""
    return path if path and os.path.isfile(path) else None


@dataclass
class Launch:
    """One sandbox's command line and the pipes it reads its data from."""

    argv: list[str]
    pass_fds: tuple[int, ...]
    info_fd: int | None
    _close: list[int] = field(default_factory=list)

    def close(self) -> None:
        """Close this process's copies of the pipes handed to bwrap."""
        for fd in self._close:
            try:
                os.close(fd)
            except OSError:
                pass
        self._close = []

    def discard(self) -> None:
        """Close the read end of the info pipe unread (a trial run)."""
        if self.info_fd is not None:
            os.close(self.info_fd)
            self.info_fd = None

    def child_pid(self, timeout: float = START_SECONDS) -> int | None:
        """The sandbox's pid as bwrap reports it (``--info-fd``), or None if it never started."""
        if self.info_fd is None:
            return None
        buf, deadline = b"", time.monotonic() + timeout
        try:
            while b"}" not in buf and (left := deadline - time.monotonic()) > 0:
                ready, _, _ = select.select([self.info_fd], [], [], left)
                if not ready:
                    break
                chunk = os.read(self.info_fd, 4096)
                if not chunk:
                    break
                buf += chunk
        finally:
            os.close(self.info_fd)
            self.info_fd = None
        try:
            return int(json.loads(buf.decode())["child-pid"])
        except (ValueError, KeyError):
            return None


class Sandbox:
    """Builds the bwrap command line for one kernel (or one trial run).

    ``python`` runs the shim inside (default: this interpreter); ``readonly`` replaces
    :func:`readonly_paths` (the Python environment and the course packages, and with them
    matplotlib's font list); ``privileged`` says
    whether bwrap will run as root (default: whether this process is root)."""

    def __init__(
        self,
        bwrap: str,
        limits: Limits,
        *,
        python: str | None = None,
        readonly: list[str] | None = None,
        privileged: bool | None = None,
    ):
        self.bwrap = bwrap
        self.limits = limits
        self.python = python or sys.executable
        self.readonly = readonly_paths() if readonly is None else list(readonly)
        self.fonts = font_cache() if readonly is None else None  # it belongs to that environment
        self.root = os.geteuid() == 0 if privileged is None else privileged

    def launch(
        self,
        argv: list[str],
        env: dict,
        cwd: str | None = None,
        files: dict[str, bytes] | None = None,
    ) -> Launch:
        """The command running ``argv`` in a fresh sandbox; ``cwd`` (a host folder) is copied to its
        working folder, ``files`` (path inside → content) are put in place read-only."""
        fds: list[int] = []

        def data(content: bytes) -> str:
            r, w = os.pipe()
            os.write(w, content)  # small (a connection file, /etc/passwd): fits in the pipe
            os.close(w)
            fds.append(r)
            return str(r)

        uid = sandbox_uid() if self.root else None
        made = {"/", "/etc", "/usr", HOME, TMPDIR}
        a = [self.bwrap] + self._namespaces() + self._system(data, uid if uid is not None else LEARNER_UID)
        a += self._writable()
        a += self._readonly(made)
        a += _parents(CONNECTION_FILE, made)
        for path, content in (files or {}).items():
            a += ["--perms", "0444", "--ro-bind-data", data(content), path]
        if cwd:
            a += _parents(SUBMISSION, made) + ["--ro-bind", cwd, SUBMISSION]
        info_r, info_w = os.pipe()
        fds.append(info_w)
        a += ["--info-fd", str(info_w), "--clearenv"]
        for name, value in sorted(inside_env(env, self.python).items()):
            a += ["--setenv", name, value]
        shim = {
            "rlimits": self.limits.rlimits(),
            "uid": uid,
            "dirs": [os.path.dirname(IPC)],
            "copy": SUBMISSION if cwd else None,
            "cwd": f"{HOME}/{os.path.basename(os.path.normpath(cwd))}" if cwd else f"{HOME}/work",
            "argv": argv,
        }
        a += ["--", self.python, "-I", "-S", "-c", SHIM, json.dumps(shim)]
        return Launch(a, tuple(fds), info_r, _close=fds)

    def _namespaces(self) -> list[str]:
        """New PID, network, IPC, UTS (and cgroup) namespaces; as root, only the capabilities the shim
        needs to hand the working folder to the kernel's uid and drop to it."""
        a = ["--die-with-parent", "--new-session"]
        a += ["--unshare-pid", "--unshare-net", "--unshare-ipc", "--unshare-uts", "--unshare-cgroup-try"]
        if self.root:
            # Privileged: it can bind folders in a 0700 home; the shim drops to an unprivileged uid.
            a += ["--cap-drop", "ALL"]
            for cap in ("CAP_SETUID", "CAP_SETGID", "CAP_CHOWN", "CAP_DAC_READ_SEARCH"):
                a += ["--cap-add", cap]
        else:
            a += ["--unshare-user", "--disable-userns", "--uid", str(LEARNER_UID), "--gid", str(LEARNER_UID)]
        return a

    @staticmethod
    def _system(data, uid: int) -> list[str]:
        """/usr and the top-level system folders, the few files of /etc, a passwd naming the kernel's
        uid, fresh /proc and /dev."""
        a = ["--ro-bind", "/usr", "/usr"]
        for top in SYSTEM:
            if os.path.islink(top):
                a += ["--symlink", os.readlink(top), top]
            elif os.path.isdir(top):
                a += ["--ro-bind", top, top]
        a += ["--perms", "0755", "--dir", "/etc"]
        for path in ETC:
            a += ["--ro-bind-try", path, path]
        passwd = f"root:x:0:0::/nonexistent:/usr/sbin/nologin\nlearner:x:{uid}:{uid}::{HOME}:/bin/sh\n"
        group = f"root:x:0:\nlearner:x:{uid}:\n"
        a += ["--perms", "0444", "--ro-bind-data", data(passwd.encode()), "/etc/passwd"]
        a += ["--perms", "0444", "--ro-bind-data", data(group.encode()), "/etc/group"]
        return a + ["--proc", "/proc", "--dev", "/dev"]

    def _writable(self) -> list[str]:
        """The two size-limited tmpfs, mounted before the read-only folders so that one of those under
        /tmp (a test's) goes on top."""
        a = []
        for tmp in (HOME, TMPDIR):
            a += ["--perms", "01777", "--size", str(self.limits.scratch), "--tmpfs", tmp]
        return a

    def _readonly(self, made: set) -> list[str]:
        """The Python environment, the course packages, and matplotlib's font list."""
        a = []
        for path in self.readonly:
            a += _parents(path, made)
            a += ["--ro-bind", path, path]
        if self.fonts:
            a += ["--perms", "01777", "--dir", MPLCONFIGDIR]
            a += ["--ro-bind", self.fonts, f"{MPLCONFIGDIR}/{os.path.basename(self.fonts)}"]
        return a


def _parents(path: str, made: set) -> list[str]:
    """``--dir`` for each missing ancestor of ``path`` (bwrap would make them 0700, unreadable to the
    kernel's uid)."""
    out = []
    parts = path.strip("/").split("/")[:-1]
    for i in range(1, len(parts) + 1):
        d = "/" + "/".join(parts[:i])
        if d not in made:
            made.add(d)
            out += ["--perms", "0755", "--dir", d]
    return out
