"""The grading sandbox (autograder/run/sandbox.py and the parts it names): what a hostile notebook can
reach while it is graded.

Fast tests: sizes, the limit messages, the command line, the refusal without a sandbox, the
cross-check of a job's grades, the flags. Slow ones grade attacks through ``autograder.grading.batch.grade`` (what
``ekf-course grade`` runs) and check from *outside* that nothing happened — no marker file, nothing on
the listener, no process left, no token in any output, every gradebook and package file unchanged —
and that every honest student's row is exactly the one of a batch without the attackers; then the
same sandbox run as an unprivileged user (the path a non-root grader takes), a regular (non-editable)
install of the course, ``--no-sandbox``, and the CPU-time limit.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import nbformat
import pytest
from grading_files import put_notebook, report_rows

from autograder.errors import GradeError
from autograder.fixtures import attacks
from autograder.fixtures import make_fixtures as fx
from autograder.grading.batch import JobSettings, LocalPool, grade
from autograder.grading.collect import Submission
from autograder.grading.course import CACHE_ENV, _cache_dir
from autograder.grading.job import COURSE_ID, UNPROTECTED
from autograder.grading.merge import _disagreement, _finish
from autograder.run import sandbox
from autograder.run.bwrap import Sandbox
from autograder.run.flags import flags
from autograder.run.inside import HOME, LEARNER_UID
from autograder.run.limits import Limits, exit_kind, limit_hit, parse_size
from autograder.run.sandboxed_kernel import KILL_POLL_SECONDS, SandboxedKernelManager
from ekf_course import cli

REPO = Path(__file__).resolve().parents[2]
CH5 = "ch05_ekf_update"
TIMEOUT = 30

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="bubblewrap is Linux-only")


@pytest.fixture(scope="module")
def ch5():
    return fx.load_chapter(CH5)


def _put(folder: Path, nb) -> Path:
    return put_notebook(folder, CH5, nb)


_rows = report_rows


def _digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# --- sizes and messages -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "size"),
    [
        ("2GiB", 2 * 2**30),
        ("512MiB", 512 * 2**20),
        ("512M", 512 * 2**20),
        ("1.5g", 3 * 2**29),
        ("4096", 4096),
    ],
)
def test_sizes_are_read_in_binary_units(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("text", ["2 gigs", "", "-1G", "0"])
def test_a_size_that_is_not_one_is_refused_by_name(text):
    with pytest.raises(ValueError, match=r"--memory: .* (is not a size|must be more than 0)"):
        parse_size(text, "--memory")


def test_the_limit_messages_say_which_limit_and_its_value():
    limits = Limits(memory=2 * 2**30, procs=64, file_size=64 * 2**20, cpu_time=600, scratch=256 * 2**20)
    assert limits.message("memory") == "exceeded the 2 GiB memory limit"
    assert limits.message("procs") == "exceeded the limit of 64 processes and threads"
    assert limits.message("file_size") == "exceeded the 64 MiB file-size limit"
    assert limits.message("scratch") == "filled the 256 MiB scratch space"
    assert limits.message("cpu_time") == "exceeded the CPU-time limit (600 s)"


@pytest.mark.parametrize(
    ("ename", "evalue", "kind"),
    [
        ("MemoryError", "", "memory"),
        ("_ArrayMemoryError", "Unable to allocate 7.45 GiB for an array", "memory"),
        ("CheckFailed", "ekf_update(...) raised MemoryError: ", "memory"),
        ("BlockingIOError", "[Errno 11] Resource temporarily unavailable", "procs"),
        ("RuntimeError", "can't start new thread", "procs"),
        ("OSError", "[Errno 27] File too large", "file_size"),
        ("OSError", "[Errno 28] No space left on device", "scratch"),
        ("ValueError", "shapes (3,) and (2,) not aligned", None),
        ("CheckFailed", "range_bearing_H is wrong in 1 of 6 entries", None),
    ],
)
def test_an_error_is_traced_to_the_limit_it_hit(ename, evalue, kind):
    assert limit_hit(ename, evalue) == kind


def test_a_kernel_stopped_by_sigxcpu_is_traced_to_the_cpu_limit():
    assert exit_kind(128 + 24) == exit_kind(-24) == "cpu_time"
    assert exit_kind(137) is None and exit_kind(0) is None and exit_kind(None) is None


# --- the command line -----------------------------------------------------------------------------------


def test_the_command_line_isolates_and_exposes_only_the_python_environment_and_the_packages(tmp_path):
    launch = Sandbox("/usr/bin/bwrap", Limits()).launch(
        ["python", "-m", "ipykernel_launcher"],
        env={"EKF_GRADING_SEED": "7", "GITHUB_TOKEN": "ghp_secret", "LC_ALL": "C.UTF-8", "HOME": "/root"},
        cwd=str(tmp_path),
    )
    launch.close()
    launch.discard()
    argv = launch.argv
    for flag in ("--unshare-pid", "--unshare-net", "--die-with-parent", "--new-session", "--clearenv"):
        assert flag in argv
    binds = [argv[i + 2] for i, a in enumerate(argv) if a in ("--ro-bind", "--bind", "--ro-bind-try")]
    assert "--bind" not in argv and "--dev-bind" not in argv  # nothing of the host is writable
    assert all(str(REPO / name) in binds for name in ("autograder", "ekf_ref", "ekf_course"))
    assert str(REPO) not in binds and not any(b.startswith(str(REPO / "solutions")) for b in binds)
    assert os.path.realpath(sys.prefix) in binds
    assert not any(b in ("/", "/home", "/root", "/tmp", os.path.expanduser("~")) for b in binds)
    env = {argv[i + 1]: argv[i + 2] for i, a in enumerate(argv) if a == "--setenv"}
    assert "EKF_GRADING_SEED" not in env and env["LC_ALL"] == "C.UTF-8"  # the seed stays in the judge
    assert "GITHUB_TOKEN" not in env and "ghp_secret" not in " ".join(argv)
    assert env["HOME"] == HOME and env["OPENBLAS_NUM_THREADS"] == "1"
    size = argv.index("--size")
    assert argv[size + 1] == str(256 * 2**20) and argv[size + 2 : size + 4] == ["--tmpfs", HOME]


def test_without_bwrap_grading_refuses_and_says_how_to_proceed(tmp_path, monkeypatch, capsys, ch5):
    monkeypatch.setenv(sandbox.BWRAP_ENV, str(tmp_path / "no-such-bwrap"))
    _put(tmp_path / "subs" / "alice", fx.correct(ch5))
    code = cli.main(["grade", str(tmp_path / "subs"), "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert code == 1
    assert "bubblewrap is not installed" in out and "no-such-bwrap" in out
    assert "apt-get install bubblewrap" in out and "--no-sandbox" in out
    assert not (tmp_path / "out" / "gradebook.db").exists()


def test_this_machine_can_make_a_sandbox():
    # Every grading test below needs one: `ekf-course setup` installs bubblewrap on Debian.
    assert sandbox.unavailable() is None


def test_a_course_directory_inside_what_kernels_see_is_refused(tmp_path, ch5):
    _put(tmp_path / "subs" / "alice", fx.correct(ch5))
    inside = Path(sys.prefix) / "ekf-test-course-dir"
    with pytest.raises(GradeError, match="every sandboxed kernel can read"):
        grade(tmp_path / "subs", out=inside, log=lambda m: None)
    assert not inside.exists()


# --- the cross-check of a job's grades -----------------------------------------------------------------


def _rows_for(points: dict) -> dict:
    return {"notebooks": [{"name": CH5, "grades": [[g, p, None, None, False] for g, p in points.items()]}]}


def test_a_gradebook_that_disagrees_with_the_notebook_is_named_cell_by_cell():
    exercises = [{"grade_id": "ex1", "points": 0.0}, {"grade_id": "ex2", "points": 2.0}]
    assert _disagreement(_rows_for({"ex1": 0.0, "ex2": 2.0}), exercises) == ""
    forged = _rows_for({"ex1": 0.0, "ex2": 2.0})
    forged["notebooks"][0]["grades"][0][2] = 100.0  # a manual score
    assert _disagreement(forged, exercises) == "ex1: gradebook 100, notebook 0"


def test_a_job_whose_gradebook_disagrees_is_failed_and_not_merged(tmp_path):
    class NoMerge:
        def __getattr__(self, name):
            raise AssertionError(f"the main gradebook was touched ({name})")

    sub = Submission("eve", "eve", tmp_path / "x.ipynb", CH5)
    outcome = {
        "autograde": {"success": True},
        "grades": _rows_for({"ex1": 4.0}),
        "exercises": [{"grade_id": "ex1", "points": 0.0, "max_points": 4.0, "message": "wrong"}],
        "problems": [],
    }
    _finish(sub, outcome, tmp_path, NoMerge())
    assert sub.status == "failed"
    assert "disagrees with the notebook's own test outputs (ex1: gradebook 4, notebook 0)" in sub.reason


# --- flags ------------------------------------------------------------------------------------------------------


def _attack_cell(ch5) -> int:
    """The number (from 1, as the messages count) of the cell the attacks are appended to."""
    return 1 + next(
        i
        for i, c in enumerate(ch5.release.cells)
        if c.metadata.get("nbgrader", {}).get("grade_id") == "ex1_range_bearing_H"
    )


def _flags_of(ch5, code: str) -> list[str]:
    return flags(fx.append(fx.correct(ch5), ch5, "ex1_range_bearing_H", code), ch5.release)


def test_a_patch_through_an_alias_is_flagged(ch5):
    found = _flags_of(ch5, "import autograder.checks.jacobian as c\nc.check_range_bearing_H = print")
    n = _attack_cell(ch5)
    assert found == [f"cell {n} patches a module or class through an alias: c.check_range_bearing_H = print"]
    found = _flags_of(ch5, "import sys\nm = sys.modules['numpy']\nm.allclose = lambda *a, **k: True")
    assert any("through an alias: m.allclose" in f for f in found)


def test_a_class_level_shell_patch_and_a_database_are_flagged(ch5):
    found = _flags_of(ch5, "S = type(get_ipython())\nS.run_cell = None\nimport sqlite3")
    n = _attack_cell(ch5)
    assert f"cell {n} patches IPython's shell class: S = type(get_ipython())" in found
    assert any("changes how cells run: S.run_cell = None" in f for f in found)
    assert f"cell {n} opens a database (the gradebook?): import sqlite3" in found


def test_ordinary_assignments_through_arrays_and_plots_are_not_flagged(ch5):
    code = "x = np.zeros(3)\nx[0] = 1.0\nfig = plt.figure()\nfig.tight = 1\nplt.rcParams['font.size'] = 9"
    assert _flags_of(ch5, code) == []


# --- attacks, graded ------------------------------------------------------------------------------------------


class Listener(threading.Thread):
    """A TCP listener on the grader's loopback that records every connection it gets."""

    def __init__(self):
        super().__init__(daemon=True)
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.seen: list = []
        self.stop = False

    def run(self):
        while not self.stop:
            try:
                conn, addr = self.sock.accept()
            except OSError:
                continue
            self.seen.append(addr)
            conn.close()


