"""The course on JupyterHub on one machine: what ``deploy/jupyterhub/`` and ``ekf-course hub`` share.

- :class:`Settings`: the hub's settings, read from ``EKF_HUB_*`` variables (``ekf-course hub`` sets
  them; ``deploy/jupyterhub/jupyterhub_config.py`` reads them), checked before the hub starts;
- :meth:`Settings.pre_spawn`: run by JupyterHub (as root) before a user's JupyterLab starts: the
  exchange made as nbgrader documents, the instructor's course directory made from ``solutions/``
  outside the clone, and the user's environment (this clone's Python first on PATH, the role's
  Jupyter configuration ``deploy/jupyterhub/{instructor,student}/`` on ``JUPYTER_CONFIG_PATH``);
- :func:`nbgrader_settings`: the nbgrader configuration of a role, called by those folders'
  ``nbgrader_config.py``;
- :func:`run`: ``ekf-course hub``, JupyterHub on loopback in the foreground until Ctrl-C.

Students get the course package from the single-user environment (the hub spawns every user's
JupyterLab with this clone's ``.venv``, where ``pip install -e .`` installed it) and the notebooks
from nbgrader's exchange alone (Assignments tab → Fetch); nbgitpuller is not needed.
"""

from __future__ import annotations

import os
import pwd
import secrets
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from autograder.course_files import REPO, SOURCE, chapters

DEPLOY = REPO / "deploy" / "jupyterhub"
CONFIG = DEPLOY / "jupyterhub_config.py"
COURSE_ID = "ekf-lesson7"
#: nbgrader's documented default place for the exchange.
DEFAULT_EXCHANGE = "/srv/nbgrader/exchange"
#: The instructor's course directory, relative to their home (outside the clone).
DEFAULT_COURSE = "ekf-course"
#: The exchange's mode, as nbgrader documents it (``mkdir``, then ``chmod ugo+rw``).
EXCHANGE_MODE = 0o777
PROXY = DEPLOY / "node_modules" / ".bin" / "configurable-http-proxy"
PROXY_HINT = "run `ekf-course setup` first (it installs configurable-http-proxy with npm)"


class HubError(RuntimeError):
    """The hub cannot start; the message says why."""


def proxy_command() -> Path:
    """configurable-http-proxy as ``ekf-course setup`` installed it (npm, like the book's assets)."""
    if not PROXY.is_file():
        raise HubError(f"configurable-http-proxy is not installed ({PROXY}): {PROXY_HINT}")
    return PROXY


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.replace(" ", ",").split(",") if n.strip()]


