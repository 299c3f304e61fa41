"""The book's build steps without building: book form, table of contents, HTML checks, assets."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import nbformat
import pytest
import yaml
from docutils import nodes
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from autograder.course_files import REPO
from ekf_course import book, book_chapters, book_html, vendor

# --- a small nbgrader source notebook -----------------------------------------------------------------

SOLUTION = '''def double(x):
    """Twice x."""
    ### BEGIN SOLUTION
    return 2 * x
    ### END SOLUTION'''
TEST = """check_double(double)
### BEGIN HIDDEN TESTS
check_double(double, seed="hidden")
### END HIDDEN TESTS"""
ANSWER = """The gain is negative because of the −1 in H.
=== BEGIN MARK SCHEME ===
Full marks for mentioning the sign of H.
=== END MARK SCHEME ==="""


def _source_notebook():
    cells = [
        new_markdown_cell("# Chapter 9 — Doubling"),
        new_code_cell("import numpy as np"),
        new_code_cell(SOLUTION),
        new_code_cell(TEST),
        new_markdown_cell(ANSWER),
    ]
    cells[2].metadata["nbgrader"] = {"solution": True, "grade": False, "grade_id": "ex1", "locked": False}
    cells[3].metadata["nbgrader"] = {"solution": False, "grade": True, "grade_id": "ex1_test", "points": 1}
    cells[4].metadata["nbgrader"] = {"solution": True, "grade": True, "grade_id": "ex2", "points": 1}
    return new_notebook(cells=cells)


@pytest.fixture
def form():
    return book_chapters.book_form(_source_notebook(), "ch09_doubling", "abc123")


def _by_source(nb, needle):
    return next(c for c in nb.cells if needle in c.source)


def test_solution_cell_loses_its_markers_and_folds_with_its_output_behind_show_solution(form):
    cell = _by_source(form, "def double")
    assert "BEGIN SOLUTION" not in cell.source and "END SOLUTION" not in cell.source
    assert "return 2 * x" in cell.source
    assert "hide-cell" in cell.metadata["tags"], "the solution's output must fold with it"
    assert cell.metadata["mystnb"]["code_prompt_show"] == "Show solution"
    assert cell.metadata["mystnb"]["code_prompt_hide"] == "Hide solution"


def test_test_cell_keeps_its_visible_check_and_loses_the_hidden_block(form):
    cell = _by_source(form, "check_double(double)")
    assert cell.source == "check_double(double)"
    text = nbformat.writes(form)
    for hidden in ("HIDDEN TESTS", 'seed="hidden"'):
        assert hidden not in text


def test_written_answer_folds_into_a_dropdown_without_the_mark_scheme(form):
    cell = _by_source(form, "The gain is negative")
    assert cell.source.startswith("````{admonition} Solution\n:class: dropdown solution")
    assert cell.source.rstrip().endswith("````")
    assert "MARK SCHEME" not in cell.source and "Full marks" not in cell.source


def test_no_nbgrader_metadata_survives(form):
    assert not any("nbgrader" in c.metadata for c in form.cells)


def test_note_under_the_title_links_the_lesson_and_names_the_check_command(form):
    assert form.cells[0].source.startswith("# Chapter 9")
    note = form.cells[1].source
    assert "{download}`Download the lesson notebook <downloads/ch09_doubling.ipynb>`" in note
    assert "ekf-course check ch09_doubling.ipynb" in note


def test_fingerprint_cell_is_removed_from_the_page(form):
    stamp = form.cells[2]
    assert "abc123" in stamp.source and stamp.metadata["tags"] == ["remove-cell"]


def test_book_form_is_byte_identical_between_runs():
    """The execution cache is keyed on the notebook: the same source must give the same bytes."""
    a = nbformat.writes(book_chapters.book_form(_source_notebook(), "ch09_doubling", "abc123"))
    b = nbformat.writes(book_chapters.book_form(_source_notebook(), "ch09_doubling", "abc123"))
    assert a == b


