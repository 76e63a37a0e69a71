"""The ``cockpit`` command line: every job of the cockpit as a subcommand.

    cockpit robots                      the robots it knows
    cockpit simulate ...                a simulated laser-tracker collection on a hidden "real" robot
    cockpit predict POSES.csv ...       predicted target and TCP positions (what a tracker operator aims at)
    cockpit poses ...                   a pose set in a working volume (random or D-optimal, ordered for travel)
    cockpit calibrate DATA.csv ...      solve the model's parameters, validate on held-out poses
    cockpit compensate TARGETS.csv ...  joint commands that put the real TCP on target poses
    cockpit diagnose DATA.csv ...       where the sim-to-real gap lies, which unmodelled effect causes it, how far it shrinks
    cockpit export ...                  the calibrated model as a URDF (geometry folded into the joint origins)
    cockpit study ...                   a Monte-Carlo study: accuracy vs pose count and design, and where it is worst
    cockpit fleet MANIFEST.toml ...     calibrate and diagnose many (robot, data, model) entries, one summary table
    cockpit import EXPORT.txt ...       a tracker's text export mapped to a measurement file (TRACKER.toml)
    cockpit program POSES.csv ...       the measurement program of a pose set (KRL, RAPID, URScript, G-code)
    cockpit filter PROGRAM ...          a robot program's Cartesian targets corrected through a calibration
    cockpit serve ...                   the web cockpit (REST API, browser page, 3D scene); --headless: REST only
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kinematics.errors import CockpitError, FitFailed
from kinematics.threads import keep_freed_memory, limit_blas_threads

from . import (
    calibrate,
    compensate,
    diagnose,
    export,
    fleet,
    poses,
    predict,
    programs,
    robots,
    serve,
    simulate,
    study,
    tracker_import,
)
from .calibrate import cmd_calibrate
from .compensate import cmd_compensate
from .diagnose import cmd_diagnose
from .export import cmd_export
from .file_robot import defer_robot_defaults, resolve_robot
from .fleet import cmd_fleet
from .poses import cmd_poses
from .predict import cmd_predict
from .robots import cmd_robots
from .serve import cmd_serve
from .simulate import cmd_simulate
from .study import cmd_study
from .tracker_import import cmd_import

__all__ = ["build_parser", "main", "version", "cmd_calibrate", "cmd_compensate", "cmd_diagnose", "cmd_export", "cmd_fleet",
           "cmd_import", "cmd_poses", "cmd_predict", "cmd_robots", "cmd_serve", "cmd_simulate", "cmd_study"]


def version() -> str:
    """The installed package's version (importlib.metadata), else pyproject.toml's (a source tree run as is)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("accurate-robot-cockpit")
    except PackageNotFoundError:
        import tomllib

        return tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]["version"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cockpit", description="Calibration cockpit for large serial robots.")
    p.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = p.add_subparsers(dest="command", required=True)
    robots.add_parser(sub)
    simulate.add_parser(sub)
    predict.add_parser(sub)
    poses.add_parser(sub)
    calibrate.add_parser(sub)
    compensate.add_parser(sub)
    programs.add_parser(sub)
    diagnose.add_parser(sub)
    study.add_parser(sub)
    fleet.add_parser(sub)
    tracker_import.add_parser(sub)
    serve.add_parser(sub)
    export.add_parser(sub)
    defer_robot_defaults(sub)  # --robot absent: the robot the input file names, else the default
    return p


def main(argv: list[str] | None = None) -> int:
    limit_blas_threads()
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command != "serve":  # a command that computes and ends (the server's job processes do it themselves)
        keep_freed_memory()
    for attr in ("out", "truth", "report", "urdf", "html", "params_out"):
        val = getattr(args, attr, None)
        if val and Path(val).is_dir():
            parser.error(f"--{attr} {val} is a directory")
    try:
        resolve_robot(args)
        return int(args.func(args))
    except FitFailed as exc:  # an absurd or non-converged fit: exit 3
        print(f"cockpit {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except CockpitError as exc:
        print(f"cockpit {args.command}: error: {exc}", file=sys.stderr)
        return 2
