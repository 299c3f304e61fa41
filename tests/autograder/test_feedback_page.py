"""Feedback pages that read offline: the course's MathJax inlined in place of the CDN's, outputs wrapped,
and a Content-Security-Policy that lets only the page's own scripts run."""

from __future__ import annotations

import base64
import hashlib
import re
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


def _policy(html: str) -> str:
    (policy,) = re.findall(r'<meta http-equiv="Content-Security-Policy" content="([^"]*)">', html)
    return policy


def test_with_the_course_mathjax_only_the_two_inlined_scripts_may_run(tmp_path):
    mathjax = tmp_path / "tex-svg.js"
    mathjax.write_text("/* the course's MathJax */\r\nrun();\r")
    html = offline_feedback(PAGE, mathjax)
    assert html.startswith('<html><head>\n<meta http-equiv="Content-Security-Policy"')
    scripts = re.findall(r"<script>(.*?)</script>", html, re.S)
    assert scripts[1] == "/* the course's MathJax */\nrun();\n"  # as the HTML parser reads it
    hashes = [
        "'sha256-" + base64.b64encode(hashlib.sha256(s.encode()).digest()).decode() + "'" for s in scripts
    ]
    directives = dict(d.strip().split(" ", 1) for d in _policy(html).split(";"))
    assert directives["script-src"] == " ".join(hashes)
    assert directives["default-src"] == "'none'" and directives["object-src"] == "'none'"
    assert directives["img-src"] == "'self' data:" and directives["form-action"] == "'none'"


def test_with_the_cdns_mathjax_the_policy_leaves_scripts_styles_and_fonts_alone(tmp_path):
    policy = _policy(offline_feedback(PAGE, tmp_path / "missing.js"))
    names = {d.strip().split(" ")[0] for d in policy.split(";")}
    assert names == {"object-src", "base-uri", "form-action", "frame-src"}