def test_book_form_of_every_real_chapter_has_no_markers_or_hidden_tests():
    for path in sorted((REPO / "solutions").glob("ch*/ch*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        text = nbformat.writes(book_chapters.book_form(nb, path.stem, "x"))
        for marker in ("BEGIN SOLUTION", "END SOLUTION", "HIDDEN TESTS", 'seed="hidden"', "MARK SCHEME"):
            assert marker not in text, f"{path.stem}: {marker}"


# --- table of contents and preparing book/ ------------------------------------------------------------


def test_toc_groups_chapters_into_the_lesson_parts_in_order(tmp_path):
    (tmp_path / "book").mkdir()
    book_chapters.write_toc(tmp_path, ["ch00_why", "ch03_tangent", "ch05_update", "ch10_limits"])
    toc = yaml.safe_load((tmp_path / "book" / "_toc.yml").read_text())
    assert toc["root"] == "intro"
    parts = [(p["caption"], [c["file"] for c in p["chapters"]]) for p in toc["parts"]]
    assert parts == [
        ("Foundations", ["chapters/ch00_why", "chapters/ch03_tangent"]),
        ("The extended Kalman filter", ["chapters/ch05_update"]),
        ("In practice", ["chapters/ch10_limits"]),
    ]


def _fake_course(root: Path, name="ch09_doubling"):
    for folder in ("solutions", "lessons"):
        (root / folder / name).mkdir(parents=True)
    nbformat.write(_source_notebook(), root / "solutions" / name / f"{name}.ipynb")
    nbformat.write(
        new_notebook(cells=[new_code_cell("raise NotImplementedError()")]),
        root / "lessons" / name / f"{name}.ipynb",
    )
    (root / "book").mkdir()
    for pkg in book_chapters.FINGERPRINT_PACKAGES:
        (root / pkg).mkdir()
        (root / pkg / "__init__.py").write_text("")
    (root / "nbgrader_config.py").write_text("")
    return name


def test_prepare_rewrites_nothing_when_nothing_changed(tmp_path):
    name = _fake_course(tmp_path)
    book_chapters.prepare(tmp_path)
    outputs = [
        tmp_path / "book" / "chapters" / f"{name}.ipynb",
        tmp_path / "book" / "chapters" / "downloads" / f"{name}.ipynb",
    ]
    for path in outputs:
        os.utime(path, (1_000_000, 1_000_000))
    changed = []
    book_chapters.prepare(tmp_path, log=changed.append)
    assert changed == []
    assert all(p.stat().st_mtime == 1_000_000 for p in outputs), (
        "an unchanged page was rewritten (Sphinx re-reads it)"
    )


def test_prepare_copies_the_release_as_the_download_and_drops_stale_chapters(tmp_path):
    name = _fake_course(tmp_path)
    stale = tmp_path / "book" / "chapters" / "ch99_gone.ipynb"
    stale.parent.mkdir(parents=True)
    stale.write_text("{}")
    book_chapters.prepare(tmp_path)
    download = tmp_path / "book" / "chapters" / "downloads" / f"{name}.ipynb"
    assert download.read_bytes() == (tmp_path / "lessons" / name / f"{name}.ipynb").read_bytes()
    assert not stale.exists()


def test_prepare_refuses_a_chapter_without_its_release(tmp_path):
    name = _fake_course(tmp_path)
    shutil.rmtree(tmp_path / "lessons" / name)
    with pytest.raises(book_chapters.BuildError, match="ekf-course release"):
        book_chapters.prepare(tmp_path)


def test_a_release_is_stale_after_its_source_or_its_output_changes(tmp_path):
    name = _fake_course(tmp_path)
    assert book.stale_releases(tmp_path) == [name]
    book.record_releases(tmp_path)
    assert book.stale_releases(tmp_path) == []
    source = tmp_path / "solutions" / name / f"{name}.ipynb"
    source.write_text(source.read_text().replace("Doubling", "Tripling"))
    assert book.stale_releases(tmp_path) == [name]
    book.record_releases(tmp_path)
    (tmp_path / "lessons" / name / f"{name}.ipynb").write_text("{}")
    assert book.stale_releases(tmp_path) == [name]


# --- checks of built HTML -----------------------------------------------------------------------------


def _site(root: Path, pages: dict[str, str]) -> Path:
    for rel, body in pages.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"<!DOCTYPE html><html><head></head><body>{body}</body></html>")
    return root


def test_link_check_accepts_files_anchors_and_outbound_links(tmp_path):
    html = _site(
        tmp_path,
        {
            "index.html": '<a href="chapters/a.html#sec-1">a</a><a href="#top">top</a><span id="top"></span>'
            '<a href="https://example.org/">out</a><a href="mailto:x@y.z">mail</a><img src="_static/f.png">',
            "chapters/a.html": '<h2 id="sec-1">1</h2><a href="../index.html">back</a><a href="./">dir</a>',
            "chapters/index.html": "",
        },
    )
    (html / "_static").mkdir()
    (html / "_static" / "f.png").write_bytes(b"png")
    assert book_html.check_links(html) == []


def test_link_check_reports_missing_files_anchors_and_network_fetches(tmp_path):
    html = _site(
        tmp_path,
        {
            "index.html": '<a href="chapters/missing.html">x</a><a href="other.html#nope">y</a>'
            '<script src="https://cdn.example.org/mathjax.js"></script>'
            '<link rel="stylesheet" href="//cdn.example.org/fa.css"><a href="/abs.html">z</a>',
            "other.html": '<p id="yes"></p>',
        },
    )
    problems = "\n".join(book_html.check_links(html))
    assert "missing file chapters/missing.html" in problems
    assert "no anchor #nope in other.html" in problems
    assert "loads https://cdn.example.org/mathjax.js from the network" in problems
    assert "loads //cdn.example.org/fa.css from the network" in problems
    assert "/abs.html is absolute" in problems


def test_content_check_flags_markers_release_code_and_widget_placeholders(tmp_path):
    html = _site(
        tmp_path,
        {
            "a.html": "<p>### BEGIN HIDDEN TESTS</p>",
            "b.html": '<div class="cell_input"><div class="highlight"><pre>raise NotImplementedError()</pre></div></div>',
            "c.html": '<script type="application/vnd.jupyter.widget-view+json">{}</script>',
            "d.html": "<p>Delete the <code>raise NotImplementedError()</code> line.</p>"
            '<div class="cell_input"><pre>try:\n    f()\nexcept NotImplementedError:\n    pass</pre></div>',
        },
    )
    problems = book_html.check_content(html)
    assert any(p.startswith("a.html") and "HIDDEN TESTS" in p for p in problems)
    assert any(p.startswith("b.html") and "NotImplementedError" in p for p in problems)
    assert any(p.startswith("c.html") and "ipywidgets" in p for p in problems)
    assert not any(p.startswith("d.html") for p in problems), "prose may mention it, code may catch it"


def test_page_weight_counts_the_html_and_the_local_files_it_loads(tmp_path):
    html = _site(tmp_path, {"p.html": '<script src="s.js"></script><img src="s.js"><a href="big.bin">x</a>'})
    (html / "s.js").write_bytes(b"x" * 1000)
    (html / "big.bin").write_bytes(b"x" * 10_000)
    [(name, own, total)] = book_html.page_weights(html)
    assert name == "p.html" and total == own + 1000


# --- offline assets and configuration ----------------------------------------------------------------


def test_missing_assets_are_listed_and_stop_the_build_with_the_setup_hint(tmp_path):
    assert set(vendor.missing(tmp_path)) == {*vendor.ENTRY_POINTS, vendor.MANIFEST}
    (tmp_path / "book").mkdir()
    with pytest.raises(book_chapters.BuildError, match="run `ekf-course setup` first"):
        book.build(root=tmp_path)


def test_the_execution_cache_exists_before_sphinx_reads_in_parallel(tmp_path, monkeypatch):
    """A first build's parallel readers each created the cache's tables, and the second one failed
    ("table nbcache already exists"); the build creates the database before it starts them."""
    import sqlite3
    import subprocess

    (tmp_path / "book").mkdir()
    monkeypatch.setattr(vendor, "missing", lambda folder: [])
    monkeypatch.setattr(book, "ensure_tools_on_path", lambda: None)
    seen = {}

    def started(cmd, **kwargs):
        db = book.execution_cache(tmp_path) / "global.db"
        with sqlite3.connect(db) as conn:
            seen["tables"] = {
                row[0] for row in conn.execute("select name from sqlite_master where type='table'")
            }
        raise RuntimeError("stop here")

    monkeypatch.setattr(subprocess, "Popen", started)
    with pytest.raises(RuntimeError, match="stop here"):
        book.build(root=tmp_path, log=lambda *_: None)
    assert "nbcache" in seen["tables"]
    # a second call keeps the database it finds (the cached executions in it)
    db = book.execution_cache(tmp_path) / "global.db"
    before = db.stat().st_mtime_ns
    book.ensure_execution_cache(tmp_path)
    assert db.stat().st_mtime_ns == before


def test_config_points_mathjax_and_widgets_at_vendored_files():
    config = yaml.safe_load((REPO / "book" / "_config.yml").read_text())["sphinx"]["config"]
    assert config["mathjax_path"] == vendor.MATHJAX_JS
    assert list(config["nb_ipywidgets_js"]) == [vendor.REQUIRE_JS, vendor.WIDGETS_JS]


def test_package_lock_pins_the_vendored_packages():
    package = json.loads((REPO / "book" / "package.json").read_text())
    lock = json.loads((REPO / "book" / "package-lock.json").read_text())
    for name, version in package["dependencies"].items():
        assert version[0].isdigit(), f"{name}: pin an exact version, not {version}"
        assert lock["packages"][f"node_modules/{name}"]["version"] == version


def test_copy_assets_keeps_only_what_pages_need(tmp_path):
    modules = tmp_path / "node_modules"
    files = {
        "mathjax/package.json": '{"version": "3.2.2"}',
        "mathjax/es5/tex-chtml.js": "",
        "mathjax/es5/tex-svg.js": "",
        "mathjax/es5/output/chtml/fonts/woff-v2/MathJax_Main-Regular.woff": "",
        "mathjax/es5/input/tex/extensions/cancel.js": "",
        "mathjax/es5/ui/menu.js": "",
        "mathjax/es5/a11y/explorer.js": "",
        "mathjax/es5/sre/mathmaps/en.json": "",
        "requirejs/package.json": '{"version": "2.3.8"}',
        "requirejs/require.js": "",
        "requirejs/bin/r.js": "",
        "@jupyter-widgets/html-manager/package.json": '{"version": "1.0.15"}',
        "@jupyter-widgets/html-manager/dist/embed-amd.js": "",
        "@jupyter-widgets/html-manager/dist/embed.js.map": "",
        "@jupyter-widgets/html-manager/dist/abc.woff2": "",
        "@jupyter-widgets/html-manager/dist/abc.woff": "",
    }
    for rel, text in files.items():
        (modules / rel).parent.mkdir(parents=True, exist_ok=True)
        (modules / rel).write_text(text)
    out = tmp_path / "_vendor"
    info = vendor.copy_assets(modules, out)
    kept = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()}
    assert vendor.missing(out) == []
    assert "mathjax/sre/mathmaps/en.json" in kept and "html-manager/abc.woff2" in kept
    assert not {"mathjax/tex-svg.js", "requirejs/bin/r.js", "html-manager/embed.js.map"} & kept
    assert info["packages"] == {
        "mathjax": "3.2.2",
        "requirejs": "2.3.8",
        "@jupyter-widgets/html-manager": "1.0.15",
    }


