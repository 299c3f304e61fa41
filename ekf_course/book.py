"""Build the HTML book: ``ekf-course build`` runs Jupyter Book on the chapters' book forms
(:mod:`ekf_course.book_chapters`), with a line per executed notebook while it runs (:class:`Progress`),
then checks the built HTML (:func:`ekf_course.book_html.check_html`).

The book's execution is cached by Jupyter Book (jupyter-cache), so a rebuild with nothing changed
executes nothing; what a build and each chapter's release were made from is stamped in
``book/_build`` (:func:`is_fresh`, :func:`stale_releases`), so that nbgrader runs only for a chapter
whose source or release changed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from autograder.console import ANSI, Heartbeat
from autograder.course_files import RELEASE, REPO, SOURCE, chapters, files_digest, tree_files

from . import vendor
from .book_chapters import BuildError, write_if_changed
from .book_html import check_html, cited_claims, pages
from .release import ensure_tools_on_path

#: Environment of the kernels that execute the book: demos render their no-kernel form, and figures
#: are displayed inline (a non-interactive backend such as agg would display none of them).
BOOK_ENV = {"EKF_DEMO_MODE": "static", "MPLBACKEND": "module://matplotlib_inline.backend_inline"}
#: The book's kernels start from their own IPython profile (``IPYTHONDIR``), whose one startup file
#: renders figures the book's way (:mod:`ekf_course.figures`: legible text, alt text, a phone layout).
KERNEL_PROFILE = Path("_build") / "ipython"
KERNEL_STARTUP = (
    "# Written by `ekf-course build`: the book's kernels render figures with ekf_course.figures.\n"
    "from ekf_course import figures as _ekf_figures\n\n"
    "_ekf_figures.install()\n"
    "del _ekf_figures\n"
)
#: Written after a successful build: what it was built from (see :func:`inputs_fingerprint`).
STAMP = "ekf-build.json"


def build_jobs() -> int:
    """Sphinx processes that read (and so execute) the chapters at once: ``EKF_BUILD_JOBS`` if set
    (1 reads one page at a time; ``bench/bench_build.py`` compares the two), else one per core, up to 4.

    Jupyter Book 1's command line has no ``-j``; its ``build_sphinx`` takes ``jobs``. Sphinx reads in
    parallel only when more than five pages changed (a first build, a change to ``ekf_ref``), in
    chunks of pages; the book's extension declares the two Jupyter Book extensions that do not say
    so parallel-safe (``book/_ext/ekf_book/__init__.py``)."""
    raw = os.environ.get("EKF_BUILD_JOBS", "").strip()
    if not raw:
        return max(1, min(os.cpu_count() or 1, 4))
    if not raw.isdigit() or int(raw) < 1:
        raise BuildError(f"EKF_BUILD_JOBS must be a whole number of processes, 1 or more, not {raw!r}")
    return int(raw)


def jupyter_book_script(jobs: int) -> str:
    """``jupyter-book`` run by this interpreter, without the slow optional imports
    (:mod:`autograder.optional_imports`), reading with ``jobs`` processes."""
    return (
        "import functools, sys\n"
        "from autograder.optional_imports import skip_slow_optional_imports\n"
        "skip_slow_optional_imports()\n"
        "import jupyter_book.sphinx\n"
        f"jupyter_book.sphinx.build_sphinx = functools.partial(jupyter_book.sphinx.build_sphinx, jobs={jobs})\n"
        "sys.argv[0] = 'jupyter-book'\n"
        "from jupyter_book.cli.main import main\n"
        "main()"
    )


def html_dir(root: Path = REPO) -> Path:
    return root / "book" / "_build" / "html"


#: What Sphinx does not watch: a change to the book's extension or templates changes how every page
#: is read and written, and a change to a static file alone is not even copied (Sphinx stops at "no
#: targets are out of date"); so after any of them the next build re-reads and rewrites every page
#: (``jupyter-book build --all``, about 10 s with every notebook from the cache).
EXTENSION_PATHS = ("book/_ext", "book/_templates", "book/_static")


def extension_fingerprint(root: Path = REPO) -> str:
    return files_digest([path for name in EXTENSION_PATHS for path in tree_files(root / name)], root)


def _last_stamp(root: Path) -> dict:
    stamp = root / "book" / "_build" / STAMP
    try:
        return json.loads(stamp.read_text())
    except (OSError, ValueError):
        return {}


def write_kernel_profile(root: Path = REPO) -> Path:
    """The IPython profile folder of the book's kernels, with its startup file (written if changed)."""
    folder = root / "book" / KERNEL_PROFILE
    write_if_changed(folder / "profile_default" / "startup" / "00-ekf-figures.py", KERNEL_STARTUP.encode())
    return folder