@dataclass
class Settings:
    instructor: str
    students: list[str]
    password: str
    exchange: Path
    state_dir: Path
    ip: str = "127.0.0.1"
    port: int = 8000
    hub_port: int = 8081  # the hub behind the proxy (loopback)
    api_port: int = 8001  # the proxy's REST API (loopback)
    course_dir: Path | None = None  # default: ~instructor/ekf-course
    #: The Python of the users' servers (the single-user environment, where the course package is
    #: installed); default: this one. Every user must be able to run it (:meth:`check_users_can_run`).
    python: Path = Path(sys.executable)

    @classmethod
    def from_environment(cls, env=os.environ) -> Settings:
        return cls(
            instructor=env.get("EKF_HUB_INSTRUCTOR", "").strip(),
            students=_names(env.get("EKF_HUB_STUDENTS", "")),
            password=env.get("EKF_HUB_PASSWORD", ""),
            exchange=Path(env.get("EKF_HUB_EXCHANGE") or DEFAULT_EXCHANGE),
            state_dir=Path(env.get("EKF_HUB_STATE") or Path.home() / ".local/state/ekf-course-hub"),
            ip=env.get("EKF_HUB_IP") or "127.0.0.1",
            port=int(env.get("EKF_HUB_PORT") or 8000),
            hub_port=int(env.get("EKF_HUB_INTERNAL_PORT") or 8081),
            api_port=int(env.get("EKF_HUB_API_PORT") or 8001),
            course_dir=Path(env["EKF_HUB_COURSE_DIR"]) if env.get("EKF_HUB_COURSE_DIR") else None,
            python=Path(env.get("EKF_HUB_PYTHON") or sys.executable),
        )

    def environment(self) -> dict[str, str]:
        """The variables :meth:`from_environment` reads back."""
        env = {
            "EKF_HUB_INSTRUCTOR": self.instructor,
            "EKF_HUB_STUDENTS": ",".join(self.students),
            "EKF_HUB_PASSWORD": self.password,
            "EKF_HUB_EXCHANGE": str(self.exchange),
            "EKF_HUB_STATE": str(self.state_dir),
            "EKF_HUB_IP": self.ip,
            "EKF_HUB_PORT": str(self.port),
            "EKF_HUB_INTERNAL_PORT": str(self.hub_port),
            "EKF_HUB_API_PORT": str(self.api_port),
            "EKF_HUB_PYTHON": str(self.python),
        }
        if self.course_dir is not None:
            env["EKF_HUB_COURSE_DIR"] = str(self.course_dir)
        return env

    @property
    def users(self) -> list[str]:
        return [self.instructor, *self.students]

    def course(self) -> Path:
        """The instructor's nbgrader course directory."""
        if self.course_dir is not None:
            return self.course_dir
        return Path(pwd.getpwnam(self.instructor).pw_dir) / DEFAULT_COURSE

    def check(self) -> None:
        """Raise :class:`HubError` saying what is wrong, before anything starts."""
        if not self.instructor:
            raise HubError("no instructor: set EKF_HUB_INSTRUCTOR (ekf-course hub --instructor NAME)")
        if not self.students:
            raise HubError("no students: set EKF_HUB_STUDENTS (ekf-course hub --students a,b)")
        if len(self.password) < 8:
            raise HubError("the shared password (EKF_HUB_PASSWORD) must have 8 characters or more")
        missing = []
        for name in self.users:
            try:
                pwd.getpwnam(name)
            except KeyError:
                missing.append(name)
        if missing:
            raise HubError(
                f"no Linux account for {', '.join(missing)}: every hub user is a real account "
                "(sudo useradd -m NAME, or ekf-course hub --create-users)"
            )
        if os.geteuid() != 0:
            raise HubError(
                "JupyterHub's LocalProcessSpawner starts each user's server as that user: run it as root"
            )
        if self.course().resolve().is_relative_to(REPO):
            raise HubError(f"the course directory {self.course()} must be outside the clone {REPO}")
        proxy_command()
        self.check_users_can_run()

    def check_users_can_run(self) -> None:
        """Every user can start this environment's Python and import the course package, as the
        spawner will run it (as them, with this process's PYTHONPATH): else :class:`HubError`.

        A venv made by root often cannot: its interpreter may be a link into ``/root`` (pyenv), and
        the hub would then answer each login with a 500 ("Permission denied ... jupyterhub-singleuser")."""
        env = {k: v for k, v in os.environ.items() if k in ("PYTHONPATH", "LANG", "LC_ALL")}
        env["PATH"] = self.path()
        runuser = shutil.which("runuser")
        if runuser is None:
            raise HubError(
                "runuser (util-linux) is not installed: the hub checks each user's environment with it"
            )
        for name in self.users:
            try:
                done = subprocess.run(
                    [runuser, "-u", name, "--", str(self.python), "-c", "import ekf_course, autograder"],
                    env=env,
                    cwd="/",
                    capture_output=True,
                    text=True,
                    timeout=60,
                )
            except (OSError, subprocess.TimeoutExpired) as exc:
                raise HubError(f"cannot run {self.python} as {name}: {exc}") from exc
            if done.returncode != 0:
                said = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
                raise HubError(
                    f"{name} cannot run the course's Python {self.python} (it is {self.python.resolve()}): "
                    f"{said}. Every user's server runs it: install the course in an environment all users "
                    "can read (python3 -m venv /opt/ekf-course; /opt/ekf-course/bin/pip install "
                    "'ekf-course[hub]'), and pass its Python with --python"
                )

    def path(self) -> str:
        """The users' PATH: the environment's bin folder first (nbgrader runs ``alembic`` by name)."""
        return os.pathsep.join([str(self.python.parent), "/usr/local/bin", "/usr/bin", "/bin"])

    # --- run by JupyterHub before a user's server starts (as root) --------------------------------

    def pre_spawn(self, spawner) -> None:
        name = spawner.user.name
        role = "instructor" if name == self.instructor else "student"
        make_exchange(self.exchange)
        env = {
            "PATH": self.path(),
            "JUPYTER_CONFIG_PATH": str(DEPLOY / role),
            "EKF_HUB_ROLE": role,
            "EKF_HUB_EXCHANGE": str(self.exchange),
            "MPLBACKEND": "agg",
        }
        if role == "instructor":
            course = self.course()
            make_course(course, name)
            env["EKF_HUB_COURSE_DIR"] = str(course)
        spawner.environment.update(env)


def make_exchange(exchange: Path) -> None:
    """The exchange folder, every user may read and write it (nbgrader's documented permissions)."""
    exchange.mkdir(parents=True, exist_ok=True)
    if exchange.stat().st_mode & 0o7777 != EXCHANGE_MODE:
        exchange.chmod(EXCHANGE_MODE)


def make_course(course: Path, owner: str) -> bool:
    """The instructor's course directory, outside the clone: ``source/`` copied from ``solutions/``
    once (never over the instructor's own edits), owned by ``owner``. True if it was made now."""
    source = course / "source"
    if source.is_dir():
        return False
    account = pwd.getpwnam(owner)
    course.mkdir(parents=True, exist_ok=True)
    for name in chapters():
        shutil.copytree(REPO / SOURCE / name, source / name)
    for path in [course, *course.rglob("*")]:
        os.chown(path, account.pw_uid, account.pw_gid)
    return True


