"""``cockpit fleet``: calibrate and diagnose many (robot, data, model) entries, one summary table."""

from __future__ import annotations

import argparse
import json
import sys

from kinematics.measurements import atomic_write

from .args import engine_args, engine_flags


def cmd_fleet(args: argparse.Namespace) -> int:
    from kinematics.fleet import read_manifest, run_fleet

    from ..study_report import render_fleet

    read_manifest(args.manifest)  # every manifest error before any worker is started

    def progress(done: int, total: int, row: dict) -> None:
        print(f"[{done} / {total}] {row['name']}: {row['status']}" + (f" ({row['error']})" if "error" in row else ""),
              file=sys.stderr)

    with engine_args(args) as engine:
        doc = run_fleet(args.manifest, engine, progress)
    atomic_write(args.out, json.dumps(doc, indent=1, default=float) + "\n")
    if args.html:
        atomic_write(args.html, render_fleet(doc))
    print(f"{'entry':<22}{'robot':<12}{'model':<10}{'nominal':>9}{'before':>9}{'after':>9}  {'verdict':<17}top effect")
    for r in doc["entries"]:
        if r["status"] != "done":
            print(f"{r['name']:<22}{r['robot']:<12}{r['model']:<10}  failed: {r['error']}")
            continue
        print(f"{r['name']:<22}{r['robot']:<12}{r['model']:<10}{r['holdout_nominal_mm']:>9.4f}"
              f"{r['holdout_before_mm']:>9.4f}{r['holdout_after_mm']:>9.4f}  {r['verdict']:<17}{r['top_effect'] or '-'}")
    print(f"held-out RMS [mm]: nominal, calibrated --model, after the diagnosis' added effects; {args.out}"
          + (f", {args.html}" if args.html else "") + f": {doc['done']} entries in {doc['wall_time_s']:.1f} s")
    return 1 if doc["failed"] else 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("fleet", help="calibrate and diagnose every entry of a fleet manifest")
    s.add_argument("manifest", help="MANIFEST.toml: [[entry]] tables with robot, data, model (see the README)")
    engine_flags(s)
    s.add_argument("--out", required=True, help="FLEET.json")
    s.add_argument("--html", help="FLEET.html: the summary table")
    s.set_defaults(func=cmd_fleet)
