"""A real browser drives the cockpit page: Debian's chromium under Playwright for Python.

One server (with a token) and one browser page are shared by the tests of this module, which run in order and
build on each other: the operator's path, reload, history, comparison, diagnosis and recalibration, robot switch,
a radians file, compensation, duplicates, a hostile CSV and the study card. They run on one pytest-xdist worker
(one group), in order. Skipped with a reason where no chromium is installed (a user's machine), never in CI
(CI=true): there it fails. Screenshots go to out/screenshots/ (or $COCKPIT_SCREENSHOTS) — look at them (the tests
that do not look at the 3D scene leave its frame empty: ``no_scene``).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader"]
TOKEN = "browser-test-token-7f3a"
SHOTS = Path(os.environ.get("COCKPIT_SCREENSHOTS", REPO / "out" / "screenshots"))
HOSTILE = "<img src=x onerror=window.__pwned=location.search>"

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser")]  # one server, one page: one worker, in order


def _wait(page, expr: str, timeout: float = 180000) -> None:
    """``page.wait_for_function`` without eval inside the page (its Content-Security-Policy forbids it,
    script-src 'self'): poll ``page.evaluate``, which the browser's debugger runs outside the policy."""
    t_end = time.time() + timeout / 1000
    while not page.evaluate(expr):
        if time.time() > t_end:
            raise TimeoutError(f"waited {timeout / 1000:.0f} s for {expr}")
        time.sleep(0.1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, url: str):
        self.url = url

    def call(self, path: str, body: dict | None = None, method: str | None = None) -> dict | str:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + "/api" + path, data=data, method=method,
                                     headers={"Content-Type": "application/json", "X-Cockpit-Token": TOKEN})
        with urllib.request.urlopen(req, timeout=60) as r:
            text = r.read().decode()
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            return text

    def wait(self, kind: str, jid: str, timeout: float = 300) -> dict:
        end = time.time() + timeout
        while time.time() < end:
            j = self.call(f"/{kind}/{jid}")
            assert isinstance(j, dict)
            if j["status"] in ("done", "failed", "cancelled"):
                return j
            time.sleep(0.3)
        raise TimeoutError(f"{kind} {jid}")


def start_server(data, stdout) -> tuple[subprocess.Popen, str]:
    """``cockpit serve`` with the token on free loopback ports, its output to ``stdout``, once it answers."""
    port, vport = _free_port(), _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--viser-port", str(vport),
                             "--data-dir", str(data), "--token", TOKEN], cwd=REPO, stdout=stdout,
                            stderr=subprocess.STDOUT, text=True)
    url = f"http://127.0.0.1:{port}"
    t_end = time.time() + 300  # a first start on a fresh clone compiles the numba kernels: tens of s under load
    while True:
        try:
            urllib.request.urlopen(urllib.request.Request(url + "/api/health", headers={"X-Cockpit-Token": TOKEN}),
                                   timeout=5)
            return proc, url
        except OSError:
            if proc.poll() is not None:
                raise RuntimeError(proc.stdout.read() if proc.stdout else "server died") from None
            if time.time() > t_end:
                proc.kill()
                raise RuntimeError("the server did not answer /api/health within 300 s") from None
            time.sleep(0.25)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    if CHROMIUM is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI must have Debian's chromium (.ci/run installs it)")
        pytest.skip("no chromium on this machine (apt-get install chromium to run the browser test)")
    proc, url = start_server(tmp_path_factory.mktemp("cockpit-data"), subprocess.PIPE)
    yield Server(url)
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture(scope="module")
def page(server):
    pw = pytest.importorskip("playwright.sync_api")
    SHOTS.mkdir(parents=True, exist_ok=True)
    with pw.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pg = browser.new_page(viewport={"width": 1600, "height": 1200})
        pg.errors = []  # type: ignore[attr-defined]
        pg.requests = []  # type: ignore[attr-defined]
        pg.dialogs = []  # type: ignore[attr-defined]
        pg.on("pageerror", lambda e: pg.errors.append(str(e)))  # type: ignore[attr-defined]
        pg.on("request", lambda r: pg.requests.append(r.url))  # type: ignore[attr-defined]
        pg.on("dialog", lambda d: (pg.dialogs.append(d.message), d.dismiss()))  # type: ignore[attr-defined]
        pg.set_default_timeout(180000)
        yield pg
        browser.close()