def test_the_sphinx_extension_strips_matplotlibs_cdn_stylesheet():
    import sys

    from docutils import nodes
    from matplotlib._animation_data import JS_INCLUDE

    sys.path.insert(0, str(REPO / "book" / "_ext"))
    try:
        import ekf_book
    finally:
        sys.path.pop(0)
    assert "font-awesome" in JS_INCLUDE, (
        "matplotlib's template changed: revisit ekf_book.offline.CDN_STYLESHEET"
    )
    doc = nodes.document(None, None)
    doc += nodes.raw("", JS_INCLUDE, format="html")
    ekf_book.offline.clean_raw_html(None, doc)
    text = doc.astext()
    assert "https://" not in text and "function Animation" in text


def test_setup_skips_npm_when_the_locked_versions_are_installed(tmp_path):
    packages = {
        "mathjax": "3.2.2",
        "requirejs": "2.3.8",
        "@jupyter-widgets/html-manager": "1.0.15",
        "axe-core": "4.14.1",
    }
    lock = {"packages": {f"node_modules/{n}": {"version": v} for n, v in packages.items()}}
    (tmp_path / "package-lock.json").write_text(json.dumps(lock))
    for name, version in packages.items():
        meta = tmp_path / "node_modules" / name / "package.json"
        meta.parent.mkdir(parents=True)
        meta.write_text(json.dumps({"version": version}))
    logged = []
    assert vendor.npm_install(tmp_path, log=logged.append) == tmp_path / "node_modules"
    assert logged == ["  npm packages already installed at the locked versions"]
    (tmp_path / "node_modules" / "mathjax" / "package.json").write_text('{"version": "3.2.1"}')
    assert not vendor._installed_as_locked(tmp_path)


