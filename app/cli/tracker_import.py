"""``cockpit import``: a tracker's text export mapped to a measurement file (``--preview``: look before writing)."""

from __future__ import annotations

import argparse
import sys

from kinematics.errors import CockpitError
from kinematics.measurements import atomic_write

from .args import warn

MAX_LISTED = 50
"""Unmatched rows printed one per line; past it a count."""


def _table(rows: list[dict]) -> list[str]:
    head = ["line", "pose", "target", "x", "y", "z", "time_s", "temp_c"]
    cells = [head] + [["" if r[c] is None else str(r[c]) for c in head] for r in rows]
    width = [max(len(row[i]) for row in cells) for i in range(len(head))]
    return ["  ".join(v.rjust(w) for v, w in zip(row, width, strict=True)) for row in cells]


def cmd_import(args: argparse.Namespace) -> int:
    from kinematics.robot import load_robot
    from kinematics.tracker_import import import_for_poses
    from kinematics.tracker_mapping import load_mapping

    if not args.preview and not args.out:
        raise CockpitError("give --out DATA.csv (or --preview to look at the mapped rows without writing)")
    robot = load_robot(args.robot)
    mapping = load_mapping(args.mapping)
    imp = import_for_poses(args.export, robot, args.poses, mapping)
    warn(imp.warnings)
    for line in imp.unmatched[:MAX_LISTED]:
        print(f"unmatched: {line}", file=sys.stderr)
    if len(imp.unmatched) > MAX_LISTED:
        print(f"unmatched: … {len(imp.unmatched) - MAX_LISTED} more rows", file=sys.stderr)
    d = imp.dataset
    summary = (f"{d.n_poses} poses, {d.n_obs} readings matched by {mapping.match}, {len(imp.unmatched)} rows "
               "unmatched")
    if args.preview:
        print("\n".join(_table(imp.preview())))
        print(f"{args.export}: {summary} (preview: nothing written)")
        return 0
    atomic_write(args.out, imp.text)
    print(f"{args.out}: {summary} (from {args.export})")
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("import", help="a tracker's text export mapped to a measurement file (TRACKER.toml)")
    s.add_argument("export", help="the tracker software's export (CSV, tab or space separated, a header or none)")
    s.add_argument("--poses", required=True, help="the pose set the robot ran (pose + joint columns, optional time_s)")
    s.add_argument("--mapping", required=True, help="the tracker's mapping (TOML: [columns], units, decimal, match …)")
    s.add_argument("--out", help="the measurement CSV to write (what cockpit calibrate reads)")
    s.add_argument("--preview", action="store_true", help="print the first mapped rows and the unmatched ones; "
                   "write nothing")
    s.add_argument("--robot", default="kr360-rail", help="built-in robot or CELL.toml (default: the one the pose "
                   "file names, else kr360-rail)")
    s.set_defaults(func=cmd_import)