@contextlib.contextmanager
def one_page(viewport: dict, **options) -> Iterator:
    """A chromium of its own with one page (120 s timeouts, its script errors in ``page.errors``), for a test that
    shares no page with others; the browser closes after it."""
    pw = pytest.importorskip("playwright.sync_api")
    SHOTS.mkdir(parents=True, exist_ok=True)
    with pw.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport=viewport, **options)
            page.set_default_timeout(120000)
            page.errors = []  # type: ignore[attr-defined]
            page.on("pageerror", lambda e: page.errors.append(str(e)))  # type: ignore[attr-defined]
            yield page
        finally:
            browser.close()


def _scene_frame(url: str) -> bool:
    return urllib.parse.urlsplit(url).path.startswith("/scene/")  # the viser client, not /api/scene/...


def _empty_scene(route) -> None:
    route.fulfill(status=200, content_type="text/html", body="<!doctype html><title>scene not loaded</title>")


@pytest.fixture()
def no_scene(page):
    """The 3D scene's frame left empty in a test that looks at no part of it. Its WebGL client, software-rendered
    here, costs seconds of CPU on every page load and renders on while the page is open: most of the browser's CPU
    time in this module. The tests that look at the scene (the operator's path, the robot switch, the hostile CSV,
    whose pose ids the scene labels) load it; the rest of the page, the server and its scene state are the same."""
    page.route(_scene_frame, _empty_scene)
    yield page
    page.unroute(_scene_frame, _empty_scene)


def _open(page, server, fragment: str = "") -> None:
    page.goto("about:blank")
    page.goto(f"{server.url}/?token={TOKEN}{fragment}")
    _wait(page, "document.body.dataset.ready === '1'")


HIDE_SOFTWARE_GL = """document.querySelectorAll('.mantine-Notification-root').forEach(n => {
    if (n.textContent.includes('Software WebGL')) n.style.display = 'none'; })"""
"""The 3D client's notice that headless chromium renders WebGL in software: the test machine's, not what a user
sees (the pictures are the documentation's: docs/screenshots.py)."""


def _shot(page, name: str, full: bool = True) -> None:
    for frame in page.frames:
        try:
            frame.evaluate(HIDE_SOFTWARE_GL)
        except Exception:  # a frame navigating or detached: nothing of it in the picture to hide
            pass
    page.screenshot(path=str(SHOTS / f"{name}.png"), full_page=full)


def _api_path(url: str) -> str:
    """A request's path without its query: the page's scene requests name its tab (``?client=…``)."""
    return urllib.parse.urlsplit(url).path


def _scene_state(page, server, timeout: float = 60) -> dict:
    """The 3D scene state of the page's own tab (``/scene/state?client=<its tab id>``, issue 22 #4), once its scene
    frame has connected (409 "not connected" until then)."""
    tab = page.evaluate("document.body.dataset.page")
    t_end = time.time() + timeout
    while True:
        try:
            st = server.call(f"/scene/state?client={tab}")
            assert isinstance(st, dict)
            return st
        except urllib.error.HTTPError as exc:
            if exc.code != 409 or time.time() > t_end:
                raise
        page.wait_for_timeout(200)  # not time.sleep: a page's routed requests are served in this thread


def _text(page, sel: str) -> str:
    return page.inner_text(sel)


def _hash(page) -> dict:
    return dict(p.split("=", 1) for p in page.evaluate("location.hash.slice(1)").split("&") if "=" in p)


def _calibrate(page, model: str) -> str:
    page.fill("#spec", model)
    page.click("#btn-cal")
    _wait(page, "/^calibration \\w+ .*(parameters|failed)/.test(document.getElementById('cal-out')"
                           ".textContent)", timeout=180000)
    return _hash(page).get("cal", "")


def _plot_axes(page, sel: str) -> tuple[str, str]:
    return page.evaluate(f"""() => {{ const d = document.querySelector('{sel}');
        return [d.layout.xaxis.title.text, d.layout.yaxis.title.text]; }}""")


def _svg_titles(page, sel: str) -> list[str]:
    return page.evaluate(f"""() => [...document.querySelectorAll('{sel} .xtitle, {sel} .ytitle')]
        .map((t) => t.textContent)""")


