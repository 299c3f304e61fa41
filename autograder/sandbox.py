"""Each submission's kernel in its own bubblewrap sandbox: the one job of this module.

Grading runs learner code. ``ekf-course grade`` (and plain ``nbgrader autograde`` with the
repository's ``nbgrader_config.py``) therefore starts every kernel through
:class:`SandboxedKernelManager`, which wraps the kernel's command line in ``bwrap`` (Debian's
``bubblewrap``, 0.8 or later). This module builds that command line and its limits, detects whether a
sandbox can be made on this machine, and turns a limit that a submission hit into a sentence.

Decisions (measured with bwrap 0.8 on Linux 6, as root and as an unprivileged user):

- **Only the kernel is sandboxed.** nbgrader, the job's gradebook, the autograded notebook and the
  feedback stay in the trusted per-job process outside; the kernel, where learner code runs, is the
  only thing inside. It cannot see any gradebook or output folder, so a forged gradebook row or a
  rewritten feedback page cannot come from it. (The alternative, the whole per-job nbgrader inside the
  sandbox, would make the gradebook the kernel's to forge.)
- **The connection is over Unix sockets the kernel binds inside its own memory-backed scratch**
  (``jupyter_client``'s ``transport="ipc"``); nbgrader connects to them from outside through
  ``/proc/<sandbox pid>/root/...``. A new network namespace cuts TCP loopback, but a path-based Unix
  socket is reachable across it. Nothing the kernel can write is on the grader's disk: no shared
  folder at all (a bind-mounted socket folder would be one the kernel could fill). The grader must be
  allowed to read ``/proc/<pid>/root`` of the sandbox: true for root, and for the same user.
- **What the kernel sees**: read-only, ``/usr`` (and ``/bin``, ``/lib``... as on the host), a few files
  of ``/etc`` (the loader cache, time zone, fonts) and a generated ``/etc/passwd``; the Python
  environment (``sys.prefix`` and the base interpreter's prefix); the folders the course packages
  ``autograder``, ``ekf_ref`` and ``ekf_course`` were imported from (for an editable install the
  repository's ``autograder/``, ``ekf_ref/`` and ``ekf_course/`` only, never ``solutions/``), which is
  where ``fresh_checks`` re-imports from (the chapters' prose imports ``ekf_course.prose``). Writable:
  two size-limited tmpfs, ``/home/learner`` (``$HOME``, holding the kernel's working folder, a copy of
  the notebook's folder, and its sockets) and ``/tmp``, each of the scratch size. Fresh ``/proc`` and
  ``/dev``. Nothing else: no gradebook, no other submission, no course folder, no grader home.
- **Namespaces**: new PID, network, IPC, UTS and mount namespaces; ``--die-with-parent`` and the PID
  namespace mean nothing started in the kernel outlives it (a double-forked daemon dies with it).
  Nested user namespaces are disabled (one could mount an unlimited tmpfs).
- **Environment**: cleared (``--clearenv``); only :data:`SAFE_ENV` (locale, the grading seed,
  ``MPLBACKEND``...) is passed, BLAS thread counts are set to 1, ``HOME`` and ``PATH`` are the sandbox's.
- **Limits** (:class:`Limits`, each with a default and an ``ekf-course grade`` flag): address space
  (``RLIMIT_AS``), processes and threads (``RLIMIT_NPROC``), file size (``RLIMIT_FSIZE``), CPU seconds
  (``RLIMIT_CPU``, soft then hard) and the scratch tmpfs (``--size``). They are set inside the sandbox by
  a few lines of Python (:data:`_SHIM`) that then ``exec`` the kernel, so no ``prlimit`` is needed.
- **As root**, ``RLIMIT_NPROC`` is not enforced for uid 0, so the kernel runs under an unprivileged uid
  of its own: ``bwrap`` runs privileged (it can bind the Python environment even when it sits in root's
  ``0700`` home, as pyenv's does), and the shim, after setting the limits and copying the notebook's
  folder, drops to uid/gid :func:`sandbox_uid` (``1900000000 +`` the job's pid: unique among running
  jobs, so two kernels never share a process count) and then enters a user namespace of its own in which
  it cannot create another. **Not as root**, ``bwrap`` runs unprivileged in a user namespace
  (``--unshare-user --disable-userns``); the limits are set inside it, where they count only the
  sandbox's own processes. Both paths are tested.
- **Interrupts** go as a message on the control channel (``interrupt_mode="message"``): a signal to the
  bwrap process would not reach the kernel in its own session.
- **The kernel is the grader's own Python** (``sys.executable -m ipykernel_launcher``), whatever kernel
  the notebook's metadata names: it is the environment that has the course installed and that is bound.
- **Availability** is detected by actually starting a sandbox once per process (:func:`check`): the
  same command line, importing the course packages and ``ipykernel`` inside, and answering on a Unix
  socket that this side reaches through ``/proc/<pid>/root``. When it fails, grading refuses with the
  reason and the way on (install bubblewrap, enable user namespaces, use the container recipe of
  ``autograder/SECURITY.md``, or ``--no-sandbox``, which grades unprotected and says so on every run).

The sandbox closes the machine to the kernel; it does not make the in-kernel checks tamper-proof (see
``autograder/SECURITY.md``).
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import select
import shutil
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache

from jupyter_client.kernelspec import KernelSpec
from jupyter_client.manager import AsyncKernelManager
from traitlets import Integer, Unicode, default

#: Path of the bwrap program; unset, ``bwrap`` is looked up on PATH.
BWRAP_ENV = "EKF_BWRAP"
#: Set to 1 to grade without a sandbox with plain nbgrader (``ekf-course grade --no-sandbox`` likewise).
NO_SANDBOX_ENV = "EKF_NO_SANDBOX"
#: Inside the sandbox: the learner's home (the one writable tmpfs), the kernel's files.
HOME = "/home/learner"
RUN = "/run/ekf"
CONNECTION_FILE = f"{RUN}/kernel.json"
SUBMISSION = f"{RUN}/submission"
IPC = f"{HOME}/.ipc/kernel"
TMPDIR = "/tmp"
MPLCONFIGDIR = f"{HOME}/.matplotlib"
#: uid (and gid) of a sandboxed kernel when the grader is root: this plus the job's pid. Above the
#: ranges systemd gives containers (up to 0x6FFF0000), below 2**31.
UID_BASE = 1_900_000_000
#: The uid inside the user namespace when the grader is not root.
LEARNER_UID = 1000
#: Environment variables passed from the grader to the kernel (and names starting with ``LC_``).
SAFE_ENV = (
    "LANG", "LANGUAGE", "TZ", "MPLBACKEND", "NBGRADER_EXECUTION", "PYTHONWARNINGS", "PYTHONHASHSEED",
    "PYTHONIOENCODING", "PYTHONUTF8", "EKF_UNDER_CHECKER", "EKF_DEMO_MODE",
)  # fmt: skip
#: Set to 1 unless given: BLAS thread pools reserve address space and count as processes.
THREAD_ENV = (
    "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)  # fmt: skip
#: Files of /etc the kernel may read (if they exist): the loader, time zone, fonts, MIME types.
ETC = (
    "/etc/ld.so.cache", "/etc/ld.so.conf", "/etc/ld.so.conf.d", "/etc/localtime", "/etc/fonts",
    "/etc/alternatives", "/etc/mime.types",
)  # fmt: skip
#: The top-level folders that are symlinks into /usr on a merged-/usr system, or bound as they are.
SYSTEM = ("/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32")
#: The course packages a notebook imports (``fresh_checks`` re-imports the first two; the chapters'
#: computed prose uses ``ekf_course.prose``).
PACKAGES = ("autograder", "ekf_ref", "ekf_course")
#: Seconds between the soft CPU limit (SIGXCPU, which stops the kernel) and the hard one (SIGKILL).
CPU_GRACE = 5
#: Seconds to wait for bwrap to report its sandbox.
START_SECONDS = 30
#: Seconds between checks that a killed sandbox is gone.
KILL_POLL_SECONDS = 0.01
#: Bytes of the sandbox's stderr kept to explain a failure.
STDERR_KEEP = 8000

KiB, MiB, GiB = 1 << 10, 1 << 20, 1 << 30
_UNITS = {"": 1, "k": KiB, "m": MiB, "g": GiB, "t": 1 << 40}


class SandboxUnavailable(RuntimeError):
    """No sandbox can be made here; the message says why and how to proceed."""


# --- limits -------------------------------------------------------------------------------------------


def parse_size(text, what: str = "size") -> int:
    """``"2GiB"``, ``"512M"``, ``"1.5g"`` or a number of bytes → bytes (binary units: 1G = 1 GiB)."""
    if isinstance(text, int):
        return text
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([kKmMgGtT]?)(?:i?[bB])?\s*", str(text))
    if not m:
        raise ValueError(f"{what}: {text!r} is not a size (write e.g. 2GiB, 512MiB or 1000000)")
    value = int(float(m.group(1)) * _UNITS[m.group(2).lower()])
    if value <= 0:
        raise ValueError(f"{what}: {text!r} must be more than 0")
    return value


def format_size(n: int) -> str:
    for unit, size in (("TiB", 1 << 40), ("GiB", GiB), ("MiB", MiB), ("KiB", KiB)):
        if n >= size:
            value = n / size
            return f"{value:g} {unit}" if value == int(value) else f"{value:.1f} {unit}"
    return f"{n} bytes"


@dataclass(frozen=True)
class Limits:
    """What one sandboxed kernel may use. Defaults fit every chapter's correct notebook with room."""

    memory: int = 2 * GiB  # address space of each process (RLIMIT_AS)
    procs: int = 64  # processes and threads (RLIMIT_NPROC); an idle kernel has about 11
    file_size: int = 64 * MiB  # largest file it may write (RLIMIT_FSIZE)
    cpu_time: int = 600  # CPU seconds of each process (RLIMIT_CPU)
    scratch: int = 256 * MiB  # each of its two writable tmpfs: home (with the working folder) and /tmp

    def describe(self) -> str:
        return (
            f"memory {format_size(self.memory)}, {self.procs} processes, files up to "
            f"{format_size(self.file_size)}, {self.cpu_time} s of CPU, {format_size(self.scratch)} scratch"
        )

    def message(self, kind: str) -> str:
        """What a submission that hit limit ``kind`` is told (report.csv, the self-check's problems)."""
        return {
            "memory": f"exceeded the {format_size(self.memory)} memory limit",
            "procs": f"exceeded the limit of {self.procs} processes and threads",
            "file_size": f"exceeded the {format_size(self.file_size)} file-size limit",
            "scratch": f"filled the {format_size(self.scratch)} scratch space",
            "cpu_time": f"exceeded the CPU-time limit ({self.cpu_time} s)",
        }[kind]

    def rlimits(self) -> list[tuple[str, int, int]]:
        return [
            ("RLIMIT_AS", self.memory, self.memory),
            ("RLIMIT_NPROC", self.procs, self.procs),
            ("RLIMIT_FSIZE", self.file_size, self.file_size),
            ("RLIMIT_CPU", self.cpu_time, self.cpu_time + CPU_GRACE),
            ("RLIMIT_CORE", 0, 0),
        ]


