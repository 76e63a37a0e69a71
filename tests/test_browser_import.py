"""The page's "import a tracker export" (static/tracker.js) in Debian's chromium: a measurement of the simulated cell
exported as a tracker would (semicolons, decimal commas, metres, its own clock) with a hostile target name, previewed
(every cell as text, the unmatched row named), then accepted: the dataset is stored and opened. One server of
test_browser's kind."""

from __future__ import annotations

import pytest
from test_browser import HOSTILE, SHOTS, TOKEN, _empty_scene, _scene_frame, _wait, one_page, server  # noqa: F401

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser2")]
MAPPING = """name = "AT960"
delimiter = ";"
decimal = ","
units = "m"
match = "time"
columns = { target = "Point", x = "X", y = "Y", z = "Z", time = "Time" }
"""


def test_a_tracker_export_is_previewed_as_text_then_accepted(server, tmp_path):  # noqa: F811
    from kinematics.measurements import read_measurements
    from kinematics.robot import load_robot

    ps = server.call("/posesets", {"count": 6, "seed": 9, "repeats": 0})
    j = server.wait("measurements", server.call("/measurements", {"poseset": ps["id"]})["id"])  # type: ignore[index]
    assert j["status"] == "done", j
    csv = str(server.call(f"/datasets/{j['result']['dataset']}/csv"))
    d = read_measurements("m.csv", load_robot("kr360-rail"), text=csv)
    rows = ["Point;X;Y;Z;Time", f"{HOSTILE};1;2;3;4"] + [
        ";".join([d.target_names[d.obs_target[k]], *(f"{v:.9f}".replace(".", ",") for v in d.xyz[k]),
                  f"{d.time_s[d.obs_pose[k]] + 5e4:.3f}".replace(".", ",")]) for k in range(d.n_obs)]  # type: ignore[index]
    (tmp_path / "at960.txt").write_text("\n".join(rows) + "\n")
    (tmp_path / "at960.toml").write_text(MAPPING)
    with one_page(viewport={"width": 1440, "height": 1000}) as page:
        page.route(_scene_frame, _empty_scene)
        page.goto(f"{server.url}/?token={TOKEN}#robot=kr360-rail&ps={ps['id']}")
        _wait(page, "document.body.dataset.ready === '1'")
        page.click("#import-box summary")
        page.set_input_files("#imp-file", str(tmp_path / "at960.txt"))
        page.set_input_files("#imp-mapping", str(tmp_path / "at960.toml"))
        page.click("#btn-import-preview")
        _wait(page, "/nothing stored yet/.test(document.getElementById('imp-out').textContent)")
        assert page.inner_text("#imp-out").startswith(f"at960.txt: {d.n_poses} poses, {d.n_obs} readings, 1 rows "
                                                      "unmatched")
        cells = page.evaluate("[...document.querySelectorAll('#imp-rows tbody tr')].map((r) => "
                              "[...r.children].map((c) => c.textContent))")
        assert len(cells) == min(20, d.n_obs) and cells[0][:3] == ["3", d.pose_ids[0], d.target_names[d.obs_target[0]]]
        assert page.evaluate("[...document.querySelectorAll('#imp-unmatched li')].map((l) => l.textContent)") == [
            f"at960.txt:2: target '{HOSTILE}' is not one of kr360-rail's targets (S1, S2, S3): map it under [targets]"]
        assert page.locator("img[src^='x']").count() == 0 and page.evaluate("window.__pwned") is None
        page.screenshot(path=str(SHOTS / "import_preview.png"), full_page=True)
        before = {x["id"] for x in server.call("/datasets")}  # type: ignore[union-attr, index]
        with page.expect_event("load"):  # the address names the new dataset: the page reloads and opens it
            page.click("#btn-import-accept")
        _wait(page, "document.body.dataset.ready === '1'")
        new = [x for x in server.call("/datasets") if x["id"] not in before]  # type: ignore[union-attr, index]
        assert [(x["source"], x["name"], x["n_readings"]) for x in new] == [("import", "at960.txt", d.n_obs)]
        assert f"ds={new[0]['id']}" in page.evaluate("location.hash")
        _wait(page, f"document.getElementById('dataset').value === '{new[0]['id']}'")
        assert page.errors == []  # type: ignore[attr-defined]