def test_operator_path_and_labelled_plots(page, server):
    _open(page, server)
    page.fill("#count", "60")
    page.click("#btn-poses")
    _wait(page, "document.getElementById('poses-out').textContent.startsWith('pose set')")
    # the page's pose sets revisit 3 configurations by default (ISO 9283), so its data measure the repeatability
    assert "66 poses in all: 60 (random) + 6 revisits of repeated configurations" in _text(page, "#poses-out")
    _shot(page, "01_poseset", full=False)
    page.click("#btn-measure")
    _wait(page, "document.getElementById('measure-out').textContent.startsWith('measured')",
                           timeout=240000)
    assert "pose " not in _text(page, "#measure-out")  # no stale "pose 59 of 60" once it is done
    cal = _calibrate(page, "rigid")
    assert cal and "parameters" in _text(page, "#cal-out")
    assert "SMR 3D 3σ" in _text(page, "#stats")
    # each plot: a plotly chart with both axes titled (units in brackets) and drawn in the SVG
    for sel in ("#plot-res", "#plot-hist"):
        x, y = _plot_axes(page, sel)
        assert x.strip() and ("[" in y or y.startswith("count")), (sel, x, y)
        assert len([t for t in _svg_titles(page, sel) if t.strip()]) == 2
    assert _plot_axes(page, "#plot-hist")[1].startswith("count")
    # residuals against a joint and against time: the x axis follows with its unit
    page.select_option("#res-x", label="q2")
    assert _plot_axes(page, "#plot-res")[0] == "q2 [deg]"
    page.select_option("#res-x", value="time_s")
    assert "[h]" in _plot_axes(page, "#plot-res")[0]
    # the parameter table and the identifiability result
    assert "tracker_frame.-.x" in _text(page, "#params")
    assert "condition number" in _text(page, "#ident") and "dependent" in _text(page, "#ident")
    frame = page.frame_locator("#scene")
    frame.locator("canvas").first.wait_for(state="visible", timeout=180000)
    time.sleep(2)
    _shot(page, "02_calibrated")
    assert page.errors == []  # type: ignore[attr-defined]


def test_reload_restores_the_open_calibration(page, server, no_scene):
    cal = _hash(page)["cal"]
    page.reload()
    _wait(page, "document.body.dataset.ready === '1'")
    assert _hash(page)["cal"] == cal
    assert cal in _text(page, "#inspect-title")
    assert "SMR 3D RMS" in _text(page, "#stats")
    assert page.evaluate("document.getElementById('plot-res').data.length") == 3
    assert "PARAMS.json" in _text(page, "#exports")
    # the same link in a fresh tab shows the same
    other = page.context.browser.new_page(viewport={"width": 1200, "height": 900})
    other.route(_scene_frame, _empty_scene)
    other.goto(f"{server.url}/?token={TOKEN}#" + page.evaluate("location.hash.slice(1)"))
    _wait(other, "document.body.dataset.ready === '1'")
    assert cal in other.inner_text("#inspect-title")
    other.close()
    _shot(page, "03_reloaded")


def test_compare_two_calibrations(page, server, no_scene):
    first = _hash(page)["cal"]
    second = _calibrate(page, "seed")
    assert second and second != first
    # compare the seed calibration (open) with the rigid one from the history
    page.click(f"#history li[data-id='{first}'] button:has-text('compare')")
    page.wait_for_selector("#compare:not([hidden])")
    stats = _text(page, "#compare-stats")
    assert f"rigid ({first})" in stats and f"seed ({second})" in stats and "difference" in stats
    for sel in ("#plot-cmp-a", "#plot-cmp-b", "#plot-cmp-hist"):
        x, y = _plot_axes(page, sel)
        assert x and y, sel
    # parameters of both models side by side; the seed's extra effects are "not in the model" of the rigid one
    params = _text(page, "#compare-params")
    assert "encoder_eccentricity" in params and "not in the model" in params
    assert _hash(page)["cmp"] == first
    page.reload()
    _wait(page, "document.body.dataset.ready === '1'")
    page.wait_for_selector("#compare:not([hidden])")
    _shot(page, "04_compare")


