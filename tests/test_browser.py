"""A real browser walks the operator's path: Debian's chromium driven by Playwright for Python.

Skipped with a reason where no chromium is installed (a user's machine), never in CI (CI=true): there it fails.
Screenshots go to out/screenshots/ in the repository (or $COCKPIT_SCREENSHOTS).
"""

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader"]


def _wait_for_function(page, expr: str, timeout: float = 30000) -> None:
    """``page.wait_for_function`` without eval inside the page: the page's Content-Security-Policy forbids it
    (script-src 'self'), so poll ``page.evaluate`` (run by the browser's debugger, outside the policy)."""
    t_end = time.time() + timeout / 1000
    while not page.evaluate(expr):
        if time.time() > t_end:
            raise TimeoutError(f"waited {timeout / 1000:.0f} s for {expr}")
        time.sleep(0.1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def server(tmp_path):
    port, vport = _free_port(), _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--viser-port", str(vport),
                             "--data-dir", str(tmp_path / "data")], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    url = f"http://127.0.0.1:{port}"
    for _ in range(120):
        try:
            urllib.request.urlopen(url + "/api/health", timeout=1)
            break
        except OSError:
            if proc.poll() is not None:
                raise RuntimeError(proc.stdout.read() if proc.stdout else "server died") from None
            time.sleep(0.25)
    yield url
    proc.terminate()
    proc.wait(timeout=10)


def test_operator_path_in_a_real_browser(server):
    if CHROMIUM is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI must have Debian's chromium (.ci/run installs it)")
        pytest.skip("no chromium on this machine (apt-get install chromium to run the browser test)")
    pw = pytest.importorskip("playwright.sync_api")
    shots = Path(os.environ.get("COCKPIT_SCREENSHOTS", REPO / "out" / "screenshots"))
    shots.mkdir(parents=True, exist_ok=True)
    with pw.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1500, "height": 1100})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server + "/")
        _wait_for_function(page, "document.getElementById('health').textContent === 'ok'", timeout=30000)
        page.fill("#count", "60")
        page.click("#btn-poses")
        _wait_for_function(page, "document.getElementById('poses-out').textContent.startsWith('pose set')", timeout=60000)
        page.screenshot(path=str(shots / "1_poseset.png"))
        page.click("#btn-measure")
        _wait_for_function(page, "document.getElementById('measure-out').textContent.startsWith('dataset')",
                               timeout=120000)
        page.click("#btn-cal")
        _wait_for_function(page, "document.getElementById('cal-out').textContent.startsWith('calibration')",
                               timeout=180000)
        # the residual plot has been drawn: coloured pixels on the canvas
        drawn = page.evaluate("""() => { const c = document.getElementById('plot-res');
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;
            for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && (d[i] !== d[i + 1] || d[i + 1] !== d[i + 2])) n++;
            return n; }""")
        assert drawn > 100
        assert "SMR 3D 3σ" in page.inner_text("#stats")
        # the 3D scene: viser's WebGL canvas renders inside the iframe (software GL: allow time)
        frame = page.frame_locator("#scene")
        frame.locator("canvas").first.wait_for(state="visible", timeout=90000)
        time.sleep(3)
        page.screenshot(path=str(shots / "2_calibrated.png"), full_page=True)
        page.fill("#diag-model", "rigid")
        page.click("#btn-diag")
        _wait_for_function(page, "/where|failed/.test(document.getElementById('diag-out').innerHTML)", timeout=240000)
        assert "where" in page.inner_html("#diag-out"), page.inner_text("#diag-out")
        page.screenshot(path=str(shots / "3_diagnosis.png"), full_page=True)
        assert "PARAMS.json" in page.inner_text("#exports")
        # error vectors of one pose in the 3D scene
        page.select_option("#res-pose", index=1)
        page.click("#btn-vectors")
        time.sleep(2)
        page.screenshot(path=str(shots / "4_pose_vectors.png"), full_page=True)
        # the API reference renders offline
        page.goto(server + "/docs")
        _wait_for_function(page, "document.querySelectorAll('.op').length > 20", timeout=30000)
        page.screenshot(path=str(shots / "5_api_docs.png"))
        browser.close()
        assert errors == []
