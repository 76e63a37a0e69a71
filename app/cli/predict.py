"""``cockpit predict``: predicted target and TCP positions (what a tracker operator aims at)."""

from __future__ import annotations

import argparse

import numpy as np

from kinematics.measurements import atomic_write, format_measurements, read_poses
from kinematics.model import Context, FlexibleModel
from kinematics.params_io import load_params
from kinematics.robot import load_robot

from .args import warn


def cmd_predict(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    if args.params:
        model, _ = load_params(args.params, robot)
    else:
        model = FlexibleModel(robot, [])
    ids, q, warns = read_poses(args.poses, robot)
    warn(warns)
    pred = model.predict(q, Context(), frame=args.frame)
    n, m = pred.points.shape[:2]
    obs_pose = np.repeat(np.arange(n), m)
    names = pred.names * n
    text = format_measurements(robot, ids, q, obs_pose, names, pred.points.reshape(-1, 3),
                               comments=[f"predicted by cockpit predict: robot {robot.name}, frame {args.frame}, "
                                         f"params {args.params or 'nominal'}"])
    atomic_write(args.out, text)
    print(f"{args.out}: {n} poses × {m} targets ({', '.join(pred.names)}) in the {args.frame} frame")
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("predict", help="predicted target and TCP positions for a pose file")
    s.add_argument("poses", help="pose file: pose + joint columns (a measurement file works too)")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--params", help="PARAMS.json (calibration or simulator truth); default: nominal robot")
    s.add_argument("--frame", choices=("world", "tracker"), default="world")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_predict)