def test_diagnosis_then_recalibrate_keeps_it_and_compares(page, server, no_scene):
    page.click("#btn-compare-close")
    page.fill("#diag-model", "rigid")
    page.fill("#diag-noise", "abc")  # not a σ: said, nothing sent (it went as null: "from the data")
    page.click("#btn-diag")
    _wait(page, "/noise σ: give mm per axis/.test(document.getElementById('diag-out').textContent)", timeout=10000)
    page.fill("#diag-noise", "")
    page.click("#btn-diag")
    _wait(page, "!document.getElementById('diag-body').hidden || /failed/.test("
                           "document.getElementById('diag-out').textContent)", timeout=600000)
    assert not page.is_hidden("#diag-body"), _text(page, "#diag-out")
    diag = _hash(page)["diag"]
    x, y = _plot_axes(page, "#plot-shrink")
    assert "RMS [mm]" in y and x
    # no legend box over the bars (it hid the top of the last ones); the floor named on its line
    assert page.evaluate("document.getElementById('plot-shrink').layout.showlegend") is False
    assert "noise floor" in page.evaluate("document.getElementById('plot-shrink').layout.annotations[0].text")
    assert "factor" in _text(page, "#diag-where")
    # the remaining gap's breakdown: the verdict's sentence, every part named, repeatability said as not measured
    # where no configuration repeats (it was left out without a word), the title short enough for its half card
    rep = server.call(f"/diagnoses/{diag}")["result"]["report"]  # type: ignore[index]
    bd = rep["verdict"]["remaining_breakdown"]
    assert rep["verdict"]["remaining_text"] in _text(page, "#diag-remaining")
    x, y = _plot_axes(page, "#plot-breakdown")
    assert x and y == "RMS [mm]" and str(round(bd["remaining_rms_mm"], 4)) in x
    labels = page.evaluate("document.getElementById('plot-breakdown').data[0].x")
    assert len(labels) == 5 and labels[0] == "measurement noise"
    assert ("not measured" in labels[1]) == (bd["repeatability_mm"] is None)
    assert page.evaluate("document.getElementById('plot-breakdown').layout.title.text") == \
        "What the remaining gap is made of"
    assert "diagnosis REPORT.json" in _text(page, "#exports")
    _shot(page, "05_diagnosis")
    # only effects that lowered the held-out RMS are offered (issue 21: the demo's 33 training poses added five
    # effects, two raising it, and "add the effects" gave a model 3× worse than seed)
    rec = [s for s in rep["steps"] if s["label"] in rep["recommended"]]
    assert all(s["holdout_rms_mm_after"] < s["holdout_rms_mm_before"] or k < len(rec) - 1 for k, s in enumerate(rec))
    assert page.locator("#btn-adopt").count() == (1 if rec else 0)
    if page.locator("#btn-adopt").count():
        n_before = len(server.call("/calibrations"))  # type: ignore[arg-type]
        page.click("#btn-adopt")
        _wait(page, f"document.getElementById('compare').hidden === false && "
                               f"location.hash.includes('diag={diag}') && "
                               "/parameters/.test(document.getElementById('cal-out').textContent)", timeout=480000)
        assert len(server.call("/calibrations")) > n_before  # type: ignore[arg-type]
        assert "diagnosis REPORT.json" in _text(page, "#exports")  # the diagnosis export stays
        hs = _hash(page)  # after (open) and before (compared): both columns and their difference
        stats = _text(page, "#compare-stats")
        assert hs["cal"] in stats and hs["cmp"] in stats and "difference" in stats
        assert "rigid+" in (page.get_attribute("#inspect-title", "title") or "")
        _shot(page, "06_recalibrated_compare")


def test_open_an_old_diagnosis_from_the_history(page, server, no_scene):
    diag = _hash(page)["diag"]
    _open(page, server, "#robot=kr360-rail")
    assert page.is_hidden("#diag-body")
    page.click(f"#history li[data-id='{diag}'] button:has-text('open')")
    page.wait_for_selector("#diag-body:not([hidden])")
    assert diag in _text(page, "#diag-title")
    assert _hash(page)["diag"] == diag
    _shot(page, "07_old_diagnosis")


