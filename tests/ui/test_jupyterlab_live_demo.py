"""The live form of a demo in a real client: JupyterLab 4 on loopback, driven by headless Chromium.

Opens a chapter that shows a slider demo, runs *Run → Run All Cells* from the menu, moves the
demo's first slider with the keyboard, and checks that the figure redraws. A second test drives
the demos' own controls (buttons, the Run toggle) with the keyboard only and audits them with
axe-core. The notebooks run in their live form (``EKF_DEMO_MODE`` unset), as a learner would run
them.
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

from autograder.course_files import REPO, chapters
from ekf_course import vendor

# One xdist worker per file (--dist loadgroup): each page is opened once.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("jupyterlab_live_demo")]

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
            nbformat.v4.new_code_cell("from ekf_display import demos\n\ndemos.tangent_demo()"),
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
    """JupyterLab 4 serving ``tmp_path/work`` on 127.0.0.1 with no token; yields (base URL, work folder)."""
    work = tmp_path / "work"
    work.mkdir()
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
        yield base, work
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


def _open_and_run_all(page, base: str, notebook: Path) -> None:
    """Open ``notebook`` in JupyterLab, pick the kernel if asked, and run *Run → Run All Cells*."""
    page.goto(f"{base}lab/tree/{notebook.name}")
    page.locator(".jp-Notebook .jp-Cell").first.wait_for(timeout=SERVER_START_S * 1000)
    # A notebook without kernelspec metadata makes JupyterLab ask for a kernel, as a learner sees.
    kernel_dialog = page.locator(".jp-Dialog", has_text="Select Kernel")
    try:
        kernel_dialog.wait_for(timeout=3000)
        kernel_dialog.locator("button", has_text=re.compile(r"^Select$")).click()
    except Exception:
        pass
    _wait_idle(page, SERVER_START_S)
    page.locator(".lm-MenuBar-itemLabel", has_text=re.compile(r"^Run$")).click()
    page.locator(".lm-Menu-itemLabel", has_text=re.compile(r"^Run All Cells$")).click()


def _wait_idle(page, seconds: float) -> None:
    page.locator(".jp-Notebook-ExecutionIndicator[data-status='idle']").first.wait_for(timeout=seconds * 1000)


def _until(condition, seconds: float = REDRAW_S) -> bool:
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.2)
    return True


def _no_stderr(page) -> None:
    errors = page.locator(".jp-OutputArea-output[data-mime-type='application/vnd.jupyter.stderr']")
    assert errors.count() == 0, f"a cell wrote to stderr: {errors.first.inner_text()[:500]}"


def test_moving_a_demo_slider_redraws_the_figure(jupyterlab, page, tmp_path):
    base, work = jupyterlab
    notebook = _notebook(work)
    _open_and_run_all(page, base, notebook)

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
    _wait_idle(page, RUN_ALL_S)
    _no_stderr(page)
    page.screenshot(path=str(tmp_path / "before.png"))

    readout = slider.locator(".widget-readout")
    value_before = readout.inner_text()
    before = _figure_src(output)
    handle = slider.locator(".noUi-handle")
    handle.scroll_into_view_if_needed()
    handle.focus()
    for _ in range(3):
        page.keyboard.press("ArrowRight")

    _until(lambda: _figure_src(output) != before)
    after = _figure_src(output)
    _wait_idle(page, REDRAW_S)
    artifacts = REPO / "test-artifacts" / "screenshots"
    artifacts.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(artifacts / f"jupyterlab_{notebook.stem}.png"))
    assert readout.inner_text() != value_before, "the slider's value did not move"
    assert after and after != before, "the figure did not redraw after the slider moved"


#: The live demos whose controls are more than one slider: buttons with a status line (chapter 4)
#: and a Run toggle that plays a step slider (chapter 2).
KEYBOARD_DEMOS = ("predict_demo", "unicycle_demo")
#: axe-core impacts that fail the audit of a demo's widgets (as the book's pages are audited).
FAILING_IMPACTS = ("serious", "critical")


def _keyboard_notebook(work: Path) -> Path:
    nb = nbformat.v4.new_notebook(
        cells=[nbformat.v4.new_code_cell("from ekf_display import demos")]
        + [nbformat.v4.new_code_cell(f"demos.{name}()") for name in KEYBOARD_DEMOS]
    )
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path = work / "keyboard_demos.ipynb"
    nbformat.write(nb, path)
    return path


def _focused_text(page) -> str:
    return page.evaluate("() => (document.activeElement.textContent || '').trim()")


def _tab_to(page, text: str, presses: int = 8) -> None:
    for _ in range(presses):
        page.keyboard.press("Tab")
        if _focused_text(page) == text:
            return
    pytest.fail(f"Tab never reached the control {text!r}")


def test_demo_controls_work_from_the_keyboard_and_have_names(jupyterlab, page, tmp_path):
    """Predict's buttons by Enter and Space, its Reset reached by Tab; the unicycle's Run toggle
    reached by Tab from its slider and started by Space; no unnamed control (axe-core)."""
    axe = vendor.axe_js()
    if axe is None:
        pytest.skip(f"axe-core is not installed in book/node_modules: {vendor.SETUP_HINT}")
    base, work = jupyterlab
    _open_and_run_all(page, base, _keyboard_notebook(work))
    outputs = {
        name: page.locator(".jp-Cell", has_text=f"demos.{name}()").locator(".jp-OutputArea-output").first
        for name in KEYBOARD_DEMOS
    }
    try:
        for out in outputs.values():
            out.locator(".widget-output img").first.wait_for(timeout=RUN_ALL_S * 1000)
        _wait_idle(page, RUN_ALL_S)
    except Exception:
        page.screenshot(path=str(tmp_path / "failure.png"))
        raise
    _no_stderr(page)

    # Chapter 4: Step (predict) and Reset are buttons; Enter and Space press them.
    predict = outputs["predict_demo"]
    status = predict.locator(".widget-label").filter(has_text="steps").first
    figure = predict.locator(".widget-output")
    start = _figure_src(figure)
    step = predict.locator("button", has_text="Step (predict)")
    step.scroll_into_view_if_needed()
    step.focus()
    page.keyboard.press("Enter")
    assert _until(lambda: status.inner_text().startswith("1 /")), status.inner_text()
    page.keyboard.press("Space")
    assert _until(lambda: status.inner_text().startswith("2 /")), status.inner_text()
    assert _until(lambda: _figure_src(figure) != start), "Step did not redraw the figure"
    _tab_to(page, "Reset", presses=2)
    page.keyboard.press("Enter")
    assert _until(lambda: status.inner_text().startswith("0 /")), status.inner_text()

    # Chapter 2: from the turn-rate slider, Tab reaches Run; Space plays the step slider from 0.
    unicycle = outputs["unicycle_demo"]
    handle = unicycle.locator(".widget-slider .noUi-handle").first
    handle.scroll_into_view_if_needed()
    handle.focus()
    _tab_to(page, "Run", presses=3)
    steps = unicycle.locator(".widget-slider").last.locator(".widget-readout")  # the step slider
    full = steps.inner_text()
    drawn = _figure_src(unicycle.locator(".widget-output"))
    page.keyboard.press("Space")
    assert _until(lambda: steps.inner_text() != full, 5), "Run did not start the steps"
    assert _until(lambda: _figure_src(unicycle.locator(".widget-output")) != drawn), "Run did not redraw"
    run = unicycle.locator("button", has_text="Run")
    # At the last step the player stops and the toggle springs back.
    assert _until(lambda: steps.inner_text() == full and "mod-active" not in run.get_attribute("class"), 30)

    page.add_script_tag(content=axe.read_text(encoding="utf-8"))
    failing, unnamed_handles = [], 0
    for name, out in outputs.items():
        result = out.evaluate(AXE_WITHOUT_SLIDER_HANDLES)
        unnamed_handles += result["handles"]
        failing += [
            f"{name}: {v['id']} ({v['impact']}): {v['help']} at {v['nodes'][:3]}"
            for v in result["violations"]
            if v["impact"] in FAILING_IMPACTS
        ]
    artifacts = REPO / "test-artifacts" / "screenshots"
    artifacts.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(artifacts / "jupyterlab_keyboard_demos.png"), full_page=True)
    assert not failing, failing
    # Set aside: exactly the unicycle's two sliders (turn rate and step), each with its visible label.
    assert unnamed_handles == 2, unnamed_handles


#: axe-core on one output, less one known gap outside this project: ipywidgets 8 draws a slider
#: with noUiSlider, whose handle (role="slider") gets no accessible name, and its description is a
#: <label> that cannot point at a <div> (axe: aria-input-field-name, "serious"). A handle is set
#: aside only if its slider shows a non-empty label beside it; how many were is returned.
AXE_WITHOUT_SLIDER_HANDLES = """async el => {
    const result = await axe.run(el, {resultTypes: ['violations']});
    let handles = 0;
    const violations = result.violations.map(v => {
        const nodes = v.nodes.filter(n => {
            const node = document.querySelector(n.target[0]);
            const label = node && node.closest('.widget-slider') &&
                node.closest('.widget-slider').querySelector('.widget-label');
            const known = v.id === 'aria-input-field-name' && node && node.matches('.noUi-handle') &&
                label && label.textContent.trim() !== '';
            if (known) handles += 1;
            return !known;
        });
        return {id: v.id, impact: v.impact, help: v.help, nodes: nodes.map(n => n.target)};
    }).filter(v => v.nodes.length);
    return {violations, handles};
}"""
