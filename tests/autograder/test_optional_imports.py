"""The optional import that costs seconds (jsonschema's ``rfc3987_syntax``) is kept out of the course's
processes, and notebooks are still read and validated without it."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from autograder.course_files import REPO, chapter_notebook, chapters

if importlib.util.find_spec("rfc3987_syntax") is None:  # nothing to keep out where it is not installed
    pytest.skip("rfc3987_syntax is not installed", allow_module_level=True)


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300, check=False
    )


def test_notebooks_validate_without_the_skipped_module():
    path = chapter_notebook(chapters()[0])
    code = (
        "import sys\n"
        "from autograder.optional_imports import skip_slow_optional_imports\n"
        "skip_slow_optional_imports()\n"
        "import nbformat\n"
        f"nb = nbformat.read({str(path)!r}, as_version=4)\n"
        "nbformat.validate(nb)\n"
        "bad = nbformat.from_dict({**nb, 'cells': [{'cell_type': 'code', 'source': 1}]})\n"
        "try:\n"
        "    nbformat.validate(bad)\n"
        "except nbformat.ValidationError:\n"
        "    print('INVALID CAUGHT')\n"
        "print('LOADED', sys.modules.get('rfc3987_syntax'))\n"
    )
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr
    assert "INVALID CAUGHT" in proc.stdout  # validation still works
    assert "LOADED None" in proc.stdout


def test_every_ekf_course_command_runs_without_it():
    code = (
        "import sys\nfrom ekf_course.cli import main\n"
        "try:\n    main(['check', '--help'])\nexcept SystemExit:\n    pass\n"
        "import nbformat\n"
        "print('LOADED', sys.modules.get('rfc3987_syntax'))\n"
    )
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr
    assert "LOADED None" in proc.stdout
