"""The course's clone on disk (:mod:`autograder.course_files`): what a chapter is, where the clone is,
one digest of files; and the console's heartbeat and escape sequences (:mod:`autograder.console`)."""

from __future__ import annotations

import shutil

import pytest

from autograder.console import ANSI, Heartbeat
from autograder.course_files import (
    CHAPTER_RE,
    REPO,
    chapter_notebook,
    chapters,
    course_root,
    files_digest,
    tree_files,
)
from autograder.errors import GradeError


def _chapter(root, name, folder="solutions"):
    path = chapter_notebook(name, root, folder)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("{}", encoding="utf-8")
    return path


def test_a_chapter_is_a_chapter_folder_holding_its_notebook(tmp_path):
    _chapter(tmp_path, "ch02_models")
    _chapter(tmp_path, "ch01_recap")
    (tmp_path / "solutions" / "ch03_empty").mkdir()  # no notebook
    (tmp_path / "solutions" / "notes").mkdir()  # not a chapter's name
    _chapter(tmp_path, "Ch04_Upper")
    (tmp_path / "solutions" / "ch05_a_file").write_text("")
    _chapter(tmp_path, "ch01_recap", "lessons")
    assert chapters(tmp_path) == ["ch01_recap", "ch02_models"]
    assert chapters(tmp_path, "lessons") == ["ch01_recap"]
    assert chapters(tmp_path / "nowhere") == []
    assert (
        chapter_notebook("ch01_recap", tmp_path) == tmp_path / "solutions" / "ch01_recap" / "ch01_recap.ipynb"
    )
    assert CHAPTER_RE.search("ch05_ekf_update (1)").group(0) == "ch05_ekf_update"


def test_the_clones_chapters_have_their_releases():
    assert "ch05_ekf_update" in chapters(REPO)
    assert chapters(REPO) == chapters(REPO, "lessons")


def test_the_course_root_is_the_clone_given_or_says_what_to_pass(tmp_path, monkeypatch):
    assert course_root() == REPO
    _chapter(tmp_path, "ch01_recap")
    assert course_root(str(tmp_path)) == tmp_path.resolve()
    with pytest.raises(GradeError, match="has no solutions/ folder"):
        course_root(tmp_path / "solutions")
    monkeypatch.setattr("autograder.course_files.REPO", tmp_path / "site-packages")
    with pytest.raises(GradeError, match="regular install.*--course PATH"):
        course_root()


def test_the_digest_follows_names_and_bytes_not_the_folder(tmp_path):
    a = tmp_path / "a"
    (a / "pkg" / "__pycache__").mkdir(parents=True)
    (a / "pkg" / "m.py").write_text("x = 1\n")
    (a / "pkg" / "n.txt").write_text("n\n")
    (a / "pkg" / "__pycache__" / "m.cpython-311.pyc").write_bytes(b"\0")

    def digest(root, pattern="**/*", **kw):
        return files_digest(tree_files(root / "pkg", pattern), root, **kw)

    first = digest(a)
    assert len(first) == 16 and len(digest(a, length=20)) == 20
    assert [p.name for p in tree_files(a / "pkg")] == ["m.py", "n.txt"]  # the cache is left out
    assert tree_files(a / "pkg" / "m.py") == [a / "pkg" / "m.py"] and tree_files(a / "none") == []
    (a / "pkg" / "__pycache__" / "m.cpython-311.pyc").write_bytes(b"\1")
    assert digest(a) == first
    shutil.copytree(a, tmp_path / "b")
    assert digest(tmp_path / "b") == first, "a moved clone has the same digest"
    assert digest(a, salt="nbgrader 0.9") != first
    assert digest(a, "**/*.py") != first
    (a / "pkg" / "n.txt").rename(a / "pkg" / "o.txt")
    renamed = digest(a)
    assert renamed != first
    (a / "pkg" / "o.txt").write_text("o\n")
    assert digest(a) not in (first, renamed)


def test_ansi_is_every_escape_sequence_of_a_terminal():
    coloured = "\x1b[0;31mCheckFailed\x1b[0m: \x1b[1mwrong\x1b[39;49;00m\x1b[K"
    assert ANSI.sub("", coloured) == "CheckFailed: wrong"


class _Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_the_heartbeat_beats_after_a_silence_then_every_so_often_and_not_when_stopped():
    clock, beats = _Clock(), []
    beat = Heartbeat(beats.append, after=5, every=2, clock=clock)
    clock.now = 100.0
    beat.tick()
    assert beats == [], "nothing is waited for before restart()"
    beat.restart()
    for clock.now in (101.0, 104.9):
        beat.tick()
    assert beats == []
    for clock.now in (105.0, 106.0, 107.0, 108.5, 109.0):
        beat.tick()
    assert beats == [5.0, 7.0, 9.0], "after 5 s of silence, then every 2 s, with the silence's length"
    beat.restart()  # a line was printed
    clock.now = 113.0
    beat.tick()
    assert beats == [5.0, 7.0, 9.0]
    beat.stop()
    clock.now = 200.0
    beat.tick()
    assert beats == [5.0, 7.0, 9.0]


def test_the_heartbeats_thread_ticks_until_it_is_left():
    import time

    beats = []
    beat = Heartbeat(beats.append, after=0.05, poll=0.02)
    beat.restart()
    with beat:
        deadline = time.monotonic() + 5
        while len(beats) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert len(beats) >= 2 and beats == sorted(beats)
    n = len(beats)
    time.sleep(0.1)
    assert len(beats) == n, "no beat once the with block is left"
