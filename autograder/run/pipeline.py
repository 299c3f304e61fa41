"""nbgrader as the course runs it: one configuration for ``ekf-course grade`` and for plain nbgrader.

The repository's ``nbgrader_config.py`` calls :func:`configure`, and so does classroom grading, so an
instructor who runs ``nbgrader autograde`` / ``generate_feedback`` directly gets the same protections:

- the guarded executor (:class:`autograder.run.executor.GuardedExecute`) instead of ``Execute``, with each
  kernel in a bubblewrap sandbox (:mod:`autograder.run.sandbox`) unless ``sandbox=False`` (for plain nbgrader:
  the environment variable ``EKF_NO_SANDBOX=1``, which logs a warning for every notebook);
- a deleted test cell put back from the source (``OverwriteCells.add_missing_cells``);
- feedback with hidden tests cleared and HTML sanitized, its templates compiled once per process
  (:class:`FeedbackExporter`), and an output nbconvert's ANSI filter would fail on stripped of its
  escape sequences (:class:`PrintableAnsi`);
- :class:`RestoreHiddenTests` before ``OverwriteCells``, so that nbgrader's "checksum has changed"
  warning fires only for a test cell a student actually edited;
- ``nbgrader validate`` that survives a kernel ignoring the interrupt, with a timeout message that
  says which cell may hang (:func:`configure_validate`);
- nbgrader's ``alembic`` found however Jupyter was started (:func:`ensure_alembic`): a new gradebook
  runs it by name from PATH, and ``.venv/bin/jupyter lab`` does not put ``.venv/bin`` there, so
  formgrader's first page hung on a 500 and left the gradebook without its ``alembic_version``.

Why that warning fired for every test cell: ``generate_assignment`` records each locked cell's source and
checksum in the gradebook *with* its hidden tests, then removes them (``ClearHiddenTests``) for the
release. At autograde ``OverwriteCells`` compares the submitted cell (without hidden tests) with that
checksum: they always differ for a cell that had hidden tests, so nbgrader warned and restored the
source even for an untouched notebook. :class:`RestoreHiddenTests` puts the recorded source back
silently where the submitted cell is exactly what the release handed out, which nbgrader would have
done anyway; an edited cell still differs and is still reported and restored by nbgrader.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

from jinja2 import BytecodeCache
from nbconvert.exporters import HTMLExporter
from nbgrader.preprocessors import NbGraderPreprocessor

from ..course_files import REPO
from .sandbox import NO_SANDBOX_ENV


class RestoreHiddenTests(NbGraderPreprocessor):
    """Give an untouched locked cell back the source the gradebook recorded (hidden tests included)."""

    def preprocess(self, nb, resources):
        from nbgrader.api import Gradebook

        self._notebook = resources["nbgrader"]["notebook"]
        self._assignment = resources["nbgrader"]["assignment"]
        with Gradebook(resources["nbgrader"]["db_url"]) as gb:
            self._gradebook = gb
            return super().preprocess(nb, resources)

    def preprocess_cell(self, cell, resources, index):
        from nbgrader.api import MissingEntry
        from nbgrader.preprocessors import ClearHiddenTests

        meta = cell.metadata.get("nbgrader", {})
        gid = meta.get("grade_id")
        if not gid or not meta.get("locked"):
            return cell, resources
        try:
            source = self._gradebook.find_source_cell(gid, self._notebook, self._assignment)
        except MissingEntry:
            return cell, resources
        if not source.locked or source.cell_type != cell.cell_type or cell.source == source.source:
            return cell, resources
        released = type(cell)(source=source.source, cell_type=source.cell_type, metadata={})
        try:
            ClearHiddenTests(enforce_metadata=False)._remove_hidden_test_region(released)
        except RuntimeError:  # unbalanced markers in the source: leave it to nbgrader
            return cell, resources
        if cell.source == released.source:
            cell.source = source.source
        return cell, resources


class _TemplateCode(BytecodeCache):
    """Jinja's compiled templates, kept in this process (and in every job forked from it)."""

    def __init__(self):
        self.code: dict[str, bytes] = {}

    def load_bytecode(self, bucket):
        if bucket.key in self.code:
            bucket.bytecode_from_string(self.code[bucket.key])

    def dump_bytecode(self, bucket):
        self.code[bucket.key] = bucket.bytecode_to_string()


