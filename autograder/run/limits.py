"""What a sandboxed kernel may use (:class:`Limits`), sizes as people write them, and which limit
a failure points to.

Each limit has a default and an ``ekf-course grade`` flag: address space (``RLIMIT_AS``), processes
and threads (``RLIMIT_NPROC``), file size (``RLIMIT_FSIZE``), CPU seconds (``RLIMIT_CPU``, soft then
hard) and the scratch tmpfs (bwrap's ``--size``). The shim of :mod:`autograder.run.inside` sets the
rlimits inside the sandbox before it starts the kernel, so no ``prlimit`` is needed.

What a submitted notebook may be (:class:`NotebookCaps`: its size, cells and metadata) is here too.
A leaf (it imports only :mod:`autograder.errors`), so the command line's flags take their defaults
from these classes without importing nbformat or nbgrader.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

from ..errors import NotebookProblem

#: Seconds between the soft CPU limit (SIGXCPU, which stops the kernel) and the hard one (SIGKILL).
CPU_GRACE = 5

KiB, MiB, GiB = 1 << 10, 1 << 20, 1 << 30
_UNITS = {"": 1, "k": KiB, "m": MiB, "g": GiB, "t": 1 << 40}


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


# --- what one submitted notebook may be ---------------------------------------------------------------------


@dataclass(frozen=True)
class NotebookCaps:
    """What one submitted notebook may be, checked before it is graded (each a flag of
    ``ekf-course grade``). A chapter's own notebook is 14-62 cells, at most 60 KB without outputs,
    with 1-4 KB of metadata; with figures a learner's is a few MB."""

    file_size: int = 20 * MiB  # bytes of the file (--max-notebook-size)
    cells: int = 1000  # cells of every kind (--max-cells)
    metadata: int = 2 * MiB  # characters of metadata: the notebook's and every cell's (--max-metadata)

    def check_size(self, name: str, size: int) -> None:
        if size > self.file_size:
            raise NotebookProblem(
                f"{name} is {format_size(size)}, over the {format_size(self.file_size)} limit of a notebook "
                "(--max-notebook-size): not graded"
            )

    def check_cells(self, name: str, n: int) -> None:
        if n > self.cells:
            raise NotebookProblem(
                f"{name} has {n:,} cells, over the limit of {self.cells:,} (--max-cells): not graded"
            )

    def check(self, name: str, nb) -> None:
        self.check_cells(name, len(nb.cells))
        meta = len(json.dumps(nb.metadata)) + sum(len(json.dumps(c.get("metadata", {}))) for c in nb.cells)
        if meta > self.metadata:
            raise NotebookProblem(
                f"{name} holds {meta:,} characters of metadata, over the limit of {self.metadata:,} "
                "(--max-metadata): not graded"
            )
