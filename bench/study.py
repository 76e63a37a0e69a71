"""Study benchmarks on the default robot: scaling over local dask workers, and the pose question.

    python bench/study.py [--quick] [--only scaling,curve,big] [--runs N] [--curve-runs K] [--big-runs N]

- scaling: the wall time of a 200-run study (random, 60 poses, ``seed`` model and truth) on 1 and 2 local dask
  workers (a LocalCluster each, started before the clock runs), the speed-up, and that both gave identical runs;
  the CPU time per run in this process (serial) and on the workers (their processes' CPU time over the study:
  what a worker costs beyond the run itself).
- curve: random vs optimal at 40/60/100/200 poses, K runs each (the README's table), on 2 local workers.
- big: a 1,000-run study (random at 40 and 60 poses, 500 runs each) on 2 local workers: that it completes, and
  the 95th percentiles from 500 runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from kinematics.engine import open_engine
from kinematics.study import StudyConfig, run_study
from kinematics.threads import limit_blas_threads

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402

VOLUME = (0.0, 1.5, 0.3, 4.0, 3.2, 2.3)  # 4 m × 1.7 m × 2 m beside the rail [m]


def _progress(done: int, total: int) -> None:
    if done % max(total // 10, 1) == 0:
        print(f"  [{done} / {total} runs]", file=sys.stderr, flush=True)


def _timed(cfg: StudyConfig, workers: int, cpu: list[float] | None = None):
    """(wall time, study); ``cpu`` gets the CPU seconds the study took (the workers' processes', or this one's)."""
    with open_engine(workers=workers) as eng:
        client = getattr(eng, "client", None)
        c0 = sum(client.run(time.process_time).values()) if client else time.process_time()
        t0 = time.perf_counter()
        study = run_study(cfg, eng, _progress)
        wall = time.perf_counter() - t0
        if cpu is not None:
            cpu.append((sum(client.run(time.process_time).values()) if client else time.process_time()) - c0)
        return wall, study


def bench_scaling(runs: int) -> None:
    cfg = StudyConfig("kr360-rail", VOLUME, (60,), ("random",), model="seed", truth="seed", runs=runs, seed=1)
    print(f"== scaling: a {runs}-run study (random, 60 poses, seed model), local dask workers; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    cpu: list[float] = []
    t0, s0 = _timed(cfg, 0, cpu)
    t1, s1 = _timed(cfg, 1, cpu)
    t2, s2 = _timed(cfg, 2, cpu)
    same = s1.document["runs"] == s2.document["runs"] == s0.document["runs"]
    print(f"in this process: {t0:.1f} s, CPU {cpu[0] / runs * 1e3:.0f} ms per run")
    print(f"1 worker: {t1:.1f} s ({runs / t1:.1f} runs/s), CPU {cpu[1] / runs * 1e3:.0f} ms per run on the worker")
    print(f"2 workers: {t2:.1f} s ({runs / t2:.1f} runs/s), CPU {cpu[2] / runs * 1e3:.0f} ms per run on the workers; "
          f"load average now {os.getloadavg()[0]:.1f}")
    print(f"speed-up: {t1 / t2:.2f}× on 2 workers; identical runs: {'yes' if same else 'NO'}")
    r = s1.document["summary"][0]
    print(f"random-60: mean RMS {r['mean_rms_mm']:.4f} mm, median 3σ {r['p50_three_sigma_mm']:.4f} mm, "
          f"p95 3σ {r['p95_three_sigma_mm']:.4f} mm")


def bench_curve(counts: tuple[int, ...], runs: int, workers: int) -> None:
    cfg = StudyConfig("kr360-rail", VOLUME, counts, ("random", "optimal"), runs=runs, seed=2)
    t, s = _timed(cfg, workers)
    print(f"== curve: held-out 3σ on the test grid vs the true robot [mm], {runs} runs per design, seed model "
          f"and truth ({s.done} runs in {t:.0f} s on {workers} workers, load average {os.getloadavg()[0]:.1f})")
    rows = {(r["method"], r["count"]): r for r in s.document["summary"]}
    print(f"{'poses':>6}{'random p50':>12}{'p95':>9}{'optimal p50':>13}{'p95':>9}{'mean RMS r/o':>16}")
    for n in counts:
        a, b = rows["random", n], rows["optimal", n]
        print(f"{n:>6}{a['p50_three_sigma_mm']:>12.4f}{a['p95_three_sigma_mm']:>9.4f}{b['p50_three_sigma_mm']:>13.4f}"
              f"{b['p95_three_sigma_mm']:>9.4f}{a['mean_rms_mm']:>9.4f} / {b['mean_rms_mm']:.4f}")
    ref = rows["random", max(counts)]["p95_three_sigma_mm"]
    reach = [n for n in counts if rows["optimal", n]["p95_three_sigma_mm"] <= ref]
    print(f"random-{max(counts)} p95 3σ {ref:.4f} mm: optimal reaches it with "
          + (f"{min(reach)} poses" if reach else f"more than {max(counts)} poses"))


def bench_big(runs: int, workers: int) -> None:
    half = runs // 2
    cfg = StudyConfig("kr360-rail", VOLUME, (40, 60), ("random",), runs=half, seed=3)
    t, s = _timed(cfg, workers)
    failed = sum(r["failed"] for r in s.document["summary"])
    print(f"== big: a {2 * half}-run study (random, 40 and 60 poses) on {workers} workers: {s.done} runs done, "
          f"{failed} failed, in {t:.0f} s ({s.done / t:.1f} runs/s; load average {os.getloadavg()[0]:.1f})")
    for r in s.document["summary"]:
        print(f"{r['design']}: mean RMS {r['mean_rms_mm']:.4f} mm, median 3σ {r['p50_three_sigma_mm']:.4f} mm, "
              f"p95 3σ {r['p95_three_sigma_mm']:.4f} mm")


def main(argv: list[str] | None = None) -> None:
    limit_blas_threads()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--only", default="scaling,curve")
    ap.add_argument("--runs", type=int, default=200, help="runs of the scaling study")
    ap.add_argument("--curve-runs", type=int, default=20)
    ap.add_argument("--big-runs", type=int, default=1000)
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "study", argv) as rec:
        _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> None:
    parts = args.only.split(",")
    if "scaling" in parts:
        bench_scaling(8 if args.quick else args.runs)
    if "curve" in parts:
        bench_curve((12, 20) if args.quick else (40, 60, 100, 200), 2 if args.quick else args.curve_runs, 2)
    if "big" in parts:
        bench_big(8 if args.quick else args.big_runs, 2)


if __name__ == "__main__":
    main()
