"""Shared by every test directory: puts ``tests/_helpers`` on the import path for
:mod:`check_helpers` (pytest runs with ``--import-mode=importlib``, which does not add test folders
to ``sys.path``). Not ``tests/`` itself: its ``ekf_ref/`` and ``autograder/`` folders would shadow
the packages of those names."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / "_helpers"))