def limit_hit(ename: str, evalue: str) -> str | None:
    """Which limit an error raised in the kernel points to (a :meth:`Limits.message` kind), or None."""
    ename, evalue = str(ename or ""), str(evalue or "")
    if ename.endswith("MemoryError") or re.search(r"raised \w*MemoryError", evalue):
        return "memory"
    if "[Errno 11]" in evalue or "can't start new thread" in evalue or "can't create new thread" in evalue:
        return "procs"
    if "[Errno 27]" in evalue or "File too large" in evalue:
        return "file_size"
    if "[Errno 28]" in evalue or "No space left on device" in evalue:
        return "scratch"
    return None


def exit_kind(returncode: int | None) -> str | None:
    """Which limit made a sandboxed kernel exit with ``returncode`` (bwrap reports 128 + signal)."""
    import signal

    if returncode in (-signal.SIGXCPU, 128 + signal.SIGXCPU):
        return "cpu_time"
    if returncode in (-signal.SIGXFSZ, 128 + signal.SIGXFSZ):
        return "file_size"
    return None


# --- availability -----------------------------------------------------------------------------------------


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
    # The trial imports what a kernel imports, then waits on a Unix socket where a kernel's would be:
    # this side must reach it through /proc/<pid>/root, as nbgrader will.
    code = (
        "import socket, autograder.kernel.serve, ekf_ref, ipykernel.kernelapp, numpy\n"
        f"s = socket.socket(socket.AF_UNIX); s.bind({IPC + '-trial'!r}); s.listen(); s.settimeout(60)\n"
        "c, _ = s.accept(); c.sendall(b'sandbox ok')\n"
    )
    launch = Sandbox(bwrap, limits).launch([sys.executable, "-c", code], env={})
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
    answer = b""
    try:
        pid = launch.child_pid()
        path = f"/proc/{pid}/root{IPC}-trial"
        deadline = time.monotonic() + 120
        while pid is not None and proc.poll() is None and time.monotonic() < deadline:
            try:
                with socket.socket(socket.AF_UNIX) as client:
                    client.settimeout(10)
                    client.connect(path)
                    answer = client.recv(100)
                break
            except OSError:
                time.sleep(0.05)
    finally:
        if proc.poll() is None:
            proc.kill()
        _, err = proc.communicate()
    if answer == b"sandbox ok":
        return None
    err = " ".join(err.decode(errors="replace").split())[-600:]
    err = err or f"exit status {proc.returncode}; its socket could not be reached through /proc/<pid>/root"
    return f"no sandbox: a trial kernel could not start in bubblewrap ({err}).{_hint(err)} {_how_on()}"


