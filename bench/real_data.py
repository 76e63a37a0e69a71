"""Real data: calibrations of ../shared/data beside the reference figures of its README.

    python bench/real_data.py [--data ../shared/data]

- ur10-ipa series C: 1,000 random training poses, the other 1,773 held out (seeded split). Reference (an
  independent rigid fit): held-out RMS 0.99 mm nominal (tracker frame and target fitted), 0.49 mm rigid.
- tiago-figaroh: train 37 postures, validation 62 (another day). Reference (FIGAROH): registration only
  3.37 / 4.87 mm, joint offsets 2.88 / 4.23 mm, full geometric 1.64 / 3.07 mm (train / validation RMS 3D).

RMS = root mean square of the 3D error over all held-out target observations [mm] (gross errors included).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from kinematics.calibrate import calibrate
from kinematics.measurements import read_measurements
from kinematics.model import FlexibleModel
from kinematics.robot import load_robot
from kinematics.threads import limit_blas_threads

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def _row(label: str, cal, t: float, ref: str) -> None:
    h = cal.report["holdout"]
    print(f"{label:<42}{cal.report['n_parameters_fitted']:>6}{cal.result.rms * 1e3:>10.3f}"
          f"{h['calibrated']['all_targets']['rms_mm']:>10.3f}{h['calibrated']['targets']['rms_mm']:>10.3f}"
          f"{t:>8.1f}   {ref}")


def _header() -> None:
    print(f"{'model':<42}{'fitted':>6}{'train':>10}{'held-out':>10}{'no gross':>10}{'s':>8}   reference")


def ur10(root: Path, quick: bool) -> None:
    path = root / "ur10-ipa" / "series_C.csv"
    if not path.is_file():
        print(f"skipped: {path} is not present")
        return
    robot = load_robot("ur10-tmac")
    data = read_measurements(path, robot)
    idx = np.random.default_rng(0).permutation(data.n_poses)
    train, hold = data.subset(np.sort(idx[:1000])), data.subset(np.sort(idx[1000:]))
    print(f"== ur10-ipa series C: {train.n_poses} training poses, {hold.n_poses} held out (RMS 3D, mm)")
    _header()
    specs = [("rigid", "none", "0.49 (rigid)"), ("seed", "none", ""), ("full", "none", "")]
    if not quick:
        specs.append(("seed", "bic", ""))
    first = True
    for spec, sel, ref in specs:
        t0 = time.perf_counter()
        cal = calibrate(FlexibleModel(robot, spec), train, hold, select=sel)
        if first:
            nominal = cal.report["holdout"]["nominal"]["all_targets"]["rms_mm"]
            print(f"{'nominal (tracker frame + target fitted)':<42}{'':>6}{'':>10}{nominal:>10.3f}{'':>10}{'':>8}"
                  "   0.99")
            first = False
        _row(spec + (" + BIC term selection" if sel == "bic" else ""), cal, time.perf_counter() - t0, ref)
        if sel == "bic":
            dropped = [s["term"] for s in cal.selection if s["action"] == "dropped"]
            print(f"  dropped by BIC: {', '.join(dropped) if dropped else 'none'}")


def tiago(root: Path) -> None:
    tr, va = root / "tiago-figaroh" / "train.csv", root / "tiago-figaroh" / "validation.csv"
    if not tr.is_file() or not va.is_file():
        print(f"skipped: {tr.parent} is not present")
        return
    robot = load_robot("tiago-hand")
    train, hold = read_measurements(tr, robot), read_measurements(va, robot)
    print(f"== tiago-figaroh: train {train.n_poses} postures, validation {hold.n_poses} (RMS 3D, mm)")
    _header()
    for label, spec, ref in [("registration (frame + markers)", "tracker_frame+smr_offset", "3.37 / 4.87"),
                             ("+ joint offsets", "tracker_frame+smr_offset+joint_offset", "2.88 / 4.23"),
                             ("rigid (full geometric)", "rigid", "1.64 / 3.07")]:
        t0 = time.perf_counter()
        cal = calibrate(FlexibleModel(robot, spec), train, hold)
        _row(label, cal, time.perf_counter() - t0, ref)


def main(argv: list[str] | None = None) -> None:
    limit_blas_threads()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    ur10(args.data, args.quick)
    tiago(args.data)


if __name__ == "__main__":
    main()
