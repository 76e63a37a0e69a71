"""``cockpit fleet``: calibrate and diagnose many (robot, data, model) entries, one summary table."""

from __future__ import annotations

import argparse
import json
import sys

from kinematics.measurements import atomic_write

from .args import engine_args, engine_flags, no_worker_timeout_flag


def cmd_fleet(args: argparse.Namespace) -> int:
    from kinematics.fleet import read_manifest, run_fleet

    from ..study_report import engine_text, fleet_lines, render_fleet

    read_manifest(args.manifest)  # every manifest error before any worker is started

    def progress(done: int, total: int, row: dict) -> None:
        print(f"[{done} / {total}] {row['name']}: {row['status']}" + (f" ({row['error']})" if "error" in row else ""),
              file=sys.stderr)

    try:
        with engine_args(args) as engine:
            doc = run_fleet(args.manifest, engine, progress)
    except KeyboardInterrupt:  # while the engine started or closed: no entry to keep
        print("cockpit fleet: interrupted before any entry was done; nothing written", file=sys.stderr)
        return 130
    atomic_write(args.out, json.dumps(doc, indent=1, default=float) + "\n")
    if args.html:
        atomic_write(args.html, render_fleet(doc))
    print("\n".join(fleet_lines(doc)))
    print(f"held-out RMS [mm]: nominal, calibrated --model, after the diagnosis' added effects; {args.out}"
          + (f", {args.html}" if args.html else "") + f": {doc['done']} entries in {doc['wall_time_s']:.1f} s on "
          + engine_text(doc["engine"]))
    if doc["stopped"]:
        print(f"cockpit fleet: stopped: {doc['stopped']} (kept in {args.out})", file=sys.stderr)
        return 130 if doc["stopped"].startswith("interrupted") else 1
    return 1 if doc["failed"] else 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("fleet", help="calibrate and diagnose every entry of a fleet manifest")
    s.add_argument("manifest", help="MANIFEST.toml: [[entry]] tables with robot, data, model (see the README)")
    engine_flags(s)
    no_worker_timeout_flag(s)
    s.add_argument("--out", required=True, help="FLEET.json")
    s.add_argument("--html", help="FLEET.html: the summary table")
    s.set_defaults(func=cmd_fleet)