def test_compensation_round_trip(page, server, no_scene):
    from kinematics.compensate import model_for_tcp
    from kinematics.measurements import read_poses
    from kinematics.params_io import load_params
    from kinematics.robot import load_robot
    from kinematics.transforms import rot_to_wxyz

    robot = load_robot("kr360-rail")
    cal = server.call("/calibrations")[-1]["id"]  # type: ignore[index]
    _open(page, server, f"#robot=kr360-rail&cal={cal}")
    tmp = SHOTS.parent / "compensation"
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "params.json").write_text(json.dumps(server.call(f"/calibrations/{cal}/params")))
    model, _ = load_params(tmp / "params.json", robot)
    model = model_for_tcp(model, "TCP2")  # the second named TCP of the cell, chosen by name in the page
    ps = server.call("/posesets")[0]  # type: ignore[index]
    _, q, _ = read_poses("poses", robot, text=server.call(f"/posesets/{ps['id']}")["csv"])  # type: ignore[index]
    q = q[:8]
    pred = model.predict(q, frame="tracker")
    p, wxyz = pred.points[:, -1] * 1000, rot_to_wxyz(pred.R_tcp)
    e1 = robot.to_file(q)[:, 0]
    lines = ["pose,x,y,z,qw,qx,qy,qz,e1"] + [
        ",".join([f"t{k}", *(f"{v:.6f}" for v in p[k]), *(f"{v:.9f}" for v in wxyz[k]), f"{e1[k]:.6f}"])
        for k in range(len(q))]
    targets = tmp / "targets.csv"
    targets.write_text("\n".join(lines) + "\n")
    page.set_input_files("#comp-file", str(targets))
    page.select_option("#comp-tcp", "TCP2")
    with page.expect_response(lambda r: _api_path(r.url) == "/api/compensations") as resp:
        page.click("#btn-comp")
    assert urllib.parse.parse_qs(urllib.parse.urlsplit(resp.value.url).query)["client"] == [
        page.evaluate("document.body.dataset.page")]  # the tab's own scene shows the compensated TCPs
    out = resp.value.json()
    _wait(page, "/targets \\(TCP TCP2\\), IK residual max/.test(document.getElementById('comp-out').textContent)",
          timeout=180000)
    assert "all reached" in _text(page, "#comp-out")
    assert out["not_reached"] == 0 and out["max_pos_err_um"] < 1.0 and out["tcp"] == "TCP2"
    # the joint commands CSV, read back, puts the calibrated TCP on the targets
    from kinematics.measurements import read_poses as read_joints

    _, qc, _ = read_joints("joints", robot, text=out["csv"])
    back = model.predict(qc, frame="tracker").points[:, -1] * 1000
    assert np.abs(back - p).max() < 1e-3  # mm
    x, y = _plot_axes(page, "#plot-comp")
    assert "µm" in y and x
    assert "t0" in _text(page, "#comp-table")
    _shot(page, "08_compensation")


def test_same_file_twice_is_one_entry(page, server, no_scene):
    ds = server.call("/datasets")[0]  # type: ignore[index]
    csv = server.call(f"/datasets/{ds['id']}/csv")
    f = SHOTS.parent / "compensation" / "same.csv"
    f.write_text(csv)  # type: ignore[arg-type]
    entries = page.locator("#history details[data-kind='Data sets'] li")
    n = entries.count()
    for _ in range(2):  # the measured file uploaded, twice: the same content as the measured data set
        page.set_input_files("#upload", [])
        page.set_input_files("#upload", str(f))
        _wait(page, "/the same file as/.test(document.getElementById('upload-out').textContent)")
    assert entries.count() == n
    assert "uploaded 3× (same content)" in entries.first.inner_text()
    assert page.locator("#dataset option").count() == n
    assert len(server.call("/datasets")) == n + 2  # type: ignore[arg-type]  # stored, but listed once


