"""A tracker mapping (TOML): how one tracker's text export maps to the measurement file's columns.

One small file per tracker (its software's export settings), e.g.::

    name = "AT960 via Spatial Analyzer"
    delimiter = ";"        # ",", ";", "tab", "space" (any run of spaces and tabs) or "auto" (default)
    decimal = ","          # "." (default) or ","
    header = true          # the first line read is a header of column names (default); false: columns by number
    skip_rows = 2          # physical lines skipped before anything is read (a title block)
    units = "m"            # x, y, z in "mm" (default), "m" or "in"
    match = "time"         # "order" (default), "id" or "time": how rows find their pose in the pose set

    [columns]              # a column's name in the header, or its number (1 = the first column)
    target = "Point"
    x = "X [m]"
    y = "Y [m]"
    z = 5
    time = "Time [s]"
    temp = "Air temp"

    [targets]              # the export's target names → the robot's (default: the same name)
    SMR1 = "S1"

The whole key list is :class:`Mapping`; every refusal names the file and the key
(``at960.toml: units: Input should be 'mm', 'm' or 'in', got 'cm'``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from .cell_file import _schema_message, read_toml
from .errors import MappingError

UNIT_MM = {"mm": 1.0, "m": 1000.0, "in": 25.4}
"""Millimetres per unit of x, y, z."""
DELIMITERS = {",": ",", ";": ";", "tab": "\t", "\t": "\t", "space": None, "auto": "auto"}
"""The ``delimiter`` values and the separator each means (None: any run of spaces and tabs)."""
COLUMN_KEYS = ("pose", "target", "x", "y", "z", "time", "temp")

Column = str | int
"""A column by its header name, or by its number (1 = the first)."""
_Seconds = Annotated[float, Field(allow_inf_nan=False, ge=0, le=86_400)]


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class Columns(_Strict):
    """Where each quantity is in the export: ``x, y, z`` always; ``target`` unless the robot carries one target;
    ``pose`` for ``match = "id"``, ``time`` for ``match = "time"``; ``temp`` [°C] optional."""

    pose: Column | None = None
    target: Column | None = None
    x: Column
    y: Column
    z: Column
    time: Column | None = None
    temp: Column | None = None

    @field_validator(*COLUMN_KEYS, mode="before")
    @classmethod
    def _column(cls, v: object) -> object:
        if v is None:
            return v
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            raise ValueError(f"give a column name (text) or a column number (1 = the first), got {v!r}")
        if isinstance(v, int) and not 1 <= v <= 10_000:
            raise ValueError(f"a column number counts from 1 (the first column), got {v}")
        if isinstance(v, str) and not v.strip():
            raise ValueError("a column name must not be empty")
        return v


class Mapping(_Strict):
    """A tracker mapping, checked (see the module docstring)."""

    name: str = ""
    delimiter: Literal[",", ";", "tab", "\t", "space", "auto"] = "auto"
    decimal: Literal[".", ","] = "."
    header: bool = True
    skip_rows: Annotated[int, Field(ge=0, le=10_000)] = 0
    comment: Annotated[str, Field(max_length=8)] = "#"
    """Lines starting with it are skipped ("" for none)."""
    units: Literal["mm", "m", "in"] = "mm"
    match: Literal["order", "id", "time"] = "order"
    time_format: Annotated[str, Field(min_length=1, max_length=64)] = "seconds"
    """``seconds`` (a number), or a ``strptime`` format such as ``%Y-%m-%d %H:%M:%S.%f``."""
    time_offset_s: Annotated[float, Field(allow_inf_nan=False)] | None = None
    """The export's clock minus the program's [s]; default: the first reading at the first pose's first reading
    (``match = "time"``), else at 0."""
    time_tolerance_s: _Seconds = 2.0
    """How far [s] outside a pose's window a reading still belongs to it (``match = "time"``)."""
    settle_s: _Seconds | None = None
    """The program's settle time per pose [s] (default ``kinematics.poses.SETTLE_S``)."""
    read_s: _Seconds | None = None
    """The time of one reading [s] (default ``kinematics.poses.READ_S``)."""
    columns: Columns
    targets: dict[str, Annotated[str, Field(min_length=1)]] = {}
    _where: str = PrivateAttr("mapping")

    @property
    def where(self) -> str:
        """The file the mapping was read from (for messages)."""
        return self._where

    @model_validator(mode="after")
    def _consistent(self) -> Mapping:
        if self.decimal == "," and self.delimiter == ",":
            raise ValueError("decimal = ',' needs another delimiter (';', 'tab' or 'space'): a comma cannot be both")
        if not self.header:
            named = [k for k in COLUMN_KEYS if isinstance(getattr(self.columns, k), str)]
            if named:
                raise ValueError(f"header = false: give columns.{named[0]} as a number (1 = the first column), "
                                 f"not a name")
        need = {"id": "pose", "time": "time"}.get(self.match)
        if need and getattr(self.columns, need) is None:
            raise ValueError(f"match = {self.match!r} needs columns.{need}")
        return self

    @property
    def separator(self) -> str | None:
        """The field separator (None: runs of spaces and tabs; ``"auto"``: chosen from the first line)."""
        return DELIMITERS[self.delimiter]

    @property
    def mm_per_unit(self) -> float:
        return UNIT_MM[self.units]


def parse_mapping(text: str, where: str) -> Mapping:
    """A mapping's TOML text checked; :class:`MappingError` names ``where`` (the file) and the key."""
    raw = read_toml(text, where, "tracker mapping", MappingError)
    try:
        mapping = Mapping.model_validate(raw)
    except ValidationError as exc:
        e = exc.errors(include_url=False)[0]
        if e["type"] == "extra_forbidden":
            loc = ".".join(str(p) for p in e["loc"])
            table = Columns if len(e["loc"]) > 1 and e["loc"][0] == "columns" else Mapping
            known = ", ".join(table.model_fields)
            raise MappingError(f"{where}: unknown key '{loc}' (known{' in [columns]' if table is Columns else ''}: "
                               f"{known})") from None
        raise MappingError(_schema_message(exc, where)) from None
    mapping._where = where
    return mapping


def load_mapping(path: str | Path) -> Mapping:
    """A mapping file read and checked (:func:`parse_mapping`)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MappingError(f"{path}: no such file") from None
    except UnicodeDecodeError:
        raise MappingError(f"{path}: not a UTF-8 text file") from None
    except OSError as exc:
        raise MappingError(f"{path}: cannot be read ({exc.strerror})") from None
    return parse_mapping(text, str(path))
