"""``cockpit poses``: a pose set in a working volume (random or D-optimal, ordered for travel)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kinematics.errors import CockpitError
from kinematics.measurements import atomic_write
from kinematics.robot import load_robot

from .args import count_arg, floats


def cmd_poses(args: argparse.Namespace) -> int:
    from kinematics.poses import add_repeats, optimal_pose_set, random_pose_set

    robot = load_robot(args.robot)
    if args.cover:
        return _cover(args, robot)
    if not args.volume:
        raise CockpitError("--volume X0,Y0,Z0,X1,Y1,Z1 is required (or --cover PROGRAM.csv)")
    volume = np.array(floats(args.volume, 6, "--volume")) / 1000.0
    if np.any(np.abs(volume[3:] - volume[:3]) < 1e-6):
        raise CockpitError("--volume: X0,Y0,Z0,X1,Y1,Z1 must span a box (every side longer than zero)")
    if args.count < 1:
        raise CockpitError("--count must be at least 1")
    rail = None
    if args.rail:
        a, b = floats(args.rail, 2, "--rail")
        j = robot.joints[0]
        if j.kind != "prismatic":
            raise CockpitError(f"--rail: {robot.name} has no rail (its first joint {j.name} is {j.kind})")
        rail = (max(min(a, b) / 1000.0, j.lower), min(max(a, b) / 1000.0, j.upper))
    rng = np.random.default_rng(args.seed)
    orient = float(np.radians(args.orientation_deg))
    try:
        if args.method == "optimal":
            ps = optimal_pose_set(robot, volume, args.count, orient, rng, spec=args.model, rail=rail,
                                  criterion=args.criterion)
        else:
            ps = random_pose_set(robot, volume, args.count, orient, rng, rail)
        ps = add_repeats(robot, ps, args.repeats, args.repeat_visits)
    except ValueError as exc:
        raise CockpitError(str(exc)) from None
    ids = _write(args.out, robot, ps, f"# cockpit poses: robot {robot.name}, volume {args.volume} mm, "
                                      f"±{args.orientation_deg:g} deg, method {args.method}, seed {args.seed}")
    n_rev = 0 if ps.repeat_of is None else int(np.sum(ps.repeat_of >= 0))
    n_conf = 0 if ps.repeat_of is None else len(np.unique(ps.repeat_of[ps.repeat_of >= 0]))
    msg = (f"{args.out}: {len(ids)} poses in all: {len(ids) - n_rev} ({args.method}, --count) + {n_rev} revisits of "
           f"{n_conf} configurations (repeatability; --repeats 0 for none)" if n_rev else
           f"{args.out}: {len(ids)} poses ({args.method})") \
          + f", {int(ps.visible.sum())} targets visible, " \
          f"estimated collection time {ps.collection_time_s / 3600:.2f} h"
    if ps.condition_number is not None:
        msg += f", condition number {ps.condition_number:.1f} ({args.model} model)"
    print(msg)
    return 0


def _write(out: str, robot, ps, head: str) -> list[str]:
    from kinematics.poses import pose_ids

    ids = pose_ids(ps)
    q_file = robot.to_file(ps.q)
    lines = [head, f"# estimated collection time {ps.collection_time_s / 3600:.2f} h",
             ",".join(["pose", *robot.joint_names, "visible"])]
    for k in range(len(ids)):
        vis = ";".join(t.name for t, v in zip(robot.targets, ps.visible[k], strict=True) if v)
        lines.append(",".join([ids[k], *(f"{v:.6f}" for v in q_file[k]), vis]))
    atomic_write(out, "\n".join(lines) + "\n")
    return ids


def _program(path: str, robot):
    """A program file's configurations: joint rows when it has every joint column, else world-frame targets."""
    from kinematics.cover import program_configurations
    from kinematics.measurements import read_poses, read_targets

    from .args import warn

    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise CockpitError(f"{path}: cannot read the program ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise CockpitError(f"{path}: not a text file (a CSV of targets or joint rows)") from None
    header = next((ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")), "")
    cols = {c.strip() for c in header.split(",")}
    if set(robot.joint_names) <= cols and not {"x", "y", "z"} <= cols:
        _, q, warns = read_poses(path, robot)
        warn(warns)
        return program_configurations(robot, None, q)
    return program_configurations(robot, read_targets(path, robot), None)


def _cover(args: argparse.Namespace, robot) -> int:
    """``--cover PROGRAM.csv``: a pose set whose envelope covers the program's joints and volume."""
    from kinematics.cover import cover_pose_set, outside_share
    from kinematics.envelope import Envelope, envelope_of
    from kinematics.measurements import dataset_from_arrays
    from kinematics.params_io import load_params
    from kinematics.poses import add_repeats

    try:
        program = _program(args.cover, robot)
        rng = np.random.default_rng(args.seed)
        ps = add_repeats(robot, cover_pose_set(robot, program, args.count, rng, args.model), args.repeats,
                         args.repeat_visits)
    except ValueError as exc:
        raise CockpitError(f"{args.cover}: {exc}") from None
    ids = _write(args.out, robot, ps, f"# cockpit poses: robot {robot.name}, covering {args.cover} "
                                      f"({len(program.q)} configurations), I-optimal at them for {args.model}, "
                                      f"seed {args.seed}")
    n = len(ps.q)
    data = dataset_from_arrays(robot, ids, ps.q, np.arange(n), np.zeros(n, dtype=int), np.zeros((n, 3)))
    left = outside_share(envelope_of(robot, data), robot, program.q)
    msg = (f"{args.out}: {len(ids)} poses covering {args.cover}: {len(program.q)} configurations, "
           f"{100 * left:.0f} % of them outside the new pose set's envelope, estimated collection time "
           f"{ps.collection_time_s / 3600:.2f} h")
    if args.params:
        model, _ = load_params(args.params, robot)
        if model.envelope is not None:
            now = outside_share(Envelope.from_json(model.envelope), robot, program.q)
            msg += (f"; the program lies {100 * now:.0f} % outside the calibration's envelope ({args.params}): "
                    f"measure these {len(ids)} poses there")
    print(msg)
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("poses", help="generate a pose set in a working volume")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--volume", help="X0,Y0,Z0,X1,Y1,Z1 in mm, world frame (required without --cover)")
    s.add_argument("--cover", metavar="PROGRAM.csv",
                   help="a program (targets: pose, x, y, z [mm] + orientation, world frame; or joint rows): poses "
                        "whose envelope covers its joints and volume, I-optimal for the prediction at its poses")
    s.add_argument("--params", help="with --cover: the calibration whose envelope the program is compared with")
    s.add_argument("--count", type=int, required=True, help="poses in the set (revisits of repeated configurations on top)")
    s.add_argument("--orientation-deg", type=float, default=30.0, help="spread of the tool orientation [deg]")
    s.add_argument("--rail", help="A,B: rail positions to use [mm]")
    s.add_argument("--method", choices=("random", "optimal"), default="random",
                   help="optimal: greedy D-optimal (or --criterion i) from a pool five times larger, for --model")
    s.add_argument("--model", default="seed", help="model spec the optimal set is chosen for")
    s.add_argument("--criterion", choices=("d", "i"), default="d",
                   help="optimal design: d = D-optimal (log det), i = I-optimal (prediction variance over the volume)")
    s.add_argument("--repeats", type=int, default=3,
                   help="configurations visited several times, spread over the collection (ISO 9283 repeatability; "
                        "0: none)")
    s.add_argument("--repeat-visits", type=int, default=3, help="visits of each repeated configuration in all")
    s.add_argument("--seed", type=count_arg, default=0, help="seed of the random draws")
    s.add_argument("--out", required=True, help="POSES.csv to write")
    s.set_defaults(func=cmd_poses)
