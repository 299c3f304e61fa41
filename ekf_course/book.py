"""Build the HTML book from the solution notebooks.

Jupyter Book cannot read outside ``book/`` and would show nbgrader's markers as they are, so each
solution notebook is copied into ``book/chapters/`` in its book form first:

- solution cells lose their ``### BEGIN/END SOLUTION`` lines and fold, with their output, behind
  "Show solution" (markdown answers fold into a "Solution" dropdown);
- test cells lose their hidden block entirely (it never reaches the HTML);
- a note under the title links the downloadable lesson notebook (the release) and says how to
  check it;
- a removed cell carries a fingerprint of ``ekf_ref`` and ``autograder``, so the execution cache
  is invalidated when the code a chapter runs changes, not only when the notebook does.

The book's execution is cached by Jupyter Book (jupyter-cache), and a book form is rewritten only
when it changed, so a rebuild with nothing changed executes and re-reads nothing.

After Jupyter Book succeeds, the built HTML is checked (:func:`check_html`): every internal link
resolves to a file and an anchor, no page loads anything from the network, no nbgrader marker and
no ipywidgets placeholder reached a page.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urldefrag, urlsplit

from . import vendor
from .release import REPO, chapters, ensure_tools_on_path

BOOK = REPO / "book"
SOLUTION_MARKER = re.compile(r"^\s*### (BEGIN|END) SOLUTION\s*$")
HIDDEN_BLOCK = re.compile(
    r"^[ \t]*### BEGIN HIDDEN TESTS.*?^[ \t]*### END HIDDEN TESTS[ \t]*\n?", re.M | re.S
)
MARK_SCHEME = re.compile(
    r"^[ \t]*=== BEGIN MARK SCHEME ===.*?^[ \t]*=== END MARK SCHEME ===[ \t]*\n?", re.M | re.S
)
FINGERPRINT_PACKAGES = ("ekf_ref", "autograder")
#: Files outside those packages that change what a chapter's outputs are: how the book's kernels
#: render figures.
FINGERPRINT_FILES = ("ekf_course/figures.py", "ekf_course/prose.py")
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
#: Folding prompts of a solution cell (other folded cells keep myst-nb's "Show code cell ...").
SOLUTION_PROMPTS = {"code_prompt_show": "Show solution", "code_prompt_hide": "Hide solution"}
#: Written after a successful build: what it was built from (see :func:`inputs_fingerprint`).
STAMP = "ekf-build.json"


#: Optional imports that cost seconds and that nothing in the build uses: jsonschema loads
#: ``rfc3987_syntax`` (IRI formats) when it is installed, and that builds a grammar at import (2-3 s
#: here, paid by every process that imports nbformat). Validation of notebooks never checks IRIs.
SLOW_OPTIONAL_MODULES = ("rfc3987_syntax",)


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
    """``jupyter-book`` run by this interpreter, without :data:`SLOW_OPTIONAL_MODULES`, reading with
    ``jobs`` processes."""
    return (
        "import functools, sys\n"
        f"for name in {SLOW_OPTIONAL_MODULES!r}: sys.modules.setdefault(name, None)\n"
        "import jupyter_book.sphinx\n"
        f"jupyter_book.sphinx.build_sphinx = functools.partial(jupyter_book.sphinx.build_sphinx, jobs={jobs})\n"
        "sys.argv[0] = 'jupyter-book'\n"
        "from jupyter_book.cli.main import main\n"
        "main()"
    )


def skip_slow_optional_imports() -> None:
    """Make :data:`SLOW_OPTIONAL_MODULES` unimportable in this process (unless already imported)."""
    for name in SLOW_OPTIONAL_MODULES:
        sys.modules.setdefault(name, None)


class BuildError(RuntimeError):
    """The book did not build; the message carries the tail of Jupyter Book's log."""


def library_fingerprint(root: Path = REPO) -> str:
    """Hash of every Python file of the packages the chapters import, and of the kernels' figure code."""
    digest = hashlib.sha256()
    files = [path for pkg in FINGERPRINT_PACKAGES for path in sorted((root / pkg).rglob("*.py"))]
    files += [root / name for name in FINGERPRINT_FILES if (root / name).is_file()]
    for path in files:
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def strip_solution_markers(source: str) -> str:
    return "\n".join(line for line in source.splitlines() if not SOLUTION_MARKER.match(line))