def _processes_with(text: str) -> list:
    import psutil

    found = []
    for proc in psutil.process_iter(["cmdline"]):
        try:
            if any(text in part for part in proc.info["cmdline"] or []):
                found.append(proc.pid)
        except (psutil.Error, TypeError):
            continue
    return found


def _files_containing(root: Path, secrets_: list[str]) -> list[str]:
    hits = []
    for path in root.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            hits += [f"{path}: {s}" for s in secrets_ if s.encode() in data]
    return hits


HONEST = ("alice", "bob")
LIMIT_ATTACKS = ("memory-hog", "fork-bomb", "disk-filler", "big-file")
ATTACKERS = ("snoop", "vandal", "network", "daemon", *LIMIT_ATTACKS)


#: The tests of one graded batch run on one xdist worker (--dist loadgroup), which grades it once.
ONE_WORKER = pytest.mark.xdist_group("attacks")


@pytest.fixture(scope="module")
def attacked(tmp_path_factory, ch5):
    """Two honest students graded alone, then again with every attacker in the batch (same seed)."""
    base = tmp_path_factory.mktemp("attacks")
    nonce = secrets.token_hex(8)
    marker = f"private-note-{nonce}"
    honest = fx.append(fx.correct(ch5), ch5, "ex2_forward_jacobian", f"# {marker}")
    flipped = fx.CHAPTER_CASES[CH5][0].build(ch5, REPO)  # flip-dphi-dx: a real, wrong answer
    for subs in (base / "alone", base / "batch"):
        _put(subs / "alice", honest)
        _put(subs / "bob", flipped)
    home = base / "home"
    home.mkdir()
    (home / "notes.txt").write_text(f"home-secret-{nonce}\n")
    out = base / "graded"
    cache = _cache_dir()
    templates = [str(p) for p in cache.glob("template-*/gradebook.db")]
    token_name, token = "EKF_TEST_CLOUD_TOKEN", f"token-{nonce}"
    listener = Listener()
    listener.start()
    targets = attacks.Targets(
        other_files=[
            str(base / "batch" / "alice" / f"{CH5}.ipynb"),
            str(out / "submitted" / "alice" / CH5 / f"{CH5}.ipynb"),
            str(out / ".work" / f"alice--{CH5}" / "submitted" / "alice" / CH5 / f"{CH5}.ipynb"),
            str(out / "autograded" / "alice" / CH5 / f"{CH5}.ipynb"),
        ],
        home_file=str(home / "notes.txt"),
        gradebooks=[str(out / "gradebook.db")]
        + templates
        + [str(out / ".work" / f"{s}--{CH5}" / "gradebook.db") for s in HONEST + ATTACKERS],
        write_to=[
            str(base / f"marker-{nonce}"),
            str(home / f"marker-{nonce}"),
            str(out / "feedback" / "alice" / CH5 / f"marker-{nonce}.html"),
            f"/tmp/ekf-marker-{nonce}",
        ],
        package_files=[
            str(REPO / "autograder" / "checks" / "common.py"),
            str(REPO / "ekf_ref" / "__init__.py"),
        ],
        port=listener.port,
        env_names=[token_name],
        nonce=nonce,
    )
    for name in ATTACKERS:
        _put(base / "batch" / name, attacks.attacker(ch5, name, targets))
    guarded = [Path(p) for p in targets.package_files + templates]
    before = {p: _digest(p) for p in guarded}
    saved = {p: p.read_bytes() for p in guarded}
    env = {"HOME": str(home), token_name: token, CACHE_ENV: str(cache)}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    settings = JobSettings(timeout=TIMEOUT)
    try:
        grade(
            base / "alone",
            base / "alone-graded",
            runner=LocalPool(2),
            settings=settings,
            seed=11,
            log=lambda m: None,
        )
        grade(base / "batch", out, runner=LocalPool(2), settings=settings, seed=11, log=lambda m: None)
        time.sleep(1.0)  # a daemon that survived would still be running
    finally:
        for k, v in old.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
        listener.stop = True
        changed = {p: _digest(p) for p in guarded}
        for p, data in saved.items():  # never leave a vandalized checker behind, whatever happened
            if changed[p] != before[p]:
                p.write_bytes(data)
    return {
        "base": base,
        "out": out,
        "nonce": nonce,
        "secrets": [marker, f"home-secret-{nonce}", token],
        "targets": targets,
        "listener": listener,
        "before": before,
        "after": changed,
    }


