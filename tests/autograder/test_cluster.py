"""Grading on a Dask cluster (``ekf-course grade --scheduler``): the same CSVs as a local ``--jobs 1``
run, nothing lost with a killed worker, and one-line errors for a scheduler that does not answer,
a missing dask, a worker without the course and a worker with other code.

The clusters are real and on loopback: a ``distributed.LocalCluster`` of two worker processes, and a
``dask scheduler`` with ``dask worker`` processes started here as subprocesses (ephemeral ports through a
scheduler file) and killed at the end. Three submissions of the smallest chapter keep it quick.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from autograder.errors import GradeError
from autograder.fixtures import make_fixtures as fx
from autograder.grading.batch import JobSettings, grade
from autograder.grading.cluster import connect

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
CH = "ch00_why_kf_breaks"
CASES = ("correct", "deleted-exercise", "nan")
SEED = 11

distributed = pytest.importorskip("distributed", reason="the cluster extra is not installed")
#: The tests compared with the local run share one xdist worker (--dist loadgroup), which grades it once.
WITH_LOCAL = pytest.mark.xdist_group("cluster-vs-local")


@pytest.fixture(scope="module")
def submissions(tmp_path_factory):
    ch = fx.load_chapter(CH)
    cases = {c.name: c for c in fx.GENERIC}
    subs = tmp_path_factory.mktemp("subs")
    for name in CASES:
        (subs / name).mkdir()
        (subs / name / f"{CH}.ipynb").write_text(fx._text(cases[name].build(ch, REPO)), encoding="utf-8")
    return subs


@pytest.fixture(scope="module")
def local(submissions, tmp_path_factory):
    """The reference: the same submissions graded here with --jobs 1 and the same seed."""
    out = tmp_path_factory.mktemp("local") / "grading"
    grade(submissions, out, settings=JobSettings(timeout=30), seed=SEED, log=lambda m: None)
    return out


def _same_csvs(a: Path, b: Path) -> None:
    for name in ("grades.csv", "report.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def _graded_lines(lines: list[str]) -> list[str]:
    return [line for line in lines if line.lstrip().startswith("[") and "(worker tcp://" in line]


# --- without a cluster ----------------------------------------------------------------------------------


def test_the_course_never_imports_dask_without_a_scheduler():
    code = (
        "import sys, autograder.grading.batch, ekf_course.cli; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_without_dask_the_error_says_to_install_the_cluster_extra(tmp_path, submissions, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now raises ImportError
    with pytest.raises(GradeError, match=r"pip install -e '\.\[cluster\]'"):
        connect("tcp://127.0.0.1:8786", log=lambda m: None)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_is_one_line_after_the_timeout(tmp_path, submissions):
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    start = time.monotonic()
    proc = subprocess.run(
        [BIN / "ekf-course", "grade", submissions, "--out", tmp_path / "g", "--scheduler", address]
        + ["--connect-timeout", "2"],
        capture_output=True,
        text=True,
        env={**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"},
    )
    assert proc.returncode == 1
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"cannot reach the Dask scheduler at {address} within 2 s")
    assert "Traceback" not in proc.stderr + proc.stdout
    assert time.monotonic() - start < 30
    assert not (tmp_path / "g" / "gradebook.db").exists()


def test_a_job_checks_its_own_chapter_of_a_many_chapter_batch(monkeypatch):
    from autograder.grading import cluster

    monkeypatch.setattr(cluster, "_CHECKED", {})
    expected = cluster.fingerprint([CH, "ch05_ekf_update"], REPO)
    assert cluster._mismatch(CH, expected) == ""
    stale = {**expected, f"solutions/{CH}": "0" * 16}
    assert cluster._mismatch(CH, stale).startswith(f"solutions/{CH}: {expected[f'solutions/{CH}']} there")
    assert cluster._mismatch("ch05_ekf_update", stale) == ""  # not that job's chapter


# --- a LocalCluster ------------------------------------------------------------------------------------------


@pytest.mark.slow
@WITH_LOCAL
def test_a_local_cluster_gives_exactly_the_csvs_of_one_local_job(submissions, local, tmp_path):
    lines: list[str] = []
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        addresses = set(cluster.workers[i].worker_address for i in cluster.workers)
        grade(
            submissions,
            tmp_path / "g",
            runner=connect(cluster.scheduler_address, log=lines.append),
            settings=JobSettings(timeout=30),
            seed=SEED,
            log=lines.append,
        )
    _same_csvs(local, tmp_path / "g")
    progress = _graded_lines(lines)
    assert len(progress) == len(CASES), lines
    assert {line.split("(worker ")[1].rstrip(")") for line in progress} <= addresses
    assert (tmp_path / "g" / "feedback" / "correct" / CH / f"{CH}.html").exists()
    assert not (tmp_path / "g" / ".work").exists()


# --- a real scheduler and workers, as subprocesses --------------------------------------------------------


class Processes:
    """``dask scheduler`` and ``dask worker`` subprocesses, each in its own process group."""

    def __init__(self, folder: Path):
        self.folder, self.procs = folder, []
        self.file = folder / "scheduler.json"

    def _start(self, args, env=None, name="p"):
        log = open(self.folder / f"{name}.log", "w")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            [BIN / "dask", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", **(env or {})},
        )
        self.procs.append(proc)
        return proc

    def scheduler(self) -> str:
        self._start(
            [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                self.file,
            ],
            name="scheduler",
        )
        deadline = time.monotonic() + 60
        while not self.file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        import json

        time.sleep(0.3)
        return json.loads(self.file.read_text())["address"]

    def worker(self, name: str, env=None):
        return self._start(
            ["worker", "--scheduler-file", self.file, "--nthreads", "1", "--no-dashboard", "--name", name],
            env=env,
            name=name,
        )

    def wait_for(self, address: str, n: int) -> None:
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(n, timeout=90)

    def close(self) -> None:
        for proc in reversed(self.procs):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(10)


@pytest.fixture
def processes(tmp_path):
    p = Processes(tmp_path)
    yield p
    p.close()


def _kill_mid_job(address: str, procs: dict, killed: list, after: float = 2.0) -> None:
    """Kill (SIGKILL, its whole process group) the first worker that has been running a job for
    ``after`` seconds: its kernel is mid-notebook then."""
    with distributed.Client(address, timeout=30) as client:
        names = {}
        seen: dict = {}
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            info = client.scheduler_info()["workers"]
            names = {addr: w["name"] for addr, w in info.items()}
            for addr, keys in client.processing().items():
                if keys:
                    seen.setdefault(addr, time.monotonic())
                    if time.monotonic() - seen[addr] >= after and names.get(addr) in procs:
                        os.killpg(procs[names[addr]].pid, signal.SIGKILL)
                        killed.append(addr)
                        return
                else:
                    seen.pop(addr, None)
            time.sleep(0.2)


@pytest.mark.slow
@WITH_LOCAL
def test_a_worker_killed_mid_batch_loses_nothing(submissions, local, tmp_path, processes):
    address = processes.scheduler()
    procs = {name: processes.worker(name) for name in ("w1", "w2")}
    processes.wait_for(address, 2)
    killed: list = []
    killer = threading.Thread(target=_kill_mid_job, args=(address, procs, killed))
    killer.start()
    lines: list[str] = []
    grade(
        submissions,
        tmp_path / "g",
        runner=connect(address, log=lines.append),
        settings=JobSettings(timeout=30),
        seed=SEED,
        log=lines.append,
    )
    killer.join()
    assert killed, "no worker was killed: the test did not test anything"
    progress = _graded_lines(lines)
    assert sorted(line.split()[1] for line in progress) == sorted(CASES), lines  # each once
    assert not any(killed[0] in line for line in progress)  # its job was graded again elsewhere
    _same_csvs(local, tmp_path / "g")


def _course_copy(folder: Path, change: bool) -> Path:
    """The course packages and the chapter's source, copied (and one comment changed) where a worker
    started with PYTHONPATH imports them instead of the installed ones."""
    for name in ("ekf_ref", "autograder", "ekf_course"):
        shutil.copytree(REPO / name, folder / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(REPO / "solutions" / CH, folder / "solutions" / CH)
    if change:
        path = folder / "autograder" / "checks" / "__init__.py"
        path.write_text(path.read_text(encoding="utf-8") + "\n# a different version\n", encoding="utf-8")
    return folder


@pytest.mark.slow
def test_a_worker_with_other_code_is_named_before_any_job(submissions, tmp_path, processes):
    address = processes.scheduler()
    other = _course_copy(tmp_path / "other", change=True)
    processes.worker("stale", env={"PYTHONPATH": str(other)})
    processes.wait_for(address, 1)
    with pytest.raises(GradeError) as err:
        grade(
            submissions,
            tmp_path / "g",
            runner=connect(address, log=lambda m: None),
            seed=SEED,
            log=lambda m: None,
        )
    message = str(err.value)
    assert message.startswith("worker tcp://127.0.0.1:") and "runs a different course" in message
    assert "autograder:" in message and "ekf_ref" not in message and "\n" not in message
    assert not (tmp_path / "g" / "submitted").exists()


@pytest.mark.slow
def test_a_worker_without_the_course_is_named(submissions, tmp_path, processes):
    address = processes.scheduler()
    blocker = tmp_path / "blocker"
    blocker.mkdir()
    # a site hook that makes `import autograder` fail in that worker, as where it was never installed
    (blocker / "sitecustomize.py").write_text(
        "import sys\n"
        "class _NoCourse:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('autograder', 'ekf_ref', 'ekf_course'):\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}')\n"
        "sys.meta_path.insert(0, _NoCourse())\n",
        encoding="utf-8",
    )
    processes.worker("bare", env={"PYTHONPATH": str(blocker)})
    processes.wait_for(address, 1)
    with pytest.raises(GradeError, match=r"^worker tcp://\S+ lacks the course package \(ModuleNotFoundError"):
        grade(
            submissions,
            tmp_path / "g",
            runner=connect(address, log=lambda m: None),
            seed=SEED,
            log=lambda m: None,
        )