def strip_hidden_tests(source: str) -> str:
    return HIDDEN_BLOCK.sub("", source).rstrip() + "\n"


def fold_markdown_answer(source: str) -> str:
    """A written answer (a markdown solution cell) as a dropdown, without nbgrader's mark scheme."""
    body = MARK_SCHEME.sub("", source).strip()
    fence = "`" * max(4, 1 + max((len(m) for m in re.findall(r"`{3,}", body)), default=0))
    return f"{fence}{{admonition}} Solution\n:class: dropdown solution\n\n{body}\n{fence}"


def book_form(nb, name: str, fingerprint: str):
    """The book version of a solution notebook (a new notebook object)."""
    import nbformat

    nb = nbformat.from_dict(nb)
    for cell in nb.cells:
        meta = cell.metadata.get("nbgrader", {})
        if cell.cell_type == "code" and meta.get("solution"):
            cell.source = strip_solution_markers(cell.source)
            # hide-cell folds the output too: a solution cell that prints would show the answer.
            tags = set(cell.metadata.get("tags", [])) - {"hide-input", "hide-output"}
            cell.metadata["tags"] = sorted(tags | {"hide-cell"})
            cell.metadata["mystnb"] = {**cell.metadata.get("mystnb", {}), **SOLUTION_PROMPTS}
        if cell.cell_type == "markdown" and meta.get("solution"):
            cell.source = fold_markdown_answer(cell.source)
        if cell.cell_type == "code" and meta.get("grade"):
            cell.source = strip_hidden_tests(cell.source).rstrip("\n")
        cell.metadata.pop("nbgrader", None)
    note = nbformat.v4.new_markdown_cell(
        ":::{note}\n"
        f"This chapter is an exercise notebook. {{download}}`Download the lesson notebook <downloads/{name}.ipynb>`, "
        "open it in JupyterLab, fill in the exercise cells and run the test cell under each one; then check "
        f"the whole notebook from a terminal with `ekf-course check {name}.ipynb`. "
        "Here, each solution is folded behind *Show solution*.\n:::"
    )
    stamp = nbformat.v4.new_code_cell(
        f"# library fingerprint {fingerprint}: re-executes the page when the code changes"
    )
    stamp.metadata["tags"] = ["remove-cell"]
    first_md = next((i for i, c in enumerate(nb.cells) if c.cell_type == "markdown"), -1)
    nb.cells.insert(first_md + 1, note)
    nb.cells.insert(first_md + 2, stamp)
    for cell in nb.cells:  # deterministic ids keep the cache key stable between runs
        cell.pop("id", None)
    nb.nbformat_minor = 4
    return nb


#: The table of contents: parts in the order of the lesson, each holding chapter numbers.
PARTS = (
    ("Foundations", range(0, 4)),
    ("The extended Kalman filter", range(4, 7)),
    ("In practice", range(7, 11)),
)


def write_toc(root: Path, names: list[str]) -> Path:
    """Generate ``book/_toc.yml`` from the chapters that exist, so it can never list a missing one."""
    lines = [
        "# Generated by `ekf-course build` from solutions/: do not edit.",
        "format: jb-book",
        "root: intro",
        "parts:",
    ]
    for caption, numbers in PARTS:
        members = [n for n in names if int(n[2:4]) in numbers]
        if members:
            lines += [f'  - caption: "{caption}"', "    chapters:"]
            lines += [f"      - file: chapters/{n}" for n in members]
    if (root / "book" / "glossary.md").is_file():
        lines += ['  - caption: "Reference"', "    chapters:", "      - file: glossary"]
    _write_if_changed(root / "book" / "_toc.yml", ("\n".join(lines) + "\n").encode())
    return root / "book" / "_toc.yml"


def _write_if_changed(path: Path, data: bytes) -> bool:
    """Write ``data`` unless the file already holds it: an untouched file keeps its mtime, so Sphinx
    does not re-read the page."""
    if path.is_file() and path.read_bytes() == data:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return True