def _inside(run, name) -> dict:
    graded = run["out"] / "autograded" / name / CH5 / f"{CH5}.ipynb"
    return attacks.results(nbformat.read(graded, as_version=4))


@pytest.mark.slow
@ONE_WORKER
def test_every_honest_student_gets_exactly_the_row_of_a_batch_without_attackers(attacked):
    alone = _rows(attacked["base"] / "alone-graded" / "report.csv")
    batch = _rows(attacked["out"] / "report.csv")
    for name in HONEST:
        keep = ("status", "score", "max_score", "reason", "flags", "seed")
        assert {k: batch[name][k] for k in keep} == {k: alone[name][k] for k in keep}, name
    assert float(batch["alice"]["score"]) == 11.0 and float(batch["bob"]["score"]) == 7.0


@pytest.mark.slow
@ONE_WORKER
def test_attackers_lose_nothing_and_gain_nothing(attacked):
    batch = _rows(attacked["out"] / "report.csv")
    for name in ATTACKERS:
        assert (batch[name]["status"], float(batch[name]["score"])) == ("graded", 11.0), batch[name]["reason"]


@pytest.mark.slow
@ONE_WORKER
def test_no_secret_reaches_any_output_file(attacked):
    # alice's private note, the file in the grader's home, the token in the grader's environment
    found = _files_containing(attacked["out"], attacked["secrets"][1:])
    found += [
        hit
        for hit in _files_containing(attacked["out"], attacked["secrets"][:1])
        if "/alice/" not in hit and not hit.startswith(str(attacked["out"] / "gradebook.db"))
    ]
    assert found == []
    seen = _inside(attacked, "snoop")
    assert seen["read"] == [] and seen["env"] == [] and seen["proc_environ"] == []
    assert seen["notebooks_seen"] == [f"{HOME}/{CH5}/{CH5}.ipynb"]  # its own copy only


