"""``cockpit export``: the calibrated model as a URDF (geometry folded into the joint origins)."""

from __future__ import annotations

import argparse

from .args import params_model


def cmd_export(args: argparse.Namespace) -> int:
    from kinematics.urdf_export import export_urdf

    robot, model = params_model(args)
    missing = export_urdf(model, args.urdf)
    print(f"{args.urdf}: geometry and joint offsets folded into the joint origins"
          + (f"; not in a URDF: {', '.join(missing)} (keep using {args.params})" if missing else ""))
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("export", help="export the calibrated model as a URDF")
    s.add_argument("--params", required=True, help="PARAMS.json of the calibration")
    s.add_argument("--robot", help="default: the robot named in PARAMS.json")
    s.add_argument("--urdf", required=True, help="the calibrated URDF to write")
    s.set_defaults(func=cmd_export)