#: Seconds of silence in Jupyter Book's log, while it reads the chapters, before a "still executing"
#: line, and between two.
QUIET_FOR = 15.0


class Progress:
    """Turns Jupyter Book's log, line by line, into a line per executed notebook (with its time),
    one for the notebooks taken from the cache, and one when the HTML is written. When Sphinx reads
    chapters in parallel their log arrives only when a chunk of them is done, so a silence of
    :data:`QUIET_FOR` seconds before the HTML is written gets a "still executing" line (its
    :attr:`heartbeat`, ticking while the build runs)."""

    READING = re.compile(r"^reading sources\.\.\. \[\s*\d+%\] (\S+)")
    EXECUTING = re.compile(r"^(\S+?\.ipynb): Executing notebook")
    EXECUTED = re.compile(r"^(\S+?\.ipynb): Executed notebook in ([\d.]+) seconds")
    FAILED = re.compile(r"^(\S+?\.ipynb).*: Executing notebook failed")
    CACHED = re.compile(r"^(\S+?\.ipynb): Using cached notebook")
    WRITING = re.compile(r"^writing output\.\.\. \[")

    def __init__(self, log, clock=time.perf_counter, jobs: int = 1):
        self.clock, self.start = clock, clock()
        self._log = log
        self.cached: list[str] = []
        self.executed: list[tuple[str, float]] = []
        self.writing = False
        self.jobs = jobs
        self.heartbeat = Heartbeat(self._still_executing, QUIET_FOR, clock=clock)
        self.heartbeat.restart()

    def log(self, text: str) -> None:
        with self.heartbeat.lock:
            self._log(text)
            if self.writing:
                self.heartbeat.stop()  # the pages are being written: no more "still executing"
            else:
                self.heartbeat.restart()

    def _at(self) -> str:
        return f"[{self.clock() - self.start:4.0f} s]"

    def _flush_cached(self) -> None:
        if self.cached:
            self.log(f"    {self._at()} {len(self.cached)} notebook(s) unchanged, outputs from the cache")
            self.cached = []

    def feed(self, line: str) -> None:
        line = ANSI.sub("", line).strip()
        with self.heartbeat.lock:
            if m := self.CACHED.match(line):
                self.cached.append(Path(m.group(1)).stem)
            elif m := self.EXECUTING.match(line):
                self._flush_cached()
                self.log(f"    {self._at()} executing {Path(m.group(1)).stem} ...")
            elif m := self.EXECUTED.match(line):
                name, seconds = Path(m.group(1)).stem, float(m.group(2))
                self.executed.append((name, seconds))
                self.log(f"    {self._at()} executed {name} in {seconds:.1f} s")
            elif m := self.FAILED.match(line):
                self.log(
                    f"    {self._at()} FAILED: {Path(m.group(1)).stem} (its traceback follows at the end)"
                )
            elif self.WRITING.match(line) and not self.writing:
                self._flush_cached()
                self.writing = True
                self.log(f"    {self._at()} writing the HTML pages")

    def _still_executing(self, seconds: float) -> None:
        self.log(
            f"    {self._at()} still executing and reading the chapters (up to {self.jobs} at a time) ..."
        )

    def close(self) -> None:
        self._flush_cached()


def execution_cache(root: Path = REPO) -> Path:
    return root / "book" / "_build" / ".jupyter_cache"


