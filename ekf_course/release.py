"""Generate the student release (``lessons/``) from the nbgrader sources (``solutions/``).

nbgrader's ``--force`` deletes the release folder before the step that can fail, so the release is
generated into a temporary course directory (with its own throw-away gradebook) and copied over
only when every chapter succeeded.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

from autograder.course_files import RELEASE, REPO, SOURCE, chapters


class ReleaseError(RuntimeError):
    """nbgrader could not generate a chapter; the message carries its log."""


def ensure_tools_on_path() -> None:
    """nbgrader runs ``alembic`` by name: make the interpreter's bin folder visible even when the
    virtual environment was not activated."""
    bindir = str(Path(sys.executable).parent)
    path = os.environ.get("PATH", "")
    if bindir not in path.split(os.pathsep):
        os.environ["PATH"] = bindir + os.pathsep + path


def _api(course_root: Path, release_dir: Path, db: Path):
    from nbgrader.apps import NbGraderAPI
    from traitlets.config import Config

    cfg = Config()
    cfg.CourseDirectory.root = str(course_root)
    cfg.CourseDirectory.source_directory = SOURCE
    cfg.CourseDirectory.release_directory = str(release_dir)
    cfg.CourseDirectory.db_url = f"sqlite:///{db}"
    cfg.CourseDirectory.course_id = "ekf-lesson7"
    return NbGraderAPI(config=cfg)


def generate(names: list[str] | None = None, root: Path = REPO, out: Path | None = None, log=print) -> Path:
    """Generate the release of ``names`` (default: every chapter) into ``out`` (a new temporary
    folder by default) and return it; raises :class:`ReleaseError` naming the failing chapter."""
    ensure_tools_on_path()
    names = names or chapters(root)
    work = Path(tempfile.mkdtemp(prefix="ekf-release-"))
    out = out or work / "release"
    api = _api(root, out, work / "gradebook.db")
    for name in names:
        log(f"  release {name}")
        result = api.generate_assignment(name, force=True)
        if not result["success"]:
            raise ReleaseError(
                f"nbgrader could not generate {name}:\n{result.get('log', '')}\n{result.get('error', '')}"
            )
    return out


def release(names: list[str] | None = None, root: Path = REPO, log=print) -> list[str]:
    """Regenerate ``lessons/`` from ``solutions/``; returns the chapters whose release changed."""
    names = names or chapters(root)
    fresh = generate(names, root, log=log)
    changed = []
    for name in names:
        dest = root / RELEASE / name
        if dest.exists() and _same_tree(fresh / name, dest):
            continue
        changed.append(name)
        if dest.exists():
            shutil.rmtree(dest)
        shutil.copytree(fresh / name, dest)
    shutil.rmtree(fresh.parent, ignore_errors=True)
    return changed


def out_of_date(names: list[str] | None = None, root: Path = REPO, log=print) -> list[str]:
    """Chapters whose committed release differs from what nbgrader generates now (nothing written)."""
    names = names or chapters(root)
    fresh = generate(names, root, log=log)
    stale = [
        n for n in names if not (root / RELEASE / n).exists() or not _same_tree(fresh / n, root / RELEASE / n)
    ]
    shutil.rmtree(fresh.parent, ignore_errors=True)
    return stale


def _same_tree(a: Path, b: Path) -> bool:
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    return files_a == files_b and all((a / f).read_bytes() == (b / f).read_bytes() for f in files_a)
