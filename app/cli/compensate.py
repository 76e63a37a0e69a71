"""``cockpit compensate``: joint commands that put the real TCP on target poses."""

from __future__ import annotations

import argparse

import numpy as np

from kinematics.measurements import atomic_write

from .args import context_flags, params_model, threads_arg, warn


def cmd_compensate(args: argparse.Namespace) -> int:
    from kinematics.errors import CockpitError
    from kinematics.measurements import read_pose_context, read_targets
    from kinematics.tape import parallel_kernels

    from ..services import compensate_targets
    from .predict import outside_note

    robot, model = params_model(args)
    tg = read_targets(args.targets, robot)
    given = {"temp_c": args.temp_c, "payload_kg": args.payload_kg, "time_s": args.time_s}
    with parallel_kernels(args.threads):
        res, lines, outside = compensate_targets(model, tg, args.frame, args.tcp, str(args.params),
                                                 read_pose_context(args.targets, robot), given, args.targets)
    note = outside_note(tg.pose_ids, outside)
    if note and args.outside == "refuse":
        raise CockpitError(f"{args.targets}: {note} (--outside refuse)")
    tcp = args.tcp or (robot.tcps[0].name if robot.tcps else "TCP")
    atomic_write(args.out, "\n".join(lines) + "\n")
    bad = np.flatnonzero(~res.reached)
    ok = res.reached
    print(f"{args.out}: {len(tg.pose_ids)} targets (TCP {tcp}), max residual "
          f"{res.pos_err[ok].max(initial=0) * 1e6:.3f} µm / {res.rot_err[ok].max(initial=0) * 1e6:.3f} µrad"
          + (f"; {len(bad)} not reached:" if len(bad) else ""))
    for k in bad[:20]:
        print(f"  {tg.pose_ids[k]}: {res.reason[k]}")
    if note:
        warn([note.replace("poses lie", "targets lie").replace("(first: pose", "(first: target")])
    return 0 if len(bad) == 0 else 1


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("compensate", help="joint commands that put the real TCP on target poses")
    s.add_argument("targets", help="TARGETS.csv: pose, x, y, z [mm] + rx, ry, rz [deg] or qw, qx, qy, qz")
    s.add_argument("--params", required=True, help="PARAMS.json of the calibration to compensate with")
    s.add_argument("--robot", help="default: the robot named in PARAMS.json")
    s.add_argument("--frame", choices=("tracker", "world"), default="tracker",
                   help="frame of the targets: the tracker (cell measurement) frame the calibration is tied to, "
                        "or the calibrated model's world frame")
    s.add_argument("--tcp", help="the named TCP of the cell file to put on the targets (default: the first, TCP)")
    s.add_argument("--threads", type=threads_arg, default=1,
                   help="split batches of targets over N of numba's threads (default 1; the same joints bit for bit)")
    context_flags(s, "target", "targets whose solution lies")
    s.add_argument("--out", required=True, help="JOINTS.csv to write (joints, residuals, reasons)")
    s.set_defaults(func=cmd_compensate)
