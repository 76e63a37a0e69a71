"""The robot of a command's input files: a measurement or pose file whose header comment names its robot
(``# simulated by cockpit simulate: robot ur10-tmac, …``) is read as that robot's when ``--robot`` is absent, and
refused by name when ``--robot`` is another robot (it listed the columns the other robot lacks instead)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kinematics.errors import CockpitError, DataFileError
from kinematics.measurements import file_robot
from kinematics.robot import load_robot

FILE_ARGS = ("data", "holdout", "poses")
"""The arguments that name a measurement or pose file (``cockpit simulate --poses`` may be a count instead)."""

ROBOT_DEFAULTS: dict[str, str] = {}
"""Per command, the robot assumed when neither ``--robot`` nor a file names one (``kr360-rail``)."""


def defer_robot_defaults(sub: argparse._SubParsersAction) -> None:
    """``--robot`` of every command that has a default robot starts unset (None), its default kept here: main()
    then chooses between the files' robot and that default (:func:`resolve_robot`)."""
    for name, parser in sub.choices.items():
        default = parser.get_default("robot")
        if isinstance(default, str):
            ROBOT_DEFAULTS[name] = default
            parser.set_defaults(robot=None)
            for action in parser._actions:
                if "--robot" in action.option_strings and not action.help:
                    action.help = (f"built-in name or cell file (.toml); absent: the robot the input file's header "
                                   f"comment names, else {default}")


def resolve_robot(args: argparse.Namespace) -> None:
    """Set ``args.robot``: given, it must be the robot every named file is for; absent, the files' robot, else the
    command's default. Raises :class:`CockpitError` naming the file, its line and both robots."""
    default = ROBOT_DEFAULTS.get(args.command)
    if default is None:
        return
    named = []
    for attr in FILE_ARGS:
        path = getattr(args, attr, None)
        if isinstance(path, str) and Path(path).is_file():
            found = file_robot(path)
            if found:
                named.append((path, *found))
    if args.robot is not None:
        robot = load_robot(args.robot)
        for path, name, line, comment in named:
            if name != robot.name:
                raise DataFileError(path, line, f"the file is for robot {name} ({comment!r}), not {robot.name}: "
                                                f"leave --robot out to read it as {name}'s, or give {robot.name}'s file")
        return
    names = sorted({n for _, n, _, _ in named})
    if len(names) > 1:
        raise CockpitError("the files are for different robots: " + "; ".join(
            f"{p} for {n} (line {ln})" for p, n, ln, _ in named) + ": give --robot and that robot's files")
    if not named:
        args.robot = default
        return
    path, name, line, comment = named[0]
    try:
        load_robot(name)
    except CockpitError:
        raise DataFileError(path, line, f"the file is for robot {name} ({comment!r}), which is not built in: give "
                                        "its cell file with --robot CELL.toml") from None
    args.robot = name
    if name != default:
        print(f"{path}: robot {name} (named in the file's header, line {line}; --robot chooses another)",
              file=sys.stderr)
