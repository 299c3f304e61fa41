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
