"""Shared by every test directory: puts ``tests/_helpers`` on the import path for
:mod:`check_helpers` (pytest runs with ``--import-mode=importlib``, which does not add test folders
to ``sys.path``). Not ``tests/`` itself: its ``ekf_ref/`` and ``autograder/`` folders would shadow
the packages of those names.

``--power`` runs the tests marked ``power``: the power analysis of the Monte Carlo checks
(``autograder/checks/POWER.md``), each check against a right filter and every named mistake at
hundreds of seeds. They measure how the checks were designed, not whether the course works, and
take 13 minutes on 2 cores (57 tests), so they run when a statistical check or its thresholds change
(CONTRIBUTING.md, "Checks"), not in every CI run; without the option each is skipped
with that reason.

The collection puts the modules holding a ``slow`` test first (their order kept, and every module's
own order). ``-n 2 --dist loadgroup`` hands out the xdist groups largest first and the other tests in
collection order, so the long end-to-end tests (the hub's, 60-140 s) start while fast tests are left
for the other worker, instead of one of them running alone at the end of the run."""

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


@pytest.hookimpl(trylast=True)  # after pytest's own order (by parametrized fixture), which it keeps
def pytest_collection_modifyitems(config, items):
    with_slow = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in with_slow)  # stable: a module's tests stay together
    if config.getoption("--power"):
        return
    skip = pytest.mark.skip(reason="the power analysis of the statistical checks: run with --power")
    for item in items:
        if "power" in item.keywords:
            item.add_marker(skip)