# --- the extension: figures, accessibility, search ---------------------------------------------------


def _extension():
    import sys

    sys.path.insert(0, str(REPO / "book" / "_ext"))
    try:
        import ekf_book
    finally:
        sys.path.pop(0)
    return ekf_book


def test_tex_becomes_the_few_characters_a_reader_would_say():
    ext = _extension()
    assert ext.search.tex_to_text(r"\hat{\mathbf x}^-") == "x^-"
    assert ext.search.tex_to_text(r"\partial\varphi/\partial\theta = -1") == "∂φ/∂θ = -1"
    assert ext.search.tex_to_text(r"\frac{d_x}{r}") == "d_x/r"
    assert ext.search.tex_to_text(r"2 \times 3") == "2 × 3"


def _page_doctree():
    from docutils.frontend import get_default_settings
    from docutils.parsers.rst import Parser
    from docutils.utils import new_document

    doc = new_document("<test>", get_default_settings(Parser))
    section = nodes.section(ids=["sec-1"])
    section += nodes.title("", "", nodes.Text("Deriving "), nodes.math("", "H"))
    para = nodes.paragraph("", "", nodes.Text("the gain "), nodes.math("", "K"), nodes.Text(" is "))
    para += nodes.math("", r"\mathbf{negative}")
    para += nodes.Text(" here.")
    section += para
    section += nodes.math_block("", r"\begin{aligned} S &= H P H^\top \end{aligned}")
    code = nodes.container(nb_element="cell_code_source")
    code += nodes.literal_block("", "secret_solution = 42")
    section += code
    bundle = nodes.container(nb_element="mime_bundle")
    for mime, text in (
        ("text/plain", "<IPython.core.display.Markdown object>"),
        ("text/markdown", "NIS 1.99"),
    ):
        form = nodes.container(mime_type=mime)
        form += nodes.paragraph("", text)
        bundle += form
    section += bundle
    doc += section
    return doc


