"""The page as a new user meets it (issue 22 #3, #4, #5, #6, #7, #13), in Debian's chromium at 1440×900 and
390×844: the 3D view as the large panel (viser's desktop layout, its panel collapsed, the legend, the tracker of the
UR10's cell), each tab's own 3D scene, a phone's stacked cards, one source of truth for the model, "preparing"
while the server warms up, the live line in mm, the compensation's IK residual named as such, the outputs and the
model restored on reload, the cards in their order, a favicon. One server of test_browser's kind; each test opens
its own page."""

from __future__ import annotations

import json
import re
import time
import urllib.error
import urllib.request

import pytest
from test_browser import (  # noqa: F401
    ARGS,
    CHROMIUM,
    SHOTS,
    TOKEN,
    _api_path,
    _empty_scene,
    _scene_frame,
    _scene_state,
    _wait,
    server,
)

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser2")]  # the second browser chain: the other worker
DESKTOP = {"width": 1440, "height": 900}
PHONE = {"width": 390, "height": 844}


@pytest.fixture(scope="module")
def browser(server):  # noqa: F811 - test_browser's server fixture
    pw = pytest.importorskip("playwright.sync_api")
    SHOTS.mkdir(parents=True, exist_ok=True)
    with pw.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def measured(server):  # noqa: F811
    ps = server.call("/posesets", {"count": 20, "seed": 5})
    job = server.call("/measurements", {"poseset": ps["id"]})
    j = server.wait("measurements", job["id"])  # type: ignore[index]
    assert j["status"] == "done", j
    return ps["id"], j["result"]["dataset"]  # type: ignore[index]


@pytest.fixture(scope="module")
def calibration(server, measured):  # noqa: F811
    job = server.call("/calibrations", {"dataset": measured[1], "robot": "kr360-rail", "model": "rigid"})
    j = server.wait("calibrations", job["id"])  # type: ignore[index]
    assert j["status"] == "done", j
    return j["id"]


def _page(browser, server, size, fragment: str = "", scene: bool = False, phone: bool = False):  # noqa: F811
    pg = browser.new_page(viewport=size, is_mobile=phone, has_touch=phone, device_scale_factor=2 if phone else 1)
    pg.set_default_timeout(120000)
    pg.errors, pg.bad = [], []  # type: ignore[attr-defined]
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))  # type: ignore[attr-defined]
    pg.on("response", lambda r: r.status >= 400 and pg.bad.append((r.status, r.url)))  # type: ignore[attr-defined]
    if not scene:
        pg.route(_scene_frame, _empty_scene)
    pg.goto(f"{server.url}/?token={TOKEN}{fragment}")
    _wait(pg, "document.body.dataset.ready === '1'")
    return pg


def _box(pg, sel: str) -> dict:
    return pg.evaluate(f"(() => {{ const r = document.querySelector({json.dumps(sel)}).getBoundingClientRect();"
                       " return {x: r.x, y: r.y, w: r.width, h: r.height, right: r.right, bottom: r.bottom}; })()")


def test_desktop_the_3d_view_is_the_large_panel(browser, server):  # noqa: F811
    pg = _page(browser, server, DESKTOP)
    scene, card = _box(pg, "#scene"), _box(pg, "#scene").copy()
    assert scene["w"] >= 0.5 * DESKTOP["width"] and scene["w"] > 576, scene  # viser's desktop layout above 576 px
    assert scene["h"] >= 0.6 * DESKTOP["height"], scene
    card = pg.evaluate("(() => { const c = document.getElementById('robot').closest('.card').getBoundingClientRect();"
                       " const s = document.getElementById('robot').getBoundingClientRect();"
                       " return [c.right, s.right]; })()")
    assert card[1] <= card[0], card  # the robot dropdown stays inside its card
    assert pg.evaluate("document.documentElement.scrollWidth") <= DESKTOP["width"]
    # the cards read 1 … 8 in the page's order
    steps = [int(m.group(1)) for t in pg.evaluate("[...document.querySelectorAll('h2')].map((h) => h.textContent)")
             if (m := re.match(r"(\d) ·", t))]
    assert steps == [1, 2, 3, 4, 5, 6, 7, 8], steps
    assert pg.locator("#btn-scene-full").is_visible()
    # a favicon (was a 404), served without the token like the page's library files
    with urllib.request.urlopen(server.url + "/favicon.ico", timeout=10) as r:
        assert r.status == 200 and r.headers["Content-Type"].startswith("image/svg+xml")
    assert not [b for b in pg.bad if "favicon" in b[1]], pg.bad  # type: ignore[attr-defined]
    assert pg.errors == []  # type: ignore[attr-defined]
    pg.close()


