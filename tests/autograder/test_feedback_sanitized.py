"""A student's markdown cell cannot script or restyle the feedback page, and the course's own still reads.

nbgrader's feedback template renders markdown cells without the ``clean_html`` that nbconvert adds
under ``sanitize_html``; the course's exporter (``autograder.run.pipeline.FeedbackExporter``)
sanitizes them after rendering, and the page's Content-Security-Policy lets only its own MathJax run.
The corpus's markdown attack (``markdown-xss`` in ``autograder/fixtures/attacks.py``) goes through
nbgrader's autograde (without a kernel: the page does not depend on what ran) and
``generate_feedback`` with the configuration of ``ekf-course grade``'s jobs (the local pool and a
Dask worker run the same job) and with the repository's ``nbgrader_config.py``; nbgrader's own
exporter, given the same notebook, shows the attack raw (so the checks can fail). The course's own
markdown (a chapter with a table) keeps its headings, math and tables.

Slow: the attack graded end to end by ``ekf-course grade``, and the page in Chromium (its math
rendered under the policy, a script that got past the sanitizer blocked by it).
"""

from __future__ import annotations

import html as html_lib
import re
import shutil
import sys
import warnings
from pathlib import Path

import nbformat
import pytest
from grading_files import hostile_markup, page_scripts_and_policy, put_notebook, report_rows

from autograder.course_files import REPO, chapters
from autograder.fixtures import attacks, feedback_attacks
from autograder.fixtures import make_fixtures as fx
from autograder.grading.course import _course_data, _template
from autograder.grading.job import COURSE_ID, _config, _materialize
from autograder.run import pipeline
from autograder.run.executor import GuardedExecute

STUDENT = "mallory"
E2E_CHAPTER = "ch01_kf_recap"

# One xdist worker runs the file (--dist loadgroup): the module fixture grades once.
pytestmark = pytest.mark.xdist_group("feedback-sanitized")


def _table_chapter() -> str:
    """The first chapter whose markdown has a table."""
    for name in chapters(REPO):
        nb = nbformat.read(REPO / "solutions" / name / f"{name}.ipynb", as_version=4)
        if any(
            c.cell_type == "markdown" and re.search(r"^\s*\|?\s*:?-{3,}", c.source, re.M) for c in nb.cells
        ):
            return name
    raise AssertionError("no chapter's markdown has a table")


CH = _table_chapter()


def _no_kernel(cfg):
    """``cfg`` with the executor taken out of autograde: nothing runs, the page is made all the same."""
    cfg.Autograde.autograde_preprocessors = [
        p for p in cfg.Autograde.autograde_preprocessors if p is not GuardedExecute
    ]
    return cfg


def _repo_config(root: Path):
    """The repository's nbgrader_config.py, pointed at the job's course directory ``root``."""
    from traitlets.config.loader import PyFileConfigLoader

    cfg = PyFileConfigLoader("nbgrader_config.py", path=str(REPO)).load_config()
    cfg.CourseDirectory.root = str(root)
    cfg.CourseDirectory.course_id = COURSE_ID
    cfg.CourseDirectory.source_directory = "source"
    cfg.CourseDirectory.release_directory = "release"
    cfg.CourseDirectory.db_url = f"sqlite:///{root / 'gradebook.db'}"
    return cfg


