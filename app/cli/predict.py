"""``cockpit predict``: predicted target and TCP positions (what a tracker operator aims at), each with its σ
and whether its pose lies outside the calibration's envelope."""

from __future__ import annotations

import argparse

import numpy as np

from kinematics.envelope import Envelope, outside_columns
from kinematics.errors import CockpitError
from kinematics.measurements import atomic_write, format_measurements, read_pose_context, read_poses
from kinematics.model import FlexibleModel
from kinematics.params_io import load_params
from kinematics.prediction import context_for, limits
from kinematics.robot import load_robot

from .args import context_flags, warn


def outside_note(ids: list[str], outside: list[list[tuple[str, float, str]]]) -> str | None:
    """'N of P poses lie outside …' with the first such pose and what lies out, or None when all are inside."""
    out = [k for k, o in enumerate(outside) if o]
    if not out:
        return None
    first = ", ".join(f"{n} by {d:.3f} {u}" for n, d, u in outside[out[0]])
    return (f"{len(out)} of {len(ids)} poses lie outside the calibration's envelope (first: pose {ids[out[0]]}: "
            f"{first}): the model was not measured there")


def cmd_predict(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    if args.params:
        model, _ = load_params(args.params, robot)
    else:
        model = FlexibleModel(robot, [])
    ids, q, warns = read_poses(args.poses, robot)
    warn(warns)
    given = {"temp_c": args.temp_c, "payload_kg": args.payload_kg, "time_s": args.time_s}
    ctx = context_for(model, args.frame, read_pose_context(args.poses, robot), given, len(ids), args.poses)
    env = Envelope.from_json(model.envelope) if model.envelope is not None else None
    lim = limits(model, q, ctx, env, args.frame)
    note = outside_note(ids, lim.outside)
    if note and args.outside == "refuse":
        raise CockpitError(f"{args.poses}: {note} (--outside refuse)")
    pred = model.predict(q, ctx, frame=args.frame)
    n, m = pred.points.shape[:2]
    obs_pose = np.repeat(np.arange(n), m)
    names = pred.names * n
    cells = [outside_columns(lim.outside[p]) for p in obs_pose]
    extra = {"sigma_mm": ["" if lim.sigma is None else f"{lim.sigma[p, k % m] * 1e3:.4f}"
                          for k, p in enumerate(obs_pose)],
             "outside": [c[0] for c in cells], "outside_by": [c[1] for c in cells]}
    text = format_measurements(robot, ids, q, obs_pose, names, pred.points.reshape(-1, 3),
                               None if ctx.time_s is None else ctx.time_s[obs_pose], ctx.temp_c, ctx.payload_kg,
                               comments=[f"predicted by cockpit predict: robot {robot.name}, frame {args.frame}, "
                                         f"params {args.params or 'nominal'}"], extra=extra)
    atomic_write(args.out, text)
    print(f"{args.out}: {n} poses × {m} targets ({', '.join(pred.names)}) in the {args.frame} frame")
    if note:
        warn([note])
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("predict", help="predicted target and TCP positions for a pose file")
    s.add_argument("poses", help="pose file: pose + joint columns (a measurement file works too); its time_s, "
                                 "temp_c and payload_kg columns are read")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--params", help="PARAMS.json (calibration or simulator truth); default: nominal robot")
    s.add_argument("--frame", choices=("world", "tracker"), default="world",
                   help="the frame of the predicted points (tracker: the parameters' or the cell's tracker frame)")
    context_flags(s, "pose", "poses")
    s.add_argument("--out", required=True, help="the measurement file of predicted points to write")
    s.set_defaults(func=cmd_predict)
