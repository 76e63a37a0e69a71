"""``cockpit robots``: the robots it knows."""

from __future__ import annotations

import argparse
import json

from kinematics.robot import BUILTIN, load_robot


def cmd_robots(args: argparse.Namespace) -> int:
    rows = [load_robot(n).summary() for n in BUILTIN]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    for s in rows:
        joints = ", ".join(f"{j['name']} ({j['unit']})" for j in s["joints"])
        targets = ", ".join(t["name"] + ("" if t["known"] else "?") for t in s["targets"])
        print(f"{s['name']:<12} {s['description']}")
        print(f"{'':<12} joints: {joints}")
        print(f"{'':<12} targets: {targets}   (? = position solved)   payload {s['payload']['mass_kg']:g} kg")
    print("Any other robot: --robot CELL.toml (a cell file naming its URDF, base_link, tool_link and targets).")
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("robots", help="list the built-in robots")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=cmd_robots)
