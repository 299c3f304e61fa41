"""What was handed in: every file of a student's folder matched to a chapter, or rejected with a
reason, read with nothing followed (no link, no special file, bounded depth and size)."""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..course_files import CHAPTER_RE
from ..errors import NotebookProblem
from ..run.flags import flags
from ..run.limits import NotebookCaps
from ..run.notebooks import grade_ids, identify, read_notebook

_SAFE_ID = re.compile(r"[^A-Za-z0-9_.-]+")


@dataclass
class Submission:
    """One student's file for one chapter (or a file that could not be matched to one)."""

    student: str
    folder: str
    path: Path | None
    assignment: str | None
    status: str = "pending"
    reason: str = ""
    flags: list[str] = field(default_factory=list)
    seed: int | None = None
    score: float = 0.0
    max_score: float = 0.0
    exercises: list[dict] = field(default_factory=list)
    grades: dict | None = None  # the rows merged into the main gradebook (checked against exercises)
    seconds: float = 0.0
    ids: set = field(default_factory=set)  # the grade ids of its cells
    whole: bool = False  # a rejection of the student's whole folder (a link or special file in it)
    source: tuple | None = None  # (submissions folder, path in it, status): where collect read it
    digest: str = ""  # sha256 of the bytes collect read (what is graded must be those)
    stamp: bytes | None = None  # its timestamp.txt, read with it
    feedback: str = ""  # "" (none made: not graded), "ok", or why the feedback page failed

    @property
    def key(self) -> str:
        return f"{self.student}--{self.assignment}"

    def exercises_score(self) -> float:
        return sum(e["points"] for e in self.exercises)

    def exercises_max(self) -> float:
        return sum(e["max_points"] for e in self.exercises)


def _student_id(name: str, taken: set[str]) -> str:
    base = _SAFE_ID.sub("_", name).strip("._") or "student"
    sid, k = base, 2
    while sid in taken:
        sid, k = f"{base}_{k}", k + 1
    taken.add(sid)
    return sid


#: Folders within folders a student's folder may hold, and entries in all (a hostile folder must not
#: stall the batch before it starts).
MAX_FOLDER_DEPTH = 16

MAX_FOLDER_ENTRIES = 10_000

#: Bytes of a timestamp.txt (nbgrader's holds one date).
MAX_TIMESTAMP_BYTES = 4096

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC

_FILE_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC


class UnsafeFolder(Exception):
    """A student's folder holds something that is not a plain file or folder (the message says which
    file and why); nothing of that student is read."""


def _kind(st: os.stat_result) -> str | None:
    """Why an entry of a student's folder is refused, by its own (not followed) status; None if fine."""
    import stat

    mode = st.st_mode
    if stat.S_ISLNK(mode):
        return "is a symbolic link"
    if stat.S_ISFIFO(mode):
        return "is a named pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "is a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "is a device"
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        return "is not a file or a folder"
    return None


