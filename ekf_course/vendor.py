"""The browser assets the built book serves itself, so that a page reads offline.

By default a Jupyter Book page loads MathJax, require.js and the ipywidgets HTML manager from CDNs.
``ekf-course setup`` installs them instead with npm (``book/package.json`` and
``book/package-lock.json`` pin the versions; ``book/node_modules/`` is the install), and copies the
few files a page needs into ``book/_vendor/`` (gitignored). The book's Sphinx extension
(``book/_ext/ekf_book/offline.py``) serves that folder as an extra static path and refuses to build
without it.

The same npm install brings ``axe-core``, the accessibility audit the browser tests run on every
page. It is never copied into ``_vendor/``: the book does not serve it, the tests inject it.

Network is needed only here, at install time; the build and the built pages never fetch anything.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from autograder.course_files import REPO

BOOK = REPO / "book"
VENDOR = BOOK / "_vendor"
MANIFEST = "manifest.json"

#: (npm package, folder inside it, files or globs kept, destination under ``_vendor/``).
#: MathJax: the TeX → CommonHTML component, its woff2 fonts, and what it loads on demand (TeX
#: extensions by autoload, the menu's lazy parts, the accessibility explorer and its speech engine).
#: The widget manager: the AMD bundle (require.js loads it) and the icon fonts its CSS points to.
ASSETS = (
    ("mathjax", "es5", ("tex-chtml.js", "output/chtml/fonts/woff-v2/*", "input/tex/extensions/*"), "mathjax"),
    ("mathjax", "es5", ("ui/*", "a11y/*", "sre/**/*"), "mathjax"),
    ("requirejs", "", ("require.js",), "requirejs"),
    ("@jupyter-widgets/html-manager", "dist", ("embed-amd.js", "*.woff2", "*.woff"), "html-manager"),
)
#: What the Sphinx configuration points at (relative to ``_vendor/``, served under ``_static/``).
MATHJAX_JS = "mathjax/tex-chtml.js"
REQUIRE_JS = "requirejs/require.js"
WIDGETS_JS = "html-manager/embed-amd.js"
ENTRY_POINTS = (MATHJAX_JS, REQUIRE_JS, WIDGETS_JS)

#: npm packages only the tests use (from ``node_modules``): never served by the book.
TEST_PACKAGES = ("axe-core",)
#: The audit the browser tests inject into each page, relative to ``node_modules``.
AXE_JS = "axe-core/axe.min.js"

SETUP_HINT = "run `ekf-course setup` first (it installs the book's offline assets with npm)"


class VendorError(RuntimeError):
    """The offline assets could not be installed, or are missing."""


def missing(vendor: Path = VENDOR) -> list[str]:
    """Entry points (and the manifest) that are not in ``vendor``: empty when the book can build."""
    needed = (*ENTRY_POINTS, MANIFEST)
    return [name for name in needed if not (vendor / name).is_file()]


def manifest(vendor: Path = VENDOR) -> dict:
    """The package versions ``vendor`` was made from (``{}`` when it was never made)."""
    path = vendor / MANIFEST
    return json.loads(path.read_text()) if path.is_file() else {}


def _installed_versions(node_modules: Path, packages=None) -> dict[str, str]:
    versions = {}
    for package in packages or dict.fromkeys(name for name, *_ in ASSETS):
        meta = json.loads((node_modules / package / "package.json").read_text())
        versions[package] = meta["version"]
    return versions


def axe_js(book: Path = BOOK) -> Path | None:
    """The axe-core script the browser tests inject (None if ``ekf-course setup`` has not run)."""
    path = book / "node_modules" / AXE_JS
    return path if path.is_file() else None


def _installed_as_locked(book: Path, packages=None) -> bool:
    """True if ``book/node_modules`` holds the locked version of every package the assets come from."""
    lock = book / "package-lock.json"
    if not lock.is_file():
        return False
    locked = json.loads(lock.read_text()).get("packages", {})
    try:
        packages = packages or [*dict.fromkeys(name for name, *_ in ASSETS), *TEST_PACKAGES]
        installed = _installed_versions(book / "node_modules", packages)
    except (OSError, ValueError, KeyError):
        return False
    return all(locked.get(f"node_modules/{name}", {}).get("version") == v for name, v in installed.items())


def npm_install(book: Path = BOOK, log=print, packages=None) -> Path:
    """``npm ci`` in ``book/`` (exactly the locked versions; no install scripts); returns node_modules.

    Skipped when node_modules already holds the locked versions of ``packages`` (default: the
    book's), so setup can be rerun offline."""
    if _installed_as_locked(book, packages):
        log("  npm packages already installed at the locked versions")
        return book / "node_modules"
    npm = shutil.which("npm")
    if npm is None:
        raise VendorError(
            "npm is not installed: install Node.js (e.g. `apt-get install nodejs npm`), then rerun"
        )
    lock = book / "package-lock.json"
    cmd = [npm, "ci" if lock.exists() else "install", "--ignore-scripts", "--no-audit", "--no-fund"]
    log(f"  {' '.join(cmd[1:])} (in {book})")
    proc = subprocess.run(cmd, cwd=book, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-30:])
        raise VendorError(f"npm failed (it needs the network at install time):\n{tail}")
    return book / "node_modules"


