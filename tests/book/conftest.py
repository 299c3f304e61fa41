"""Fixtures of the book tests: one build per session, served on loopback, one headless Chromium."""

from __future__ import annotations

import fcntl
import functools
import http.server
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import pytest

from autograder.course_files import REPO
from ekf_course import book, vendor

ARTIFACTS = REPO / "test-artifacts"


@pytest.fixture(scope="session")
def built_book() -> Path:
    """``book/_build/html``, built by ``ekf-course build`` unless the last build is of these inputs."""
    if vendor.missing():
        pytest.fail(f"the book's offline assets are missing: {vendor.SETUP_HINT}")
    lock_path = REPO / "book" / "_build" / ".tests.lock"
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "w") as lock:  # one build at a time (pytest -n runs a session per worker)
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not book.is_fresh():
            proc = subprocess.run(
                [sys.executable, "-m", "ekf_course.cli", "build"], cwd=REPO, capture_output=True, text=True
            )
            assert proc.returncode == 0, (
                f"ekf-course build failed:\n{proc.stdout[-6000:]}\n{proc.stderr[-3000:]}"
            )
    return book.html_dir()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 - the stdlib's name
        pass


@pytest.fixture(scope="session")
def chromium() -> str:
    """Chromium's path; skips the test, with the reason, before the book is built, when missing."""
    exe = vendor.chromium_path()
    if exe is None:
        pytest.skip(vendor.NO_CHROMIUM)
    return exe


@pytest.fixture(scope="session")
def book_url(chromium, built_book):
    """Base URL of the built book, served by ``http.server`` on 127.0.0.1 (a free port).

    Only the browser tests use it: it asks for Chromium first, so that without one they skip
    instead of building the book for nothing."""
    handler = functools.partial(_QuietHandler, directory=str(built_book))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def browser(chromium):
    """Debian's Chromium, headless, driven by Playwright (skipped when either is missing).

    Module-scoped: Playwright's sync API runs an event loop, and the UI tests start their own.
    Without Chromium the test is skipped (by the session fixture ``chromium``) before the book is
    built."""
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="Playwright is not installed (pip install -e '.[dev]')"
    )
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=list(vendor.CHROMIUM_ARGS))
        yield browser
        browser.close()


@pytest.fixture(scope="session")
def screenshots(request) -> Path:
    """``test-artifacts/screenshots/``, without the book's screenshots of an earlier run.

    Emptied once per run, not once per session: each xdist worker has a session of its own, and a
    worker whose first browser test comes later must not delete what the other one saved (nor
    trip over a file the other is deleting, which failed every test of a run's pages). The run's
    id (pytest-xdist's, the same in every worker; a new one without xdist) is kept in ``.run``,
    under a lock."""
    workerinput = getattr(request.config, "workerinput", None)
    run = workerinput["testrunuid"] if workerinput else uuid.uuid4().hex
    folder = ARTIFACTS / "screenshots"
    folder.mkdir(parents=True, exist_ok=True)
    stamp = folder / ".run"
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not stamp.is_file() or stamp.read_text() != run:
            for old in folder.iterdir():
                if old.is_file() and not old.name.startswith(("jupyterlab_", ".")):
                    old.unlink()
            stamp.write_text(run)
    return folder