def test_search_text_is_prose_and_outputs_without_math_source_or_code():
    ext = _extension()
    html = ext.search._page_html(_page_doctree(), ["text/html", "text/markdown", "text/plain"])
    assert html.startswith('<section id="sec-1">Deriving H ')
    assert "the gain K is negative here." in " ".join(html.split())
    assert "NIS 1.99" in html
    for absent in ("aligned", "begin", "mathbf", "secret_solution", "IPython.core"):
        assert absent not in html


def test_math_is_left_out_of_the_index_and_the_page_is_restored_in_order():
    from sphinx.search import IndexBuilder

    ext = _extension()
    seen = {}

    def feed(self, docname, filename, title, doctree):
        seen["text"] = doctree.astext()

    doc = _page_doctree()
    before = doc.pformat()
    ext.search.index_without_math(feed)(None, "p", "p.html", "t", doc)
    assert "mathbf" not in seen["text"] and "aligned" not in seen["text"]
    assert "Deriving H" in seen["text"], "math in a title is indexed as its letters"
    assert doc.pformat() == before, "the page must be written with its math where it was"
    assert IndexBuilder.feed.__name__ in ("feed", "feed_without_math")


def test_a_figure_png_gives_its_image_alt_text_and_a_phone_twin(tmp_path):
    import matplotlib

    matplotlib.use("agg")
    import matplotlib.pyplot as plt
    from IPython.core import pylabtools

    from ekf_course import figures

    ext = _extension()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    axes[0].set_title("how wrong")
    png = figures.render_png(fig, pylabtools.print_figure)
    plt.close(fig)
    (tmp_path / "_build" / "jupyter_execute").mkdir(parents=True)
    (tmp_path / "_build" / "jupyter_execute" / "abc.png").write_bytes(png)
    doc = nodes.document(None, None)
    para = nodes.paragraph()
    para += nodes.image(uri="/_build/jupyter_execute/abc.png")
    doc += para

    class App:
        srcdir = str(tmp_path)

        class env:
            docname = "chapters/ch01"

    ext.images.describe_figures(App, doc)
    wide, narrow = list(doc.findall(nodes.image))
    [note] = [p for p in doc.findall(nodes.paragraph) if "ekf-narrow-note" in p["classes"]]
    assert note.astext().startswith("On a narrow screen the 2 panels of this figure are stacked")
    assert wide["uri"].endswith("abc-wide.png") and "ekf-wide" in wide["classes"]
    assert narrow["uri"].endswith("abc-narrow.png") and narrow["classes"] == ["ekf-narrow"]
    assert wide["alt"] == narrow["alt"] and "“how wrong”" in wide["alt"]
    assert wide["loading"] == narrow["loading"] == "lazy"
    served = (tmp_path / "_build" / "jupyter_execute" / "abc-wide.png").read_bytes()
    assert figures.NARROW_KEY not in figures.read_text_chunks(served), "the phone PNG is not sent twice"


