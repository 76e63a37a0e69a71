"""A cell file (TOML) read within bounds and checked against its schema.

The bounds are checked on the text before tomllib reads it (its time and depth grow with them); the schema
(pydantic, :class:`CellFile`) names the key of every refusal. ``tcp``/``tcps`` and the nest tolerances are
checked by :func:`kinematics.tcps.parse_tcps`.
"""

from __future__ import annotations

import math
import tomllib
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import CockpitError, RobotError

MAX_CELL_BYTES = 64 << 10
"""A cell file is a few hundred bytes to a few KiB."""
MAX_KEY_PARTS = 8
"""Dotted parts of one TOML key (``a.b.c`` has 3): tomllib's time grows with the square of a key's depth (a 60 KB
``a.a.a…`` took 280 s and 3.5 GB)."""
MAX_KEY_CHARS = 128
"""Characters of one TOML key (all its parts)."""
MAX_NESTING = 16
"""Arrays and inline tables nested in a cell file (tomllib recurses: 5,000 deep is a RecursionError)."""
MAX_LENGTH_MM = 1e9
"""Largest magnitude of a cell file's lengths [mm] (1000 km: anything past it is a typo)."""


def check_toml_shape(text: str, where: str, what: str = "cell file", error: type[CockpitError] = RobotError) -> None:
    """Bounds on a cell file (or another small TOML: ``what`` names it, ``error`` is raised) checked before tomllib
    reads it (its time and depth grow with them): size (:data:`MAX_CELL_BYTES`), dotted parts and characters of a
    key (:data:`MAX_KEY_PARTS`, :data:`MAX_KEY_CHARS`), nesting of arrays and inline tables (:data:`MAX_NESTING`).
    Strings and comments are skipped; the message names the line."""
    size = len(text.encode("utf-8", "surrogatepass"))
    if size > MAX_CELL_BYTES:
        raise error(f"{where}: the {what} has {size} bytes, more than the limit of {MAX_CELL_BYTES >> 10} KiB")
    stack: list[str] = []  # open '[' / '{' of values
    line, i, n = 1, 0, len(text)
    in_key, header, parts, chars = True, False, 1, 0

    def key_char(count: int = 1) -> None:
        nonlocal chars
        chars += count
        if chars > MAX_KEY_CHARS:
            raise error(f"{where}:{line}: a key longer than the limit of {MAX_KEY_CHARS} characters")

    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            if not stack:
                in_key, header, parts, chars = True, False, 1, 0
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        elif c in "\"'":
            q = c * 3 if text.startswith(c * 3, i) else c
            j = i + len(q)
            while j < n and not text.startswith(q, j) and (len(q) == 3 or text[j] != "\n"):
                j += 2 if c == '"' and text[j] == "\\" else 1
            line += text.count("\n", i, j)
            if in_key:
                key_char(j - i)
            i = j + len(q)
            continue
        elif in_key:
            if c == "=":
                in_key = False
            elif c == "[" and not header and chars == 0 and parts == 1 and not stack:
                pass  # a table header [a.b] / [[a.b]]
            elif c == "]" and not stack:
                in_key, header = False, True
            elif c == ".":
                parts += 1
                if parts > MAX_KEY_PARTS:
                    raise error(f"{where}:{line}: a key of more than the limit of {MAX_KEY_PARTS} dotted parts")
            elif not c.isspace():
                key_char()
        elif c in "[{":
            stack.append(c)
            if len(stack) > MAX_NESTING:
                raise error(f"{where}:{line}: arrays and inline tables nested deeper than the limit of "
                                 f"{MAX_NESTING}")
            if c == "{":
                in_key, parts, chars = True, 1, 0
        elif c in "]}":
            if stack:
                stack.pop()
        elif c == "," and stack and stack[-1] == "{":
            in_key, parts, chars = True, 1, 0
        i += 1


_Number = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_LENGTH_MM, le=MAX_LENGTH_MM)]
_Vec3 = Annotated[list[_Number], Field(min_length=3, max_length=3)]
_Angles = Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-360, le=360)]],
                    Field(min_length=3, max_length=3)]


class _Table(BaseModel):
    model_config = ConfigDict(strict=True, extra="allow")


class TargetEntry(_Table):
    name: str
    position_mm: _Vec3 = [0.0, 0.0, 0.0]
    axis: _Vec3 = [0.0, 0.0, 1.0]
    known: bool = True

    @field_validator("axis")
    @classmethod
    def _nonzero(cls, v: list[float]) -> list[float]:
        if math.hypot(*v) < 1e-9:
            raise ValueError("the nest axis must not be zero")
        return v


class PayloadEntry(_Table):
    mass_kg: Annotated[float, Field(allow_inf_nan=False, ge=0, le=1e5)] = 0.0
    com_mm: _Vec3 = [0.0, 0.0, 0.0]


class TrackerEntry(_Table):
    position_mm: _Vec3 = [0.0, 0.0, 0.0]
    rpy_deg: _Angles = [0.0, 0.0, 0.0]
    known: bool = True


class CellFile(_Table):
    """The schema of a cell file (TOML): every refusal names the key. ``tcp``/``tcps`` and the nest tolerances are
    checked by :func:`kinematics.tcps.parse_tcps`."""

    name: str
    description: str = ""
    urdf: str
    base_link: str
    tool_link: str
    joints: list[str] | None = None
    gravity: _Vec3 = [0.0, 0.0, -9.80665]
    smr_acceptance_deg: Annotated[float, Field(allow_inf_nan=False, gt=0, le=180)] = 30.0
    payload: PayloadEntry = PayloadEntry()
    tracker: TrackerEntry = TrackerEntry()
    targets: list[TargetEntry]

    @field_validator("gravity")
    @classmethod
    def _gravity(cls, v: list[float]) -> list[float]:
        if math.hypot(*v) > 100:
            raise ValueError("gravity must be at most 100 m/s² long")
        return v

    @model_validator(mode="after")
    def _links(self) -> CellFile:
        if self.base_link == self.tool_link:
            raise ValueError(f"base_link and tool_link are both {self.base_link!r}: the chain has no joint")
        return self


def _schema_message(exc: ValidationError, where: str) -> str:
    e = exc.errors(include_url=False)[0]
    loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in e["loc"]).lstrip(".")
    if e["type"] == "missing":
        head, _, last = loc.rpartition(".")
        return f"{where}: {head + ': ' if head else ''}missing '{last}'"
    msg = str(e["msg"]).removeprefix("Value error, ")
    got = repr(e.get("input"))
    got = got if len(got) <= 60 else got[:57] + "..."
    return f"{where}: {loc + ': ' if loc else ''}{msg}" + ("" if e["type"] == "value_error" else f", got {got}")


def read_toml(text: str, where: str, what: str = "cell file", error: type[CockpitError] = RobotError) -> dict:
    """A cell file's TOML (or another small TOML's: ``what``, ``error``) read within bounds
    (:func:`check_toml_shape` first), not yet checked."""
    check_toml_shape(text, where, what, error)
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise error(f"{where}: not a valid TOML {what}: {exc}") from None


def parse_cell(text: str, where: str) -> dict:
    """A cell file's text read (:func:`read_toml`) and checked against :class:`CellFile`."""
    cell = read_toml(text, where)
    try:
        CellFile.model_validate(cell)
    except ValidationError as exc:
        raise RobotError(_schema_message(exc, where)) from None
    return cell