def test_phone_cards_stacked_at_390_px(browser, server):  # noqa: F811
    pg = _page(browser, server, PHONE, phone=True)
    assert pg.evaluate("window.innerWidth") == PHONE["width"]  # the viewport meta: not the desktop page at 40 %
    assert pg.evaluate("document.documentElement.scrollWidth") <= PHONE["width"] + 1
    boxes = pg.evaluate("[...document.querySelectorAll('.card')].filter((c) => !c.hidden)"
                        ".map((c) => { const r = c.getBoundingClientRect(); return [r.x, r.right, r.y, r.bottom]; })")
    assert all(x >= 0 and right <= PHONE["width"] for x, right, _, _ in boxes), boxes
    tops = [b[2] for b in boxes]
    assert all(b1[2] >= b0[3] - 1 for b0, b1 in zip(boxes, boxes[1:], strict=False)), tops  # one column
    assert _box(pg, "#scene")["right"] <= PHONE["width"]
    assert _box(pg, "#btn-poses")["right"] <= PHONE["width"]
    pg.screenshot(path=str(SHOTS / "first_hour_phone.png"))
    assert pg.errors == []  # type: ignore[attr-defined]
    pg.close()


def test_the_model_shown_is_the_model_used(browser, server, measured):  # noqa: F811
    _, ds = measured
    pg = _page(browser, server, DESKTOP, f"#ds={ds}")
    assert "measured: dataset" in pg.inner_text("#measure-out")  # the measurement restored with its data set
    pg.fill("#spec", "rigid+joint_compliance@q2")  # what "Add the effects and recalibrate" leaves there
    assert pg.input_value("#model") == "spec"
    pg.select_option("#model", "rigid")  # the operator chooses rigid: the spec goes
    assert pg.input_value("#spec") == "" and pg.inner_text("#model-used") == "calibrates with rigid"
    with pg.expect_request(lambda r: r.url.endswith("/api/calibrations") and r.method == "POST") as req:
        pg.click("#btn-cal")
    assert json.loads(req.value.post_data or "{}")["model"] == "rigid"
    _wait(pg, "/^calibration \\w+ .*parameters/.test(document.getElementById('cal-out').textContent)")
    assert "model=rigid" in pg.evaluate("location.hash")
    pg.reload()
    _wait(pg, "document.body.dataset.ready === '1'")
    assert pg.input_value("#model") == "rigid" and pg.input_value("#spec") == ""  # restored on reload
    pg.close()
    pg = _page(browser, server, DESKTOP, f"#ds={ds}&model=rigid%2Bjoint_compliance%40q2")
    assert pg.input_value("#model") == "spec" and pg.input_value("#spec") == "rigid+joint_compliance@q2"
    pg.close()


