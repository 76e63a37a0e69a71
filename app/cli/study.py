"""``cockpit study``: a Monte-Carlo study: accuracy vs pose count and design, and where it is worst."""

from __future__ import annotations

import argparse
import json
import sys

from kinematics.errors import CockpitError
from kinematics.measurements import atomic_write

from .args import count_arg, engine_args, engine_flags, floats, no_worker_timeout_flag


def cmd_study(args: argparse.Namespace) -> int:
    from kinematics.study import StudyConfig, run_study, validate

    from ..study_report import render_study

    try:
        counts = [int(v) for v in args.count.split(",")]
    except ValueError:
        raise CockpitError(f"--count {args.count!r}: expected whole numbers of poses, e.g. 40,60,100") from None
    noise: float | str = "tracker" if args.noise_mm == "tracker" else floats(args.noise_mm, 1, "--noise-mm")[0] / 1e3
    grid = [int(v) for v in floats(args.grid, 3, "--grid")]
    cfg = StudyConfig(robot=args.robot, volume=tuple(v / 1e3 for v in floats(args.volume, 6, "--volume")),
                      counts=tuple(counts), methods=tuple(m.strip() for m in args.method.split(",")),
                      model=args.model, truth=args.truth, runs=args.runs, seed=args.seed,
                      orientation_deg=args.orientation_deg, grid=(grid[0], grid[1], grid[2]), noise=noise,
                      dropout=args.dropout)
    validate(cfg)  # before any worker is started
    step = [0.0]

    def progress(done: int, total: int) -> None:
        if done == total or done / total >= step[0]:
            step[0] = done / total + 0.05
            print(f"[{done:>5} / {total} runs]", file=sys.stderr)

    try:
        with engine_args(args) as engine:
            print(f"engine: {engine.description}", file=sys.stderr)
            study = run_study(cfg, engine, progress)
    except KeyboardInterrupt:  # while the engine started or closed: no run to keep
        print("cockpit study: interrupted before any run was done; nothing written", file=sys.stderr)
        return 130
    doc = study.document
    atomic_write(args.out, json.dumps(doc, indent=1) + "\n")
    if args.html:
        atomic_write(args.html, render_study(doc))
    print(f"{'design':<14}{'runs':>6}{'failed':>7}{'mean RMS':>10}{'p50 3σ':>9}{'p95 3σ':>9}  [mm, test grid vs truth]")
    for s in doc["summary"]:
        vals = "".join(f"{s[k]:>{w}.4f}" if k in s else f"{'-':>{w}}"
                       for k, w in (("mean_rms_mm", 10), ("p50_three_sigma_mm", 9), ("p95_three_sigma_mm", 9)))
        print(f"{s['design']:<14}{s['runs']:>6}{s['failed']:>7}{vals}")
    print(f"{args.out}" + (f", {args.html}" if args.html else "") + f": {doc['done']} runs in {doc['wall_time_s']:.1f} s "
          f"on {doc['engine']['kind']} ({doc['engine']['workers']} workers)")
    if study.stopped:
        print(f"cockpit study: stopped: {study.stopped} (kept in {args.out})", file=sys.stderr)
        return 130 if study.interrupted else 1
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("study", help="Monte-Carlo study: accuracy vs pose count and design over a volume")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--volume", required=True, help="X0,Y0,Z0,X1,Y1,Z1 in mm, world frame")
    s.add_argument("--count", required=True, help="pose counts N[,N…]")
    s.add_argument("--method", default="random", help="random|optimal[,…]")
    s.add_argument("--model", default="seed", help="the model calibrated in every run (preset or spec)")
    s.add_argument("--truth", default="seed", help="effects of the hidden robots (preset or spec), realistic sizes")
    s.add_argument("--runs", type=int, default=20, help="runs per design")
    s.add_argument("--seed", type=count_arg, default=0, help="seed of the runs (run k draws from seed and k)")
    s.add_argument("--orientation-deg", type=float, default=30.0, help="spread of the tool orientation [deg]")
    s.add_argument("--grid", default="5,4,3", help="test poses per axis of the volume: NX,NY,NZ")
    s.add_argument("--noise-mm", default="tracker", help="tracker σ [mm] or 'tracker' (15 µm + 6 µm/m)")
    s.add_argument("--dropout", type=float, default=0.02, help="chance a visible target is not read")
    engine_flags(s)
    no_worker_timeout_flag(s)
    s.add_argument("--out", required=True, help="STUDY.json")
    s.add_argument("--html", help="STUDY.html: the curve and the accuracy map (self-contained)")
    s.set_defaults(func=cmd_study)
