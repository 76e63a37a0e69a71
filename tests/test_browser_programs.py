"""The page's robot programs (static/programs.js) in Debian's chromium: the open pose set's measurement program
downloaded (KRL: a zip of the .src and .dat), and a G-code program with a hostile file name filtered through the
open calibration — every target's row, the history entry and the download, all as text. One server of
test_browser's kind."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import pytest
from test_browser import HOSTILE, SHOTS, TOKEN, _empty_scene, _scene_frame, _wait, one_page, server  # noqa: F401

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser2")]
PROGRAM = Path(__file__).parent / "data" / "programs" / "kr360.nc"


def test_measurement_program_download_and_a_program_filtered_in_the_page(server):  # noqa: F811
    ps = server.call("/posesets", {"count": 30, "seed": 4, "repeats": 0})
    meas = server.wait("measurements", server.call("/measurements", {"poseset": ps["id"]})["id"])  # type: ignore[index]
    cal = server.wait("calibrations", server.call("/calibrations", {  # type: ignore[index]
        "dataset": meas["result"]["dataset"], "model": "rigid"})["id"])
    assert cal["status"] == "done", cal
    with one_page(viewport={"width": 1440, "height": 1000}, accept_downloads=True) as page:
        page.route(_scene_frame, _empty_scene)
        page.goto(f"{server.url}/?token={TOKEN}#robot=kr360-rail&ps={ps['id']}&cal={cal['id']}")
        _wait(page, "document.body.dataset.ready === '1'")
        with page.expect_download() as dl:
            page.click("#btn-prog")
        assert dl.value.suggested_filename == "cockpit_meas.zip"
        z = zipfile.ZipFile(io.BytesIO(Path(dl.value.path()).read_bytes()))
        assert sorted(z.namelist()) == ["cockpit_meas.dat", "cockpit_meas.src"]
        assert z.read("cockpit_meas.src").decode().count("WAIT SEC 1.000") == 30
        name = f"{HOSTILE}.nc"
        page.set_input_files("#filt-file", files=[{"name": name, "mimeType": "text/plain",
                                                   "buffer": PROGRAM.read_bytes()}])
        page.click("#btn-filt")
        _wait(page, "/targets/.test(document.getElementById('filt-out').textContent)")
        assert page.inner_text("#filt-out").startswith(f"{name}: 4 targets, 4 corrected, 0 not corrected")
        rows = page.evaluate("[...document.querySelectorAll('#filt-table tbody tr')].map((r) => "
                             "[...r.children].map((c) => c.textContent))")
        assert [r[:3] for r in rows] == [[name, str(n), "corrected"] for n in (4, 5, 8, 9)]
        assert all(float(r[3]) > 0 for r in rows)
        _wait(page, "document.querySelectorAll(\"#history details[data-kind='Filtered programs'] li\").length === 1")
        entry = page.inner_text("#history details[data-kind='Filtered programs'] li")
        assert entry.startswith(f"{name} (gcode) · 4/4 corrected · calibration {cal['id']}")
        assert page.locator("img[src^='x']").count() == 0 and page.evaluate("window.__pwned") is None
        page.locator("#compensate").screenshot(path=str(SHOTS / "filter_program.png"))
        with page.expect_download() as dl:
            page.click("#filt-out a")
        text = Path(dl.value.path()).read_text()
        assert text.count("(cockpit: corrected") == 4 and text.splitlines()[:3] == PROGRAM.read_text().splitlines()[:3]
        assert page.errors == []  # type: ignore[attr-defined]