def test_live_line_once_in_mm(browser, server, measured):  # noqa: F811
    _, ds = measured
    pg = _page(browser, server, DESKTOP, f"#ds={ds}")
    running = {"id": "fakejob1", "kind": "calibration", "status": "running", "progress": 0.3,
               "message": "iteration 3, cost 1.2000e-03 m², step 1.00e-03",
               "live": {"iteration": 3, "cost": 0.0012, "rms_mm": 0.12}}
    pg.route("**/api/calibrations", lambda r: r.fulfill(status=202, content_type="application/json",
                                                        body=json.dumps({"id": "fakejob1", "status": "queued"})))
    pg.route("**/api/calibrations/fakejob1", lambda r: r.fulfill(status=200, content_type="application/json",
                                                                 body=json.dumps(running)))
    pg.select_option("#model", "rigid")
    pg.click("#btn-cal")
    _wait(pg, "document.getElementById('cal-out').textContent.includes('iteration 3')", timeout=20000)
    line = pg.inner_text("#cal-out")
    assert line == "running 30 %  iteration 3, training RMS ≈ 0.1200 mm", line
    assert "m²" not in line and line.count("iteration") == 1
    pg.close()


def test_compensation_names_the_ik_residual_and_survives_a_reload(browser, server, calibration, tmp_path):  # noqa: F811
    cal = calibration
    pg = _page(browser, server, DESKTOP, f"#cal={cal}")
    out = {"targets": 1, "tcp": "TCP", "not_reached": 0, "outside": 0, "max_pos_err_um": 0.007,
           "max_rot_err_urad": 0.002, "joints": ["e1", "q1"], "csv": "pose,e1,q1\nt1,1.0,2.0\n",
           "rows": [{"pose": "t1", "joints": {"e1": 1.0, "q1": 2.0}, "pos_err_um": 0.007, "rot_err_urad": 0.002,
                     "converged": True, "within_limits": True, "reason": ""}]}
    pg.route(lambda url: _api_path(url) == "/api/compensations",  # the page names its tab: ?client=…
             lambda r: r.fulfill(status=200, content_type="application/json", body=json.dumps(out)))
    f = tmp_path / "targets.csv"
    f.write_text("pose,x,y,z,rx,ry,rz\nt1,2500,2200,1200,0,90,0\n")
    pg.set_input_files("#comp-file", str(f))
    pg.click("#btn-comp")
    _wait(pg, "document.getElementById('comp-out').textContent.includes('IK residual')", timeout=20000)
    text = pg.inner_text("#comp-out")
    assert "1 targets (TCP), IK residual max 0.007 µm" in text and "not its accuracy" in text, text
    assert "TCP TCP" not in text and "max reached error" not in text
    pg.reload()
    _wait(pg, "document.body.dataset.ready === '1'")
    _wait(pg, "document.getElementById('comp-out').textContent.includes('IK residual')", timeout=20000)
    assert pg.inner_text("#comp-out") == text and "t1" in pg.inner_text("#comp-table")
    pg.close()


def test_preparing_while_the_server_warms_up(browser, server):  # noqa: F811
    t_end = time.time() + 120
    while (w := server.call("/warmup"))["status"] == "preparing" and time.time() < t_end:  # type: ignore[index]
        time.sleep(0.5)
    assert w["status"] == "ready", w  # type: ignore[index]  # cockpit serve warmed its kernels at start
    pg = browser.new_page(viewport=DESKTOP)
    pg.route(_scene_frame, _empty_scene)
    answers = iter([{"status": "preparing"}] * 3)
    pg.route("**/api/warmup", lambda r: r.fulfill(status=200, content_type="application/json",
                                                  body=json.dumps(next(answers, {"status": "ready", "seconds": 1}))))
    pg.goto(f"{server.url}/?token={TOKEN}")
    _wait(pg, "!document.getElementById('warm').hidden", timeout=20000)
    assert pg.inner_text("#warm").startswith("preparing")
    _wait(pg, "document.getElementById('warm').hidden", timeout=20000)
    pg.close()