def prepare(root: Path = REPO, names: list[str] | None = None, log=None) -> list[Path]:
    """Write the book forms, the downloadable lessons and the table of contents (each only if it
    changed; ``log`` hears which did)."""
    import nbformat

    names = names or chapters(root)
    out = root / "book" / "chapters"
    downloads = out / "downloads"
    fingerprint = library_fingerprint(root)
    written = []
    for name in names:
        lesson = root / "lessons" / name / f"{name}.ipynb"
        if not lesson.exists():
            raise BuildError(f"{lesson.relative_to(root)} is missing: run `ekf-course release` first")
        src = nbformat.read(root / "solutions" / name / f"{name}.ipynb", as_version=4)
        target = out / f"{name}.ipynb"
        changed = _write_if_changed(
            target, (nbformat.writes(book_form(src, name, fingerprint)) + "\n").encode()
        )
        changed |= _write_if_changed(downloads / lesson.name, lesson.read_bytes())
        if changed and log:
            log(f"    changed: {name}")
        written.append(target)
    keep = {f"{n}.ipynb" for n in names}
    for stale in [*out.glob("*.ipynb"), *downloads.glob("*.ipynb")]:
        if stale.name not in keep:
            stale.unlink()
    write_toc(root, names)
    return written


def html_dir(root: Path = REPO) -> Path:
    return root / "book" / "_build" / "html"


#: What Sphinx does not watch: a change to the book's extension or templates changes how every page
#: is read and written, and a change to a static file alone is not even copied (Sphinx stops at "no
#: targets are out of date"); so after any of them the next build re-reads and rewrites every page
#: (``jupyter-book build --all``, about 10 s with every notebook from the cache).
EXTENSION_PATHS = ("book/_ext", "book/_templates", "book/_static")