# --- the nbgrader configuration of each role (deploy/jupyterhub/<role>/nbgrader_config.py) ------------


def nbgrader_settings(c, role: str) -> None:
    """nbgrader on this hub: one course, the shared exchange; the instructor's course directory with
    the course's grading pipeline (sandbox, restored test cells, cleared hidden tests)."""
    from autograder.run.pipeline import configure, configure_validate, ensure_alembic, sandbox_wanted

    ensure_alembic()
    c.CourseDirectory.course_id = COURSE_ID
    c.Exchange.root = os.environ.get("EKF_HUB_EXCHANGE") or DEFAULT_EXCHANGE
    if role == "instructor":
        c.CourseDirectory.root = os.environ.get("EKF_HUB_COURSE_DIR") or str(Path.home() / DEFAULT_COURSE)
        configure(c, sandbox=sandbox_wanted(), timeout=60)
    else:
        configure_validate(c)


# --- ekf-course hub ------------------------------------------------------------------------------------


def create_users(names, log=print) -> list[str]:
    """``useradd -m`` every name that has no account yet; the names created."""
    made = []
    for name in names:
        try:
            pwd.getpwnam(name)
        except KeyError:
            subprocess.run(["useradd", "--create-home", "--shell", "/bin/bash", name], check=True)
            made.append(name)
    if made:
        log(f"created Linux accounts {', '.join(made)} (remove them with: userdel -r NAME)")
    return made


def wait_until_up(url: str, proc: subprocess.Popen, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while True:
        try:
            with urllib.request.urlopen(url + "hub/api/", timeout=2) as res:
                if res.status == 200:
                    return
        except OSError:
            pass
        if proc.poll() is not None:
            raise HubError(f"JupyterHub exited with status {proc.returncode} before it answered")
        if time.monotonic() > deadline:
            raise HubError(f"JupyterHub did not answer on {url} within {seconds:.0f} s")
        time.sleep(0.3)


def start(settings: Settings, log_file=None) -> subprocess.Popen:
    """Start JupyterHub with ``deploy/jupyterhub/jupyterhub_config.py`` (not waiting for it)."""
    settings.check()
    settings.state_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    env = {**os.environ, **settings.environment()}
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    cmd = [str(Path(sys.executable).parent / "jupyterhub"), "-f", str(CONFIG)]
    return subprocess.Popen(
        cmd,
        cwd=settings.state_dir,
        env=env,
        stdout=log_file,
        stderr=subprocess.STDOUT if log_file is not None else None,
        start_new_session=True,
    )


def run(args, log=print) -> int:
    """``ekf-course hub``: start JupyterHub on loopback, say what was started, stop on Ctrl-C."""
    settings = Settings(
        instructor=args.instructor,
        students=_names(args.students),
        password=args.password or secrets.token_urlsafe(12),
        exchange=Path(args.exchange),
        state_dir=Path(args.state).expanduser(),
        ip="127.0.0.1",
        port=args.port,
        hub_port=args.port + 1,
        api_port=args.port + 2,
        course_dir=Path(args.course_dir).expanduser() if args.course_dir else None,
        python=Path(args.python) if args.python else Path(sys.executable),
    )
    try:
        if args.create_users:
            create_users(settings.users, log=log)
        settings.check()
    except (HubError, subprocess.CalledProcessError) as exc:
        log(f"cannot start the hub: {exc}")
        return 1
    logfile = settings.state_dir / "jupyterhub.log"
    settings.state_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    with open(logfile, "a") as fh:
        proc = start(settings, fh)
        url = f"http://127.0.0.1:{settings.port}/"
        try:
            wait_until_up(url, proc, args.start_timeout)
        except HubError as exc:
            proc.terminate()
            log(f"cannot start the hub: {exc}; its log: {logfile}")
            return 1
        log(f"JupyterHub (pid {proc.pid}) with configurable-http-proxy, on {url} (this computer only)")
        log(f"  log in at {url}hub/login with the shared password: {settings.password}")
        log(f"  instructor: {settings.instructor} (Formgrader: {url}user/{settings.instructor}/formgrader)")
        log(f"  students: {', '.join(settings.students)} (Nbgrader > Assignment List in JupyterLab)")
        log(f"  course directory: {settings.course()}; exchange: {settings.exchange}")
        log(f"  the users' Python: {settings.python}")
        log(f"  state and log: {settings.state_dir}")
        log(f"stop it with Ctrl-C here, or: kill -INT {proc.pid}")
        try:
            proc.wait()
        except KeyboardInterrupt:
            log("stopping JupyterHub (and every user's server)...")
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
            log("stopped")
            return 0
    log(f"JupyterHub exited with status {proc.returncode}; its log: {logfile}")
    return 0 if proc.returncode in (0, -signal.SIGINT) else 1