class PrintableAnsi(NbGraderPreprocessor):
    """Strip the escape sequences of an output that nbconvert's ANSI filter cannot turn into HTML.

    nbconvert 7's ``ansi2html`` raises ``IndexError`` on a colour code that ends where its colour
    should follow (``\\x1b[38m``, ``\\x1b[1;48m``), and one such output would fail the whole feedback
    page (the submission keeps its grade, the student gets no page). Only a text that fails is
    changed, and only in the feedback: the autograded notebook keeps what the kernel printed."""

    def preprocess(self, nb, resources):
        for cell in nb.cells:
            for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
                if "text" in out:
                    out["text"] = _printable(out["text"])
                if "traceback" in out:
                    out["traceback"] = [_printable(line) for line in out["traceback"]]
                data = out.get("data") or {}
                if isinstance(data.get("text/plain"), str):
                    data["text/plain"] = _printable(data["text/plain"])
        return nb, resources


def _printable(text):
    from nbconvert.filters.ansi import ansi2html, strip_ansi

    if not isinstance(text, str) or "\x1b" not in text:
        return text
    try:
        ansi2html(text)
    except Exception:  # noqa: BLE001 - whatever the filter raises, the page must be made
        return strip_ansi(text).replace("\x1b", "")
    return text


class FeedbackExporter(HTMLExporter):
    """nbconvert's HTML exporter (with nbgrader's ``feedback`` template, as configured), whose Jinja
    templates are compiled once per process instead of once per notebook.

    nbgrader makes a new exporter, hence a new Jinja environment, for each ``generate_feedback``, and
    compiling the nine templates of the feedback page took 0.1-0.2 s of every submission's job
    (``bench/README.md``). The compiled code is kept by template name and checked against the
    template's source (Jinja's bytecode cache), and every environment of this class is made the same
    way, so the page is the one a fresh environment renders. Classroom grading fills it before it
    forks the jobs (:func:`autograder.grading.job._warm_up`)."""

    _code = _TemplateCode()

    def _create_environment(self):
        environment = super()._create_environment()
        environment.bytecode_cache = self._code
        return environment

    def from_notebook_node(self, nb, resources=None, **kw):
        output, resources = super().from_notebook_node(nb, resources, **kw)
        return offline_feedback(output), resources


#: The MathJax of a feedback page, from the book's npm install (``ekf-course setup``): the SVG
#: build, which carries its fonts, so it works inlined (nbgrader releases only the HTML file).
FEEDBACK_MATHJAX = REPO / "book/node_modules/mathjax/es5/tex-svg.js"
_MATHJAX_BLOCK = re.compile(r"<!-- Load mathjax -->.*?<!-- End of mathjax configuration -->", re.S)
_MATHJAX_CONFIG = (
    "<script>window.MathJax = {tex: {inlineMath: [['$', '$'], ['\\\\(', '\\\\)']], "
    "displayMath: [['$$', '$$'], ['\\\\[', '\\\\]']], processEscapes: true}, "
    "svg: {fontCache: 'global'}, options: {enableMenu: false}};</script>"
)
#: A diagnosis (an error or printed output) wraps to the page instead of scrolling sideways.
_WRAP_CSS = (
    "<style>.output_area pre, .output_subarea pre { white-space: pre-wrap; overflow-wrap: anywhere; "
    "overflow-x: visible; }</style>"
)


def offline_feedback(html: str, mathjax: Path = FEEDBACK_MATHJAX) -> str:
    """A feedback page that reads offline: nbconvert's MathJax from a CDN replaced by the course's
    own copy, inlined (about 2 MB; without ``ekf-course setup``'s npm install the CDN stays), and
    outputs wrapped to the page's width."""
    if mathjax.is_file() and _MATHJAX_BLOCK.search(html):
        script = mathjax.read_text(encoding="utf-8")
        block = f"{_MATHJAX_CONFIG}\n<script>{script}</script>"
        html = _MATHJAX_BLOCK.sub(lambda _: block, html, count=1)
    return html.replace("</head>", _WRAP_CSS + "\n</head>", 1)


