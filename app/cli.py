"""The ``cockpit`` command line: every job of the cockpit as a subcommand.

    cockpit robots                      the robots it knows
    cockpit simulate ...                a simulated laser-tracker collection on a hidden "real" robot
    cockpit predict POSES.csv ...       predicted target and TCP positions (what a tracker operator aims at)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from kinematics.errors import CockpitError
from kinematics.measurements import atomic_write, format_measurements, read_poses
from kinematics.model import Context, FlexibleModel
from kinematics.params_io import load_params, save_params
from kinematics.robot import BUILTIN, load_robot
from kinematics.simulate import SimOptions, apply_given, draw_truth, effects_for, random_poses, simulate


def _warn(msgs: list[str]) -> None:
    for m in msgs:
        print(f"warning: {m}", file=sys.stderr)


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


def _parse_set(items: list[str]) -> dict[str, float]:
    out = {}
    for it in items:
        name, eq, val = it.partition("=")
        try:
            if not eq:
                raise ValueError
            out[name.strip()] = float(val)
        except ValueError:
            raise CockpitError(f"--set {it!r}: expected NAME=VALUE with VALUE in the parameter's display unit") from None
    return out


def cmd_simulate(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    rng = np.random.default_rng(args.seed)
    if args.noise_mm == "tracker":
        noise: float | str = "tracker"
    else:
        try:
            noise = float(args.noise_mm) / 1000.0
        except ValueError:
            raise CockpitError(f"--noise-mm {args.noise_mm!r}: give σ in mm or 'tracker' (15 µm + 6 µm/m)") from None
        if noise < 0:
            raise CockpitError("--noise-mm must not be negative")
    opts = SimOptions(noise=noise, dropout=args.dropout, outliers=args.outliers, magnitude=args.magnitude,
                      temp_start_c=args.temp_start, temp_rise_c=args.temp_rise, given=_parse_set(args.set))
    truth = draw_truth(robot, effects_for(robot, args.effects), rng, opts.magnitude)
    try:
        apply_given(truth, opts.given)
    except KeyError as exc:
        raise CockpitError(str(exc.args[0])) from None
    if args.poses.isdigit():
        n = int(args.poses)
        if n < 1:
            raise CockpitError("--poses must be at least 1")
        q = random_poses(robot, n, rng)
        ids = None
    else:
        ids, q, warns = read_poses(args.poses, robot)
        _warn(warns)
    sim = simulate(robot, q, truth, rng, opts, ids)
    d = sim.data
    t_obs = sim.time_obs
    comments = [f"simulated by cockpit simulate: robot {robot.name}, effects {args.effects}, seed {args.seed}, "
                f"noise {args.noise_mm} mm", "x, y, z in mm in the tracker frame; joints in deg / mm"]
    text = format_measurements(robot, d.pose_ids, d.q, d.obs_pose, [d.target_names[i] for i in d.obs_target],
                               d.xyz, time_s=t_obs, temp_c=d.temp_c, comments=comments)
    atomic_write(args.out, text)
    if args.truth:
        save_params(sim.truth, args.truth, truth=True, seed=args.seed,
                    noise_mm=args.noise_mm, outliers=[{"pose": p, "smr": s} for p, s in sim.outliers])
    dropped = (len(q) - d.n_poses)
    print(f"{args.out}: {d.n_poses} poses, {d.n_obs} readings"
          + (f" ({dropped} poses with no visible target dropped)" if dropped else "")
          + f", {t_obs[-1] / 3600:.2f} h of collection, {len(sim.outliers)} outliers")
    if args.truth:
        print(f"{args.truth}: {len(sim.truth.registry)} truth parameters")
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    if args.params:
        model, _ = load_params(args.params, robot)
    else:
        model = FlexibleModel(robot, [])
    ids, q, warns = read_poses(args.poses, robot)
    _warn(warns)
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cockpit", description="Calibration cockpit for large serial robots.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("robots", help="list the built-in robots")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=cmd_robots)

    s = sub.add_parser("simulate", help="simulate a laser-tracker collection on a hidden 'real' robot")
    s.add_argument("--robot", default="kr360-rail", help="built-in name or cell file (.toml)")
    s.add_argument("--poses", default="200", help="a number of random poses, or a pose file (CSV) measured in order")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--effects", default="seed",
                   help="effects of the hidden robot: none, a preset (rigid, seed, full) or a spec")
    s.add_argument("--noise-mm", default="tracker", help="isotropic σ [mm], or 'tracker' (15 µm + 6 µm/m)")
    s.add_argument("--dropout", type=float, default=0.02, help="chance a visible target is not read")
    s.add_argument("--outliers", type=float, default=0.0, help="fraction of gross-error readings")
    s.add_argument("--magnitude", type=float, default=1.0, help="scale of the random effect sizes")
    s.add_argument("--temp-start", type=float, default=20.5, help="temperature at the start [°C]")
    s.add_argument("--temp-rise", type=float, default=1.0, help="temperature rise over 3 h [°C]")
    s.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="give a truth parameter (display units), e.g. joint_compliance.q2.c=0.003")
    s.add_argument("--out", required=True, help="measurement file to write")
    s.add_argument("--truth", help="truth parameter file (PARAMS.json format) to write")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("predict", help="predicted target and TCP positions for a pose file")
    s.add_argument("poses", help="pose file: pose + joint columns (a measurement file works too)")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--params", help="PARAMS.json (calibration or simulator truth); default: nominal robot")
    s.add_argument("--frame", choices=("world", "tracker"), default="world")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_predict)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for attr in ("out", "truth"):
        val = getattr(args, attr, None)
        if val and Path(val).is_dir():
            parser.error(f"--{attr} {val} is a directory")
    try:
        return int(args.func(args))
    except CockpitError as exc:
        print(f"cockpit {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
