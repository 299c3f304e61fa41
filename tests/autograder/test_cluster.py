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


def _worker_state():
    """A function to run on a worker after a batch: whether it imported nbgrader, whether the warm-up
    file it gave its forkserver is still there, whether it has a forkserver, whether its profiler
    runs again. Built here, inside a function, so that Dask sends it by value: a worker cannot
    import this test module (``tests`` is not on its path when pytest runs as ``.venv/bin/pytest``)."""

    def state(dask_worker) -> dict:
        import os
        import sys
        from multiprocessing import forkserver

        from autograder.grading.cluster import WARM_UP_ENV

        warm = os.environ.get(WARM_UP_ENV)
        return {
            "nbgrader": "nbgrader" in sys.modules,
            "warm-up file": bool(warm) and os.path.exists(warm),
            "forkserver": forkserver._forkserver._forkserver_pid is not None,
            "profiler": dask_worker.periodic_callbacks["profile"].is_running(),
        }

    return state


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


def test_a_workers_checks_never_import_nbgrader():
    """Only the forkserver imports the grading code: the worker process answers the probe (versions,
    fingerprint) and checks each job's chapter without it."""
    code = (
        "import sys\n"
        "from autograder.grading import cluster\n"
        f"facts = cluster.worker_facts([{CH!r}], False, None)\n"
        f"assert cluster._mismatch({CH!r}, cluster.fingerprint([{CH!r}])) == ''\n"
        "print(facts['versions']['nbgrader'], 'nbgrader' in sys.modules, 'nbconvert' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    from importlib.metadata import version

    assert out.split() == [version("nbgrader"), "False", "False"]


def test_a_job_checks_its_own_chapter_of_a_many_chapter_batch(monkeypatch):
    from autograder.grading import cluster

    monkeypatch.setattr(cluster, "_CHECKED", {})
    expected = cluster.fingerprint([CH, "ch05_ekf_update"], REPO)
    assert cluster._mismatch(CH, expected) == ""
    stale = {**expected, f"solutions/{CH}": "0" * 16}
    assert cluster._mismatch(CH, stale).startswith(f"solutions/{CH}: {expected[f'solutions/{CH}']} there")
    assert cluster._mismatch("ch05_ekf_update", stale) == ""  # not that job's chapter


@pytest.mark.slow
def test_the_forkserver_preload_warms_up_and_runs_the_main_script_once(tmp_path):
    """What :mod:`autograder.grading.cluster_preload` does in a worker's forkserver, in a fresh
    interpreter: it grades the chapter's source once without a kernel (the feedback page's templates
    are compiled for the jobs), runs the worker's main script once, and a job forked from it then
    finds that script run (multiprocessing does not run it again)."""
    from autograder.grading import cluster
    from autograder.grading.course import _template

    template = _template(REPO, [CH], log=lambda m: None)
    source = REPO / "solutions" / CH
    course = {
        "assignment": CH,
        "gradebook": (template / "gradebook.db").read_bytes(),
        "source": {str(p.relative_to(source)): p.read_bytes() for p in source.rglob("*") if p.is_file()},
    }
    warm = cluster._warm_up_file(course)
    assert oct(os.stat(warm).st_mode & 0o777) == "0o600"
    main = tmp_path / "worker_main.py"
    ran = tmp_path / "ran"
    main.write_text(f"open({str(ran)!r}, 'a').write(__name__ + '\\n')\n", encoding="utf-8")
    code = (
        "import os\n"
        "from multiprocessing import spawn\n"
        "import autograder.grading.cluster_preload\n"
        "from autograder.run import executor, pipeline\n"
        f"runs = lambda: open({str(ran)!r}).read().count('__mp_main__')\n"
        "before = runs()\n"
        "spawn.prepare({'init_main_from_path': os.environ['EKF_FORKSERVER_MAIN']})  # what a job does\n"
        "print(bool(pipeline.FeedbackExporter._code.code), 'GuardedExecute' in vars(executor), before, runs())"
    )
    env = {**os.environ, cluster.WARM_UP_ENV: warm, cluster.MAIN_ENV: str(main)}
    env.pop(cluster.LIMITS_ENV, None)  # no trial sandbox: not what this tests
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    env["TMPDIR"] = str(scratch)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300
        )
    finally:
        gone = not os.path.exists(warm)
        Path(warm).unlink(missing_ok=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert gone  # the preload removed the chapter's file once it had read it
    # warmed up (the feedback page's templates, the executor); the main script run in the preload,
    # and not again when a job is prepared
    assert proc.stdout.split() == ["True", "True", "1", "1"]
    assert list(scratch.iterdir()) == []  # the warm-up's course folder is removed


class _Callback:
    def __init__(self, running: bool):
        self.running, self.calls = running, []

    def is_running(self) -> bool:
        return self.running

    def stop(self) -> None:
        self.running = False
        self.calls.append("stop")

    def start(self) -> None:
        self.running = True
        self.calls.append("start")


class _Worker:
    """What :func:`cluster._unprofiled` uses of a Dask worker: its periodic callbacks and its loop."""

    def __init__(self, profile):
        self.periodic_callbacks = {"profile": profile} if profile else {}
        self.loop = self
        self.queued: list = []

    def add_callback(self, callback) -> None:  # the loop runs it later, in its own thread
        self.queued.append(callback)

    def run_loop(self) -> None:
        while self.queued:
            self.queued.pop(0)()


def test_grading_tasks_pause_the_workers_profiler_until_the_last_one_ends():
    from autograder.grading import cluster

    profile = _Callback(running=True)
    worker = _Worker(profile)
    with cluster._unprofiled(worker):
        worker.run_loop()
        assert not profile.running
        with cluster._unprofiled(worker):  # a second task on a two-thread worker
            worker.run_loop()
        worker.run_loop()
        assert not profile.running  # the first task still runs
    worker.run_loop()
    assert profile.running and profile.calls == ["stop", "start"]

    off = _Callback(running=False)  # a worker whose profiler the operator turned off stays off
    worker = _Worker(off)
    with cluster._unprofiled(worker):
        pass
    worker.run_loop()
    assert not off.running and off.calls == []
    with cluster._unprofiled(_Worker(None)):  # profiling disabled in the config: no callback at all
        pass


def test_a_missing_or_broken_warm_up_file_is_only_a_lost_speed_up(tmp_path):
    from autograder.grading import cluster_preload

    assert cluster_preload._read_warm_up(str(tmp_path / "gone.json")) is None  # a restarted forkserver
    assert cluster_preload._warm_up(None) is False
    broken = tmp_path / "broken.json"
    broken.write_text("{}", encoding="utf-8")
    assert cluster_preload._read_warm_up(str(broken)) is None
    assert not broken.exists()  # removed all the same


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
        with distributed.Client(cluster.scheduler_address, timeout=30) as client:
            facts = client.run(_worker_state())
    _same_csvs(local, tmp_path / "g")
    assert len(facts) == 2
    for state in facts.values():  # the forkserver has the grading code; the worker process does not
        assert state == {"nbgrader": False, "warm-up file": False, "forkserver": True, "profiler": True}, (
            facts
        )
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