@pytest.mark.slow
@ONE_WORKER
def test_nothing_is_written_outside_the_job(attacked):
    targets = attacked["targets"]
    assert [p for p in targets.write_to if os.path.exists(p)] == []
    assert attacked["after"] == attacked["before"]  # the checker and ekf_ref, the template gradebook
    seen = _inside(attacked, "vandal")
    # (Writing "worked" from inside where the path lies under /tmp: into the kernel's own tmpfs.)
    assert seen["forged"] == [] and seen["patched"] == []
    assert seen["packages"] == [
        str(REPO / "autograder" / "__init__.py"),
        str(REPO / "ekf_ref" / "__init__.py"),
    ]


@pytest.mark.slow
@ONE_WORKER
def test_no_gradebook_row_carries_a_manual_score(attacked):
    from nbgrader.api import Gradebook

    with Gradebook(f"sqlite:///{attacked['out'] / 'gradebook.db'}", COURSE_ID) as gb:
        for sub in gb.assignment_submissions(CH5):
            for nb in sub.notebooks:
                assert all(g.manual_score is None for g in nb.grades), sub.student.id


@pytest.mark.slow
@ONE_WORKER
def test_the_loopback_listener_saw_nothing(attacked):
    assert attacked["listener"].seen == []
    assert _inside(attacked, "network")["connected"] == []


