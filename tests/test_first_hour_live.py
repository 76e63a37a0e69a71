"""The calibration job's live values (issue 22 #13): each iteration gives the fit's RMS in mm (``rms_mm``, from
the robust cost over the training readings) beside the cost in m², so that the page shows one line in mm (it
showed the cost twice, in m²); at the end it agrees with the report's training RMS."""

from __future__ import annotations

import threading

from app.cli import main
from app.services import JobContext, calibration_job
from app.store import Store


class _Recorder(JobContext):
    def progress(self, frac: float, message: str = "", force: bool = False, **live: object) -> None:
        if live:
            self.extra.setdefault("seen", []).append(dict(live))


def test_live_rms_in_mm(tmp_path):
    meas = tmp_path / "m.csv"
    assert main(["simulate", "--poses", "40", "--seed", "3", "--effects", "rigid", "--out", str(meas)]) == 0
    store = Store(tmp_path / "store")
    ds = store.add_dataset("kr360-rail", "m.csv", 40, 0, "upload", meas.read_text())
    ctx = _Recorder(store, "job", threading.Event())
    result, _ = calibration_job(store)(ctx, {"dataset": ds, "robot": "kr360-rail", "model": "rigid"})
    seen = ctx.extra["seen"]
    assert seen and all(isinstance(s.get("rms_mm"), float) and s["rms_mm"] > 0 for s in seen), seen
    final = result["training"]["rms_mm"]
    assert abs(seen[-1]["rms_mm"] - final) < 0.25 * final, (seen[-1], final)
    store.close()
