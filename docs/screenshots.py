"""Regenerate the documentation's screenshots (never taken by hand):

    python docs/screenshots.py

runs the real-browser tests (tests/test_browser.py: Debian's chromium drives the cockpit page through the operator's
path; tests/test_browser_cover.py: a program partly outside the calibration's envelope) with their screenshots
going to a temporary folder, then copies the ones the tutorial shows into docs/img/, scaled to at most 1200 px wide.
The README's picture is docs/img/cockpit.png (the pose set in the 3D scene).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
IMG = REPO / "docs" / "img"
SHOTS = {  # the browser test's name → the documentation's
    "01_poseset.png": "cockpit.png",
    "02_calibrated.png": "calibrated.png",
    "04_compare.png": "compare.png",
    "05_diagnosis.png": "diagnosis.png",
    "08_compensation.png": "compensation.png",
    "09_radians_failed.png": "radians.png",
    "study.png": "study.png",
    "compensation_sigma_cover.png": "compensation_sigma.png",
}
WIDTH = 1200


def shrink(src: Path, dst: Path) -> tuple[int, int]:
    """``src`` at most WIDTH px wide in 256 colours (a page's flat colours: a quarter of the bytes, the same look)."""
    from PIL import Image

    im = Image.open(src).convert("RGB")
    if im.width > WIDTH:
        im = im.resize((WIDTH, round(im.height * WIDTH / im.width)), Image.Resampling.LANCZOS)
    im.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(dst, optimize=True)
    return im.width, im.height


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="cockpit-shots-") as tmp:
        env = {**os.environ, "COCKPIT_SCREENSHOTS": tmp}
        run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider",
                              "tests/test_browser.py", "tests/test_browser_cover.py"], cwd=REPO, env=env)
        IMG.mkdir(parents=True, exist_ok=True)
        missing = []
        for src, dst in SHOTS.items():
            path = Path(tmp) / src
            if not path.is_file():
                missing.append(src)
                continue
            w, h = shrink(path, IMG / dst)
            print(f"docs/img/{dst}: {w} × {h}")
    if missing:
        print(f"not taken (a browser test failed?): {', '.join(missing)}", file=sys.stderr)
        return 1
    return run.returncode


if __name__ == "__main__":
    sys.exit(main())