def unavailable(limits: Limits | None = None) -> str | None:
    """Why no sandbox can be made here (tried once per process), or None when it can."""
    return _probe(bwrap_path(), limits or Limits())


def check(limits: Limits | None = None) -> None:
    """Raise :class:`SandboxUnavailable` with the reason when no sandbox can be made here."""
    why = unavailable(limits)
    if why:
        raise SandboxUnavailable(why)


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


def sandbox_uid() -> int:
    """The uid a kernel runs under when the grader is root: unique among the running jobs."""
    return UID_BASE + os.getpid() % (1 << 22)


# --- the command line ------------------------------------------------------------------------------------

# Runs inside the sandbox (``python -I -S -c``): limits, the working folder, (as root) the drop to an
# unprivileged uid in a user namespace that cannot nest, then the kernel. Never sees learner code.
_SHIM = r"""
import ctypes, json, os, resource, shutil, sys
cfg = json.loads(sys.argv[1])
for name, soft, hard in cfg["rlimits"]:
    resource.setrlimit(getattr(resource, name), (soft, hard))
uid = cfg["uid"]
for d in cfg["dirs"]:
    os.makedirs(d, exist_ok=True)
if cfg["copy"]:
    shutil.copytree(cfg["copy"], cfg["cwd"], symlinks=True, dirs_exist_ok=True)
else:
    os.makedirs(cfg["cwd"], exist_ok=True)
if uid is not None:
    for d in cfg["dirs"] + [cfg["cwd"]]:
        for top, dirs, files in os.walk(d):
            for p in [top] + [os.path.join(top, n) for n in dirs + files]:
                os.lchown(p, uid, uid)
    os.setgroups([])
    os.setresgid(uid, uid, uid)
    os.setresuid(uid, uid, uid)
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(4, 1, 0, 0, 0)  # PR_SET_DUMPABLE: write our own uid map
    if libc.unshare(0x10000000) == 0:  # CLONE_NEWUSER, so that no further one can be made
        for name, text in (("setgroups", "deny"), ("uid_map", f"{uid} {uid} 1"), ("gid_map", f"{uid} {uid} 1")):
            with open(f"/proc/self/{name}", "w") as fh:
                fh.write(text)
        with open("/proc/sys/user/max_user_namespaces", "w") as fh:
            fh.write("0")
    elif ctypes.get_errno() not in (1, 22, 28):  # EPERM/EINVAL/ENOSPC: user namespaces are off anyway
        raise OSError(ctypes.get_errno(), "unshare(CLONE_NEWUSER)")
os.umask(0o022)
os.chdir(cfg["cwd"])
os.execv(cfg["argv"][0], cfg["argv"])
"""


