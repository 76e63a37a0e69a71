"""``cockpit program`` (the measurement program of a pose set, for the robot's controller) and ``cockpit filter``
(a robot program's Cartesian targets corrected through a calibration).

``cockpit filter`` exits 0 when every target is corrected (targets outside the calibration's envelope are
corrected and listed on stderr as warnings), 1 when a target is not corrected (not reached, or its base is not in
the program: left as written with a comment saying why; the first is named), 2 on bad input and with
``--outside refuse`` when a target lies outside the envelope (nothing written).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from kinematics.errors import CockpitError
from kinematics.measurements import atomic_write

from .args import context_flags, finite_float, params_model, warn

SETTLE_MAX_S = 3600.0


def settle_arg(text: str) -> float:
    """``--settle``: seconds, 0 … 3600."""
    v = finite_float(text)
    if not 0.0 <= v <= SETTLE_MAX_S:
        raise argparse.ArgumentTypeError(f"expected seconds from 0 to {SETTLE_MAX_S:g}, got {text!r}")
    return v


def cmd_program(args: argparse.Namespace) -> int:
    from kinematics.measurements import read_poses
    from kinematics.programs import language
    from kinematics.robot import load_robot

    robot = load_robot(args.robot)
    lang = language(args.format)
    ids, q, warns = read_poses(args.poses, robot)
    warn(warns)
    files = lang.measurement(robot, ids, q, args.settle, args.name, Path(args.poses).name)
    out = Path(args.out_dir)
    if out.exists() and not out.is_dir():
        raise CockpitError(f"--out {out}: not a directory")
    for name, text in files.items():
        atomic_write(out / name, text)
    print(f"{', '.join(str(out / n) for n in files)}: {len(ids)} poses ({lang.TITLE}), settle "
          f"{args.settle:g} s, robot {robot.name}")
    return 0


def _partner(path: Path) -> Path | None:
    """A KRL file's other half (the ``.dat`` of a ``.src``, the ``.src`` of a ``.dat``) beside it, if there is one."""
    want = ".dat" if path.suffix.lower() == ".src" else ".src"
    for p in sorted(path.parent.glob(path.stem + ".*")):
        if p.suffix.lower() == want and p.is_file():
            return p
    return None


def cmd_filter(args: argparse.Namespace) -> int:
    from kinematics.programs import filter_program, format_of, language
    from kinematics.programs.common import read_file, write_file

    fmt = format_of(args.program, args.format)
    src, out = Path(args.program), Path(args.out)
    paths = {src: out}
    if fmt == "krl" and (other := _partner(src)) is not None:
        paths[other] = out.with_suffix(other.suffix)
    same = [str(p) for p, d in paths.items() if d.resolve() == p.resolve()]
    if same:
        raise CockpitError(f"--out {out}: that is the program itself ({same[0]}): write the filtered one elsewhere "
                           "(the original is what its corrections are measured from)")
    if fmt == "krl" and out.stem.lower() != src.stem.lower():
        warn([f"--out {out}: a KRL program's DEF name is its file's name ({src.stem}): keep the name, in another "
              "folder"])
    texts = {str(p): read_file(p) for p in paths}
    robot, model = params_model(args)
    given = {"temp_c": args.temp_c, "payload_kg": args.payload_kg, "time_s": args.time_s}
    res = filter_program(language(fmt), {f: t for f, (t, _) in texts.items()}, model, args.tcp, given,
                         args.program)
    outside = res.outside
    if outside and args.outside == "refuse":
        r = outside[0]
        raise CockpitError(f"{r['file']}:{r['line']}: {len(outside)} targets lie outside the calibration's envelope "
                           f"(first: {r['outside']}): the model was not measured there (--outside refuse)")
    for p, dest in paths.items():
        write_file(dest, res.files[str(p)], texts[str(p)][1])
    warn(res.warnings + [f"{r['file']}:{r['line']}: outside the calibration's envelope: {r['outside']}"
                         for r in outside])
    bad = res.not_corrected
    done = [r for r in res.rows if r["status"] == "corrected"]
    worst = max((r["correction_mm"] for r in done), default=0.0)
    print(f"{', '.join(str(d) for d in paths.values())}: {len(res.rows)} targets, {len(done)} corrected (largest "
          f"{worst:.3f} mm), {len(res.rows) - len(done) - len(bad)} unchanged, {len(bad)} not corrected")
    for r in bad[:20]:
        print(f"  {r['file']}:{r['line']}: not corrected: {r['reason']}")
    return 1 if bad else 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from kinematics.programs import EXTENSIONS, LANGUAGES

    s = sub.add_parser("program", help="the measurement program of a pose set for the robot's controller")
    s.add_argument("poses", help="POSES.csv: the pose set (pose + joint columns), visited in its order")
    s.add_argument("--format", required=True, choices=tuple(LANGUAGES),
                   help="krl (.src + .dat), rapid (.mod), urscript (.script), gcode (.nc)")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--settle", type=settle_arg, default=1.0, help="seconds to wait at every pose (default 1)")
    s.add_argument("--name", default="cockpit_meas", help="the program's name (default cockpit_meas)")
    s.add_argument("--out", dest="out_dir", required=True, metavar="DIR", help="the folder to write the program to")
    s.set_defaults(func=cmd_program)

    f = sub.add_parser("filter", help="a robot program's Cartesian targets corrected through a calibration",
                       description="Every Cartesian target of PROGRAM replaced by the one that puts the calibrated "
                                   "TCP on it; everything else byte for byte. Exit 0: every target corrected "
                                   "(outside the envelope: warned); 1: a target not corrected (left as written, "
                                   "with a comment); 2: bad input, or --outside refuse and a target outside.")
    f.add_argument("program", help="PROGRAM: KRL .src (its .dat beside it is filtered too), RAPID .mod, URScript "
                                   ".script, G-code .nc")
    f.add_argument("--params", required=True)
    f.add_argument("--robot", help="default: the robot named in PARAMS.json")
    f.add_argument("--format", choices=tuple(LANGUAGES),
                   help=f"default: from the extension ({', '.join(EXTENSIONS)})")
    f.add_argument("--tcp", help="the named TCP of the cell file where the program declares no tool (default: the "
                                 "first, TCP)")
    context_flags(f, "target", "targets that lie")
    f.add_argument("--out", required=True, help="FILTERED: the corrected program (KRL: its .dat beside it)")
    f.set_defaults(func=cmd_filter)
