"""The library's own exceptions; ``app/`` maps them to CLI messages and HTTP errors."""

from __future__ import annotations


class CockpitError(Exception):
    """Base of every error the library raises on bad input."""


class RobotError(CockpitError):
    """A robot or cell file that cannot be loaded."""


class SpecError(CockpitError):
    """A model spec that names an unknown effect, location or option."""


class DataFileError(CockpitError):
    """A measurement or pose file that cannot be read; the message names file, line and problem."""

    def __init__(self, path: str, line: int | None, problem: str):
        self.path = path
        self.line = line
        self.problem = problem
        where = f"{path}:{line}" if line is not None else path
        super().__init__(f"{where}: {problem}")


class MappingError(CockpitError):
    """A tracker mapping (TOML) that cannot be used; the message names the file and the key."""


class ParamsFileError(CockpitError):
    """A parameter file that does not fit the robot or model."""


class NotEnoughData(CockpitError):
    """Too few poses or readings (or all alike) for what is asked: the message says how many are needed and why."""


class FitFailed(CockpitError):
    """A fit whose result is absurd for the robot or that did not converge; the message carries the likely causes.

    ``report`` is the calibration report (``status: failed``) for a look, ``hints`` the causes found in the data.
    """

    def __init__(self, message: str, report: dict | None = None, hints: list[str] | None = None):
        super().__init__(message)
        self.report = report
        self.hints = hints or []
