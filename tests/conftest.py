"""Shared by every test directory: puts ``tests/_helpers`` on the import path for
:mod:`check_helpers` (pytest runs with ``--import-mode=importlib``, which does not add test folders
to ``sys.path``). Not ``tests/`` itself: its ``ekf_ref/`` and ``autograder/`` folders would shadow
the packages of those names.

``--power`` runs the tests marked ``power``: the power analysis of the Monte Carlo checks
(``autograder/checks/POWER.md``), each check against a right filter and every named mistake at
hundreds of seeds. They measure how the checks were designed, not whether the course works, and
take 13 minutes on 2 cores (57 tests), so they run when a statistical check or its thresholds change
(CONTRIBUTING.md, "Checks"), not in every CI run; without the option each is skipped
with that reason."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "_helpers"))


def pytest_addoption(parser):
    parser.addoption(
        "--power",
        action="store_true",
        help="also run the power analysis of the statistical checks (tests marked power; long)",
    )


def pytest_collection_modifyitems(config, items):
    if config.getoption("--power"):
        return
    skip = pytest.mark.skip(reason="the power analysis of the statistical checks: run with --power")
    for item in items:
        if "power" in item.keywords:
            item.add_marker(skip)