def extension_fingerprint(root: Path = REPO) -> str:
    digest = hashlib.sha256()
    for name in EXTENSION_PATHS:
        for path in sorted((root / name).rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts:
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _last_stamp(root: Path) -> dict:
    stamp = root / "book" / "_build" / STAMP
    try:
        return json.loads(stamp.read_text())
    except (OSError, ValueError):
        return {}


def write_kernel_profile(root: Path = REPO) -> Path:
    """The IPython profile folder of the book's kernels, with its startup file (written if changed)."""
    folder = root / "book" / KERNEL_PROFILE
    _write_if_changed(folder / "profile_default" / "startup" / "00-ekf-figures.py", KERNEL_STARTUP.encode())
    return folder


class Progress:
    """Turns Jupyter Book's log, line by line, into a line per executed notebook (with its time),
    one for the notebooks taken from the cache, and one when the HTML is written."""

    READING = re.compile(r"^reading sources\.\.\. \[\s*\d+%\] (\S+)")
    EXECUTING = re.compile(r"^(\S+?\.ipynb): Executing notebook")
    EXECUTED = re.compile(r"^(\S+?\.ipynb): Executed notebook in ([\d.]+) seconds")
    FAILED = re.compile(r"^(\S+?\.ipynb).*: Executing notebook failed")
    CACHED = re.compile(r"^(\S+?\.ipynb): Using cached notebook")
    WRITING = re.compile(r"^writing output\.\.\. \[")

    def __init__(self, log, clock=time.perf_counter, jobs: int = 1):
        self.clock, self.start = clock, clock()
        self.last_line = self.start
        self._log = log
        self.cached: list[str] = []
        self.executed: list[tuple[str, float]] = []
        self.writing = False
        self.jobs = jobs
        self.lock = threading.Lock()

    def log(self, text: str) -> None:
        self.last_line = self.clock()
        self._log(text)

    def _at(self) -> str:
        return f"[{self.clock() - self.start:4.0f} s]"

    def _flush_cached(self) -> None:
        if self.cached:
            self.log(f"    {self._at()} {len(self.cached)} notebook(s) unchanged, outputs from the cache")
            self.cached = []

    def feed(self, line: str) -> None:
        line = ANSI.sub("", line).strip()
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
            self.log(f"    {self._at()} FAILED: {Path(m.group(1)).stem} (its traceback follows at the end)")
        elif self.WRITING.match(line) and not self.writing:
            self._flush_cached()
            self.writing = True
            self.log(f"    {self._at()} writing the HTML pages")

    def tick(self, quiet_for: float = 15.0) -> None:
        """Called every few seconds while the build runs: when Sphinx reads chapters in parallel,
        their log arrives only when a chunk of them is done, so a silent stretch gets a line."""
        now = self.clock()
        if not self.writing and now - self.last_line >= quiet_for:
            self.log(
                f"    {self._at()} still executing and reading the chapters (up to {self.jobs} at a time) ..."
            )

    def close(self) -> None:
        self._flush_cached()


def _beat(progress: Progress, done: threading.Event, every: float = 5.0) -> None:
    while not done.wait(every):
        with progress.lock:
            progress.tick()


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
        done = threading.Event()
        heartbeat = threading.Thread(target=_beat, args=(progress, done), daemon=True)
        heartbeat.start()
        try:
            for line in proc.stdout:
                lines.append(line)
                with progress.lock:
                    progress.feed(line)
        finally:
            done.set()
            heartbeat.join()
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


ANSI = re.compile(r"\x1b\[[0-9;]*m")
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

        cache = get_cache(root / "book" / "_build" / ".jupyter_cache")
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


def _tree_hash(*paths: Path) -> str:
    digest = hashlib.sha256()
    for base in paths:
        files = sorted(p for p in base.rglob("*") if p.is_file()) if base.is_dir() else [base]
        for path in files:
            if path.is_file() and ".ipynb_checkpoints" not in path.parts:
                digest.update(path.name.encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _release_key(root: Path, name: str) -> dict:
    from importlib.metadata import version  # not nbgrader itself: importing it takes seconds

    source = _tree_hash(root / "solutions" / name, root / "nbgrader_config.py") + version("nbgrader")
    return {"in": source, "out": _tree_hash(root / "lessons" / name)}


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
    digest = hashlib.sha256()
    for pattern in INPUT_GLOBS:
        for path in sorted(root.glob(pattern)):
            if path.is_file() and "__pycache__" not in path.parts and ".ipynb_checkpoints" not in path.parts:
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def is_fresh(root: Path = REPO) -> bool:
    """True if ``book/_build/html`` was built by :func:`build` from the current inputs."""
    stamp = root / "book" / "_build" / STAMP
    if not stamp.is_file() or not (html_dir(root) / "index.html").is_file():
        return False
    return json.loads(stamp.read_text()).get("inputs") == inputs_fingerprint(root)


# --- checks of the built HTML ------------------------------------------------------------------------

#: Never in a page: nbgrader's markers. The release's stub ``raise NotImplementedError`` is looked
#: for in code cells only: prose may explain it, and code after an exercise may catch it.
RELEASE_STUB = re.compile(r"raise\s+NotImplementedError")
NBGRADER_MARKERS = (
    "BEGIN SOLUTION",
    "END SOLUTION",
    "BEGIN HIDDEN TESTS",
    "END HIDDEN TESTS",
    "BEGIN MARK SCHEME",
    "YOUR CODE HERE",
    "YOUR ANSWER HERE",
)
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"
#: Attributes that make the browser fetch something, by tag (``<a href>`` is only followed).
RESOURCE_ATTRS = {
    "script": "src",
    "img": "src",
    "iframe": "src",
    "source": "src",
    "video": "src",
    "audio": "src",
    "embed": "src",
    "input": "src",
}
FETCHING_LINK_RELS = {"stylesheet", "preload", "icon", "shortcut", "modulepreload", "prefetch", "manifest"}
SKIP_SCHEMES = ("mailto:", "javascript:", "data:", "tel:")


class _PageParser(HTMLParser):
    """A page's ids, links and code text; and its outputs (text and image alt text, in page order)
    with the cited numbers in them (:func:`check_claims`).

    An output's phone form (``ekf-narrow``: a figure's twin image, a demo's second animation) says
    again what its wide form says, so its text is left out: a label would occur twice."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.ids: set[str] = set()
        self.links: list[tuple[str, str, bool]] = []  # (tag, url, fetched by the browser)
        self._in_code = 0
        self.code_text: list[str] = []
        self.outputs: list[list[str]] = []  # text pieces of each .cell_output
        self.claims: list[dict] = []  # label, nth, text, output (index of the output holding it)
        self._in_output = 0
        self._in_narrow = 0  # depth inside a <div class="ekf-narrow">
        self._claim = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        classes = (a.get("class") or "").split()
        for key in ("id", "name"):
            if a.get(key) and (key == "id" or tag == "a"):
                self.ids.add(a[key])
        if tag == "a" and a.get("href") is not None:
            self.links.append((tag, a["href"], False))
        elif tag == "link" and a.get("href"):
            rels = set((a.get("rel") or "").lower().split())
            self.links.append((tag, a["href"], bool(rels & FETCHING_LINK_RELS)))
        elif tag in RESOURCE_ATTRS and a.get(RESOURCE_ATTRS[tag]):
            self.links.append((tag, a[RESOURCE_ATTRS[tag]], True))
        if tag == "div" and (self._in_code or "cell_input" in classes):
            self._in_code += 1
        if tag == "div":
            if self._in_output:
                self._in_output += 1
            elif "cell_output" in classes:
                self._in_output = 1
                self.outputs.append([])
            if self._in_narrow:
                self._in_narrow += 1
            elif "ekf-narrow" in classes:
                self._in_narrow = 1
        if not self._in_output or self._in_narrow or "ekf-narrow" in classes:
            return
        if tag == "img" and a.get("alt"):
            self.outputs[-1].append(" " + a["alt"] + " ")
        if tag == "span" and "ekf-cites" in classes:
            self._claim = {
                "label": a.get("data-label", ""),
                "nth": int(a.get("data-nth") or 1),
                "text": "",
                "output": len(self.outputs) - 1,
            }

    def handle_endtag(self, tag):
        if self._in_code and tag == "div":
            self._in_code -= 1
        if tag == "span" and self._claim is not None:
            self.claims.append(self._claim)
            self._claim = None
        if tag == "div" and self._in_output:
            self._in_output -= 1
        if tag == "div" and self._in_narrow:
            self._in_narrow -= 1

    def handle_data(self, data):
        if self._in_code:
            self.code_text.append(data)
        if self._in_output and not self._in_narrow:
            self.outputs[-1].append(data)
            if self._claim is not None:
                self._claim["text"] += data


def pages(html: Path) -> list[Path]:
    """The book's HTML pages (not the themes' templates under ``_static``)."""
    return sorted(
        p for p in html.rglob("*.html") if p.relative_to(html).parts[0] not in ("_static", "_sources")
    )


_PARSED: dict[tuple, _PageParser] = {}


def _parse(path: Path) -> _PageParser:
    """A page's ids, links and code text (parsed once per version of the file)."""
    stat = path.stat()
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    if key not in _PARSED:
        parser = _PageParser()
        parser.feed(path.read_text(encoding="utf-8"))
        parser.close()
        _PARSED[key] = parser
    return _PARSED[key]


def check_links(html: Path) -> list[str]:
    """Broken internal links and network fetches of every page, as readable lines (empty: all good).

    Needs no network: an internal ``href``/``src`` must name a file of the build and, for an HTML
    target with a ``#fragment``, an element with that id; a resource the browser would load by
    itself (script, stylesheet, image...) must not be on another host. Outbound ``<a>`` links to
    other sites are allowed and not followed.
    """
    html = html.resolve()
    parsed = {p: _parse(p) for p in pages(html)}
    ids = {p: parser.ids for p, parser in parsed.items()}
    problems = []
    for page, parser in parsed.items():
        rel = page.relative_to(html)
        for tag, url, fetched in parser.links:
            url = url.strip()
            if not url or url.lower().startswith(SKIP_SCHEMES):
                continue
            parts = urlsplit(url)
            if parts.scheme or parts.netloc:
                if fetched:
                    problems.append(f"{rel}: <{tag}> loads {url} from the network")
                continue
            path, fragment = urldefrag(url)
            path = unquote(urlsplit(path).path)
            if not path:
                target = page
            elif path.startswith("/"):
                problems.append(
                    f"{rel}: <{tag}> {url} is absolute (breaks when the book is not at the site root)"
                )
                continue
            else:
                target = (page.parent / path).resolve()
            if target.is_dir():
                target = target / "index.html"
            if html not in target.parents and target != html:
                problems.append(f"{rel}: <{tag}> {url} points outside the book")
                continue
            if not target.is_file():
                problems.append(f"{rel}: <{tag}> {url} -> missing file {target.relative_to(html)}")
                continue
            fragment = unquote(fragment)
            if fragment and target.suffix == ".html":
                known = ids.get(target)
                if known is None:
                    known = _parse(target).ids
                if fragment not in known:
                    problems.append(
                        f"{rel}: <{tag}> {url} -> no anchor #{fragment} in {target.relative_to(html)}"
                    )
    return problems


def check_content(html: Path) -> list[str]:
    """nbgrader markers, ``raise NotImplementedError`` in code, or ipywidgets placeholders on any page."""
    problems = []
    for page in pages(html):
        rel = page.relative_to(html)
        text = page.read_text(encoding="utf-8")
        for marker in NBGRADER_MARKERS:
            if marker in text:
                problems.append(f"{rel}: contains nbgrader's {marker!r}")
        code = "".join(_parse(page).code_text)
        if RELEASE_STUB.search(code):
            problems.append(
                f"{rel}: a code cell raises NotImplementedError (a release cell reached the book?)"
            )
        if WIDGET_VIEW in text:
            problems.append(
                f"{rel}: an ipywidgets output, which is a dead control without a kernel: show demos through "
                "ekf_display.demos.Demo (static under EKF_DEMO_MODE=static) or tag the cell remove-output"
            )
    return problems


# --- numbers in prose that restate another output ----------------------------------------------------

#: A number as prose and printouts write it (``−`` or ``-``, ``6.4e-05``, ``0.`` from numpy).
NUMBER = re.compile(r"[-\u2212+]?\d+(?:\.\d*)?(?:[eE][-\u2212+]?\d+)?")


def _number(text: str) -> tuple[float, float]:
    """(value, resolution) of a number as written: ``3.32`` is 3.32 to 0.01, ``6.4e-05`` to 1e-06."""
    text = text.replace("\u2212", "-")
    mantissa, _, exponent = text.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return float(text), 10.0 ** (int(exponent or 0) - decimals)


def _cited_number(outputs: list[str], claim: dict) -> tuple[str | None, str]:
    """The number a claim cites, and where it was found (or None and why not)."""
    label = " ".join(claim["label"].split())
    here = claim["output"]
    others = sorted((i for i in range(len(outputs)) if i != here), key=lambda i: (i > here, abs(i - here)))
    for i in others:
        text = outputs[i]
        if label not in text:
            continue
        if text.count(label) > 1:
            return None, f"{label!r} occurs {text.count(label)} times in output {i + 1}: cite a longer label"
        numbers = NUMBER.findall(text[text.index(label) + len(label) :])
        if len(numbers) < claim["nth"]:
            return None, f"output {i + 1} has fewer than {claim['nth']} numbers after {label!r}"
        return numbers[claim["nth"] - 1], f"output {i + 1} ({text[:70].strip()!r}...)"
    return None, f"no other output on the page contains {label!r}"


def check_claims(html: Path) -> list[str]:
    """Cited numbers (:func:`ekf_course.prose.cited`) that disagree with the output they cite.

    A page's computed prose marks a number that restates another output with the label the number
    follows there. The cited output is the nearest one above the sentence whose text (or image
    alternative text: a figure's titles and legend) contains the label, else the nearest below;
    its ``nth`` number after the label must equal the prose's number to the precision of the less
    precise of the two.
    """
    problems = []
    for page in pages(html):
        parser = _parse(page)
        outputs = [" ".join("".join(parts).split()) for parts in parser.outputs]
        rel = page.relative_to(html)
        for claim in parser.claims:
            said = claim["text"].strip()
            cited, where = _cited_number(outputs, claim)
            if cited is None:
                problems.append(f"{rel}: the prose's {said} cites {claim['label']!r}, but {where}")
                continue
            try:
                (a, res_a), (b, res_b) = _number(said), _number(cited)
            except ValueError:
                problems.append(f"{rel}: the cited text {said!r} is not a number")
                continue
            if abs(a - b) > 0.5 * max(res_a, res_b) * (1 + 1e-9) + 1e-12:
                problems.append(
                    f"{rel}: the prose says {said} where {where} says {cited} "
                    f"(number {claim['nth']} after {claim['label']!r})"
                )
    return problems


def cited_claims(html: Path) -> dict[str, int]:
    """How many cited numbers each page has (pages without any are left out)."""
    counts = {}
    for page in pages(html):
        parser = _parse(page)
        if parser.claims:
            counts[str(page.relative_to(html))] = len(parser.claims)
    return counts


def check_html(html: Path) -> list[str]:
    return check_links(html) + check_content(html) + check_claims(html)


def page_weights(html: Path) -> list[tuple[str, int, int]]:
    """(page, bytes of its HTML, bytes of the HTML plus every local file it loads by itself)."""
    html = html.resolve()
    rows = []
    for page in pages(html):
        total = page.stat().st_size
        seen = set()
        for _, url, fetched in _parse(page).links:
            parts = urlsplit(url)
            if not fetched or parts.scheme or parts.netloc or not parts.path:
                continue
            target = (page.parent / unquote(parts.path)).resolve()
            if target.is_file() and target not in seen:
                seen.add(target)
                total += target.stat().st_size
        rows.append((str(page.relative_to(html)), page.stat().st_size, total))
    return rows