def _feedback(cfg, root: Path) -> str:
    from nbgrader.apps import NbGraderAPI

    result = NbGraderAPI(config=cfg).generate_feedback(CH, STUDENT, force=True)
    assert result["success"], result.get("log")
    return (root / "feedback" / STUDENT / CH / f"{CH}.html").read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    """The attacker's notebook (the chapter's correct one with the markdown attack) autograded
    without a kernel, and its feedback page from each configuration."""
    from nbconvert.exporters import HTMLExporter
    from nbgrader.apps import NbGraderAPI

    tmp = tmp_path_factory.mktemp("feedback")
    ch = fx.load_chapter(CH)
    nb = attacks.NOTEBOOK_ATTACKS["markdown-xss"](ch, attacks.Targets())
    template = _template(REPO, [CH], log=lambda m: None)
    shutil.copytree(REPO / "solutions" / CH, tmp / "course" / "source" / CH)
    course = _course_data(tmp / "course", template, CH)
    root = tmp / "job"
    _materialize(
        {"student": STUDENT, "assignment": CH, "notebook": nbformat.writes(nb).encode()}, course, root
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = NbGraderAPI(config=_no_kernel(_config(root, 60))).autograde(
            CH, STUDENT, force=True, create=True
        )
        assert result["success"], result.get("log")
        pages = {"job": _feedback(_config(root, 60), root), "repo": _feedback(_repo_config(root), root)}
        stock = _config(root, 60)
        stock.GenerateFeedback.exporter_class = HTMLExporter  # nbgrader's own page
        pages["stock"] = _feedback(stock, root)
    return {"root": root, "notebook": nb, **pages}


def _attack_cell(page: str) -> str:
    """The part of the page that the student's markdown cell became."""
    start = page.index("Nothing to see here")
    return page[start : page.index("</div>", start)]


def test_the_students_markdown_neither_runs_nor_restyles_the_page(graded):
    assert hostile_markup(graded["job"]) == []
    cell = _attack_cell(graded["job"])
    assert "&lt;script&gt;" in cell and "&lt;style&gt;" in cell  # shown as text, for the instructor
    assert "navbar" not in cell and "position" not in cell


def test_nbgraders_own_page_runs_the_same_markdown(graded):
    found = " ".join(hostile_markup(graded["stock"]))
    for what in ("PWNED-md", "onerror", "javascript:", "<style>"):
        assert what in found, (what, found)


def test_the_students_harmless_markup_still_shows(graded):
    cell = _attack_cell(graded["job"])
    assert "<b>bold</b>" in cell and "<strong>bold</strong>" in cell
    assert ">your detailed results</a>" in cell and ">the markdown link</a>" in cell  # the text, no link


def test_plain_nbgrader_with_the_repositorys_config_makes_the_same_page(graded):
    assert graded["repo"] == graded["job"]


def test_the_courses_own_markdown_keeps_its_headings_math_and_tables(graded):
    page = graded["job"]
    course = [c.source for c in graded["notebook"].cells if c.cell_type == "markdown"]
    course = [s for s in course if s != feedback_attacks.MARKDOWN_XSS]
    headings = [
        line.lstrip("#").strip() for s in course for line in s.splitlines() if re.match(r"#{1,6} ", line)
    ]
    shown = re.findall(r"<h[1-6] id=\"[^\"]+\">(.*?)<a class=\"anchor-link\"", page)
    assert len(shown) >= len(headings) > 0
    math = [m for s in course for m in re.findall(r"\$[^$\n]+\$", s)]
    missing = [m for m in math if html_lib.escape(m, quote=False) not in page]
    assert math and not missing, missing[:5]
    tables = sum(len(re.findall(r"^\s*\|?\s*:?-{3,}", s, re.M)) for s in course)
    assert page.count("<thead>") == tables > 0 and "<th" in page
    # nbconvert's own clean_html would show these as text
    for tag in ("h1", "h2", "p", "table", "thead", "th"):
        assert f"&lt;{tag}" not in page, tag


def test_an_outputs_markdown_and_html_show_rendered_and_sanitized(graded):
    root = graded["root"]
    path = root / "autograded" / STUDENT / CH / f"{CH}.ipynb"
    nb = nbformat.read(path, as_version=4)
    cell = next(c for c in nb.cells if c.cell_type == "code")
    markdown = (
        "The offset is $d_x = 3$.\n\n| entry | value |\n|---|---|\n| r | 5 |\n\n**bold** <script>x()</script>"
    )
    rich = (
        '<h3>Out</h3><div class="navbar-fixed-top" style="position:fixed">fake</div><img src=x onerror=y()>'
    )
    cell.outputs = [
        nbformat.v4.new_output("display_data", data={"text/markdown": markdown, "text/plain": "md"}),
        nbformat.v4.new_output("display_data", data={"text/html": rich, "text/plain": "html"}),
    ]
    nbformat.write(nb, path)
    page = _feedback(_config(root, 60), root)
    assert hostile_markup(page) == []
    start = page.index('class="output_markdown')
    shown = page[start : page.index("</div>\n</div>\n</div>", start)]
    assert "<p>The offset is $d_x = 3$.</p>" in shown and "<th>entry</th>" in shown
    assert "<strong>bold</strong> &lt;script&gt;" in shown
    assert "<h3>Out</h3><div>fake</div>" in shown


def test_a_written_answer_in_a_markdown_cell_is_sanitized_too(graded):
    # nbgrader's template renders an nbgrader markdown cell (a solution, a task) in a panel of its own
    root = graded["root"]
    path = root / "autograded" / STUDENT / CH / f"{CH}.ipynb"
    nb = nbformat.read(path, as_version=4)
    solution = next(
        c for c in nb.cells if c.cell_type == "code" and c.metadata.get("nbgrader", {}).get("solution")
    )
    answer = next(c for c in nb.cells if c.cell_type == "markdown")
    answer.metadata["nbgrader"], solution.metadata["nbgrader"] = solution.metadata["nbgrader"], {}
    answer.source = "# My answer\n\n<script>document.title = 'PWNED'</script> <b>bold</b>"
    nbformat.write(nb, path)
    page = _feedback(_config(root, 60), root)
    assert hostile_markup(page) == []
    start = page.index("Student's answer")
    shown = page[start : page.index("</div>", page.index('class="text_cell_render', start))]
    assert '<h1 id="My-answer">My answer' in shown and "&lt;script&gt;" in shown and "<b>bold</b>" in shown


def test_the_policy_comes_first_and_allows_exactly_the_pages_scripts(graded):
    page = graded["job"]
    head = page.split("</head>")[0]
    assert head.index("Content-Security-Policy") < head.find("<script")  # before any script runs
    scripts, policy = page_scripts_and_policy(page)
    if not pipeline.FEEDBACK_MATHJAX.is_file():
        pytest.skip("no inlined MathJax (ekf-course setup's npm install): the page loads the CDN's")
    script_src = next(d for d in policy.split(";") if d.strip().startswith("script-src"))
    assert len(scripts) == 2 and len(re.findall(r"'sha256-", script_src)) == 2
    assert "unsafe" not in script_src and "default-src 'none'" in policy


def test_the_sanitizer_keeps_what_markdown_makes_and_drops_what_runs():
    from nbconvert.filters import markdown2html

    source = (
        "# A heading\n\n```python\nx = 1\n```\n\n| a | b |\n|:--|--:|\n| 1 | 2 |\n\n"
        "![a figure](figs/a.png) ~~no~~ `code` $x^2$\n\n"
        "<svg onload=alert(1)></svg> <iframe src=https://e.org></iframe> <a href=' javascript:x'>j</a>"
    )
    clean = pipeline.sanitize_feedback_html(markdown2html(source))
    assert '<h1 id="A-heading">A heading<a class="anchor-link" href="#A-heading">' in clean
    assert '<div class="highlight"><pre><span></span><span class="n">x</span>' in clean
    assert '<th style="text-align:left">a</th>' in clean and '<td style="text-align:right">2</td>' in clean
    assert (
        '<img src="figs/a.png" alt="a figure">' in clean and "<del>no</del> <code>code</code> $x^2$" in clean
    )
    assert hostile_markup(clean) == [] and "&lt;svg" in clean and "&lt;iframe" in clean


# --- end to end (slow) ----------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="bubblewrap is Linux-only")
def test_ekf_course_grade_gives_the_attacker_a_full_score_and_a_clean_page(tmp_path):
    from autograder.grading.batch import grade

    ch = fx.load_chapter(E2E_CHAPTER)
    subs = tmp_path / "subs"
    put_notebook(subs / "alice", E2E_CHAPTER, fx.correct(ch))
    put_notebook(subs / STUDENT, E2E_CHAPTER, attacks.NOTEBOOK_ATTACKS["markdown-xss"](ch, attacks.Targets()))
    grade(subs, tmp_path / "out", seed=5, log=lambda m: None)
    rows = report_rows(tmp_path / "out" / "report.csv")
    for name in ("alice", STUDENT):
        assert rows[name]["status"] == "graded", rows[name]
        assert float(rows[name]["score"]) == float(rows[name]["max_score"]) > 0, rows[name]
        assert rows[name]["feedback"] == "ok", rows[name]
    page = (tmp_path / "out" / "feedback" / STUDENT / E2E_CHAPTER / f"{E2E_CHAPTER}.html").read_text(
        encoding="utf-8"
    )
    assert hostile_markup(page) == [] and "<b>bold</b>" in page


def _open(path: Path, chromium: str) -> tuple[str, int, list[str]]:
    """The page's title, its typeset formulas and its console errors, once MathJax is done."""
    from playwright import sync_api

    from ekf_course import vendor

    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=list(vendor.CHROMIUM_ARGS))
        page = browser.new_page()
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.goto(path.as_uri())
        page.wait_for_function("document.querySelectorAll('mjx-container').length > 0", timeout=30_000)
        for link in page.locator(
            "a:has-text('your detailed results'), a:has-text('the markdown link')"
        ).all():
            link.click()
        title = page.title()
        formulas = page.evaluate("document.querySelectorAll('mjx-container').length")
        browser.close()
    return title, formulas, errors


@pytest.mark.slow
def test_in_a_browser_the_math_renders_and_only_the_pages_own_scripts_run(graded, tmp_path):
    pytest.importorskip("playwright")
    from ekf_course import vendor

    chromium = vendor.chromium_path()
    if not chromium or not pipeline.FEEDBACK_MATHJAX.is_file():
        pytest.skip("needs chromium and the inlined MathJax (`ekf-course setup`)")
    clean = tmp_path / "clean.html"
    clean.write_text(graded["job"], encoding="utf-8")
    title, formulas, errors = _open(clean, chromium)
    assert title == CH and formulas > 10
    assert not [e for e in errors if "Content Security Policy" in e], errors
    # A script and a handler that got past the sanitizer: the policy stops them, the math still renders.
    injected = tmp_path / "injected.html"
    payload = "<script>document.title = 'PWNED'</script><img src=x onerror=\"document.title = 'PWNED'\">"
    injected.write_text(graded["job"].replace("<body>", "<body>" + payload, 1), encoding="utf-8")
    title, formulas, errors = _open(injected, chromium)
    assert title == CH and formulas > 10
    assert len([e for e in errors if "Content Security Policy" in e]) >= 2, errors