def _open_dir(base: Path, rel: tuple[str, ...]) -> int:
    """A descriptor of folder ``base/rel``, each component of ``rel`` opened without following a
    link (``base``, the submissions folder the instructor named, is trusted)."""
    fd = os.open(base, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for name in rel:
            new = os.open(name, _DIR_FLAGS, dir_fd=fd)
            os.close(fd)
            fd = new
    except BaseException:
        os.close(fd)
        raise
    return fd


def _scan(base: Path, folder: str) -> list[tuple[tuple[str, ...], os.stat_result]]:
    """Every regular file under ``base/folder`` as ``(path relative to base, status)``, walked through
    descriptors with nothing followed. Raises :class:`UnsafeFolder` for the first link, FIFO, socket,
    device, hard link to a file outside the folder, or a folder too deep or too full."""
    files: list[tuple[tuple[str, ...], os.stat_result]] = []
    count = 0

    def where(rel) -> str:
        return "/".join(rel)

    def walk(rel: tuple[str, ...]) -> None:
        nonlocal count
        if len(rel) > MAX_FOLDER_DEPTH + 1:
            raise UnsafeFolder(f"{where(rel)} is more than {MAX_FOLDER_DEPTH} folders deep: not read")
        try:
            fd = _open_dir(base, rel)
        except OSError as exc:
            raise UnsafeFolder(f"{where(rel)} cannot be opened as a plain folder ({exc.strerror})") from None
        try:
            with os.scandir(fd) as it:
                entries = sorted(it, key=lambda e: e.name)
            for entry in entries:
                count += 1
                if count > MAX_FOLDER_ENTRIES:
                    raise UnsafeFolder(f"{folder} holds more than {MAX_FOLDER_ENTRIES:,} files: not read")
                st = entry.stat(follow_symlinks=False)
                why = _kind(st)
                if why:
                    what = ""
                    if "symbolic" in why:
                        try:
                            what = f" (to {os.readlink(entry.name, dir_fd=fd)})"
                        except OSError:
                            pass
                    raise UnsafeFolder(
                        f"{where(rel + (entry.name,))} {why}{what}: links and special files "
                        "are never followed, nothing of this student was read"
                    )
                if entry.is_dir(follow_symlinks=False):
                    walk(rel + (entry.name,))
                else:
                    files.append((rel + (entry.name,), st))
        finally:
            os.close(fd)

    walk((folder,))
    here: dict = {}
    for _rel, st in files:
        here[(st.st_dev, st.st_ino)] = here.get((st.st_dev, st.st_ino), 0) + 1
    for rel, st in files:
        if st.st_nlink > here[(st.st_dev, st.st_ino)]:
            raise UnsafeFolder(
                f"{where(rel)} is a hard link to a file outside the submission ({st.st_nlink} names, "
                f"{here[(st.st_dev, st.st_ino)]} in this folder): not read"
            )
    return files


def _read_file(base: Path, rel: tuple[str, ...], st: os.stat_result | None, limit: int) -> bytes:
    """The bytes of regular file ``base/rel``, opened with nothing followed and checked to be the file
    that was scanned (``st``: same device and inode; else UnsafeFolder), at most ``limit + 1`` bytes
    (one more than the limit, so that the caller's size check sees a file that grew past it)."""
    import stat

    fd = _open_dir(base, rel[:-1])
    try:
        try:
            ffd = os.open(rel[-1], _FILE_FLAGS, dir_fd=fd)
        except OSError as exc:
            raise UnsafeFolder(f"{'/'.join(rel)} cannot be opened as a plain file ({exc.strerror})") from None
    finally:
        os.close(fd)
    try:
        now = os.fstat(ffd)
        if not stat.S_ISREG(now.st_mode) or (
            st is not None and (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino)
        ):
            raise UnsafeFolder(f"{'/'.join(rel)} was replaced while it was being read: not read")
        chunks, left = [], limit + 1
        while left > 0 and (chunk := os.read(ffd, min(left, 1 << 20))):
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    finally:
        os.close(ffd)


def _is_notebook(rel: tuple[str, ...]) -> bool:
    return (
        rel[-1].endswith(".ipynb")
        and ".ipynb_checkpoints" not in rel
        and not any(part.startswith(".") for part in rel[1:])
    )


def _guess(rel: tuple[str, ...], known) -> str | None:
    stem = rel[-1][: -len(".ipynb")] if rel[-1].endswith(".ipynb") else rel[-1]
    parent = rel[-2] if len(rel) > 2 else ""
    guess = next((m.group(0) for m in map(CHAPTER_RE.search, (stem, parent)) if m), None)
    return guess if guess in known else None


def collect(
    submissions: Path, sources: dict, releases: dict | None = None, caps: NotebookCaps | None = None
) -> tuple[list[Submission], list[str]]:
    """Match every notebook under ``submissions`` to a student and a chapter; returns the
    submissions to grade (and the rejected ones, with reasons) and warnings about the input.

    Nothing is read through a link: a student folder that is a link, or that holds a symbolic link, a
    hard link to a file outside it, a FIFO, a socket or a device anywhere, has all its submissions
    rejected with the file and the reason, and none of its files is opened (:func:`_scan`). Each
    notebook is read once, through descriptors, within ``caps`` (:func:`_read_file`); what is graded
    later is checked to be those same bytes."""
    caps = caps or NotebookCaps()
    submissions = Path(submissions)
    warnings_ = []
    out: list[Submission] = []
    taken: set[str] = set()
    known = dict(sources)
    with os.scandir(submissions) as it:
        top = sorted((e for e in it if not e.name.startswith(".")), key=lambda e: e.name)
    for loose in top:
        if loose.name.endswith(".ipynb") and not loose.is_dir(follow_symlinks=False):
            warnings_.append(
                f"{loose.name} is not in a student folder: not graded "
                "(put it in a folder named after the student)"
            )
            out.append(
                Submission(
                    "(none)", "", submissions / loose.name, None, "rejected", "not in a student folder"
                )
            )
    for entry in top:
        st = entry.stat(follow_symlinks=False)
        why = _kind(st)
        if not why and not entry.is_dir(follow_symlinks=False):
            continue  # a loose file (above) or anything else that is not a folder
        if why and entry.name.endswith(".ipynb"):
            continue  # a loose notebook that is a link: rejected above, never opened
        sid = _student_id(entry.name, taken)
        if sid != entry.name:
            warnings_.append(f"student folder {entry.name!r} is graded as student id {sid!r}")
        if why:
            out.append(
                _rejected_folder(
                    sid,
                    entry.name,
                    submissions / entry.name,
                    None,
                    f"the student folder {entry.name} {why}: not followed, not graded",
                )
            )
            continue
        out += _collect_student(submissions, entry.name, sid, known, releases, caps)
    return out, warnings_


def _rejected_folder(sid, folder, path, assignment, reason) -> Submission:
    sub = Submission(sid, folder, path, assignment, "rejected", reason)
    sub.whole = True
    return sub


def _collect_student(base: Path, folder: str, sid: str, known: dict, releases, caps) -> list[Submission]:
    """One student's submissions (or their rejection, :func:`collect`)."""
    try:
        files = _scan(base, folder)
    except UnsafeFolder as exc:
        return [_rejected_folder(sid, folder, base / folder, None, str(exc))]
    notebooks = [(rel, st) for rel, st in files if _is_notebook(rel)]
    if not notebooks:
        return [Submission(sid, folder, None, None, "missing", "the folder holds no notebook")]
    stamps = {rel[:-1]: (rel, st) for rel, st in files if rel[-1] == "timestamp.txt"}
    out: list[Submission] = []
    chosen: dict[str, Submission] = {}
    for rel, st in notebooks:
        path = base.joinpath(*rel)
        guess = _guess(rel, known)
        try:
            caps.check_size(rel[-1], st.st_size)  # by its size on disk, before a byte is read
            data = _read_file(base, rel, st, caps.file_size)
            nb = read_notebook(path, caps, data=data)
            stamp, stamp_note = None, ""
            if rel[:-1] in stamps:
                srel, sst = stamps[rel[:-1]]
                stamp = _read_file(base, srel, sst, MAX_TIMESTAMP_BYTES)
                if len(stamp) > MAX_TIMESTAMP_BYTES:
                    raise NotebookProblem(
                        f"{'/'.join(srel)} is over {MAX_TIMESTAMP_BYTES} bytes: not a timestamp"
                    )
                stamp, stamp_note = _readable_stamp(stamp, "/".join(srel))
        except UnsafeFolder as exc:
            return [_rejected_folder(sid, folder, path, guess, str(exc))]
        except NotebookProblem as exc:
            out.append(Submission(sid, folder, path, guess, "rejected", str(exc)))
            continue
        try:
            sub = _matched(sid, folder, path, guess, nb, known, releases)
        except Exception as exc:  # noqa: BLE001 - one student's file never stops the class's batch
            why = " ".join(str(exc).split())[:200]
            sub = Submission(
                sid,
                folder,
                path,
                guess,
                "rejected",
                f'the grader could not read file "{path.name}" ({type(exc).__name__}: {why}): not graded, '
                "look at it by hand",
            )
        if sub.status == "rejected":
            out.append(sub)
            continue
        sub.source = (base, rel, st)
        sub.digest = hashlib.sha256(data).hexdigest()
        sub.stamp = stamp
        if stamp_note:
            sub.reason = stamp_note
        previous = chosen.get(sub.assignment)
        if previous is None or _preferred(sub.path, previous.path, sub.assignment):
            if previous is not None:
                sub.reason = (
                    sub.reason + "; " if sub.reason else ""
                ) + f"also found {previous.path.name} (not graded)"
            chosen[sub.assignment] = sub
        else:
            previous.reason = (
                previous.reason + "; " if previous.reason else ""
            ) + f"also found {path.name} (not graded)"
    return out + list(chosen.values())


def _matched(sid, folder, path: Path, guess, nb, known: dict, releases) -> Submission:
    """The submission of a readable notebook: matched to its chapter by its cells, with its flags,
    or rejected when its cells belong to no chapter or to another than its name says."""
    actual = identify(nb, known)
    if actual is None:
        what = (
            "no nbgrader cells: was it copied into a new notebook?"
            if not grade_ids(nb)
            else ("its cells belong to no chapter of this course")
        )
        return Submission(sid, folder, path, guess, "rejected", f'file "{path.name}": {what}')
    if guess and actual != guess:
        return Submission(
            sid,
            folder,
            path,
            guess,
            "rejected",
            f'file "{path.name}" is named after {guess} but holds the exercises of {actual} '
            "(a different assignment)",
        )
    sub = Submission(sid, folder, path, actual, flags=flags(nb, (releases or {}).get(actual)))
    sub.ids = set(grade_ids(nb))
    return sub


def _readable_stamp(stamp: bytes, where: str) -> tuple[bytes | None, str]:
    """A timestamp.txt as nbgrader reads it (a date, parsed as nbgrader's ``parse_utc`` does), or
    None and a note: nbgrader fails the whole submission on one it cannot read (it calls a method
    its course directory does not have), so the notebook is graded without it, and the reason says
    so."""
    from dateutil.parser import parse

    try:
        parse(stamp.decode("utf-8").strip())
        return stamp, ""
    except (ValueError, OverflowError, TypeError):  # UnicodeDecodeError and dateutil's ParserError too
        shown = " ".join(stamp.decode("utf-8", "replace").split())[:40]
        return None, f'{where} is not a date ("{shown}"): graded without a submission time'


def _submitted_bytes(sub: Submission, caps: NotebookCaps | None = None) -> bytes:
    """The notebook collect read, read again the same way; UnsafeFolder if it is not the same file
    with the same bytes any more."""
    base, rel, st = sub.source
    data = _read_file(base, rel, st, (caps or NotebookCaps()).file_size)
    if hashlib.sha256(data).hexdigest() != sub.digest:
        raise UnsafeFolder(f"{'/'.join(rel)} changed after it was read: not graded")
    return data


def _preferred(a: Path, b: Path, assignment: str) -> bool:
    """Of two files for the same chapter, grade the one with the chapter's own name, else the first."""
    rank = lambda p: (p.name != f"{assignment}.ipynb", str(p))  # noqa: E731
    return rank(a) < rank(b)


def _rel(sub: Submission) -> str:
    if sub.path is None:
        return ""
    return str(Path(*sub.path.parts[-2:])) if sub.folder else sub.path.name