def test_scene_desktop_layout_legend_and_the_ur10_tracker(browser, server, calibration):  # noqa: F811
    cal = calibration
    pg = _page(browser, server, DESKTOP, f"#cal={cal}", scene=True)
    frame = pg.frame_locator("#scene")
    frame.locator("canvas").first.wait_for(state="visible")
    frame.get_by_text("error [mm]", exact=False).first.wait_for(state="visible", timeout=60000)  # the legend
    time.sleep(1)
    assert not frame.get_by_text("e1 [mm]").first.is_visible()  # the joint panel starts collapsed
    pg.screenshot(path=str(SHOTS / "first_hour_scene.png"))
    pg.select_option("#robot", "ur10-tmac")
    _wait(pg, "document.getElementById('history-robot').textContent === '(ur10-tmac)'")
    # the UR10's cell does not know its tracker's placement: drawn where the cell (and its simulation) puts it,
    # labelled so (the label is drawn in the canvas; tests/test_first_hour_scene.py checks the node)
    t_end = time.time() + 30  # this tab's own scene (issue 22 #4)
    while _scene_state(pg, server)["robot"] != "ur10-tmac" and time.time() < t_end:
        time.sleep(0.2)
    assert _scene_state(pg, server)["robot"] == "ur10-tmac"
    time.sleep(3)
    pg.screenshot(path=str(SHOTS / "first_hour_scene_ur10.png"))
    assert pg.errors == []  # type: ignore[attr-defined]
    pg.close()


def test_each_tab_has_its_own_scene(browser, server, calibration):  # noqa: F811
    """Issue 22 #4: one scene for every tab showed another page's robot and vectors (14,946 of them froze another
    robot's page). Two tabs of one browser, each with its 3D scene: A on the KR360 with the calibration's error
    vectors, B on the UR10 with none; what B does leaves A's scene as it was, and closing B frees B's."""
    ctx = browser.new_context(viewport=DESKTOP)
    a, b = ctx.new_page(), ctx.new_page()
    for pg, frag in ((a, f"#robot=kr360-rail&cal={calibration}"), (b, "#robot=kr360-rail")):
        pg.errors = []  # type: ignore[attr-defined]
        pg.on("pageerror", lambda e, pg=pg: pg.errors.append(str(e)))  # type: ignore[attr-defined]
        pg.goto(f"{server.url}/?token={TOKEN}{frag}")
        _wait(pg, "document.body.dataset.ready === '1'")
    tab_a, tab_b = (pg.evaluate("document.body.dataset.page") for pg in (a, b))
    assert tab_a != tab_b

    def scene_is(pg, robot: str, vectors: bool) -> dict:
        t_end = time.time() + 60
        while time.time() < t_end:
            st = _scene_state(pg, server)
            if st["robot"] == robot and (st["vectors"] is not None) == vectors:
                return st
            pg.wait_for_timeout(200)
        raise AssertionError(f"{robot} with{'' if vectors else 'out'} vectors expected, the tab's scene shows {st}")

    scene_is(a, "kr360-rail", True)  # A's calibration's vectors in A's scene, then its envelope
    t_end = time.time() + 30
    while (st_a := _scene_state(a, server))["envelope"] is None and time.time() < t_end:
        a.wait_for_timeout(200)
    assert st_a["vectors"]["shown"] > 0 and st_a["envelope"] is not None
    assert scene_is(b, "kr360-rail", False)["vectors"] is None  # none in B's: the same robot, no calibration open
    b.select_option("#robot", "ur10-tmac")  # B goes to another robot: its scene only
    _wait(b, "document.getElementById('history-robot').textContent === '(ur10-tmac)'")
    st_b = scene_is(b, "ur10-tmac", False)
    assert st_b["framing"] != st_a["framing"]
    again = _scene_state(a, server)
    assert again == st_a  # A's robot, vectors, framing and selection as they were
    b.close()  # B's scene is freed with its tab
    t_end = time.time() + 20
    while True:
        try:
            server.call(f"/scene/state?client={tab_b}")
        except urllib.error.HTTPError as exc:
            assert exc.code == 409 and "not connected" in json.loads(exc.read())["detail"]
            break
        assert time.time() < t_end, "the closed tab's scene is still kept"
        time.sleep(0.2)
    assert _scene_state(a, server) == st_a
    assert a.errors == [] and b.errors == []  # type: ignore[attr-defined]
    ctx.close()
