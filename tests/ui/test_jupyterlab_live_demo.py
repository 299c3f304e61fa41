"""The live form of a demo in a real client: JupyterLab 4 on loopback, driven by headless Chromium.

Opens a chapter that shows a slider demo, runs *Run → Run All Cells* from the menu, moves the
demo's first slider with the keyboard, and checks that the figure redraws. The notebook runs in
its live form (``EKF_DEMO_MODE`` unset), as a learner would run it.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import nbformat
import pytest

from ekf_course import vendor
from ekf_course.release import REPO, chapters

pytestmark = pytest.mark.slow

#: Demos with a slider, in the order a chapter is preferred for this test (cheapest first).
SLIDER_DEMOS = ("range_curve_demo", "tangent_demo", "update_demo", "linearization_error_demo")
SERVER_START_S = 60
RUN_ALL_S = 40
REDRAW_S = 20


def _chapter_with_slider_demo() -> tuple[str, Path] | None:
    """(demo, solution notebook) of the first chapter whose code shows a slider demo."""
    for demo in SLIDER_DEMOS:
        for name in chapters():
            path = REPO / "solutions" / name / f"{name}.ipynb"
            nb = nbformat.read(path, as_version=4)
            if any(c.cell_type == "code" and re.search(rf"\b{demo}\(", c.source) for c in nb.cells):
                return demo, path
    return None


def _notebook(tmp: Path) -> Path:
    """The chapter to open, copied into ``tmp``; a one-cell stand-in until a chapter shows a demo."""
    found = _chapter_with_slider_demo()
    if found:
        _, src = found
        return Path(shutil.copy2(src, tmp / src.name))
    nb = nbformat.v4.new_notebook(
        cells=[
            nbformat.v4.new_markdown_cell("# Stand-in: no chapter shows a slider demo yet"),
            nbformat.v4.new_code_cell("from ekf_ref import demos\n\ndemos.tangent_demo()"),
        ]
    )
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path = tmp / "standin_demo.ipynb"
    nbformat.write(nb, path)
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def jupyterlab(tmp_path):
    """JupyterLab 4 serving ``tmp_path/work`` on 127.0.0.1 with no token; yields (base URL, notebook)."""
    work = tmp_path / "work"
    work.mkdir()
    notebook = _notebook(work)
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("EKF_DEMO_MODE", "MPLBACKEND")}
    env.update(
        JUPYTER_CONFIG_DIR=str(tmp_path / "config"),
        JUPYTER_RUNTIME_DIR=str(tmp_path / "runtime"),
        JUPYTERLAB_SETTINGS_DIR=str(tmp_path / "settings"),
        JUPYTERLAB_WORKSPACES_DIR=str(tmp_path / "workspaces"),
        PATH=str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", ""),
    )
    cmd = [
        str(Path(sys.executable).parent / "jupyter"),
        "lab",
        "--allow-root",
        "--no-browser",
        "--ServerApp.token=",
        "--ServerApp.password=",
        "--ServerApp.ip=127.0.0.1",
        f"--port={port}",
        "--port-retries=0",
        f"--ServerApp.root_dir={work}",
    ]
    # No "get notified about Jupyter news?" toast over the notebook (and no request for the news).
    news = tmp_path / "settings" / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
    news.parent.mkdir(parents=True)
    news.write_text('{"fetchNews": "false"}')
    log = open(tmp_path / "jupyterlab.log", "w")  # noqa: SIM115 - closed at teardown
    proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}/"
    try:
        deadline = time.monotonic() + SERVER_START_S
        while True:
            try:
                with urllib.request.urlopen(base + "api/status", timeout=2) as res:
                    if res.status == 200:
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"JupyterLab did not start:\n{(tmp_path / 'jupyterlab.log').read_text()[-3000:]}")
            time.sleep(0.3)
        yield base, notebook
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


@pytest.fixture
def page():
    sync_api = pytest.importorskip("playwright.sync_api")
    exe = vendor.chromium_path()
    if exe is None:
        pytest.skip("chromium is not installed (`ekf-course setup` installs it as root; or set EKF_CHROMIUM)")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=list(vendor.CHROMIUM_ARGS))
        context = browser.new_context(viewport={"width": 1400, "height": 1000})
        # JupyterLab runs offline: anything not on loopback is refused.
        context.route(
            "**/*",
            lambda route: (
                route.continue_()
                if urlsplit(route.request.url).hostname in ("127.0.0.1", "localhost")
                else route.abort()
            ),
        )
        yield context.new_page()
        browser.close()


def _figure_src(output):
    img = output.locator("img").first
    return img.get_attribute("src") if img.count() else None


def test_moving_a_demo_slider_redraws_the_figure(jupyterlab, page, tmp_path):
    base, notebook = jupyterlab
    page.goto(f"{base}lab/tree/{notebook.name}")
    page.locator(".jp-Notebook .jp-Cell").first.wait_for(timeout=SERVER_START_S * 1000)
    # A notebook without kernelspec metadata makes JupyterLab ask for a kernel, as a learner sees.
    kernel_dialog = page.locator(".jp-Dialog", has_text="Select Kernel")
    try:
        kernel_dialog.wait_for(timeout=3000)
        kernel_dialog.locator("button", has_text=re.compile(r"^Select$")).click()
    except Exception:
        pass
    page.locator(".jp-Notebook-ExecutionIndicator[data-status='idle']").first.wait_for(
        timeout=SERVER_START_S * 1000
    )

    page.locator(".lm-MenuBar-itemLabel", has_text=re.compile(r"^Run$")).click()
    page.locator(".lm-Menu-itemLabel", has_text=re.compile(r"^Run All Cells$")).click()

    # The demo: an output holding the widgets, among them a slider and an Output with the figure.
    demo = page.locator(".jp-OutputArea-output", has=page.locator(".widget-slider")).first
    try:
        demo.wait_for(timeout=RUN_ALL_S * 1000)
    except Exception:
        page.screenshot(path=str(tmp_path / "failure.png"))
        raise
    slider = demo.locator(".widget-slider").first
    output = demo.locator(".widget-output").last
    output.locator("img").first.wait_for(timeout=REDRAW_S * 1000)
    page.locator(".jp-Notebook-ExecutionIndicator[data-status='idle']").first.wait_for(
        timeout=RUN_ALL_S * 1000
    )
    errors = page.locator(".jp-OutputArea-output[data-mime-type='application/vnd.jupyter.stderr']")
    assert errors.count() == 0, f"a cell wrote to stderr: {errors.first.inner_text()[:500]}"
    page.screenshot(path=str(tmp_path / "before.png"))

    readout = slider.locator(".widget-readout")
    value_before = readout.inner_text()
    before = _figure_src(output)
    handle = slider.locator(".noUi-handle")
    handle.scroll_into_view_if_needed()
    handle.focus()
    for _ in range(3):
        page.keyboard.press("ArrowRight")

    deadline = time.monotonic() + REDRAW_S
    after = before
    while after == before and time.monotonic() < deadline:
        time.sleep(0.2)
        after = _figure_src(output)
    page.locator(".jp-Notebook-ExecutionIndicator[data-status='idle']").first.wait_for(
        timeout=REDRAW_S * 1000
    )
    artifacts = REPO / "test-artifacts" / "screenshots"
    artifacts.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(artifacts / f"jupyterlab_{notebook.stem}.png"))
    assert readout.inner_text() != value_before, "the slider's value did not move"
    assert after and after != before, "the figure did not redraw after the slider moved"
