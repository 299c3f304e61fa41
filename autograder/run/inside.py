"""The inside of a kernel's sandbox: where its files are, which uid it runs under, the environment
it is given, and the shim that sets its limits and starts it.

- **Writable**: two size-limited tmpfs, ``/home/learner`` (:data:`HOME`, holding the kernel's working
  folder, a copy of the notebook's folder, and its sockets) and ``/tmp``.
- **Environment**: cleared (bwrap's ``--clearenv``); only :data:`SAFE_ENV` (locale, ``MPLBACKEND``...)
  is passed, BLAS thread counts are set to 1, ``HOME`` and ``PATH`` are the sandbox's, and
  ``PYTHONPATH`` names the folders the course packages (:data:`PACKAGES`) were imported from.
- **As root**, ``RLIMIT_NPROC`` is not enforced for uid 0, so the kernel runs under an unprivileged uid
  of its own: the shim (:data:`SHIM`), after setting the limits and copying the notebook's folder,
  drops to uid/gid :func:`sandbox_uid` (``1900000000 +`` the job's pid: unique among running jobs, so
  two kernels never share a process count) and then enters a user namespace of its own in which it
  cannot create another. **Not as root**, bwrap itself runs in a user namespace as
  :data:`LEARNER_UID`, and the limits set inside count only the sandbox's own processes.
"""

from __future__ import annotations

import importlib.util
import os
import sys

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
#: The course packages a notebook imports (the checks and the reference, the demos; the chapters'
#: computed prose uses ``ekf_course.prose``).
PACKAGES = ("autograder", "ekf_ref", "ekf_display", "ekf_course")


def sandbox_uid() -> int:
    """The uid a kernel runs under when the grader is root: unique among the running jobs."""
    return UID_BASE + os.getpid() % (1 << 22)


def kernel_uid() -> int:
    """The uid that owns a sandboxed kernel's files, as this side sees them."""
    return sandbox_uid() if os.geteuid() == 0 else os.geteuid()


# Runs inside the sandbox (``python -I -S -c``): limits, the working folder, (as root) the drop to an
# unprivileged uid in a user namespace that cannot nest, then the kernel. Never sees learner code.
SHIM = r"""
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


def inside_env(env: dict, python: str = sys.executable) -> dict[str, str]:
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
    parents = sorted({os.path.dirname(p) for p in package_dirs().values()})
    out["PYTHONPATH"] = os.pathsep.join(parents)
    return out


def package_dirs() -> dict[str, str]:
    """The folder each course package is imported from, as this process sees it."""
    out = {}
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            out[name] = os.path.realpath(list(spec.submodule_search_locations)[0])
    return out