def test_the_solution_toggle_has_no_label_hiding_its_text():
    ext = _extension()

    class Writer:
        body = []

    node = {"classes": ["tag_hide-cell"], "prompt_show": "Show solution", "prompt_hide": "Hide solution"}
    ext.accessibility.visit_hide_cell(Writer, node)
    html = "".join(Writer.body)
    assert "<summary>" in html and "aria-label" not in html
    assert '<p class="collapsed admonition-title">Show solution</p>' in html


def test_the_animation_slider_gets_a_name():
    from matplotlib._animation_data import DISPLAY_TEMPLATE

    ext = _extension()
    doc = nodes.document(None, None)
    html = DISPLAY_TEMPLATE.replace("{{", "{").replace("}}", "}").replace("{id}", "abc123")
    doc += nodes.raw("", html, format="html")
    ext.offline.clean_raw_html(None, doc)
    assert 'type="range" aria-label="Frame of the animation"' in doc.astext()


# --- build progress, setup, serve, the command line ----------------------------------------------------

JB_LOG = """\x1b[01mreading sources... \x1b[39;49;00m[  8%] \x1b[35mchapters/ch00_why\x1b[39;49;00m
/r/book/chapters/ch00_why.ipynb: Using cached notebook: ID=1 [mystnb]
\x1b[01mreading sources... \x1b[39;49;00m[ 17%] \x1b[35mchapters/ch01_recap\x1b[39;49;00m
/r/book/chapters/ch01_recap.ipynb: Executing notebook using local CWD [mystnb]
/r/book/chapters/ch01_recap.ipynb: Executed notebook in 3.25 seconds [mystnb]
/r/book/chapters/ch02_models.ipynb: WARNING: Executing notebook failed: CellExecutionError [mystnb.exec]
writing output...
\x1b[01mwriting output... \x1b[39;49;00m[ 50%] \x1b[32mchapters/ch00_why\x1b[39;49;00m
\x1b[01mwriting output... \x1b[39;49;00m[100%] \x1b[32mchapters/ch01_recap\x1b[39;49;00m
"""


