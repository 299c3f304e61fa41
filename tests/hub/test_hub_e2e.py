"""The course in a real classroom: JupyterHub on loopback, real Linux users, Chromium, release to feedback.

One test, in the order a class meets it (issue 24):

1. the instructor opens formgrader and generates and releases the chapter;
2. student A fetches it in the Assignments tab, types a correct answer and a wrong one into two
   exercise cells, runs Validate (the wrong one's diagnosis and every exercise's points are on
   screen) and submits; student B submits the untouched release;
3. the instructor collects and autogrades with formgrader's button (the repository's pipeline:
   sandbox, judge, restored test cells), and with ``ekf-course grade`` on the collected course
   directory: both give the same scores; then generates and releases feedback;
4. student A fetches the feedback and reads the points per exercise and the diagnosis in the
   browser (math rendered offline, the diagnosis wrapped);
5. the LMS CSV has both students with the right totals.

The hub is started with ``ekf-course hub`` itself; the three users are created with ``useradd``
and removed with ``userdel -r`` by the test. Screenshots of every step, and the seconds each step
took, go to ``test-artifacts/hub/``. It needs root (LocalProcessSpawner starts servers as the users):
without it, or when the hub does not start, the test *fails* with the reason; it never skips.

The chapter is chapter 5: a correct ``range_bearing_H`` (4 of its 11 points) and an ``ekf_update``
without the angle wrap.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from autograder.course_files import REPO
from ekf_course import vendor

pytestmark = [pytest.mark.slow, pytest.mark.hub, pytest.mark.xdist_group("hub_e2e")]

ARTIFACTS = REPO / "test-artifacts" / "hub"
PASSWORD = "ekf-shared-password"
BIN = Path(sys.executable).parent

CH05_H = '''def range_bearing_H(x, landmark):
    """Jacobian of [range, bearing] to `landmark` with respect to the pose x = [x, y, θ]: shape (2, 3)."""
    dx, dy = landmark[0] - x[0], landmark[1] - x[1]
    q = dx**2 + dy**2
    r = np.sqrt(q)
    return np.array([[-dx / r, -dy / r, 0.0], [dy / q, -dx / q, -1.0]])
'''
CH05_UPDATE_NO_WRAP = '''def ekf_update(x, P, z, R, h, H_jac):
    """EKF update with a range-bearing measurement z = [r, φ]: returns (x_new, P_new)."""
    H = H_jac(x)
    y = z - h(x)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ y, (np.eye(len(x)) - K @ H) @ P
'''
CHAPTER = "ch05_ekf_update"
#: What student A types (function name -> the cell's new code).
ANSWERS = {"range_bearing_H": CH05_H, "ekf_update": CH05_UPDATE_NO_WRAP}
#: The diagnosis of the missing wrap, as the student reads it (the grader may break its lines).
DIAGNOSIS = r"must\s+be\s+wrapped\s+into\s+\(−π,\s+π\]\s+\(angle-wrap\s+bug\)"
PASSING = "ex1_range_bearing_H"
#: Student A's points and the chapter's maximum.
GOT, TOP = 4, 11


def _free_ports(n: int) -> int:
    """A port p with p, p+1, p+2 free on 127.0.0.1 (ekf-course hub takes three)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port + n > 65535:
            continue
        ok = True
        for k in range(1, n):
            with socket.socket() as t:
                try:
                    t.bind(("127.0.0.1", port + k))
                except OSError:
                    ok = False
        if ok:
            return port
    raise RuntimeError("no three consecutive free ports")