def ensure_execution_cache(root: Path = REPO) -> Path:
    """Create the execution cache's database, if there is none yet, before Sphinx starts.

    jupyter-cache creates it on first use, by looking whether the file exists and then creating its
    tables; Sphinx's parallel readers each do that on a first build, and the one that comes second
    fails with "table nbcache already exists", which ends the build. Created here, in one process,
    the readers only open it."""
    folder = execution_cache(root)
    if not (folder / "global.db").exists():
        from jupyter_cache import get_cache

        folder.mkdir(parents=True, exist_ok=True)
        get_cache(folder).db  # noqa: B018 - the property creates the database and its tables
    return folder


def build(root: Path = REPO, log=print) -> Path:
    """Run Jupyter Book (warnings are errors), then check the HTML; returns the HTML folder.

    Jupyter Book's log is read as it runs, so that ``log`` hears of every notebook executed."""
    absent = vendor.missing(root / "book" / "_vendor")
    if absent:
        raise BuildError(f"the book's offline assets are missing ({', '.join(absent)}): {vendor.SETUP_HINT}")
    ensure_tools_on_path()
    # Jupyter Book writes a failing notebook's traceback there and never removes it.
    shutil.rmtree(html_dir(root) / "reports", ignore_errors=True)
    env = {
        **os.environ,
        **BOOK_ENV,
        "IPYTHONDIR": str(write_kernel_profile(root)),
        "PYTHONUNBUFFERED": "1",  # the log arrives line by line, not when the build ends
    }
    jobs = build_jobs()
    ensure_execution_cache(root)
    cmd = [
        sys.executable,
        "-c",
        jupyter_book_script(jobs),
        "build",
        str(root / "book"),
        "-W",
        "-n",
        "--keep-going",
    ]
    extension = extension_fingerprint(root)
    if _last_stamp(root).get("extension") != extension:
        cmd.append("--all")
        log(
            "    the book's extension, templates or static files changed: every page is read again "
            "(outputs from the cache)"
        )
    start = time.perf_counter()
    progress = Progress(log, jobs=jobs)
    lines = []
    with subprocess.Popen(
        cmd, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
    ) as proc:
        with progress.heartbeat:
            for line in proc.stdout:
                lines.append(line)
                progress.feed(line)
    progress.close()
    elapsed = time.perf_counter() - start
    if proc.returncode != 0:
        out = ANSI.sub("", "".join(lines))
        tail = "\n".join(line for line in out.splitlines()[-60:] if "Kernel is running over TCP" not in line)
        raise BuildError(f"jupyter-book build failed after {elapsed:.0f} s:\n{tail}{_failed_cells(out)}")
    log(f"    jupyter-book build: {elapsed:.1f} s")
    html = html_dir(root)
    problems = check_html(html)
    if problems:
        listing = "\n".join(f"  {p}" for p in problems[:40])
        more = f"\n  ... and {len(problems) - 40} more" if len(problems) > 40 else ""
        raise BuildError(f"the built book has {len(problems)} problems:\n{listing}{more}")
    log(
        f"    checked {len(pages(html))} pages: links resolve, nothing fetched from the network, no nbgrader "
        f"markers, {sum(cited_claims(html).values())} cited numbers agree with their outputs"
    )
    record_execution_times(root, progress.executed)
    stamp = {"inputs": inputs_fingerprint(root), "extension": extension}
    (root / "book" / "_build" / STAMP).write_text(json.dumps(stamp) + "\n")
    return html


ERR_LOG = re.compile(r"traceback saved in: (\S+\.err\.log)")


def _failed_cells(log: str, lines: int = 12) -> str:
    """The end of each failing notebook's traceback (Jupyter Book only names the file holding it)."""
    parts = []
    for path in dict.fromkeys(ERR_LOG.findall(log)):
        try:
            text = ANSI.sub("", Path(path).read_text(errors="replace"))
        except OSError:
            continue
        tail = "\n".join(f"    {ln}" for ln in text.rstrip().splitlines()[-lines:])
        parts.append(f"\n\n{Path(path).name[: -len('.err.log')]}: the failing cell ends with\n{tail}")
    return "".join(parts)


#: Seconds each chapter's execution took, as the build's log reported it (``{notebook: seconds}``).
EXEC_TIMES = "ekf-exec-times.json"