def test_build_progress_is_a_line_per_executed_notebook_with_its_time():
    lines = []
    clock = iter(range(100))
    progress = book.Progress(lines.append, clock=lambda: next(clock))
    for line in JB_LOG.splitlines():
        progress.feed(line)
    progress.close()
    text = "\n".join(lines)
    assert "executing ch01_recap ..." in text and "executed ch01_recap in 3.2 s" in text
    assert "1 notebook(s) unchanged, outputs from the cache" in text
    assert "FAILED: ch02_models" in text
    assert text.count("writing the HTML pages") == 1, "the [mo] builder's 'writing output...' is not the HTML"
    assert progress.executed == [("ch01_recap", 3.25)]


def test_a_silent_stretch_of_the_build_gets_a_still_running_line_and_the_html_stage_none():
    lines, now = [], [0.0]
    progress = book.Progress(lines.append, clock=lambda: now[0], jobs=2)
    now[0] = 10.0
    progress.heartbeat.tick()
    assert lines == [], "ten seconds of silence is not yet worth a line"
    now[0] = 16.0
    progress.heartbeat.tick()
    assert len(lines) == 1 and "still executing and reading the chapters (up to 2 at a time)" in lines[0]
    assert "16 s" in lines[0]
    now[0] = 20.0
    progress.heartbeat.tick()
    assert len(lines) == 1, "the silence is counted from the last line printed"
    progress.feed("ch00.ipynb: Executed notebook in 3.00 seconds [mystnb]")
    now[0] = 40.0
    progress.feed("writing output... [ 50%] chapters/ch00")
    now[0] = 80.0
    progress.heartbeat.tick()
    assert not any("still" in line for line in lines[2:]), "writing the pages is announced once, not ticked"


def test_build_jobs_is_one_per_core_up_to_four_or_the_variable_and_a_bad_value_is_named(monkeypatch):
    monkeypatch.delenv("EKF_BUILD_JOBS", raising=False)
    monkeypatch.setattr(book.os, "cpu_count", lambda: 16)
    assert book.build_jobs() == 4
    monkeypatch.setattr(book.os, "cpu_count", lambda: None)
    assert book.build_jobs() == 1
    monkeypatch.setenv("EKF_BUILD_JOBS", "3")
    assert book.build_jobs() == 3
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv("EKF_BUILD_JOBS", bad)
        with pytest.raises(book_chapters.BuildError, match=f"EKF_BUILD_JOBS must be a whole number.*{bad!r}"):
            book.build_jobs()
    assert "jobs=3)" in book.jupyter_book_script(3)


def test_setup_says_why_before_it_installs_chromium_and_no_browser_skips_it(monkeypatch):
    calls = []
    monkeypatch.setattr(vendor, "chromium_path", lambda: None)
    monkeypatch.setattr(vendor.os, "geteuid", lambda: 0)
    monkeypatch.setattr(vendor.shutil, "which", lambda name: f"/usr/bin/{name}")
    monkeypatch.setattr(vendor.subprocess, "run", lambda cmd, **kw: calls.append(cmd))
    logged = []
    assert vendor.ensure_chromium(log=logged.append, install=False) is None
    assert calls == [] and logged == []
    vendor.ensure_chromium(log=logged.append)
    assert "system-wide with apt-get, because the browser tests" in logged[0]
    assert "--no-browser" in logged[1]
    assert calls[-1][:2] == ["apt-get", "install"], "it says so before apt-get runs"


