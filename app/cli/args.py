"""What the commands share: the argparse types (whole numbers, ratios, σ in mm, comma-separated numbers), the
engine flags and the engine they open, the robot and model of ``--params``, measurement files and warnings."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from kinematics.errors import CockpitError
from kinematics.params_io import load_params
from kinematics.robot import load_robot


def warn(msgs: list[str]) -> None:
    for m in msgs:
        print(f"warning: {m}", file=sys.stderr)


def load_data(path: str, robot):
    from kinematics.copies import copies_warnings
    from kinematics.measurements import read_measurements

    data = read_measurements(path, robot)
    warn(data.warnings + copies_warnings(data, path))
    return data


def params_model(args: argparse.Namespace):
    """The robot (``--robot``, else the one PARAMS.json carries or names) and the model of ``--params``."""
    from kinematics.robot import BUILTIN
    from kinematics.robot_record import robot_from_record

    doc: dict = {}
    try:
        doc = json.loads(Path(args.params).read_text())
    except (OSError, ValueError):
        pass  # load_params below gives the file's own error
    doc = doc if isinstance(doc, dict) else {}
    name = doc.get("robot")
    carried = None if args.robot else robot_from_record(doc, args.params)
    if not args.robot and carried is None and isinstance(name, str) and name not in BUILTIN:
        raise CockpitError(f"{args.params}: the parameters are for robot {name!r}, which is not built in, and the "
                           "file carries no cell (calibrated before PARAMS.json kept it): give --robot CELL.toml")
    robot = carried or load_robot(args.robot or name or "kr360-rail")
    model, _ = load_params(args.params, robot)
    return robot, model


def finite_float(text: str) -> float:
    """An argparse type: a finite number (``nan``, ``inf`` refused)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def context_flags(s: argparse.ArgumentParser, what: str, outside: str) -> None:
    """``--temp-c``, ``--payload-kg``, ``--time-s`` (a value for every ``what`` where the file has no such column)
    and ``--outside warn|refuse`` (``outside``: what is judged against the calibration's envelope): predict's and
    compensate's."""
    for flag, name, unit in (("--temp-c", "temperature", "°C"), ("--payload-kg", "payload mass", "kg"),
                             ("--time-s", "time", "s")):
        col = flag[2:].replace("-", "_")
        s.add_argument(flag, type=finite_float, help=f"{name} [{unit}] of every {what}, where the file has no {col}")
    s.add_argument("--outside", choices=("warn", "refuse"), default="warn",
                   help=f"{outside} outside the calibration's envelope: warn (default; marked in the outside and "
                        "outside_by columns) or refuse (exit 2 naming the first, nothing written)")


def floats(text: str, n: int, flag: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise CockpitError(f"{flag} {text!r}: expected {n} comma-separated numbers")
    return vals


def coverage_arg(text: str) -> float | str:
    """``--coverage``: ``auto`` or a ratio ≥ 0."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a ratio >= 0, got {text!r}")
    return value


def noise_mm_arg(text: str) -> float:
    """``--noise-mm``: σ per axis [mm], finite, > 0 and ≤ 10 mm (0 divided by zero, a negative or NaN σ gave a
    report with a negative or NaN floor)."""
    from kinematics.diagnosis import NOISE_MM_MAX

    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= NOISE_MM_MAX:
        raise argparse.ArgumentTypeError(f"expected σ per axis in mm, > 0 and <= {NOISE_MM_MAX:g}, got {text!r}")
    return value


def whole_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: a whole number ≥ ``low`` (``--seed``: numpy refuses a negative seed with a traceback;
    ``--max-steps`` ≥ 0; ``--threads`` ≥ 1)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = low - 1
        if n < low:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got {text!r}")
        return n
    return parse


count_arg, threads_arg = whole_at_least(0), whole_at_least(1)


def engine_flags(s: argparse.ArgumentParser, default: str = "one per CPU") -> None:
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help=f"local dask workers (default: {default}; 0: in this process)")
    g.add_argument("--scheduler", help="address of a dask scheduler (tcp://HOST:8786) whose workers do the work")


def engine_args(args: argparse.Namespace):
    from kinematics.engine import NO_WORKER_TIMEOUT_S, open_engine

    return open_engine(workers=args.workers, scheduler=args.scheduler,
                       no_worker_timeout_s=getattr(args, "no_worker_timeout", None) or NO_WORKER_TIMEOUT_S)


def no_worker_timeout_flag(s: argparse.ArgumentParser) -> None:
    """``--no-worker-timeout S``: how long a study or fleet waits while the cluster has no worker."""
    s.add_argument("--no-worker-timeout", type=finite_float, metavar="S",
                   help="seconds to wait while the dask cluster has no worker before stopping with the runs done "
                        "(default 60)")
