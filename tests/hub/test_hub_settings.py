"""``ekf-course hub``'s settings: read back from the environment, and refused with the reason."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

from ekf_course import hub


def _settings(**kw):
    base = {
        "instructor": "teacher",
        "students": ["alice", "bob"],
        "password": "a-long-password",
        "exchange": Path("/srv/nbgrader/exchange"),
        "state_dir": Path("/tmp/state"),
    }
    return hub.Settings(**{**base, **kw})


def test_the_environment_round_trips():
    settings = _settings(port=9000, hub_port=9001, api_port=9002, course_dir=Path("/c"), python=Path("/p"))
    assert hub.Settings.from_environment(settings.environment()) == settings


@pytest.mark.parametrize(
    ("change", "said"),
    [
        ({"instructor": ""}, "no instructor"),
        ({"students": []}, "no students"),
        ({"password": "short"}, "8 characters"),
        ({"instructor": "no-such-account-ekf"}, "no Linux account for no-such-account-ekf"),
    ],
)
def test_a_hub_that_cannot_work_is_refused_with_the_reason(change, said):
    settings = _settings(**{"instructor": "root", "students": ["root"], **change})
    with pytest.raises(hub.HubError, match=said):
        settings.check()


def test_the_course_directory_must_be_outside_the_clone(monkeypatch):
    settings = _settings(instructor="root", students=["root"], course_dir=hub.REPO / "course")
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    with pytest.raises(hub.HubError, match="must be outside the clone"):
        settings.check()


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("runuser") is None, reason="runs a command as nobody")
def test_a_python_the_users_cannot_run_is_refused_naming_the_user(tmp_path):
    closed = tmp_path / "closed"
    closed.mkdir(mode=0o700)
    (closed / "python").symlink_to(sys.executable)
    settings = _settings(instructor="nobody", students=["nobody"], python=closed / "python")
    with pytest.raises(hub.HubError, match="nobody cannot run the course's Python"):
        settings.check_users_can_run()
