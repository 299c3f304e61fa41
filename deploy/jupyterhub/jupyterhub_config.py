"""JupyterHub for the EKF course on one machine: an instructor and their students, real Linux accounts.

Start it with ``ekf-course hub`` (which sets the variables below and says what it started), or as root:

    EKF_HUB_INSTRUCTOR=teacher EKF_HUB_STUDENTS=alice,bob EKF_HUB_PASSWORD=... \\
        .venv/bin/jupyterhub -f deploy/jupyterhub/jupyterhub_config.py

What it sets up (see deploy/jupyterhub/README.md):

- **Accounts**: every user is a Linux account that exists already; ``LocalProcessSpawner`` starts each
  one's JupyterLab as that user, in their home folder, with the course's Python environment
  (``EKF_HUB_PYTHON``, default the hub's own; the course package ``ekf_ref``/``autograder``/``ekf_course``
  is installed there, so fetched notebooks import it). Every user must be able to run it: the hub
  checks that before it starts.
- **Authenticator**: a *placeholder*, JupyterHub's shared password (``EKF_HUB_PASSWORD``, 8 characters
  or more): anyone with it can log in as any of the listed users. Replace it before a class uses the
  hub (OAuth, or LTI from the LMS: see the README).
- **nbgrader**: the exchange in ``EKF_HUB_EXCHANGE`` (default ``/srv/nbgrader/exchange``), made
  world-writable as nbgrader documents; the instructor's course directory ``EKF_HUB_COURSE_DIR``
  (default ``~INSTRUCTOR/ekf-course``), outside the clone, made on first start from ``solutions/``;
  students get the Assignments tab and Validate, the instructor also formgrader and Create Assignment.
  The per-role Jupyter configuration is in ``deploy/jupyterhub/{instructor,student}/``.
- **Network**: the hub listens on ``EKF_HUB_IP`` (default 127.0.0.1) port ``EKF_HUB_PORT`` (default
  8000) through configurable-http-proxy (installed with npm by ``ekf-course setup``); the hub itself
  and the proxy's API stay on loopback, ``EKF_HUB_INTERNAL_PORT`` and ``EKF_HUB_API_PORT``
  (``ekf-course hub`` takes the next two ports).
"""

from ekf_course import hub

c = get_config()  # noqa: F821 - injected by JupyterHub

settings = hub.Settings.from_environment()
settings.check()

# --- where the hub keeps its state, and how it is reached -------------------------------------------
state = settings.state_dir
state.mkdir(parents=True, exist_ok=True, mode=0o700)
c.JupyterHub.ip = settings.ip
c.JupyterHub.port = settings.port
c.JupyterHub.hub_ip = "127.0.0.1"
c.JupyterHub.hub_port = settings.hub_port
c.ConfigurableHTTPProxy.api_url = f"http://127.0.0.1:{settings.api_port}"
c.JupyterHub.cookie_secret_file = str(state / "jupyterhub_cookie_secret")
c.JupyterHub.db_url = f"sqlite:///{state / 'jupyterhub.sqlite'}"
c.JupyterHub.pid_file = str(state / "jupyterhub.pid")
c.ConfigurableHTTPProxy.command = [str(hub.proxy_command())]
c.ConfigurableHTTPProxy.pid_file = str(state / "jupyterhub-proxy.pid")
c.JupyterHub.cleanup_servers = True
c.JupyterHub.cleanup_proxy = True

# --- who may log in (placeholder authenticator) --------------------------------------------------------
c.JupyterHub.authenticator_class = "shared-password"
c.SharedPasswordAuthenticator.user_password = settings.password
c.Authenticator.allowed_users = set(settings.users)
c.Authenticator.admin_users = set()  # the instructor needs formgrader, not the hub's admin panel

# --- each user's JupyterLab: a real Linux account, this clone's environment ----------------------------
c.JupyterHub.spawner_class = "localprocess"
c.Spawner.cmd = [str(settings.python), "-m", "jupyterhub.singleuser"]
c.Spawner.default_url = "/lab"
c.Spawner.notebook_dir = "~"
c.Spawner.start_timeout = 120
c.Spawner.http_timeout = 120
c.Spawner.args = ["--ServerApp.terminals_enabled=True"]
c.Spawner.pre_spawn_hook = settings.pre_spawn
