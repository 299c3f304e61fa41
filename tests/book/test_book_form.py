"""The book's build steps without building: book form, table of contents, HTML checks, assets."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import nbformat
import pytest
import yaml
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from ekf_course import book, vendor
from ekf_course.release import REPO

# --- a small nbgrader source notebook -----------------------------------------------------------------

SOLUTION = '''def double(x):
    """Twice x."""
    ### BEGIN SOLUTION
    return 2 * x
    ### END SOLUTION'''
TEST = """check_double(double)
### BEGIN HIDDEN TESTS
from autograder.guard import fresh_checks
_fresh = fresh_checks()
_fresh.check_double(double, seed=_fresh.grading_seed())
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
    return book.book_form(_source_notebook(), "ch09_doubling", "abc123")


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
    for hidden in ("HIDDEN TESTS", "fresh_checks", "grading_seed"):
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
    a = nbformat.writes(book.book_form(_source_notebook(), "ch09_doubling", "abc123"))
    b = nbformat.writes(book.book_form(_source_notebook(), "ch09_doubling", "abc123"))
    assert a == b


def test_book_form_of_every_real_chapter_has_no_markers_or_hidden_tests():
    for path in sorted((REPO / "solutions").glob("ch*/ch*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        text = nbformat.writes(book.book_form(nb, path.stem, "x"))
        for marker in ("BEGIN SOLUTION", "END SOLUTION", "HIDDEN TESTS", "fresh_checks", "MARK SCHEME"):
            assert marker not in text, f"{path.stem}: {marker}"


# --- table of contents and preparing book/ ------------------------------------------------------------


def test_toc_groups_chapters_into_the_lesson_parts_in_order(tmp_path):
    (tmp_path / "book").mkdir()
    book.write_toc(tmp_path, ["ch00_why", "ch03_tangent", "ch05_update", "ch10_limits"])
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
    for pkg in book.FINGERPRINT_PACKAGES:
        (root / pkg).mkdir()
        (root / pkg / "__init__.py").write_text("")
    (root / "nbgrader_config.py").write_text("")
    return name


def test_prepare_rewrites_nothing_when_nothing_changed(tmp_path):
    name = _fake_course(tmp_path)
    book.prepare(tmp_path)
    outputs = [
        tmp_path / "book" / "chapters" / f"{name}.ipynb",
        tmp_path / "book" / "chapters" / "downloads" / f"{name}.ipynb",
    ]
    for path in outputs:
        os.utime(path, (1_000_000, 1_000_000))
    changed = []
    book.prepare(tmp_path, log=changed.append)
    assert changed == []
    assert all(p.stat().st_mtime == 1_000_000 for p in outputs), (
        "an unchanged page was rewritten (Sphinx re-reads it)"
    )


def test_prepare_copies_the_release_as_the_download_and_drops_stale_chapters(tmp_path):
    name = _fake_course(tmp_path)
    stale = tmp_path / "book" / "chapters" / "ch99_gone.ipynb"
    stale.parent.mkdir(parents=True)
    stale.write_text("{}")
    book.prepare(tmp_path)
    download = tmp_path / "book" / "chapters" / "downloads" / f"{name}.ipynb"
    assert download.read_bytes() == (tmp_path / "lessons" / name / f"{name}.ipynb").read_bytes()
    assert not stale.exists()


def test_prepare_refuses_a_chapter_without_its_release(tmp_path):
    name = _fake_course(tmp_path)
    shutil.rmtree(tmp_path / "lessons" / name)
    with pytest.raises(book.BuildError, match="ekf-course release"):
        book.prepare(tmp_path)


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
    assert book.check_links(html) == []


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
    problems = "\n".join(book.check_links(html))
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
    problems = book.check_content(html)
    assert any(p.startswith("a.html") and "HIDDEN TESTS" in p for p in problems)
    assert any(p.startswith("b.html") and "NotImplementedError" in p for p in problems)
    assert any(p.startswith("c.html") and "ipywidgets" in p for p in problems)
    assert not any(p.startswith("d.html") for p in problems), "prose may mention it, code may catch it"


def test_page_weight_counts_the_html_and_the_local_files_it_loads(tmp_path):
    html = _site(tmp_path, {"p.html": '<script src="s.js"></script><img src="s.js"><a href="big.bin">x</a>'})
    (html / "s.js").write_bytes(b"x" * 1000)
    (html / "big.bin").write_bytes(b"x" * 10_000)
    [(name, own, total)] = book.page_weights(html)
    assert name == "p.html" and total == own + 1000


# --- offline assets and configuration ----------------------------------------------------------------


def test_missing_assets_are_listed_and_stop_the_build_with_the_setup_hint(tmp_path):
    assert set(vendor.missing(tmp_path)) == {*vendor.ENTRY_POINTS, vendor.MANIFEST}
    (tmp_path / "book").mkdir()
    with pytest.raises(book.BuildError, match="run `ekf-course setup` first"):
        book.build(root=tmp_path)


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
    assert "font-awesome" in JS_INCLUDE, "matplotlib's template changed: revisit ekf_book.CDN_STYLESHEET"
    doc = nodes.document(None, None)
    doc += nodes.raw("", JS_INCLUDE, format="html")
    ekf_book.strip_cdn_stylesheets(None, doc)
    text = doc.astext()
    assert "https://" not in text and "function Animation" in text


def test_setup_skips_npm_when_the_locked_versions_are_installed(tmp_path):
    packages = {"mathjax": "3.2.2", "requirejs": "2.3.8", "@jupyter-widgets/html-manager": "1.0.15"}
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
