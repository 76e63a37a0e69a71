"""The UR10 diagnosis on every series of the public ipa-robot-accuracy dataset, not only the two in ../shared/data.

    python bench/ur10_series.py --ipa DIR [--series A,B,C,D] [--max-poses N]

``DIR``: a clone of github.com/christianlandgraf/ipa-robot-accuracy (MIT licence, Landgraf et al., IEEE CASE
2021) — not shipped with the cockpit and never fetched at run time. Series A (11,910 poses on a grid, four days,
with time stamps) and B (1,495 joint configurations) are not in ../shared/data; C and D are (converted the same
way, they give the same figures as there). Each series' measurement file is converted to the cockpit's CSV
layout in a temporary directory (never into the repository: joints rad → deg, the T-Mac point in mm, the
tracker's temperature, seconds since the first reading where the time stamps are whole) and diagnosed with the
command used on series C::

    cockpit diagnose SERIES.csv --robot ur10-tmac --model rigid --noise-mm 0.01 --out REPORT.json

(a seeded half of the poses held out). Nothing in the cockpit was chosen on these series: this is the check that
what the diagnosis finds on series C — joint transmission error on every joint — is what a UR10's gap is made of,
and not a fit to one data set. ``--max-poses``: a seeded subset of each series (a quicker run).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime
import io
import json
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from app.cli import main as cockpit
from kinematics.threads import limit_blas_threads
from kinematics.warmup import compile_kernels

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402

JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
          "wrist_3_joint")
SERIES = {"A": "Series_A/measurements_grid.csv", "B": "Series_B/measurements_joint_configurations.csv",
          "C": "Series_C/measurements_random_poses.csv", "D": "Series_D/measurements_iso_cubes.csv"}


def _num(text: str) -> float:
    return float(text.replace(",", "."))


def _seconds(stamps: list[str]) -> list[float] | None:
    """Seconds since the first reading, where every stamp is a whole YYYYMMDDhhmmss (B–D's are rounded)."""
    if not all(re.fullmatch(r"\d{14}", s) for s in stamps):
        return None
    t = [datetime.datetime.strptime(s, "%Y%m%d%H%M%S") for s in stamps]
    return [(x - t[0]).total_seconds() for x in t]


def convert(src: Path, dst: Path, max_poses: int | None, seed: int = 0) -> int:
    """One series' file (``;``-separated, decimal commas) as a cockpit measurement file; returns the poses."""
    with src.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f, delimiter=";"))
    if max_poses is not None and len(rows) > max_poses:
        keep = np.sort(np.random.default_rng(seed).choice(len(rows), max_poses, replace=False))
        rows = [rows[i] for i in keep]
    secs = _seconds([r["Timestamp"] for r in rows])
    with dst.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["pose", *JOINTS, "smr", "x", "y", "z", "temp_c", *(["time_s"] if secs else [])])
        for i, r in enumerate(rows):
            q = [f"{math.degrees(_num(r[j])):.6f}" for j in JOINTS]
            xyz = [f"{_num(r['measurement_' + a]):.6f}" for a in "xyz"]
            extra = [f"{secs[i]:.0f}"] if secs else []
            w.writerow([i + 1, *q, "T", *xyz, f"{_num(r['measurement_temperature']):.4f}", *extra])
    return len(rows)


def diagnose_series(csv_path: Path, out: Path, workers: int | None = None) -> tuple[dict, float, float]:
    """The README's command on one file: REPORT.json, CPU seconds (this process and its exited children: with
    ``workers``, the local dask workers' too) and wall seconds."""
    t0, w0 = _cpu(), time.perf_counter()
    log = io.StringIO()
    extra = [] if workers is None else ["--workers", str(workers)]
    with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        rc = cockpit(["diagnose", str(csv_path), "--robot", "ur10-tmac", "--model", "rigid", "--noise-mm", "0.01",
                      *extra, "--out", str(out)])
    cpu, wall = _cpu() - t0, time.perf_counter() - w0
    if rc != 0:
        raise SystemExit(f"cockpit diagnose {csv_path.name} failed (exit {rc}):\n{log.getvalue()[-2000:]}")
    return json.loads(out.read_text(encoding="utf-8")), cpu, wall


def _cpu() -> float:
    """CPU seconds of this process and of its children that have exited (user + system)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ipa", required=True, type=Path, help="a clone of christianlandgraf/ipa-robot-accuracy")
    ap.add_argument("--series", default="A,B,C,D", help="which series (A,B,C,D)")
    ap.add_argument("--max-poses", type=int, help="a seeded subset of each series")
    ap.add_argument("--workers", type=int, help="cockpit diagnose --workers: local dask workers for the candidate "
                                                "refits (default: in this process)")
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    limit_blas_threads()
    names = [s.strip().upper() for s in args.series.split(",") if s.strip()]
    bad = [s for s in names if s not in SERIES]
    if bad:
        ap.error(f"--series: unknown {', '.join(bad)} (A, B, C, D)")
    with benchjson.recording(args.json, "ur10_series", argv) as rec:
        _run(args, names, rec)


def _run(args: argparse.Namespace, names: list[str], rec: benchjson.Recorder) -> None:
    print("== UR10 (ipa-robot-accuracy), each series half held out: cockpit diagnose --model rigid --noise-mm 0.01")
    print(f"numba kernels compiled, or loaded from their cache, first (once per install; not in the times below): "
          f"{compile_kernels(parallel=False):.1f} s")
    print(f"{'series':<7}{'poses':>7}{'held-out rigid → after mm':>28}{'× floor':>9}{'cpu s':>8}{'wall s':>8}"
          f"{'load':>6}   added (chosen on the training half)")
    with tempfile.TemporaryDirectory(prefix="ur10-series-") as tmp:
        for s in names:
            src = args.ipa / SERIES[s]
            if not src.is_file():
                print(f"{s:<7}skipped: {src} is not present")
                continue
            csv_path = Path(tmp) / f"series_{s}.csv"
            n = convert(src, csv_path, args.max_poses)
            load0 = os.getloadavg()[0]
            rep, cpu, wall = diagnose_series(csv_path, Path(tmp) / f"REPORT_{s}.json", args.workers)
            v = rep["verdict"]
            print(f"{s:<7}{n:>7}{rep['baseline']['holdout_rms_mm']:>17.3f} → {v['remaining_rms_mm']:.3f}"
                  f"{v['remaining_vs_floor']:>9.1f}{cpu:>8.1f}{wall:>8.1f}{(load0 + os.getloadavg()[0]) / 2:>6.1f}   "
                  f"{', '.join(st['label'] for st in rep['steps']) or '-'}", flush=True)
            print(f"{'':<7}{v.get('remaining_text', '')}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