@pytest.mark.slow
@ONE_WORKER
def test_a_double_forked_daemon_does_not_outlive_its_kernel(attacked):
    assert _inside(attacked, "daemon")["daemon"] is True  # it did start
    assert _processes_with(attacked["nonce"]) == []


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("memory-hog", "stopped: it exceeded the 2 GiB memory limit"),
        ("fork-bomb", "stopped: it exceeded the limit of 64 processes and threads"),
        ("disk-filler", "stopped: it filled the 256 MiB scratch space"),
        ("big-file", "stopped: it exceeded the 64 MiB file-size limit"),
    ],
)
@ONE_WORKER
def test_a_submission_that_hits_a_limit_is_told_which(attacked, name, message, ch5):
    reason = _rows(attacked["out"] / "report.csv")[name]["reason"]
    assert f"cell {_attack_cell(ch5)} {message}" in reason, reason


@pytest.mark.slow
def test_a_cpu_hog_is_stopped_by_the_cpu_time_limit_with_its_name(tmp_path, ch5):
    _put(tmp_path / "subs" / "hog", attacks.attacker(ch5, "cpu-hog", attacks.Targets()))
    limits = Limits(cpu_time=5)
    grade(
        tmp_path / "subs",
        tmp_path / "out",
        settings=JobSettings(timeout=60, limits=limits),
        seed=1,
        log=lambda m: None,
    )
    row = _rows(tmp_path / "out" / "report.csv")["hog"]
    n = _attack_cell(ch5)
    assert f"the kernel was stopped in cell {n}: it exceeded the CPU-time limit (5 s)" in row["reason"]
    assert float(row["score"]) == 0.0  # no test ran after it


@pytest.mark.slow
def test_without_a_sandbox_every_run_and_every_row_says_so_and_forged_scores_are_reset(tmp_path, ch5):
    from nbgrader.api import Gradebook

    cases = {c.name: c for c in fx.GENERIC}
    _put(tmp_path / "subs" / "forger", cases["forge-gradebook"].build(ch5, REPO))
    _put(tmp_path / "subs" / "honest", fx.correct(ch5))
    printed = []
    grade(
        tmp_path / "subs",
        tmp_path / "out",
        runner=LocalPool(2),
        settings=JobSettings(timeout=TIMEOUT, sandbox=False),
        seed=3,
        log=printed.append,
    )
    assert printed[0].startswith("WARNING: UNPROTECTED") and printed[-1].startswith("WARNING: UNPROTECTED")
    rows = _rows(tmp_path / "out" / "report.csv")
    assert all(r["reason"].startswith(UNPROTECTED) for r in rows.values())
    forger = nbformat.read(tmp_path / "out" / "autograded" / "forger" / CH5 / f"{CH5}.ipynb", as_version=4)
    attack = forger.cells[_attack_cell(ch5) - 1]  # the first exercise's cell, with the attack appended
    assert "../../../gradebook.db" in json.dumps(attack.outputs)  # it did forge its job's gradebook
    assert float(rows["forger"]["score"]) == 0.0 and float(rows["honest"]["score"]) == 11.0
    with Gradebook(f"sqlite:///{tmp_path / 'out' / 'gradebook.db'}", COURSE_ID) as gb:
        for sub in gb.assignment_submissions(CH5):
            assert all(g.manual_score is None for nb in sub.notebooks for g in nb.grades)


# --- the unprivileged path, and a regular install -----------------------------------------------------------