class Steps:
    """Screenshots and seconds per step, kept in test-artifacts/hub/."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.times: dict[str, float] = {}
        self.start = time.perf_counter()
        self._last = self.start
        self.n = 0

    def shot(self, page, name: str, full_page: bool = True) -> None:
        self.n += 1
        page.screenshot(path=str(self.folder / f"{self.n:02d}-{name}.png"), full_page=full_page)

    def done(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = round(now - self._last, 1)
        self._last = now

    def write(self, **extra) -> None:
        total = round(time.perf_counter() - self.start, 1)
        report = {"steps_s": self.times, "total_s": total, **extra}
        (self.folder / "timings.json").write_text(json.dumps(report, indent=2) + "\n")
        print(f"hub e2e: {total} s; " + ", ".join(f"{k} {v} s" for k, v in self.times.items()))


# --- users and the hub --------------------------------------------------------------------------------


@pytest.fixture
def classroom():
    """Three real Linux accounts (homes in a fresh folder under /tmp), removed afterwards."""
    if os.geteuid() != 0:
        pytest.fail(
            "the hub test needs root: JupyterHub's LocalProcessSpawner starts each user's server as "
            "that Linux user, and the test creates and removes the users (useradd/userdel)"
        )
    if shutil.which("useradd") is None:
        pytest.fail("useradd is not installed: the hub test creates real Linux users")
    base = Path(tempfile.mkdtemp(prefix="ekf-hub-", dir="/tmp"))
    base.chmod(0o755)
    (base / "home").mkdir(mode=0o755)
    tag = f"{os.getpid() % 100000}"
    users = {"instructor": f"ekf{tag}t", "a": f"ekf{tag}a", "b": f"ekf{tag}b"}
    made = []
    try:
        for name in users.values():
            subprocess.run(
                [
                    "useradd",
                    "--create-home",
                    "--home-dir",
                    str(base / "home" / name),
                    "--shell",
                    "/bin/bash",
                    name,
                ],
                check=True,
                capture_output=True,
            )
            made.append(name)
        yield users, base, _view(base)
    finally:
        for name in made:
            _end_processes_of(name)
            subprocess.run(["userdel", "--remove", name], capture_output=True)
        shutil.rmtree(base, ignore_errors=True)


#: Runs a command in a private mount namespace where folder $4 is replaced by $3, which shows only
#: $1 (bound at $2): the interpreter's folder, the rest of $4 hidden.
_VIEW = 'mount --bind "$1" "$2" && mount --rbind "$3" "$4" && shift 4 && exec "$@"'


def _view(base: Path) -> list[str]:
    """A prefix under which every account can run this Python: nothing if they can already; else a
    private mount namespace in which the one folder on the interpreter's path they may not enter
    (pyenv's ``/root``, mode 0700) is replaced by a 0711 folder holding only the interpreter's tree.

    The hub refuses an interpreter its users cannot run, as it should; the test is about the
    classroom, not about where this machine keeps its Python. Same interpreter, same packages: a copy
    on another patch release of Python did not do (soupsieve's selectors fail on 3.11.2)."""
    real = Path(sys.executable).resolve()
    closed = [p for p in reversed(real.parents) if not p.stat().st_mode & 0o001]
    if not closed:
        return []
    if len(closed) > 1 or not real.stat().st_mode & 0o001 or shutil.which("unshare") is None:
        pytest.fail(
            f"{sys.executable} resolves to {real}, which other accounts cannot run "
            f"({', '.join(map(str, closed))} closed to them): the hub's users need a Python they can run"
        )
    shut = closed[0]
    inner = real.relative_to(shut).parts[0]
    view = base / "view"
    view.mkdir(mode=0o711)
    (view / inner).mkdir()
    return ["unshare", "--mount", "--propagation", "private", "sh", "-c", _VIEW, "sh"] + [
        str(shut / inner),
        str(view / inner),
        str(view),
        str(shut),
    ]


def _end_processes_of(user: str) -> None:
    """The test's own leftovers: processes the hub started as ``user`` (found by uid, ended by pid)."""
    import psutil

    for proc in psutil.process_iter(["pid", "username"]):
        if proc.info["username"] == user:
            try:
                proc.kill()
            except psutil.Error:
                pass


@pytest.fixture
def hub(classroom):
    users, base, view = classroom
    port = _free_ports(3)
    state = base / "state"
    cmd = view + [
        str(BIN / "ekf-course"),
        "hub",
        "--instructor",
        users["instructor"],
        "--students",
        f"{users['a']},{users['b']}",
        "--port",
        str(port),
        "--password",
        PASSWORD,
        "--exchange",
        str(base / "exchange"),
        "--state",
        str(state),
        "--start-timeout",
        "90",
    ]
    out = open(base / "ekf-course-hub.out", "w")  # noqa: SIM115 - closed at teardown
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 120
    said = ""
    while True:
        said = (base / "ekf-course-hub.out").read_text()
        if "stop it with" in said:
            break
        if proc.poll() is not None or time.monotonic() > deadline:
            log = state / "jupyterhub.log"
            tail = log.read_text()[-3000:] if log.exists() else "(no hub log)"
            proc.kill()
            pytest.fail(f"the hub did not start ({' '.join(cmd)}):\n{said}\n--- jupyterhub.log ---\n{tail}")
        time.sleep(0.5)
    assert f"http://127.0.0.1:{port}/" in said and "kill -INT" in said, said
    try:
        yield {
            "url": f"http://127.0.0.1:{port}/",
            "users": users,
            "base": base,
            "said": said,
            "state": state,
            "view": view,
        }
    finally:
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
        out.close()
        for name in ("jupyterhub.log",):
            if (state / name).exists():
                shutil.copy(state / name, ARTIFACTS / name)
        shutil.copy(base / "ekf-course-hub.out", ARTIFACTS / "ekf-course-hub.out")


# --- the browser ---------------------------------------------------------------------------------------


def _log_in(browser, hub, user: str):
    """Log ``user`` in with the shared password (their server starts now; :func:`_lab` waits for it)."""
    ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = ctx.new_page()
    page.set_default_timeout(60_000)
    page.goto(hub["url"] + "hub/login")
    page.fill("#username_input", user)
    page.fill("#password_input", PASSWORD)
    page.click("#login_submit")
    return ctx, page


def _lab(hub, page, user: str):
    """Wait for ``user``'s JupyterLab; fail with the hub's page and log if their server does not start."""
    deadline = time.monotonic() + 150
    lab = re.compile(rf"/user/{user}/lab")
    while not lab.search(page.url):
        failed = page.locator("text=/Spawn failed|Unhandled error|500 : Internal Server Error/")
        if failed.count() or time.monotonic() > deadline:
            log = hub["state"] / "jupyterhub.log"
            tail = log.read_text()[-3000:] if log.exists() else "(no hub log)"
            page.screenshot(path=str(ARTIFACTS / f"login-{user}.png"))
            pytest.fail(
                f"{user}'s JupyterLab did not start (at {page.url}): "
                f"{page.inner_text('body')[:800]}\n--- jupyterhub.log ---\n{tail}"
            )
        page.wait_for_timeout(500)
    page.wait_for_selector(".jp-LabShell", timeout=120_000)
    return page


def _close_modal(page) -> str:
    """The text of formgrader's success dialog, closed; its error dialog fails the test with its text."""
    page.wait_for_selector(":is(#success-modal, #error-modal):is(.in, .show)", timeout=240_000)
    if page.locator("#error-modal:is(.in, .show)").count():
        pytest.fail(f"formgrader says: {page.inner_text('#error-modal')}")
    text = page.inner_text("#success-modal")
    page.click("#success-modal button.close")
    page.wait_for_selector("#success-modal", state="hidden")
    return text


def _formgrader_row(page, chapter: str):
    return page.locator("tr", has=page.locator("td.name", has_text=chapter))


def _assignment_list(page):
    page.click("li.lm-MenuBar-item:has-text('Nbgrader')")
    page.click("li.lm-Menu-item:has-text('Assignment List')")
    page.wait_for_selector("#nbgrader-assignment-list", timeout=60_000)
    return page.locator("#nbgrader-assignment-list")


def _item(listing, which: str, chapter: str):
    """The chapter's row in the Assignments tab's released, fetched or submitted list."""
    return listing.locator(f"#{which}_assignments_list .list_item:not(.nested_list_item)", has_text=chapter)


def _type_into_cell(page, starts: str, code: str) -> None:
    cell = page.locator(".jp-CodeCell", has=page.locator(".cm-content", has_text=starts)).first
    editor = cell.locator(".cm-content")
    editor.click()
    page.keyboard.press("Control+a")
    page.keyboard.press("Delete")
    page.keyboard.insert_text(code)


def test_release_fetch_validate_submit_grade_feedback(hub):
    from playwright.sync_api import sync_playwright

    chapter = CHAPTER
    url, users, base = hub["url"], hub["users"], hub["base"]
    inst, a, b = users["instructor"], users["a"], users["b"]
    if ARTIFACTS.exists():
        shutil.rmtree(ARTIFACTS)
    ARTIFACTS.mkdir(parents=True)
    steps = Steps(ARTIFACTS)
    got, top = GOT, TOP
    chromium = vendor.chromium_path()
    if chromium is None:
        pytest.fail(vendor.NO_CHROMIUM)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=list(vendor.CHROMIUM_ARGS))
        try:
            # everyone logs in at once: the three servers start side by side
            ictx, ipage = _log_in(browser, hub, inst)
            actx, apage = _log_in(browser, hub, a)
            bctx, bpage = _log_in(browser, hub, b)

            # 1. the instructor generates and releases the chapter from formgrader
            _lab(hub, ipage, inst)
            ipage.goto(url + f"user/{inst}/formgrader")
            row = _formgrader_row(ipage, chapter)
            row.wait_for(timeout=60_000)
            steps.shot(ipage, "formgrader")
            row.locator("td.assign a").click()
            assert "Successfully created the student version" in _close_modal(ipage)
            row.locator("td.release a").click()
            assert "Successfully released" in _close_modal(ipage)
            ipage.wait_for_selector(f"tr:has(td.name:has-text('{chapter}')) td.status:has-text('released')")
            steps.shot(ipage, "released")
            steps.done("1 release")

            # 2. student A: fetch, answer two exercises, Validate, submit
            _lab(hub, apage, a)
            listing = _assignment_list(apage)
            _item(listing, "released", chapter).locator("button:has-text('Fetch')").click()
            _item(listing, "fetched", chapter).wait_for()
            steps.shot(apage, "a-fetched")
            apage.goto(url + f"user/{a}/lab/tree/{chapter}/{chapter}.ipynb")
            apage.wait_for_selector(".jp-Notebook .jp-CodeCell", timeout=60_000)
            apage.wait_for_selector(".jp-Notebook-ExecutionIndicator[data-status='idle']", timeout=60_000)
            for function, code in ANSWERS.items():
                _type_into_cell(apage, f"def {function}(", code)
            apage.keyboard.press("Control+s")
            apage.wait_for_timeout(1500)
            steps.shot(apage, "a-answers")
            apage.click(".validate-button")
            dialog = apage.locator(".jp-Dialog:has-text('Validation Results')")
            dialog.wait_for(timeout=240_000)
            message = dialog.locator("#validation-message")
            message.wait_for()
            text = message.inner_text()
            steps.shot(apage, "a-validate")
            assert re.search(DIAGNOSIS, text), text
            wide = apage.evaluate(
                "[...document.querySelectorAll('#validation-message pre')]"
                ".filter(e => e.scrollWidth > e.clientWidth + 1).length"
            )
            assert wide == 0, f"{wide} diagnoses in the Validate dialog scroll sideways"
            message.get_by_text(re.compile(r"angle-wrap\s+bug")).first.scroll_into_view_if_needed()
            steps.shot(apage, "a-validate-diagnosis", full_page=False)
            assert f"Points per exercise: {got} / {top}" in text, text
            assert re.search(rf"{PASSING}\s+{got} / {got}\s+passed", text), text
            dialog.locator("button.jp-mod-accept").click()
            listing = _assignment_list(apage)
            _item(listing, "fetched", chapter).locator("button:has-text('Submit')").click()
            _item(listing, "submitted", chapter).wait_for(timeout=60_000)
            steps.shot(apage, "a-submitted")
            steps.done("2 student A")

            _lab(hub, bpage, b)
            listing = _assignment_list(bpage)
            _item(listing, "released", chapter).locator("button:has-text('Fetch')").click()
            _item(listing, "fetched", chapter).locator("button:has-text('Submit')").click()
            _item(listing, "submitted", chapter).wait_for(timeout=60_000)
            steps.shot(bpage, "b-submitted")
            bctx.close()
            steps.done("2 student B")

            # 3. the instructor collects and autogrades with formgrader's button
            ipage.goto(url + f"user/{inst}/formgrader")
            row = _formgrader_row(ipage, chapter)
            row.locator("td.collect a").click()
            assert "Successfully collected" in _close_modal(ipage)
            ipage.goto(url + f"user/{inst}/formgrader/manage_submissions/{chapter}")
            for student in (a, b):
                srow = ipage.locator("tr", has=ipage.locator("td.student-id", has_text=student))
                srow.wait_for()
                srow.locator("td.autograde a").click()
                assert "Successfully autograded" in _close_modal(ipage)
            ipage.reload()
            formgrader = {}
            for student in (a, b):
                srow = ipage.locator("tr", has=ipage.locator("td.student-id", has_text=student))
                srow.locator("td.score:has-text('/')").wait_for()
                formgrader[student] = srow.locator("td.score").inner_text().strip()
            steps.shot(ipage, "formgrader-autograded")
            assert formgrader == {a: f"{got} / {top}", b: f"0 / {top}"}, formgrader
            steps.done("3 formgrader autograde")

            # ... and with ekf-course grade on the collected course directory, as the instructor
            course = base / "home" / inst / "ekf-course"
            graded = subprocess.run(
                hub["view"] + ["runuser", "-u", inst, "--", str(BIN / "ekf-course"), "grade", str(course)],
                capture_output=True,
                text=True,
                cwd=str(base / "home" / inst),
                env={**os.environ, "HOME": str(base / "home" / inst)},
                timeout=600,
            )
            (ARTIFACTS / "ekf-course-grade.out").write_text(graded.stdout + graded.stderr)
            assert graded.returncode == 0, graded.stdout[-3000:] + graded.stderr[-3000:]
            table = {m.group(1): m.group(2) for m in re.finditer(rf"^({a}|{b})\s+(\S+)", graded.stdout, re.M)}
            assert table == {a: f"{got}/{top}", b: f"0/{top}"}, graded.stdout
            assert {k: v.replace(" ", "") for k, v in formgrader.items()} == table
            steps.done("3 ekf-course grade")

            # generate and release feedback from formgrader
            ipage.goto(url + f"user/{inst}/formgrader")
            row = _formgrader_row(ipage, chapter)
            row.locator("td.generate-feedback a").click()
            assert "Successfully generated feedback" in _close_modal(ipage)
            row.locator("td.release-feedback a").click()
            assert "Successfully released feedback" in _close_modal(ipage)
            steps.shot(ipage, "feedback-released")
            steps.done("3 feedback")

            # 4. student A fetches the feedback and reads it
            listing = _assignment_list(apage)
            _item(listing, "submitted", chapter).locator("button:has-text('Fetch Feedback')").click()
            listing.locator("text=(view feedback)").click()
            # nbgrader's link only moves the file browser to the feedback folder
            apage.locator(".jp-DirListing-item", has_text=f"{chapter}.html").wait_for(timeout=60_000)
            steps.shot(apage, "a-feedback-fetched")
            found = sorted((base / "home" / a / chapter / "feedback").glob(f"*/{chapter}.html"))
            assert found, "no feedback file in the student's folder"
            rel = found[-1].relative_to(base / "home" / a)
            fpage = actx.new_page()
            fpage.goto(url + f"user/{a}/files/{rel}")
            fpage.wait_for_function("document.querySelectorAll('mjx-container').length > 0", timeout=30_000)
            body = fpage.inner_text("body")
            assert f"{chapter} (Score: {got:.1f} / {top:.1f})" in body, body[:2000]
            scores = re.findall(r"\(Score: (\d+\.\d) / (\d+\.\d)\)", body)
            assert scores == [
                ("4.0", "11.0"),
                ("4.0", "4.0"),
                ("0.0", "2.0"),
                ("0.0", "2.0"),
                ("0.0", "3.0"),
            ], (
                scores,
                body[:2000],
            )
            assert re.search(DIAGNOSIS, body), body[:4000]
            overflowing = fpage.evaluate(
                "[...document.querySelectorAll('.output_area pre')]"
                ".filter(e => e.scrollWidth > e.clientWidth + 1).length"
            )
            assert overflowing == 0, f"{overflowing} outputs scroll sideways"
            raw_math = fpage.evaluate(
                "[...document.querySelectorAll('.text_cell_render')].some(e => /\\$[^$]+\\$/.test(e.innerText))"
            )
            assert not raw_math, "math left raw on the feedback page"
            steps.shot(fpage, "a-feedback-page")
            fpage.get_by_text(re.compile(r"angle-wrap\s+bug")).first.scroll_into_view_if_needed()
            steps.shot(fpage, "a-feedback-diagnosis", full_page=False)
            steps.done("4 feedback read")
        finally:
            browser.close()

    # 5. the LMS CSV: both students, the right totals (ekf-course grade's, and formgrader's gradebook)
    grading = base / "home" / inst / "ekf-course-grading"
    with open(grading / "lms.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    shutil.copy(grading / "lms.csv", ARTIFACTS / "lms.csv")
    totals = {r["SIS Login ID"]: r[f"Total ({top})"] for r in rows}
    assert totals == {a: str(got), b: "0"}, rows
    exported = subprocess.run(
        [
            str(BIN / "ekf-course"),
            "export",
            str(base / "home" / inst / "ekf-course"),
            "--out",
            str(base / "fg.csv"),
        ],
        capture_output=True,
        text=True,
    )
    assert exported.returncode == 0, exported.stdout + exported.stderr
    with open(base / "fg.csv", newline="", encoding="utf-8") as fh:
        fg = {r["SIS Login ID"]: r[f"Total ({top})"] for r in csv.DictReader(fh)}
    assert fg == totals
    steps.done("5 csv")
    steps.write(chapter=chapter, scores={a: got, b: 0}, top=top)