def test_the_browser_tests_skip_with_the_reason_when_chromium_is_missing():
    import subprocess
    import sys

    env = {**os.environ, "EKF_CHROMIUM": "/nonexistent/chromium"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "no:xdist",
            "-o",
            "addopts=--import-mode=importlib",
            "-rs",
            "-q",
            str(REPO / "tests" / "book" / "test_browser.py::test_search_finds_a_chapter_offline[Jacobian]"),
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "1 skipped" in proc.stdout, proc.stdout[-2000:]
    assert "Chromium is not installed: the browser tests need it" in proc.stdout


def test_axe_core_is_installed_for_the_tests_but_never_vendored_into_the_book():
    assert "axe-core" in json.loads((REPO / "book" / "package.json").read_text())["dependencies"]
    assert all(package != "axe-core" for package, *_ in vendor.ASSETS)
    assert vendor.TEST_PACKAGES == ("axe-core",)


def test_setup_reinstalls_when_the_test_only_package_is_missing(tmp_path):
    packages = {"mathjax": "3.2.2", "requirejs": "2.3.8", "@jupyter-widgets/html-manager": "1.0.15"}
    lock = {"packages": {f"node_modules/{n}": {"version": v} for n, v in packages.items()}}
    lock["packages"]["node_modules/axe-core"] = {"version": "4.14.1"}
    (tmp_path / "package-lock.json").write_text(json.dumps(lock))
    for name, version in packages.items():
        meta = tmp_path / "node_modules" / name / "package.json"
        meta.parent.mkdir(parents=True)
        meta.write_text(json.dumps({"version": version}))
    assert not vendor._installed_as_locked(tmp_path), "axe-core is missing: npm ci must run"
    meta = tmp_path / "node_modules" / "axe-core" / "package.json"
    meta.parent.mkdir(parents=True)
    meta.write_text(json.dumps({"version": "4.14.1"}))
    assert vendor._installed_as_locked(tmp_path)
    assert vendor.axe_js(tmp_path) is None  # the script itself is not there in this fake install


def test_serve_answers_on_loopback_only(tmp_path):
    import threading
    import urllib.request

    from ekf_course import serve

    (tmp_path / "index.html").write_text("<p>the book</p>")
    server = serve.make_server(tmp_path, 0)
    try:
        assert server.server_address[0] == "127.0.0.1"
        threading.Thread(target=server.serve_forever, daemon=True).start()
        url = serve.url_of(server)
        assert url.startswith("http://127.0.0.1:")
        assert urllib.request.urlopen(url + "index.html", timeout=5).read() == b"<p>the book</p>"
    finally:
        server.shutdown()
        server.server_close()


def test_serve_without_a_build_says_to_build(monkeypatch, tmp_path, capsys):
    from ekf_course import cli

    monkeypatch.setattr(book, "html_dir", lambda root=None: tmp_path / "none")
    assert cli.main(["serve"]) == 1
    assert "run `ekf-course build` first" in capsys.readouterr().out


def test_serve_prints_the_url_and_stops_on_ctrl_c(monkeypatch, tmp_path, capsys):
    from ekf_course import cli, serve

    (tmp_path / "index.html").write_text("x")
    monkeypatch.setattr(book, "html_dir", lambda root=None: tmp_path)

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(serve.http.server.ThreadingHTTPServer, "serve_forever", interrupted)
    assert cli.main(["serve", "--port", "0"]) == 0
    out = capsys.readouterr().out
    assert "open http://127.0.0.1:" in out and "Ctrl-C stops" in out and "stopped" in out


@pytest.mark.parametrize("command", ["setup", "build", "serve", "release", "check", "grade"])
def test_every_sub_command_has_a_description(command, capsys):
    from ekf_course import cli

    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    text = capsys.readouterr().out
    usage, _, rest = text.partition("\n\n")
    description = rest.split("\n\n")[0]
    assert len(description.split()) >= 12 and not description.startswith(("positional", "options")), text
