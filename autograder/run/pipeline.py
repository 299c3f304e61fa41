"""nbgrader as the course runs it: one configuration for ``ekf-course grade`` and for plain nbgrader.

The repository's ``nbgrader_config.py`` calls :func:`configure`, and so does classroom grading, so an
instructor who runs ``nbgrader autograde`` / ``generate_feedback`` directly gets the same protections:

- the guarded executor (:class:`autograder.run.executor.GuardedExecute`) instead of ``Execute``, with each
  kernel in a bubblewrap sandbox (:mod:`autograder.run.sandbox`) unless ``sandbox=False`` (for plain nbgrader:
  the environment variable ``EKF_NO_SANDBOX=1``, which logs a warning for every notebook);
- a deleted test cell put back from the source (``OverwriteCells.add_missing_cells``);
- feedback with hidden tests cleared, its markdown cells and HTML outputs sanitized and a
  Content-Security-Policy on the page, its templates compiled once per process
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

import base64
import functools
import hashlib
import os
import re
import sys
from pathlib import Path

from jinja2 import BytecodeCache
from nbconvert.exporters import HTMLExporter
from nbgrader.preprocessors import NbGraderPreprocessor
from traitlets import default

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


#: The feedback page's template: nbgrader's ``feedback`` template (``index.html.j2`` on the
#: exporter's template path, where nbgrader's configuration puts it first) with its markdown cells
#: sanitized. nbgrader's own block renders a markdown cell as ``markdown2html | strip_files_prefix``
#: and leaves out the ``clean_html`` that nbconvert's classic template adds under ``sanitize_html``,
#: so a student's markdown cell reached the page as raw HTML (a ``<script>`` ran, a ``<style>``
#: faked the score). This is nbgrader's block with the cell's HTML sanitized last: after the markdown
#: is rendered (so that a ``[x](javascript:...)`` link is caught) and after ``strip_files_prefix``
#: (which turns ``files/javascript:...``, a harmless relative link, into ``javascript:...``). A
#: template, not a replaced ``markdown2html`` filter, because only the template runs after
#: ``strip_files_prefix``; ``clean_html`` is the exporter's (:func:`sanitize_feedback_html`).
FEEDBACK_TEMPLATE = """{%- extends 'index.html.j2' -%}
{% block markdowncell scoped %}
{%- set html_value = cell.source | markdown2html | strip_files_prefix | clean_html -%}
<div class="cell border-box-sizing text_cell rendered">
  {{ self.empty_in_prompt() }}
  {%- if 'nbgrader' in cell.metadata and (cell.metadata.nbgrader.solution or cell.metadata.nbgrader.grade or cell.metadata.nbgrader.task) -%}
  <div class="panel panel-primary nbgrader_cell">
    {{ nbgrader_heading(cell) }}
    <div class="panel-body">
      <div class="text_cell_render border-box-sizing rendered_html">
        {{ html_value }}
      </div>
    </div>
    {{ nbgrader_footer(cell) }}
  </div>
  {%- else -%}
  <div class="inner_cell">
    <div class="text_cell_render border-box-sizing rendered_html">
      {{ html_value }}
    </div>
  </div>
  {%- endif -%}
</div>
{% endblock markdowncell %}
"""

#: What the feedback page keeps of a notebook's HTML (a markdown cell, an HTML or markdown output):
#: what nbconvert's markdown renderer makes, headings with their anchors, paragraphs, lists,
#: definition lists, tables with their columns' alignment, images with a relative or web address,
#: code highlighted by pygments; everything else is shown escaped, as text. nbconvert's own
#: ``clean_html`` keeps less (no headings, paragraphs, images or table headers: it shows them as
#: ``&lt;h1&gt;``...), and keeps every ``class`` and ``id``, which a student could use to borrow the
#: page's own positioning (Bootstrap's ``navbar-fixed-top``) or the ids its links point at.
_FEEDBACK_TAGS = frozenset(
    "a abbr acronym b blockquote br code dd del div dl dt em h1 h2 h3 h4 h5 h6 hr i img kbd li ol p "
    "pre s span strong sub sup table tbody td th thead tr ul".split()
)
_FEEDBACK_ATTRIBUTES = {
    "a": {"href", "title"},
    "abbr": {"title"},
    "acronym": {"title"},
    "img": {"src", "alt", "title", "width", "height"},
    "th": {"style", "colspan", "rowspan"},  # style: the column's text-align, the only CSS kept
    "td": {"style", "colspan", "rowspan"},
}
_HEADINGS = frozenset({"h1", "h2", "h3", "h4", "h5", "h6"})


@functools.cache
def _feedback_classes() -> dict[str, frozenset[str]]:
    """The classes nbconvert's markdown renderer gives each element (code ``language-*`` aside)."""
    from pygments.token import STANDARD_TYPES

    return {
        "a": frozenset({"anchor-link"}),
        "div": frozenset({"highlight", "jp-Mermaid"}),
        "pre": frozenset({"mermaid"}),
        "li": frozenset({"task-list-item"}),
        "span": frozenset(name for name in STANDARD_TYPES.values() if name),  # pygments' tokens
    }


def _kept_attribute(tag: str, name: str, value: str) -> bool:
    """Whether the sanitizer keeps attribute ``name`` of a ``tag``: the sanitizer itself still drops
    every ``on*`` handler, a ``javascript:`` (or any non-web) address and a style other than
    ``text-align``, whatever this says."""
    if name in _FEEDBACK_ATTRIBUTES.get(tag, ()):
        return True
    if name == "id":
        return tag in _HEADINGS  # a heading's anchor
    if name == "class":
        kept = _feedback_classes().get(tag, frozenset())
        return all(c in kept or (tag == "code" and c.startswith("language-")) for c in value.split())
    return False