def copy_assets(node_modules: Path, vendor: Path = VENDOR) -> dict:
    """Rebuild ``vendor`` from an npm install, keeping only :data:`ASSETS`; returns the manifest."""
    if vendor.exists():
        shutil.rmtree(vendor)
    files = 0
    size = 0
    for package, folder, patterns, dest in ASSETS:
        src = node_modules / package / folder
        if not src.is_dir():
            raise VendorError(f"{src} is missing: the npm install is incomplete")
        for pattern in patterns:
            matches = [p for p in src.glob(pattern) if p.is_file()]
            if not matches:
                raise VendorError(f"{package}: nothing matches {folder}/{pattern}")
            for path in matches:
                target = vendor / dest / path.relative_to(src)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, target)
                files += 1
                size += path.stat().st_size
    info = {"packages": _installed_versions(node_modules), "files": files, "bytes": size}
    (vendor / MANIFEST).write_text(json.dumps(info, indent=2) + "\n")
    return info


def install(book: Path = BOOK, log=print) -> dict:
    """Install the locked npm packages and vendor the pruned assets; returns the manifest."""
    node_modules = npm_install(book, log=log)
    info = copy_assets(node_modules, book / "_vendor")
    versions = ", ".join(f"{k} {v}" for k, v in info["packages"].items())
    log(
        f"  vendored {info['files']} files ({info['bytes'] / 1e6:.1f} MB) into {book / '_vendor'}: {versions}"
    )
    tools = _installed_versions(node_modules, TEST_PACKAGES)
    log(f"  for the tests only (not served): {', '.join(f'{k} {v}' for k, v in tools.items())}")
    return info


# --- JupyterHub's proxy (deploy/jupyterhub) -------------------------------------------------------

HUB = REPO / "deploy" / "jupyterhub"
PROXY_PACKAGE = "configurable-http-proxy"


def install_proxy(hub: Path = HUB, log=print) -> str:
    """``npm ci`` of configurable-http-proxy in ``deploy/jupyterhub`` (its package-lock.json pins the
    version), as the book's assets are installed; returns the installed version."""
    node_modules = npm_install(hub, log=log, packages=[PROXY_PACKAGE])
    return _installed_versions(node_modules, [PROXY_PACKAGE])[PROXY_PACKAGE]


#: Where ``ekf-course setup`` enables the course's Validate hook for this environment's Jupyter.
SERVER_CONFIG = Path(sys.prefix) / "etc" / "jupyter" / "jupyter_server_config.d" / "ekf-course.json"


def enable_validate_hook(path: Path = SERVER_CONFIG) -> Path:
    """Enable :mod:`autograder.validate_hook` in this environment's Jupyter server (any way Lab starts)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    config = {"ServerApp": {"jpserver_extensions": {"autograder.validate_hook": True}}}
    path.write_text(json.dumps(config, indent=2) + "\n")
    return path


# --- the browser the tests drive -------------------------------------------------------------------

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
#: Headless flags for tests: no sandbox (containers, root), and none of Chromium's own network calls.
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def chromium_path() -> str | None:
    """The system Chromium the browser tests drive (``EKF_CHROMIUM`` overrides), or None."""
    override = os.environ.get("EKF_CHROMIUM")
    if override:
        return override if Path(override).is_file() else None
    for candidate in CHROMIUM_CANDIDATES:
        if Path(candidate).is_file():
            return candidate
    return shutil.which("chromium") or shutil.which("chromium-browser")


#: Why setup installs a browser, said before it does.
CHROMIUM_WHY = (
    "the browser tests (tests/book/test_screens.py, test_browser.py) open every page of the built book in headless "
    "Chromium; nothing else needs it"
)
#: The reason the browser tests give when they skip.
NO_CHROMIUM = (
    "Chromium is not installed: the browser tests need it (`ekf-course setup` installs Debian's "
    "package as root; or set EKF_CHROMIUM to a Chromium binary)"
)


def ensure_chromium(log=print, install: bool = True) -> str | None:
    """Return Chromium's path; if it is missing, ``install`` is true and we are root on Debian,
    say so and why, then ``apt-get install`` it (system-wide)."""
    found = chromium_path()
    if found or not install:
        return found
    if os.geteuid() == 0 and shutil.which("apt-get"):
        log(
            f"  Chromium is missing. Installing Debian's chromium system-wide with apt-get, because {CHROMIUM_WHY}."
        )
        log("  (`ekf-course setup --no-browser` skips this; the browser tests are then skipped.)")
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        subprocess.run(["apt-get", "update"], check=False, env=env)
        subprocess.run(
            ["apt-get", "install", "-y", "--no-install-recommends", "chromium"], check=False, env=env
        )
        return chromium_path()
    return None


def ensure_bwrap(log=print) -> str | None:
    """Return bwrap's path; if it is missing and we are root on Debian, ``apt-get install`` bubblewrap."""
    found = shutil.which("bwrap")
    if found:
        return found
    if os.geteuid() == 0 and shutil.which("apt-get"):
        log(
            "  bubblewrap is missing. Installing Debian's bubblewrap system-wide with apt-get, because "
            "`ekf-course grade` runs every submission's kernel in its sandbox."
        )
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        subprocess.run(["apt-get", "update"], check=False, env=env)
        subprocess.run(
            ["apt-get", "install", "-y", "--no-install-recommends", "bubblewrap"], check=False, env=env
        )
        return shutil.which("bwrap")
    return None
