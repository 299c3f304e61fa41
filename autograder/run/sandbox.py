"""Whether a kernel sandbox can be made on this machine: the one job of this module.

Grading runs learner code. ``ekf-course grade`` (and plain ``nbgrader autograde`` with the
repository's ``nbgrader_config.py``) therefore starts every kernel through
:class:`autograder.run.sandboxed_kernel.SandboxedKernelManager`, which wraps the kernel's command line
in ``bwrap`` (Debian's ``bubblewrap``, 0.8 or later). The sandbox's parts, one module each:
:mod:`~autograder.run.bwrap` (the command line: namespaces and mounts), :mod:`~autograder.run.inside`
(the paths, uid, environment and start-up shim inside), :mod:`~autograder.run.limits` (what a kernel
may use), :mod:`~autograder.run.kernel_sockets` (the kernel's sockets, reached only as its own) and
:mod:`~autograder.run.sandboxed_kernel` (the kernel manager). Each module's docstring says what it
decides, as measured with bwrap 0.8 on Linux 6, as root and as an unprivileged user.

**Only the kernel is sandboxed.** nbgrader, the job's gradebook, the autograded notebook and the
feedback stay in the trusted per-job process outside; the kernel, where learner code runs, is the only
thing inside. It cannot see any gradebook or output folder, so a forged gradebook row or a rewritten
feedback page cannot come from it. (The alternative, the whole per-job nbgrader inside the sandbox,
would make the gradebook the kernel's to forge.)

**Availability** is detected by actually starting a sandbox once per process (:func:`check`): the same
command line, importing the course packages and ``ipykernel`` inside, and answering on a Unix socket
that this side reaches through ``/proc/<pid>/root``. When it fails, grading refuses with the reason and
the way on (install bubblewrap, enable user namespaces, use the container recipe of
``autograder/SECURITY.md``, or ``--no-sandbox``, which grades unprotected and says so on every run).

The sandbox closes the machine to the kernel; it does not make the in-kernel checks tamper-proof (see
``autograder/SECURITY.md``).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from functools import lru_cache

from .bwrap import Sandbox
from .inside import IPC, kernel_uid
from .kernel_sockets import ForeignSocket, KernelSockets
from .limits import Limits

#: Path of the bwrap program; unset, ``bwrap`` is looked up on PATH.
BWRAP_ENV = "EKF_BWRAP"
#: Set to 1 to grade without a sandbox with plain nbgrader (``ekf-course grade --no-sandbox`` likewise).
NO_SANDBOX_ENV = "EKF_NO_SANDBOX"


#: The trial run: it imports what a kernel imports, then waits on a Unix socket where a kernel's would
#: be; this side must reach it through /proc/<pid>/root, as nbgrader will.
_TRIAL = (
    "import socket, autograder.kernel.serve, ekf_ref, ipykernel.kernelapp, numpy\n"
    f"s = socket.socket(socket.AF_UNIX); s.bind({IPC + '-trial'!r}); s.listen(); s.settimeout(60)\n"
    "c, _ = s.accept(); c.sendall(b'sandbox ok')\n"
)


class SandboxUnavailable(RuntimeError):
    """No sandbox can be made here; the message says why and how to proceed."""


def bwrap_path() -> str | None:
    configured = os.environ.get(BWRAP_ENV, "").strip()
    if configured:
        return configured if os.path.isfile(configured) and os.access(configured, os.X_OK) else None
    return shutil.which("bwrap")


def _how_on() -> str:
    return (
        "Install bubblewrap (`sudo apt-get install bubblewrap`, or `ekf-course setup` as root on Debian), "
        "grade inside the Linux container of autograder/SECURITY.md, or pass --no-sandbox to grade "
        "UNPROTECTED (learner code then runs as you, with your files, network and environment)."
    )


def _hint(stderr: str) -> str:
    text = stderr.lower()
    if any(s in text for s in ("namespace", "uid map", "operation not permitted", "permission denied")):
        return (
            " User namespaces look disabled or restricted here: check `sysctl user.max_user_namespaces` "
            "(must be > 0), `kernel.unprivileged_userns_clone=1` (Debian) or "
            "`kernel.apparmor_restrict_unprivileged_userns=0` (Ubuntu 24.04), or grade as root."
        )
    return ""


@lru_cache(maxsize=8)
def _probe(bwrap: str | None, limits: Limits) -> str | None:
    if not sys.platform.startswith("linux"):
        return f"the sandbox needs Linux (bubblewrap); this is {sys.platform}. {_how_on()}"
    if bwrap is None:
        where = os.environ.get(BWRAP_ENV, "").strip()
        what = f"{BWRAP_ENV}={where} is not an executable file" if where else "bwrap is not on PATH"
        return f"no sandbox: bubblewrap is not installed ({what}). {_how_on()}"
    launch = Sandbox(bwrap, limits).launch([sys.executable, "-c", _TRIAL], env={})
    try:
        proc = subprocess.Popen(
            launch.argv,
            pass_fds=launch.pass_fds,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
    except OSError as exc:
        launch.discard()
        return f"no sandbox: {bwrap} could not be run ({exc}). {_how_on()}"
    finally:
        launch.close()
    answer, err = _trial_answer(launch, proc)
    if answer == b"sandbox ok":
        return None
    err = " ".join(err.decode(errors="replace").split())[-600:]
    err = err or f"exit status {proc.returncode}; its socket could not be reached through /proc/<pid>/root"
    return f"no sandbox: a trial kernel could not start in bubblewrap ({err}).{_hint(err)} {_how_on()}"


def _trial_answer(launch, proc) -> tuple[bytes, bytes]:
    """What the trial sandbox answered on its socket (or why its socket was refused), and its stderr;
    the trial is killed and its sockets closed."""
    answer = b""
    sockets = None
    try:
        pid = launch.child_pid()
        if pid is not None:
            sockets = KernelSockets(pid, kernel_uid(), alive=lambda: proc.poll() is None, wait=120)
        deadline = time.monotonic() + 120
        while sockets is not None and proc.poll() is None and time.monotonic() < deadline:
            try:
                path = sockets.path(os.path.basename(IPC) + "-trial")
                with socket.socket(socket.AF_UNIX) as client:
                    client.settimeout(10)
                    client.connect(path)
                    answer = client.recv(100)
                break
            except ForeignSocket as exc:
                answer = str(exc).encode()
                break
            except OSError:
                time.sleep(0.05)
    finally:
        if proc.poll() is None:
            proc.kill()
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:  # a sandbox still setting up outlives a killed bwrap a while
            err = b""
        if sockets is not None:
            sockets.close()
    return answer, err


def unavailable(limits: Limits | None = None) -> str | None:
    """Why no sandbox can be made here (tried once per process), or None when it can."""
    return _probe(bwrap_path(), limits or Limits())


def check(limits: Limits | None = None) -> None:
    """Raise :class:`SandboxUnavailable` with the reason when no sandbox can be made here."""
    why = unavailable(limits)
    if why:
        raise SandboxUnavailable(why)
