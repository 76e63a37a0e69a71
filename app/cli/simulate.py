"""``cockpit simulate``: a simulated laser-tracker collection on a hidden "real" robot."""

from __future__ import annotations

import argparse

import numpy as np

from kinematics.errors import CockpitError
from kinematics.measurements import atomic_write, format_measurements, read_poses
from kinematics.params_io import save_params
from kinematics.robot import load_robot
from kinematics.simulate import SimOptions, apply_given, draw_truth, effects_for, random_poses, simulate

from .args import count_arg, warn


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
    if not 0 <= args.repeatability_deg <= 1:
        raise CockpitError(f"--repeatability-deg {args.repeatability_deg:g}: give σ per joint and visit in degrees, "
                           "0 … 1 (mm for a prismatic joint)")
    if not 0 <= args.motor_rise <= 100:
        raise CockpitError(f"--motor-rise {args.motor_rise:g}: give the motors' warm-up above the air in K, 0 … 100")
    opts = SimOptions(noise=noise, dropout=args.dropout, outliers=args.outliers, magnitude=args.magnitude,
                      temp_start_c=args.temp_start, temp_rise_c=args.temp_rise, given=_parse_set(args.set),
                      repeatability_deg=args.repeatability_deg, motor_rise_c=args.motor_rise)
    truth = draw_truth(robot, effects_for(robot, args.effects), rng, opts.magnitude)
    try:
        apply_given(truth, opts.given)
    except KeyError as exc:
        raise CockpitError(f"--set: {exc.args[0]}") from None
    if args.poses.isdigit():
        n = int(args.poses)
        if n < 1:
            raise CockpitError("--poses must be at least 1")
        q = random_poses(robot, n, rng)
        ids = None
    else:
        ids, q, warns = read_poses(args.poses, robot)
        warn(warns)
    sim = simulate(robot, q, truth, rng, opts, ids)
    d = sim.data
    t_obs = sim.time_obs
    comments = [f"simulated by cockpit simulate: robot {robot.name}, effects {args.effects}, seed {args.seed}, "
                f"noise {args.noise_mm} mm", "x, y, z in mm in the tracker frame; joints in deg / mm"]
    text = format_measurements(robot, d.pose_ids, d.q, d.obs_pose, [d.target_names[i] for i in d.obs_target],
                               d.xyz, time_s=t_obs, temp_c=d.temp_c, comments=comments, temp_joint_c=d.temp_joint_c)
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


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("simulate", help="simulate a laser-tracker collection on a hidden 'real' robot")
    s.add_argument("--robot", default="kr360-rail", help="built-in name or cell file (.toml)")
    s.add_argument("--poses", default="200", help="a number of random poses, or a pose file (CSV) measured in order")
    s.add_argument("--seed", type=count_arg, default=0, help="seed of the hidden robot, the noise and the draws")
    s.add_argument("--effects", default="seed",
                   help="effects of the hidden robot: none, a preset (rigid, seed, full) or a spec")
    s.add_argument("--noise-mm", default="tracker", help="isotropic σ [mm], or 'tracker' (15 µm + 6 µm/m)")
    s.add_argument("--dropout", type=float, default=0.02, help="chance a visible target is not read")
    s.add_argument("--outliers", type=float, default=0.0, help="fraction of gross-error readings")
    s.add_argument("--magnitude", type=float, default=1.0, help="scale of the random effect sizes")
    s.add_argument("--temp-start", type=float, default=20.5, help="temperature at the start [°C]")
    s.add_argument("--temp-rise", type=float, default=1.0, help="temperature rise over 3 h [°C]")
    s.add_argument("--motor-rise", type=float, default=0.0,
                   help="each axis' motor side warms by about this much above the air over the collection [K] "
                        "(20 min time constant; writes temp_<joint>_c columns; 0: none)")
    s.add_argument("--repeatability-deg", type=float, default=0.0,
                   help="the robot's repeatability: at each visit every joint lands off its command by N(0, σ) "
                        "[deg; mm for a prismatic joint] (the file records the command)")
    s.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="give a truth parameter (display units), e.g. joint_compliance.q2.c=0.003")
    s.add_argument("--out", required=True, help="measurement file to write")
    s.add_argument("--truth", help="truth parameter file (PARAMS.json format) to write")
    s.set_defaults(func=cmd_simulate)