def test_radians_file_is_a_failed_fit_with_the_unit_hint(page, server, no_scene):
    ds = server.call("/datasets")[0]  # type: ignore[index]
    lines = str(server.call(f"/datasets/{ds['id']}/csv")).splitlines()
    head_at = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    head = lines[head_at].split(",")
    qcols = [i for i, c in enumerate(head) if c.startswith("q")]
    out = lines[:head_at + 1]
    for ln in lines[head_at + 1:]:
        f = ln.split(",")
        for i in qcols:
            f[i] = f"{np.radians(float(f[i])):.6f}"
        out.append(",".join(f))
    path = SHOTS.parent / "compensation" / "radians.csv"
    path.write_text("\n".join(out) + "\n")
    page.set_input_files("#upload", str(path))
    _wait(page, "/readings/.test(document.getElementById('upload-out').textContent) || "
                           "document.getElementById('upload-out').classList.contains('err')")
    upload_text = _text(page, "#upload-out")
    if "err" in (page.get_attribute("#upload-out", "class") or ""):
        # refused at upload (the reader's unit check): a failure naming radians
        assert "radian" in upload_text
    else:
        _calibrate(page, "rigid")
        out = _text(page, "#cal-out")
        job = server.call(f"/calibrations/{_hash(page)['cal']}")
        assert job["status"] == "failed", job  # type: ignore[index]  # the library's sanity check fails the fit
        assert "err" in (page.get_attribute("#cal-out", "class") or ""), out  # shown as a failure, in red
        assert "failed" in out and "radian" in out, out  # with its hint naming the unit
        assert page.evaluate("!document.getElementById('plot-res').data") is True  # no plots of a failed fit
        assert "Calibrate first." in _text(page, "#exports")
        item = page.locator(f"#history li[data-id='{job['id']}']")  # type: ignore[index]
        assert "failed" in item.inner_text() and "radian" in item.inner_text()
    _shot(page, "09_radians_failed")


def test_robot_switch_resets_the_steps_and_reframes(page, server):
    cal = server.call("/calibrations")[0]["id"]  # type: ignore[index]
    _open(page, server, f"#robot=kr360-rail&cal={cal}")
    assert "PARAMS.json" in _text(page, "#exports")
    before = _scene_state(page, server)  # this tab's own scene (issue 22 #4)
    assert before["robot"] == "kr360-rail"
    tab = page.evaluate("document.body.dataset.page")

    def robot_focus(r) -> bool:  # not the calibration's focus the page may still have in flight from _open
        return (_api_path(r.url) == "/api/scene/focus" and r.request.method == "POST"
                and json.loads(r.request.post_data or "{}").get("kind") == "robot")

    with page.expect_response(robot_focus) as resp:
        page.select_option("#robot", "ur10-tmac")
    assert json.loads(resp.value.request.post_data or "{}") == {"kind": "robot", "id": "ur10-tmac"}
    assert urllib.parse.parse_qs(urllib.parse.urlsplit(resp.value.url).query) == {"client": [tab]}
    assert resp.value.ok
    _wait(page, "document.getElementById('history-robot').textContent === '(ur10-tmac)'")
    assert _hash(page) == {"robot": "ur10-tmac"}
    assert "ur10-tmac" in _text(page, "#cell")
    assert _text(page, "#cal-out") == "" and _text(page, "#poses-out") == "" and _text(page, "#measure-out") == ""
    assert _text(page, "#exports") == "Calibrate first."
    assert page.is_disabled("#btn-measure")
    assert page.evaluate("!document.getElementById('plot-res').data") is True
    assert page.locator("#stats tr").count() == 0
    assert page.locator("#dataset option").count() == 0  # the KR360's data are not the UR10's
    # the scene shows the UR10 and frames it (its box and camera are the UR10's, not the KR360's)
    after = _scene_state(page, server)
    assert after["robot"] == "ur10-tmac"
    assert after["framing"] != before["framing"] and after["vectors"] is None
    def diagonal(st: dict) -> float:
        return float(np.linalg.norm(np.subtract(st["framing"]["hi"], st["framing"]["lo"])))
    assert diagonal(after) < 0.5 * diagonal(before)  # type: ignore[arg-type]  # a UR10-sized box, not the rail cell
    time.sleep(3)
    _shot(page, "10_robot_switched")