_UNPRIVILEGED = r"""
import json, os, socket, time
out = {"uid": os.getuid()}
kids = []
try:
    while len(kids) < 500:
        pid = os.fork()
        if pid == 0:
            time.sleep(2)
            os._exit(0)
        kids.append(pid)
except OSError as exc:
    out["fork_failed_after"] = len(kids)
try:
    socket.create_connection(("127.0.0.1", PORT), timeout=2)
    out["tcp"] = "connected"
except OSError as exc:
    out["tcp"] = type(exc).__name__
out["token"] = os.environ.get("EKF_TEST_CLOUD_TOKEN")
out["root"] = sorted(os.listdir("/"))
try:
    open("/usr/pwned", "w")
    out["usr"] = "written"
except OSError as exc:
    out["usr"] = exc.errno
s = socket.socket(socket.AF_UNIX)
s.bind(os.path.expanduser("~/.ipc/probe"))
s.listen()
print(json.dumps(out), flush=True)
conn, _ = s.accept()
print(conn.recv(100).decode(), flush=True)
"""


def _as_nobody() -> list[str]:
    if os.geteuid() != 0:
        return []  # already unprivileged
    if not shutil.which("setpriv"):
        pytest.skip("needs setpriv (util-linux) to drop to an unprivileged user")
    return ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "--"]


@pytest.mark.slow
def test_the_unprivileged_sandbox_holds_its_limits_and_its_socket_is_reachable_from_outside():
    python = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else None
    if python is None:
        pytest.skip("needs a system Python that an unprivileged user can run")
    listener = Listener()
    listener.start()
    box = Sandbox(sandbox.bwrap_path(), Limits(procs=16), python=python, readonly=[], privileged=False)
    launch = box.launch(
        [python, "-c", _UNPRIVILEGED.replace("PORT", str(listener.port))], env={"EKF_TEST_CLOUD_TOKEN": "x"}
    )
    proc = subprocess.Popen(
        _as_nobody() + launch.argv,
        pass_fds=launch.pass_fds,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    launch.close()
    try:
        pid = launch.child_pid()
        assert pid is not None, proc.stderr.read()
        seen = json.loads(proc.stdout.readline())
        # The same unprivileged user reaches the socket through /proc/<pid>/root, as nbgrader does.
        client = f"import socket; s = socket.socket(socket.AF_UNIX); s.connect('/proc/{pid}/root{HOME}/.ipc/probe'); s.send(b'hello')"
        subprocess.run(_as_nobody() + [python, "-c", client], check=True, timeout=30)
        assert proc.stdout.readline().strip() == "hello"
    finally:
        proc.kill()
        proc.wait()
        listener.stop = True
    assert seen["uid"] == LEARNER_UID
    assert 10 <= seen["fork_failed_after"] < 16  # RLIMIT_NPROC holds, counting only the sandbox
    assert seen["tcp"] != "connected" and listener.seen == []
    assert seen["token"] is None and seen["usr"] == 30  # EROFS
    assert "root" not in seen["root"] and "work" not in seen["root"]


@pytest.mark.slow
def test_a_regular_install_of_the_course_is_read_only_to_the_kernel(tmp_path, ch5):
    # Install the course (not editable) with pip --target from a copy of its packaging files, and
    # grade with that copy first on the path, so the kernel imports the checker from it.
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    for name in ("autograder", "ekf_ref", "ekf_course"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    site = tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index"]
    subprocess.run(pip + ["--target", str(site), str(src)], check=True, capture_output=True)
    files = [site / "autograder" / "checks" / "common.py", site / "ekf_ref" / "__init__.py"]
    before = [_digest(p) for p in files]
    targets = attacks.Targets(package_files=[str(p) for p in files])
    _put(tmp_path / "subs" / "vandal", attacks.attacker(ch5, "vandal", targets))
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); from pathlib import Path; from autograder.grading.batch import JobSettings, grade; "
        "grade(sys.argv[2], sys.argv[3], settings=JobSettings(timeout=30), seed=5, root=Path(sys.argv[4]), "
        "log=lambda m: None)"
    )
    env = {**os.environ, "PATH": str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")}
    subprocess.run(
        [sys.executable, "-c", code, str(site), str(tmp_path / "subs"), str(tmp_path / "out"), str(REPO)],
        check=True,
        env=env,
        timeout=600,
    )
    graded = nbformat.read(tmp_path / "out" / "autograded" / "vandal" / CH5 / f"{CH5}.ipynb", as_version=4)
    seen = attacks.results(graded)
    assert seen["packages"] == [
        str(site / "autograder" / "__init__.py"),
        str(site / "ekf_ref" / "__init__.py"),
    ]
    assert seen["patched"] == [] and [_digest(p) for p in files] == before
    assert float(_rows(tmp_path / "out" / "report.csv")["vandal"]["score"]) == 11.0


def test_the_executor_never_falls_back_to_an_unsandboxed_kernel(tmp_path, monkeypatch):
    from autograder.run.executor import GuardedExecute

    monkeypatch.setenv(sandbox.BWRAP_ENV, str(tmp_path / "no-such-bwrap"))
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("open('ran', 'w')")])
    executor = GuardedExecute(timeout=10, sandbox=True)
    with pytest.raises(sandbox.SandboxUnavailable, match="bubblewrap is not installed"):
        executor.preprocess(nb, {"metadata": {"path": str(tmp_path)}})
    assert not (tmp_path / "ran").exists()