def _inside_env(env: dict, python: str = sys.executable) -> dict[str, str]:
    out = {k: v for k, v in env.items() if k in SAFE_ENV or k.startswith("LC_")}
    for name in THREAD_ENV:
        out.setdefault(name, "1")
    out.setdefault("LANG", "C.UTF-8")
    out.update(
        HOME=HOME,
        TMPDIR=TMPDIR,
        MPLCONFIGDIR=MPLCONFIGDIR,
        PATH=os.pathsep.join([os.path.dirname(python), "/usr/local/bin", "/usr/bin", "/bin"]),
        PYTHONNOUSERSITE="1",
        PYTHONDONTWRITEBYTECODE="1",
        USER="learner",
        LOGNAME="learner",
    )
    parents = sorted({os.path.dirname(p) for p in _package_dirs().values()})
    out["PYTHONPATH"] = os.pathsep.join(parents)
    return out


def _package_dirs() -> dict[str, str]:
    """The folder each course package is imported from, as this process sees it."""
    out = {}
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            out[name] = os.path.realpath(list(spec.submodule_search_locations)[0])
    return out


def _under(path: str, folders) -> bool:
    return any(path == f or path.startswith(f.rstrip("/") + "/") for f in folders)


def readonly_paths() -> list[str]:
    """Host folders bound read-only into every sandbox (besides the system's), outermost first."""
    candidates = [sys.prefix, sys.exec_prefix, sys.base_prefix, sys.base_exec_prefix]
    candidates.append(os.path.dirname(os.path.dirname(os.path.realpath(sys.executable))))
    candidates += list(_package_dirs().values())
    out: list[str] = []
    for path in sorted({os.path.realpath(p) for p in candidates if p}, key=len):
        if path in ("/", "") or _under(path, ["/usr"] + out) or not os.path.isdir(path):
            continue
        out.append(path)
    return out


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
        for name, value in sorted(_inside_env(env, self.python).items()):
            a += ["--setenv", name, value]
        shim = {
            "rlimits": self.limits.rlimits(),
            "uid": uid,
            "dirs": [os.path.dirname(IPC)],
            "copy": SUBMISSION if cwd else None,
            "cwd": f"{HOME}/{os.path.basename(os.path.normpath(cwd))}" if cwd else f"{HOME}/work",
            "argv": argv,
        }
        a += ["--", self.python, "-I", "-S", "-c", _SHIM, json.dumps(shim)]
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


# --- the kernel manager ----------------------------------------------------------------------------------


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
        # The kernel binds its sockets inside; this side reaches them through the sandbox's root.
        self.ip = f"/proc/{pid}/root{IPC}"
        self.provisioner.connection_info = self.get_connection_info()
        self._connection_file_written = False
        self.write_connection_file()

    async def _async_wait(self, pollinterval: float = 0.1) -> None:
        # jupyter_client polls a killed kernel's process every 0.1 s until it is gone; one SIGKILL
        # to bwrap takes the whole sandbox down within milliseconds, so poll more often (each kill
        # waited 0.1 s more than it had to).
        await super()._async_wait(pollinterval=min(pollinterval, KILL_POLL_SECONDS))

    def cleanup_ipc_files(self):
        """The sockets live in the sandbox's tmpfs and vanish with it."""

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