def test_hostile_csv_runs_no_script_and_the_token_stays_unreadable(page, server):
    _open(page, server, "#robot=kr360-rail")
    ds = server.call("/datasets")[0]  # type: ignore[index]
    lines = str(server.call(f"/datasets/{ds['id']}/csv")).splitlines()
    head_at = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    out = lines[:head_at + 1]
    for ln in lines[head_at + 1:]:
        f = ln.split(",")
        f[0] = HOSTILE.replace("x", f"x{f[0]}", 1)
        out.append(",".join(f))
    path = SHOTS.parent / "compensation" / "hostile.csv"
    path.write_text("\n".join(out) + "\n")
    page.set_input_files("#upload", str(path))
    _wait(page, "/readings/.test(document.getElementById('upload-out').textContent)")
    _calibrate(page, "rigid")
    # the pose ids are on the page as text: in the pose selector, in hover text, in the history
    options = page.evaluate("[...document.querySelectorAll('#res-pose option')].map((o) => o.textContent)")
    assert any(o.startswith("<img src=x") for o in options)
    page.select_option("#res-pose", index=1)
    box = page.locator("#plot-res .nsewdrag").first.bounding_box()
    assert box
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    for _ in range(20):
        page.mouse.move(box["x"] + box["width"] * (0.05 + 0.045 * _), box["y"] + box["height"] / 2, steps=3)
    time.sleep(1)
    assert page.evaluate("window.__pwned") is None
    assert page.locator("img[src^='x']").count() == 0
    assert not [u for u in page.requests if re.search(r"/x\d+$", u)]  # type: ignore[attr-defined]
    assert page.dialogs == []  # type: ignore[attr-defined]
    # the token: an HttpOnly cookie (no script reads it), and gone from the address once the page has loaded
    assert TOKEN not in page.evaluate("document.cookie") and TOKEN not in page.evaluate("location.href")
    assert TOKEN not in page.content()
    _shot(page, "11_hostile_csv")
    assert page.errors == []  # type: ignore[attr-defined]


def small_study(page, server) -> None:
    """A study of 2 runs at 12 random poses (rigid) started from the page's card, until its table has its row."""
    _open(page, server, "#robot=kr360-rail")
    page.fill("#study-counts", "12")
    page.fill("#study-runs", "2")
    page.fill("#study-model", "rigid")
    page.fill("#study-truth", "rigid")
    page.uncheck("#study-optimal")
    page.click("#btn-study")
    _wait(page, "document.querySelectorAll('#study-table tr').length === 2")


def test_study_card(page, server, no_scene):
    """A small study from the page: its table row, the accuracy map's legend, the curve as a plotly chart."""
    small_study(page, server)
    cells = page.locator("#study-table tr").nth(1).locator("td").all_text_contents()
    assert cells[:3] == ["random-12", "2", "0"] and float(cells[5]) > 0
    page.click("#btn-study-map")
    _wait(page, "document.getElementById('study-legend').textContent.includes('test poses')")
    assert page.text_content("#study-legend").startswith("random-12, p95 per test pose: ")
    # the page serves plotly.js from the installed package: the curve is a plotly chart
    _wait(page, "!!window.Plotly && !!document.querySelector('#plot-study svg')")
    page.locator("#study-card").screenshot(path=str(SHOTS / "study.png"))
    assert page.errors == []  # type: ignore[attr-defined]


def test_an_added_robot_is_removed_from_the_page(no_scene, server):
    """Issue 27 #2: 'remove robot' beside an added robot (DELETE /api/robots/{name}); built-in robots have none."""
    from kinematics.robot import ROBOTS_DIR

    page = no_scene
    _open(page, server, "#robot=kr360-rail")
    assert page.is_hidden("#btn-robot-remove")  # a built-in robot stays
    cell = (ROBOTS_DIR / "kr360-rail.toml").read_text().replace('name = "kr360-rail"', 'name = "gone-kr360"')
    page.click("#add-robot summary")
    page.set_input_files("#robot-cell", {"name": "gone.toml", "mimeType": "text/plain", "buffer": cell.encode()})
    page.set_input_files("#robot-urdf", {"name": "kr360_rail.urdf", "mimeType": "application/xml",
                                         "buffer": (ROBOTS_DIR / "kr360_rail.urdf").read_bytes()})
    page.click("#btn-robot")
    _wait(page, "document.getElementById('robot').value === 'gone-kr360'")
    assert page.is_visible("#btn-robot-remove")
    page.click("#btn-robot-remove")
    _wait(page, "/gone-kr360 removed/.test(document.getElementById('robot-out').textContent)")
    assert "gone-kr360" not in [r["name"] for r in server.call("/robots")]  # type: ignore[index, union-attr]
    assert page.locator("#robot option[value='gone-kr360']").count() == 0
    assert page.evaluate("document.getElementById('robot').value") == "kr360-rail"
