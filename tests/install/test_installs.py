"""An install per audience: the base install is the learner's, and works without any extra.

The learner's path (the checks a notebook's test cells call, ``ekf-course check``) is run in a
Python where the extras' packages cannot be imported (an import hook refuses them), so a module of
the base install that needs nbgrader, Jupyter Book, Dask, psutil or JupyterHub fails here first.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
EXTRAS_ONLY = ("nbgrader", "jupyter_book", "dask", "distributed", "psutil", "jupyterhub", "sphinx")

BLOCK = f"""
import sys
class _NoExtras:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {EXTRAS_ONLY!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (not in the base install)")
        return None
sys.meta_path.insert(0, _NoExtras())
"""


def _project():
    return tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]


def _names(requirements) -> set[str]:
    import re

    return {re.split(r"[<>=\[ ;]", r, maxsplit=1)[0].lower() for r in requirements}


def test_the_base_install_holds_none_of_the_other_audiences_packages():
    base = _names(_project()["dependencies"])
    assert not base & {"nbgrader", "jupyter-book", "dask", "psutil", "jupyterhub", "pytest"}, base
    assert {"numpy", "scipy", "matplotlib", "ipywidgets", "jupyterlab"} <= base


def test_each_extra_carries_its_audience_and_dev_all_of_them():
    extras = _project()["optional-dependencies"]
    assert "nbgrader" in _names(extras["grade"]) and "psutil" in _names(extras["grade"])
    assert "jupyter-book" in _names(extras["book"])
    assert "dask" in _names(extras["cluster"])
    assert "jupyterhub" in _names(extras["hub"])
    dev = " ".join(extras["dev"])
    for extra in ("grade", "book", "cluster", "hub"):
        assert extra in dev, f"[dev] lacks [{extra}]"
    assert "hypothesis" in _names(extras["dev"])


def _run(code: str, cwd: Path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-c", BLOCK + code], capture_output=True, text=True, cwd=cwd, env=env, timeout=600
    )


def test_a_notebooks_checks_import_without_the_extras(tmp_path):
    code = (
        "import importlib, pkgutil, autograder.checks as c\n"
        "for m in pkgutil.iter_modules(c.__path__):\n"
        "    importlib.import_module('autograder.checks.' + m.name)\n"
        "import autograder.selfcheck, ekf_ref\n"
        "print('imported')\n"
    )
    proc = _run(code, tmp_path)
    assert proc.returncode == 0 and "imported" in proc.stdout, proc.stderr[-2000:]


@pytest.mark.slow
def test_the_self_check_runs_without_the_extras(tmp_path):
    nb = REPO / "solutions" / "ch04_ekf_predict" / "ch04_ekf_predict.ipynb"
    (tmp_path / nb.name).write_bytes(nb.read_bytes())
    code = f"from autograder import selfcheck\nraise SystemExit(selfcheck.main({nb.name!r}, timeout=120))\n"
    proc = _run(code, tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "7 / 7" in proc.stdout


def test_grading_without_its_extra_says_which_to_install(tmp_path):
    proc = _run("from ekf_course.cli import main\nraise SystemExit(main(['grade', 'subs']))\n", tmp_path)
    assert proc.returncode == 2
    assert "needs the 'grade' extra" in proc.stdout and "pip install 'ekf-course[grade]'" in proc.stdout


def test_grade_help_shows_the_settings_defaults_without_the_extras(tmp_path):
    """The flags' defaults are the settings' own (one number each, in leaf modules), and listing them
    imports no nbgrader."""
    code = (
        "import sys\nfrom ekf_course.cli import main\ntry:\n    main(['grade', '--help'])\nfinally:\n"
        "    print('IMPORTED', sorted(m for m in sys.modules if m.startswith('nbgrader')))\n"
    )
    proc = _run(code, tmp_path)
    assert proc.returncode == 0, proc.stderr
    from autograder.grading.settings import JobSettings
    from autograder.run.limits import Limits, NotebookCaps

    help_text = " ".join(proc.stdout.split())
    job, limits, caps = JobSettings(), Limits(), NotebookCaps()
    for flag, value in [
        ("--timeout TIMEOUT seconds per cell", job.timeout),
        ("a fixed ceiling", job.job_timeout),
        ("processes and threads per kernel", limits.procs),
        ("CPU seconds per kernel process", limits.cpu_time),
        ("cells of a notebook", caps.cells),
        ("whole graded notebook", job.max_output),
    ]:
        assert f"{flag} (default {value})" in help_text, flag
    assert "address space per process (default 2GiB)" in help_text
    assert "IMPORTED []" in proc.stdout


# --- grading from a regular (non-editable) install ---------------------------------------------------------


@pytest.fixture(scope="module")
def regular_install(tmp_path_factory):
    """The project installed as a wheel (not editable) into a folder of its own, first on the path:
    the layout of ``pip install .``, where the package has no clone around it."""
    target = tmp_path_factory.mktemp("site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target",
         str(target), str(REPO)],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    return target


def _grade(site: Path, cwd: Path, *args) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run(
        [sys.executable, "-m", "ekf_course.cli", "grade", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def test_grading_from_a_regular_install_asks_for_the_clone(regular_install, tmp_path):
    (tmp_path / "subs").mkdir()
    out = _grade(regular_install, tmp_path, str(tmp_path / "subs"))
    assert out.returncode == 2, out.stdout + out.stderr
    assert "regular install" in out.stdout and "--course PATH" in out.stdout
    assert "Traceback" not in out.stdout + out.stderr
    wrong = _grade(regular_install, tmp_path, str(tmp_path / "subs"), "--course", str(tmp_path))
    assert wrong.returncode == 2 and "has no solutions/ folder" in wrong.stdout


@pytest.mark.slow
def test_a_regular_install_grades_with_the_clone_given(regular_install, tmp_path):
    """--course names the clone: a blank chapter-1 release is graded (0 of its points), from the
    installed package, not the clone's."""
    release = REPO / "lessons" / "ch01_kf_recap" / "ch01_kf_recap.ipynb"
    (tmp_path / "subs" / "ann").mkdir(parents=True)
    (tmp_path / "subs" / "ann" / release.name).write_bytes(release.read_bytes())
    out = _grade(
        regular_install, tmp_path, str(tmp_path / "subs"), "--course", str(REPO), "--out", str(tmp_path / "g")
    )
    assert out.returncode == 0, out.stdout + out.stderr
    import csv

    with open(tmp_path / "g" / "report.csv", newline="", encoding="utf-8") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["student_id"] == "ann" and float(row["score"]) == 0.0 and float(row["max_score"]) > 0


def test_a_regular_install_ships_no_test_corpus(regular_install):
    assert (regular_install / "autograder" / "checks").is_dir()
    assert not (regular_install / "autograder" / "fixtures").exists()