@functools.cache
def _sanitizer():
    from nbconvert.preprocessors.sanitize import SanitizeHTML

    return SanitizeHTML(tags=sorted(_FEEDBACK_TAGS), attributes=_kept_attribute, styles=["text-align"])


def sanitize_feedback_html(html) -> str:
    """``html`` as the feedback page shows it: cleaned by nbconvert's own sanitizer
    (``SanitizeHTML``, the same engine as its ``clean_html``) with the page's allowlist above. A
    ``data:`` address is dropped too (nbconvert's sanitizer keeps web addresses only), so an image
    attached to a student's markdown cell shows its alt text; the course's notebooks attach none."""
    html = html.decode() if isinstance(html, bytes) else str(html)
    return _sanitizer().sanitize_html_tags(html)


class FeedbackExporter(HTMLExporter):
    """nbconvert's HTML exporter with nbgrader's ``feedback`` template (as configured), its markdown
    cells and HTML outputs sanitized, and its Jinja templates compiled once per process instead of
    once per notebook.

    The page's template is :data:`FEEDBACK_TEMPLATE`, and its ``clean_html`` filter is
    :func:`sanitize_feedback_html`, so a markdown cell is sanitized always and an HTML or markdown
    output under ``sanitize_html`` (:func:`configure` sets it, and it is this exporter's default).
    :func:`offline_feedback` then gives the page its MathJax and its Content-Security-Policy.

    nbgrader makes a new exporter, hence a new Jinja environment, for each ``generate_feedback``, and
    compiling the nine templates of the feedback page took 0.1-0.2 s of every submission's job
    (``bench/README.md``). The compiled code is kept by template name and checked against the
    template's source (Jinja's bytecode cache), and every environment of this class is made the same
    way, so the page is the one a fresh environment renders. Classroom grading fills it before it
    forks the jobs (:func:`autograder.grading.job._warm_up`)."""

    _code = _TemplateCode()

    @default("raw_template")
    def _feedback_template(self):
        return FEEDBACK_TEMPLATE

    @default("sanitize_html")
    def _sanitized(self):
        return True

    def default_filters(self):
        yield from super().default_filters()
        yield ("clean_html", sanitize_feedback_html)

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
    "window.MathJax = {tex: {inlineMath: [['$', '$'], ['\\\\(', '\\\\)']], "
    "displayMath: [['$$', '$$'], ['\\\\[', '\\\\]']], processEscapes: true}, "
    "svg: {fontCache: 'global'}, options: {enableMenu: false}};"
)
#: A diagnosis (an error or printed output) wraps to the page instead of scrolling sideways.
_WRAP_CSS = (
    "<style>.output_area pre, .output_subarea pre { white-space: pre-wrap; overflow-wrap: anywhere; "
    "overflow-x: visible; }</style>"
)
#: What every feedback page forbids: plugins, a <base> that moves its relative links, forms, frames.
_CSP_ALWAYS = "object-src 'none'; base-uri 'none'; form-action 'none'; frame-src 'none'"


def feedback_csp(scripts: list[str] | None) -> str:
    """The Content-Security-Policy of a feedback page whose only scripts are ``scripts`` (their
    text, allowed by hash), or, for ``None``, of a page that loads nbconvert's MathJax from its CDN.

    With the course's MathJax inlined nothing else may run or load: no other script, inline or
    not, no event handler, no ``javascript:`` address; styles inline only (the page's and
    MathJax's); images inline or beside the page. The CDN's MathJax 2 loads further scripts, fonts
    and styles from the CDN as it goes, which no test here can follow offline, so that page's policy
    leaves scripts, styles, fonts and images alone and forbids only what neither needs."""
    if scripts is None:
        return _CSP_ALWAYS
    hashes = " ".join(
        "'sha256-" + base64.b64encode(hashlib.sha256(s.encode("utf-8")).digest()).decode() + "'"
        for s in scripts
    )
    return (
        f"default-src 'none'; script-src {hashes}; style-src 'unsafe-inline'; img-src 'self' data:; "
        f"font-src 'self' data:; {_CSP_ALWAYS}"
    )


def offline_feedback(html: str, mathjax: Path = FEEDBACK_MATHJAX) -> str:
    """A feedback page that reads offline: nbconvert's MathJax from a CDN replaced by the course's
    own copy, inlined (about 2 MB; without ``ekf-course setup``'s npm install the CDN stays),
    outputs wrapped to the page's width, and the page's Content-Security-Policy
    (:func:`feedback_csp`) first in its head."""
    scripts = None
    if mathjax.is_file() and _MATHJAX_BLOCK.search(html):
        # Read as text, a CR or CRLF is LF, as the HTML parser reads it in a script: the hash is of
        # what the browser runs.
        script = mathjax.read_text(encoding="utf-8")
        scripts = [_MATHJAX_CONFIG, script]
        block = "\n".join(f"<script>{s}</script>" for s in scripts)
        html = _MATHJAX_BLOCK.sub(lambda _: block, html, count=1)
    csp = f'<meta http-equiv="Content-Security-Policy" content="{feedback_csp(scripts)}">'
    html = html.replace("<head>", "<head>\n" + csp, 1)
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
