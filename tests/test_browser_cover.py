"""The compensation's σ colours and "measure N more poses there" in Debian's chromium (issue 21 #2, #5): a program
partly outside a small-volume calibration compensated on the page — every reached target's σ cell green, amber or
red by the calibration's bands (and the tab's own 3D scene draws the TCPs in the same colours), the offer naming
the share outside and N, and its button making the cover pose set, which becomes the open one. One server of
test_browser's kind."""

from __future__ import annotations

import json
import re

import pytest
from test_browser import SHOTS, TOKEN, _api_path, _hash, _scene_state, _wait, one_page, server  # noqa: F401
from test_cover_route import SMALL, program_text

from kinematics.robot import load_robot

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser2")]


def test_sigma_colours_and_the_one_click_cover_pose_set(server, tmp_path):  # noqa: F811
    ps = server.call("/posesets", {"count": 30, "seed": 3, "volume": SMALL})
    meas = server.wait("measurements", server.call("/measurements", {"poseset": ps["id"]})["id"])  # type: ignore[index]
    cal = server.wait("calibrations", server.call("/calibrations", {  # type: ignore[index]
        "dataset": meas["result"]["dataset"], "model": "rigid"})["id"])
    assert cal["status"] == "done", cal
    prog = tmp_path / "program.csv"
    prog.write_text(program_text(load_robot("kr360-rail")))  # 6 targets in SMALL, 4 far from it
    with one_page(viewport={"width": 1440, "height": 1000}) as page:
        page.goto(f"{server.url}/?token={TOKEN}#robot=kr360-rail&cal={cal['id']}")
        _wait(page, "document.body.dataset.ready === '1'")
        _scene_state(page, server)  # the tab's 3D scene connected
        page.set_input_files("#comp-file", str(prog))
        page.select_option("#comp-frame", "world")
        with page.expect_response(lambda r: _api_path(r.url) == "/api/compensations") as resp:
            page.click("#btn-comp")
        out = resp.value.json()
        _wait(page, "document.getElementById('comp-out').textContent.includes('IK residual')")
        lo, hi = out["sigma_bands_mm"]
        # the table: one σ cell per reached target, its class the band of its σ
        cells = page.evaluate("[...document.querySelectorAll('#comp-table tbody tr')].map((r) => "
                              "[r.children[0].textContent, (r.querySelector('span.sig') || {}).className || ''])")
        want = {row["pose"]: "" if row["sigma_mm"] is None else
                f"sig sig-{0 if row['sigma_mm'] <= lo else 1 if row['sigma_mm'] <= hi else 2}" for row in out["rows"]}
        assert dict(cells) == want and len(cells) == out["targets"] == 10
        classes = {c for _, c in cells if c}
        assert "sig sig-0" in classes and len(classes) >= 2, classes  # the far targets' σ beyond the inside ones'
        legend = page.inner_text("#comp-sigma")
        assert f"≤ {lo:.3f} mm" in legend and f"≤ {hi:.3f} mm" in legend, legend
        # the tab's own 3D scene draws the reached TCPs in the same three colours
        counts = [sum(c == f"sig sig-{b}" for _, c in cells) for b in range(3)]
        assert _scene_state(page, server)["sigma"] == {"bands_mm": [lo, hi], "counts": counts}
        # the offer: the share outside and N, and the button that makes those poses
        assert 0 < out["outside"] < out["targets"] and out["cover_poses"] > 0
        offer = page.inner_text("#comp-cover")
        pct = round(100 * out["outside_share"])
        assert offer.startswith(f"this program lies {pct} % outside the calibration's envelope — measure "
                                f"{out['cover_poses']} more poses there"), offer
        assert page.inner_text("#btn-cover") == f"Make these {out['cover_poses']} poses"
        page.locator("#compensate").screenshot(path=str(SHOTS / "compensation_sigma_cover.png"))
        def shown(r) -> bool:  # the tab's scene asked to show the new pose set
            return _api_path(r.url) == "/api/scene/focus" and json.loads(r.request.post_data or "{}").get(
                "kind") == "poseset"

        with page.expect_response(lambda r: _api_path(r.url) == "/api/posesets/cover") as made, \
                page.expect_response(shown) as focus:
            page.click("#btn-cover")
        cover = made.value.json()
        assert json.loads(focus.value.request.post_data or "{}") == {"kind": "poseset", "id": cover["id"]}
        assert focus.value.ok
        assert made.value.status == 201 and cover["count"] == out["cover_poses"]
        _wait(page, "/it is the open pose set/.test(document.getElementById('comp-cover').textContent)")
        assert re.match(f"pose set {cover['id']}: {cover['count']} poses covering the {out['outside']} of "
                        f"{out['targets']} targets outside calibration {cal['id']}'s envelope",
                        page.inner_text("#comp-cover")), page.inner_text("#comp-cover")
        assert _hash(page)["ps"] == cover["id"]  # the open pose set, in the address too
        assert page.inner_text("#poses-out").startswith(f"pose set {cover['id']}: {cover['count']} poses")
        assert page.is_enabled("#btn-measure")  # measure it next
        stored = server.call(f"/posesets/{cover['id']}")
        assert stored["params"]["method"] == "cover" and stored["params"]["calibration"] == cal["id"]  # type: ignore[index]
        assert page.errors == []  # type: ignore[attr-defined]