def record_execution_times(root: Path, executed: list[tuple[str, float]]) -> None:
    path = root / "book" / "_build" / EXEC_TIMES
    try:
        known = json.loads(path.read_text())
    except (OSError, ValueError):
        known = {}
    known.update({f"{name}.ipynb": seconds for name, seconds in executed})
    path.write_text(json.dumps(known, indent=1, sort_keys=True) + "\n")


def execution_report(root: Path = REPO) -> list[tuple[str, float | None]]:
    """(notebook, seconds of its cached execution) for every chapter of the book; None if not cached.

    The seconds are those the build's log reported when it executed the notebook (a no-change
    rebuild reads one small file instead of hashing every notebook against the execution cache,
    about 0.8 s); a notebook the record does not know is looked up in the cache."""
    try:
        known = json.loads((root / "book" / "_build" / EXEC_TIMES).read_text())
    except (OSError, ValueError):
        known = {}
    paths = sorted((root / "book" / "chapters").glob("*.ipynb"))
    rows = {p.name: known[p.name] for p in paths if p.name in known}
    missing = [p for p in paths if p.name not in rows]
    if missing:
        import nbformat
        from jupyter_cache import get_cache

        cache = get_cache(execution_cache(root))
        for path in missing:
            try:
                record = cache.match_cache_notebook(nbformat.read(path, as_version=4))
            except KeyError:
                rows[path.name] = None
                continue
            rows[path.name] = (record.data or {}).get("execution_seconds")
        found = [(p.stem, rows[p.name]) for p in missing if rows[p.name] is not None]
        if found and (root / "book" / "_build").is_dir():
            record_execution_times(root, found)  # the next report needs no lookup
    return [(p.name, rows[p.name]) for p in paths]


# --- what a build was made from ---------------------------------------------------------------------

RELEASE_STAMP = "ekf-release.json"


def _release_key(root: Path, name: str) -> dict:
    from importlib.metadata import version  # not nbgrader itself: importing it takes seconds

    source = tree_files(root / SOURCE / name) + tree_files(root / "nbgrader_config.py")
    return {
        "in": files_digest(source, root, salt=version("nbgrader")),
        "out": files_digest(tree_files(root / RELEASE / name), root),
    }


def stale_releases(root: Path = REPO, names: list[str] | None = None) -> list[str]:
    """Chapters whose ``lessons/`` may not be what nbgrader makes of ``solutions/`` now: their
    source or their release changed since :func:`record_releases` (nbgrader takes seconds per
    chapter, so a rebuild skips the ones that did not)."""
    names = names or chapters(root)
    stamp = root / "book" / "_build" / RELEASE_STAMP
    known = json.loads(stamp.read_text()) if stamp.is_file() else {}
    return [n for n in names if known.get(n) != _release_key(root, n)]


def record_releases(root: Path = REPO, names: list[str] | None = None) -> None:
    names = names or chapters(root)
    stamp = root / "book" / "_build" / RELEASE_STAMP
    known = json.loads(stamp.read_text()) if stamp.is_file() else {}
    known.update({n: _release_key(root, n) for n in names})
    stamp.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps(known, indent=1, sort_keys=True) + "\n")


#: Inputs of the book (globs under the repository root); the stamp lets tests reuse a fresh build.
INPUT_GLOBS = (
    "solutions/**/*.ipynb",
    "lessons/**/*.ipynb",
    "ekf_ref/**/*.py",
    "autograder/**/*.py",
    "ekf_course/**/*.py",
    "book/*.md",
    "book/_config.yml",
    "book/_ext/**/*",
    "book/_static/*",
    "book/_templates/*",
    "book/_vendor/manifest.json",
)


def inputs_fingerprint(root: Path = REPO) -> str:
    return files_digest([path for pattern in INPUT_GLOBS for path in tree_files(root, pattern)], root)


def is_fresh(root: Path = REPO) -> bool:
    """True if ``book/_build/html`` was built by :func:`build` from the current inputs."""
    stamp = root / "book" / "_build" / STAMP
    if not stamp.is_file() or not (html_dir(root) / "index.html").is_file():
        return False
    return json.loads(stamp.read_text()).get("inputs") == inputs_fingerprint(root)