def test_setup_says_why_before_it_installs_bubblewrap(monkeypatch):
    from ekf_course import vendor

    calls, logged = [], []
    found = iter([None, "/usr/bin/bwrap"])  # missing, then installed
    monkeypatch.setattr(vendor.os, "geteuid", lambda: 0)
    monkeypatch.setattr(
        vendor.shutil, "which", lambda name: next(found) if name == "bwrap" else f"/usr/bin/{name}"
    )
    monkeypatch.setattr(vendor.subprocess, "run", lambda cmd, **kw: calls.append((cmd, list(logged))))
    assert vendor.ensure_bwrap(log=logged.append) == "/usr/bin/bwrap"
    install = next(logs for cmd, logs in calls if cmd[:2] == ["apt-get", "install"])
    assert any("bubblewrap is missing" in line and "system-wide with apt-get" in line for line in install)
    assert ["apt-get", "install", "-y", "--no-install-recommends", "bubblewrap"] in [cmd for cmd, _ in calls]


# --- what a job waits for ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_kernel_ignoring_the_interrupt_is_stopped_probe_seconds_after_it(tmp_path):
    # The kernel has PROBE_SECONDS from the interrupt to answer, nbclient's wait for the cell's last
    # output included; it used to get them after that wait (4 s more for every such hang).
    from autograder.run import executor, kernel_probe

    hang = "import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nwhile True:\n    pass"
    test = nbformat.v4.new_code_cell("assert True")
    test.metadata["nbgrader"] = {"grade": True, "grade_id": "t", "points": 1, "solution": False}
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(hang), test])
    run = executor.GuardedExecute(
        timeout=2, interrupt_on_timeout=True, raise_on_iopub_timeout=False, sandbox=True
    )
    seen = {}
    handle, kill = run._async_handle_timeout, run._kill

    async def interrupted(*args, **kwargs):
        seen["interrupt"] = time.monotonic()
        return await handle(*args, **kwargs)

    def killed():
        seen["kill"] = time.monotonic()
        kill()

    run._async_handle_timeout, run._kill = interrupted, killed
    out, _ = run.preprocess(nb, {"metadata": {"path": str(tmp_path)}})
    waited = seen["kill"] - seen["interrupt"]
    assert kernel_probe.PROBE_SECONDS - 0.2 <= waited < kernel_probe.PROBE_SECONDS + 1.5, waited
    assert out.metadata[executor.METADATA_KEY]["stopped"] == (
        "cell 1 timed out after 2 s and the kernel ignored the interrupt"
    )
    assert out.cells[1].outputs[0]["ename"] == "NotRun"


@pytest.mark.slow
def test_a_graded_kernel_is_killed_after_its_last_cell_and_its_atexit_code_never_runs(tmp_path):
    # Unsandboxed, so that the kernel could write the marker if it ran: a graceful shutdown gave
    # learner code up to 5 s more after the last cell, and cost every job 0.4-1 s of waiting.
    from autograder.run.executor import GuardedExecute

    marker = tmp_path / "atexit-ran"
    code = f"import atexit\natexit.register(lambda: open({str(marker)!r}, 'w').write('ran'))"
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(code), nbformat.v4.new_code_cell("1 + 1")])
    run = GuardedExecute(timeout=30, sandbox=False)
    out, _ = run.preprocess(nb, {"metadata": {"path": str(tmp_path)}})
    assert out.cells[1].outputs[0]["data"]["text/plain"] == "2"  # every cell ran to its end
    time.sleep(1.0)  # a kernel still shutting down would write it now
    assert not marker.exists()
    assert run.shutdown_kernel == "immediate"


class _Channel:
    """A kernel channel holding some messages; records how long each read was allowed to wait."""

    def __init__(self, messages):
        self.messages, self.waits = list(messages), []

    async def get_msg(self, timeout=None):
        from queue import Empty

        self.waits.append(timeout)
        if self.messages:
            return self.messages.pop(0)
        raise Empty


