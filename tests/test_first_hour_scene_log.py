"""A page reload or a closed tab (issue 22 #12): the 3D scene's websocket relay (app/scene_proxy.py) logged an
"Exception in ASGI application" traceback each time (the client had gone when the relay closed its side). A
normal disconnect logs nothing."""

from __future__ import annotations

import time

import pytest
from test_browser import ARGS, CHROMIUM, TOKEN, _wait, start_server

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser2")]


def test_reload_and_tab_close_log_no_traceback(tmp_path):
    if CHROMIUM is None:
        pytest.skip("no chromium on this machine")
    pw = pytest.importorskip("playwright.sync_api")
    log = tmp_path / "server.log"
    with open(log, "w") as out:
        proc, url = start_server(tmp_path / "data", out)
    try:
        with pw.sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            pg = b.new_page(viewport={"width": 1440, "height": 900})
            pg.goto(f"{url}/?token={TOKEN}")
            _wait(pg, "document.body.dataset.ready === '1'")
            pg.frame_locator("#scene").get_by_text("Connected").first.wait_for(state="visible", timeout=120000)
            pg.reload()  # the relay's client goes away
            _wait(pg, "document.body.dataset.ready === '1'")
            pg.frame_locator("#scene").get_by_text("Connected").first.wait_for(state="visible", timeout=120000)
            pg.close()  # and the tab closes
            b.close()
        time.sleep(2)
    finally:
        proc.terminate()
        proc.wait(timeout=15)
    text = log.read_text()
    assert "Traceback" not in text and "Exception in ASGI application" not in text, text[-3000:]
