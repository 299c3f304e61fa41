"""Feedback pages that read offline: the course's MathJax inlined in place of the CDN's, outputs wrapped."""

from __future__ import annotations

from pathlib import Path

from autograder.run.pipeline import offline_feedback

PAGE = """<html><head>
<!-- Load mathjax -->
<script src="https://cdnjs.cloudflare.com/ajax/libs/mathjax/2.7.7/latest.js?config=TeX-AMS_CHTML-full"></script>
<!-- End of mathjax configuration -->
</head><body><div class="output_area"><pre>CheckFailed: a long diagnosis</pre></div></body></html>"""


def test_the_cdn_mathjax_is_replaced_by_the_course_copy_inlined(tmp_path):
    mathjax = tmp_path / "tex-svg.js"
    mathjax.write_text("/* the course's MathJax */")
    html = offline_feedback(PAGE, mathjax)
    assert "cdnjs" not in html
    assert "<script>/* the course's MathJax */</script>" in html
    assert "window.MathJax" in html


def test_outputs_wrap_to_the_page():
    html = offline_feedback(PAGE, mathjax=Path("/nonexistent.js"))
    head = html.split("</head>")[0]
    assert "white-space: pre-wrap" in head


def test_without_the_npm_install_the_page_keeps_its_cdn_mathjax(tmp_path):
    html = offline_feedback(PAGE, tmp_path / "missing.js")
    assert "cdnjs" in html