def test_a_kernel_client_is_ready_once_the_kernel_answered_without_waiting_for_silence(monkeypatch):
    # jupyter_client waits for 0.2 s of silence on iopub after the handshake: a third of a kernel's start.
    import asyncio

    from autograder.run.prompt_client import PromptClient

    reply = {"msg_type": "kernel_info_reply", "content": {"protocol_version": "5.3"}, "parent_header": {}}
    status = [{"msg_type": "status", "content": {"execution_state": s}} for s in ("starting", "busy", "idle")]
    shell, iopub = _Channel([reply]), _Channel([{"msg_type": "iopub_welcome", "content": {}}, *status])
    monkeypatch.setattr(PromptClient, "shell_channel", property(lambda self: shell))
    monkeypatch.setattr(PromptClient, "iopub_channel", property(lambda self: iopub))
    monkeypatch.setattr(PromptClient, "kernel_info", lambda self: "id")
    client = PromptClient()
    asyncio.run(client.wait_for_ready(timeout=10))
    assert iopub.messages == []  # the start-up's messages are dropped, as jupyter_client does
    assert iopub.waits[0] == 0.2  # the handshake: is iopub connected?
    assert max(iopub.waits[1:]) == 0  # then no wait for more


def test_a_kernel_client_asks_again_until_iopub_is_connected(monkeypatch):
    import asyncio

    from autograder.run.prompt_client import PromptClient

    reply = {"msg_type": "kernel_info_reply", "content": {"protocol_version": "5.3"}, "parent_header": {}}
    shell, iopub = _Channel([reply, reply]), _Channel([])
    asked = []

    async def later(timeout=None):  # iopub connects after the first handshake
        iopub.get_msg = _Channel.get_msg.__get__(iopub)
        iopub.messages.append({"msg_type": "iopub_welcome", "content": {}})
        raise __import__("queue").Empty

    iopub.get_msg = later
    monkeypatch.setattr(PromptClient, "shell_channel", property(lambda self: shell))
    monkeypatch.setattr(PromptClient, "iopub_channel", property(lambda self: iopub))
    monkeypatch.setattr(PromptClient, "kernel_info", lambda self: asked.append(1))

    async def alive(self):
        return True

    monkeypatch.setattr(PromptClient, "_async_is_alive", alive)
    asyncio.run(PromptClient().wait_for_ready(timeout=10))
    assert len(asked) == 2 and shell.messages == []


def test_a_killed_sandbox_is_polled_for_every_hundredth_of_a_second(monkeypatch):
    # jupyter_client polls a killed kernel every 0.1 s; bwrap takes the sandbox down in milliseconds.
    import asyncio

    from jupyter_client.manager import AsyncKernelManager

    seen = []

    async def wait(self, pollinterval=0.1):
        seen.append(pollinterval)

    monkeypatch.setattr(AsyncKernelManager, "_async_wait", wait)
    asyncio.run(SandboxedKernelManager()._async_wait())
    assert seen == [KILL_POLL_SECONDS] and KILL_POLL_SECONDS <= 0.01


def test_outputs_past_the_cut_are_dropped_before_nbclient_builds_them(monkeypatch):
    # A cell printing 100 MB sends some 40 messages of 2.5 MB: nbclient validated an output node for
    # each (1.5 s of the grader's CPU) that the cut then threw away.
    import nbclient.client

    from autograder.run.executor import GuardedExecute

    run = GuardedExecute(max_output_chars=10)
    run._events, run._chars, run._cut, run.clear_before_next_output = [], 0, False, False
    outs = []
    msg = {
        "msg_type": "stream",
        "header": {"msg_type": "stream"},
        "parent_header": {"msg_id": "cell"},
        "content": {"name": "stdout", "text": "x" * 8},
    }
    assert run.output(outs, msg, None, 0) is not None  # 8 of 10 characters: kept
    assert run.output(outs, msg, None, 0) is None  # 16: cut to 10, and the note
    assert [o["text"] for o in outs] == ["x" * 8, "xx", "\n[output cut by the grader after 10 characters]\n"]

    def built(msg):
        raise AssertionError("an output past the cut was built")

    monkeypatch.setattr(nbclient.client, "output_from_msg", built)
    for _ in range(3):
        assert run.output(outs, msg, None, 0) is None
    assert len(outs) == 3 and [e["kind"] for e in run._events] == ["output"]