def configure(cfg, *, sandbox: bool = True, limits=None, timeout: int | None = None):
    """Set the course's autograde and feedback pipeline on the traitlets config ``cfg``."""
    from nbconvert.preprocessors import CSSHTMLHeaderPreprocessor
    from nbgrader.converters.autograde import Autograde
    from nbgrader.preprocessors import ClearHiddenTests, Execute, GetGrades, OverwriteCells

    from .executor import GuardedExecute

    if timeout is not None:
        cfg.Execute.timeout = timeout
    cfg.Execute.interrupt_on_timeout = True
    cfg.Execute.raise_on_iopub_timeout = False
    cfg.OverwriteCells.add_missing_cells = True
    traits = Autograde.class_traits()
    sanitize = traits["sanitize_preprocessors"].default()
    at = sanitize.index(OverwriteCells)
    cfg.Autograde.sanitize_preprocessors = sanitize[:at] + [RestoreHiddenTests] + sanitize[at:]
    cfg.Autograde.autograde_preprocessors = [
        GuardedExecute if p is Execute else p for p in traits["autograde_preprocessors"].default()
    ]
    cfg.GuardedExecute.sandbox = bool(sandbox)
    cfg.GuardedExecute.judge = True  # every test cell is decided in the grading process
    if limits is not None:
        cfg.SandboxedKernelManager.memory = str(limits.memory)
        cfg.SandboxedKernelManager.max_procs = limits.procs
        cfg.SandboxedKernelManager.max_file_size = str(limits.file_size)
        cfg.SandboxedKernelManager.cpu_time = limits.cpu_time
        cfg.SandboxedKernelManager.scratch = str(limits.scratch)
    configure_validate(cfg)
    ensure_alembic()
    cfg.GenerateFeedback.preprocessors = [
        GetGrades,
        ClearHiddenTests,
        PrintableAnsi,
        CSSHTMLHeaderPreprocessor,
    ]
    cfg.GenerateFeedback.exporter_class = FeedbackExporter
    cfg.HTMLExporter.sanitize_html = True  # a cell's <script> output must not run in the reader's browser
    return cfg


def ensure_alembic() -> None:
    """Put this interpreter's bin folder (where pip put ``alembic``) first on PATH, if it is not on it.

    nbgrader runs ``alembic heads`` by name when it creates a gradebook. Called by :func:`configure`,
    so by every ``nbgrader_config.py`` of the course: formgrader and the Assignments tab read it in
    the Jupyter server's own process, before they open the gradebook."""
    bindir = str(Path(sys.executable).parent)
    if bindir not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = bindir + os.pathsep + os.environ.get("PATH", "")


def configure_validate(cfg) -> None:
    """``nbgrader validate`` with this configuration (run from the repository root).

    nbgrader's validator runs the notebook with its own ``Execute`` (not the guarded executor: it
    is the student's check of their own notebook). With nbgrader's default
    ``raise_on_iopub_timeout = True`` a cell that ignores the interrupt (``signal.signal(SIGINT,
    SIG_IGN)`` and a loop) ended the whole validation with a traceback ("nbgrader encountered a
    fatal error"); ``Execute.raise_on_iopub_timeout = False`` above keeps it going, and every later
    test cell then fails with the timeout. Its message, nbgrader's "No reply from kernel before
    timeout", is replaced for the validator alone (``Validator.Execute``, so grading keeps its own
    messages) by one that says an earlier cell may be the one still running. The line width is
    left at nbgrader's 90: a failed check's message is wrapped to fit it in the kernel
    (:mod:`autograder.nbgrader_validate`), which also reaches students whose nbgrader does not
    read this file."""
    from ..nbgrader_validate import wrap_message

    text = (
        "CellTimeoutError: no answer from the kernel before the timeout. This cell, or an earlier "
        "one still running (an infinite loop? a cell that ignores the interrupt?), was "
        "interrupted; `ekf-course check NOTEBOOK` names the cell that hangs."
    )
    lines = wrap_message(text)
    lines[0] = "\x1b[0;31mCellTimeoutError\x1b[0m" + lines[0][len("CellTimeoutError") :]
    cfg.Validator.Execute.error_on_timeout = {"ename": "CellTimeoutError", "evalue": "", "traceback": lines}


def sandbox_wanted() -> bool:
    """For plain nbgrader: sandboxed unless ``EKF_NO_SANDBOX=1``."""
    return os.environ.get(NO_SANDBOX_ENV, "").strip() not in ("1", "true", "yes")
