"""The envelope of a calibration: what its training data cover, and how far a pose lies outside it.

A calibration is measured on some poses; its parameters are what those poses determine, and a model that fits
them well can be wrong elsewhere (another joint range, another temperature). The envelope records, from the
training data alone:

- per joint, the exercised intervals of its value [deg, mm], split where the training poses leave a gap wider
  than :data:`GAP_DEG` / :data:`GAP_MM` (a joint measured at −300…−180° and at 0…40° has two intervals);
- the ranges of the context the data carry: temperature [°C], payload [kg], time since the collection's start [s];
- the TCP's volume: the box of the TCP positions in the world frame [mm];
- the orientation spread: the largest angle of the tool's z axis from its mean direction [deg].

:meth:`Envelope.outside` says, for each pose (and its context), which quantity lies outside and by how much
(deg, mm, °C, kg, s): the distance to the nearest exercised interval. Inside every interval, nothing.
Written into PARAMS.json as ``envelope`` by calibration and diagnosis; read by ``predict`` and ``compensate``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .measurements import Dataset
from .model import Context, FlexibleModel
from .robot import Robot
from .spans import GAP_DEG, GAP_MM, intervals
from .transforms import Array

TOL = {"deg": 0.05, "mm": 0.5, "°C": 0.05, "kg": 0.05, "s": 1.0}
"""How far beyond an interval still counts as inside (encoder and sensor resolution, file rounding)."""


def distance(x: float, ivs: list[list[float]]) -> float:
    """How far ``x`` lies from the nearest of the intervals (0 inside one)."""
    return min((max(lo - x, x - hi, 0.0) for lo, hi in ivs), default=float("inf"))


@dataclass
class Envelope:
    """What the training data cover (display units: deg, mm, °C, kg, s)."""

    poses: int
    joints: dict[str, dict] = field(default_factory=dict)
    """Per joint: ``unit`` (deg / mm) and ``intervals`` [[low, high], …]."""
    context: dict[str, list[float]] = field(default_factory=dict)
    """``temp_c`` / ``payload_kg`` / ``time_s``: [low, high], where the training data carry the column."""
    tcp_box_mm: list[list[float]] | None = None
    """[[x, y, z] low, [x, y, z] high] of the TCP in the world frame [mm]."""
    tool_axis: list[float] | None = None
    """The mean direction of the tool's z axis in the world frame (unit vector)."""
    tool_axis_spread_deg: float | None = None
    """The largest angle of the tool's z axis from ``tool_axis`` over the training poses."""

    def to_json(self) -> dict:
        return {"poses": self.poses, "joints": self.joints, "context": self.context, "tcp_box_mm": self.tcp_box_mm,
                "tool_axis": self.tool_axis, "tool_axis_spread_deg": self.tool_axis_spread_deg,
                "gap": {"deg": GAP_DEG, "mm": GAP_MM}}

    @classmethod
    def from_json(cls, doc: dict) -> Envelope:
        return cls(int(doc.get("poses", 0)), dict(doc.get("joints", {})), dict(doc.get("context", {})),
                   doc.get("tcp_box_mm"), doc.get("tool_axis"), doc.get("tool_axis_spread_deg"))

    def outside(self, robot: Robot, q: Array, ctx: Context | None = None,
                tcp_mm: Array | None = None, tool_z: Array | None = None,
                context: tuple[str, ...] = ("temp_c", "payload_kg")) -> list[list[tuple[str, float, str]]]:
        """Per pose, what lies outside the envelope: (quantity, by how much, unit) — a joint name, ``temp_c``,
        ``payload_kg``, ``time_s``, ``tcp_volume`` (mm beyond the box) or ``tool_axis`` (deg beyond the spread).
        ``q`` (N, dof) [rad, m]; ``tcp_mm`` (N, 3) world TCP positions [mm] and ``tool_z`` (N, 3) the tool's z
        axes, when at hand. ``context``: the context columns judged — the temperature and the payload change any
        robot; the time since a collection's start only what reads it (a tracker drift): a program run on
        another day is not outside for its clock."""
        qf = robot.to_file(np.atleast_2d(q))
        out: list[list[tuple[str, float, str]]] = [[] for _ in range(len(qf))]
        for k, j in enumerate(robot.joints):
            rec = self.joints.get(j.name)
            if rec is None:
                continue
            for i, x in enumerate(qf[:, k]):
                d = distance(float(x), rec["intervals"])
                if d > TOL[rec["unit"]]:
                    out[i].append((j.name, d, rec["unit"]))
        ctx = ctx or Context()
        for name, unit in (("temp_c", "°C"), ("payload_kg", "kg"), ("time_s", "s")):
            rng, vals = self.context.get(name) if name in context else None, getattr(ctx, name)
            if rng is None or vals is None:
                continue
            for i, x in enumerate(np.asarray(vals, dtype=float)):
                d = distance(float(x), [rng]) if np.isfinite(x) else 0.0
                if d > TOL[unit]:
                    out[i].append((name, d, unit))
        if tcp_mm is not None and self.tcp_box_mm is not None:
            lo, hi = np.asarray(self.tcp_box_mm[0]), np.asarray(self.tcp_box_mm[1])
            d_box = np.linalg.norm(np.maximum(np.maximum(lo - tcp_mm, tcp_mm - hi), 0.0), axis=1)
            for i in np.flatnonzero(d_box > TOL["mm"]).tolist():
                out[i].append(("tcp_volume", float(d_box[i]), "mm"))
        if tool_z is not None and self.tool_axis is not None and self.tool_axis_spread_deg is not None:
            ang = np.degrees(np.arccos(np.clip(tool_z @ np.asarray(self.tool_axis), -1.0, 1.0)))
            for i in np.flatnonzero(ang - self.tool_axis_spread_deg > TOL["deg"]).tolist():
                out[i].append(("tool_axis", float(ang[i] - self.tool_axis_spread_deg), "deg"))
        return out


def check_envelope(doc: object, source: str) -> None:
    """A PARAMS.json ``envelope`` as :meth:`Envelope.to_json` writes it, or a :class:`ParamsFileError` naming the
    key that is not (a hand-edited file must not reach ``predict`` as a traceback)."""
    from .errors import ParamsFileError

    def number(x: object) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(float(x))

    def pair(x: object) -> bool:
        return isinstance(x, list) and len(x) == 2 and all(number(v) for v in x) and x[0] <= x[1]

    def bad(key: str, need: str) -> ParamsFileError:
        return ParamsFileError(f"{source}: envelope.{key} is not as the cockpit writes it ({need})")

    if not isinstance(doc, dict):
        raise ParamsFileError(f"{source}: envelope must be an object (joints, context, tcp_box_mm, …)")
    for name, rec in (doc.get("joints") or {}).items():
        if not (isinstance(rec, dict) and rec.get("unit") in TOL and isinstance(rec.get("intervals"), list)
                and all(pair(iv) for iv in rec["intervals"])):
            raise bad(f"joints.{name}", "a unit, deg or mm, and intervals [[low, high], …]")
    for name, rng in (doc.get("context") or {}).items():
        if name not in ("temp_c", "payload_kg", "time_s") or not pair(rng):
            raise bad(f"context.{name}", "[low, high] of temp_c, payload_kg or time_s")
    box = doc.get("tcp_box_mm")
    if box is not None and not (isinstance(box, list) and len(box) == 2
                                and all(isinstance(c, list) and len(c) == 3 and all(number(v) for v in c) for c in box)):
        raise bad("tcp_box_mm", "[[x, y, z] low, [x, y, z] high]")
    axis = doc.get("tool_axis")
    if axis is not None and not (isinstance(axis, list) and len(axis) == 3 and all(number(v) for v in axis)):
        raise bad("tool_axis", "[x, y, z]")
    spread = doc.get("tool_axis_spread_deg")
    if spread is not None and not number(spread):
        raise bad("tool_axis_spread_deg", "a number")


def tcp_pose_world(robot: Robot, q: Array, ctx: Context | None = None) -> tuple[Array, Array]:
    """World TCP positions [mm] (N, 3) and tool z axes (N, 3) of the nominal robot: the envelope's volume and
    orientation are those of the commanded poses, whatever the calibration adds."""
    pred = FlexibleModel(robot, []).predict(np.atleast_2d(q), ctx, frame="world")
    return pred.points[:, -1] * 1e3, pred.R_tcp[:, :, 2]


def envelope_of(robot: Robot, data: Dataset) -> Envelope:
    """The envelope of the poses (and context) of ``data``."""
    env = Envelope(data.n_poses)
    if data.n_poses == 0:
        return env
    qf = robot.to_file(data.q)
    for k, j in enumerate(robot.joints):
        unit = "mm" if j.kind == "prismatic" else "deg"
        env.joints[j.name] = {"unit": unit, "intervals": intervals(qf[:, k], GAP_MM if unit == "mm" else GAP_DEG)}
    for name in ("temp_c", "payload_kg", "time_s"):
        vals = getattr(data, name)
        if vals is not None and np.isfinite(vals).any():
            v = np.asarray(vals, dtype=float)[np.isfinite(vals)]
            env.context[name] = [float(v.min()), float(v.max())]
    tcp, z = tcp_pose_world(robot, data.q, data.context())
    env.tcp_box_mm = [tcp.min(axis=0).tolist(), tcp.max(axis=0).tolist()]
    mean = z.mean(axis=0)
    mean = mean / max(float(np.linalg.norm(mean)), 1e-12)
    env.tool_axis = mean.tolist()
    env.tool_axis_spread_deg = float(np.degrees(np.arccos(np.clip(z @ mean, -1.0, 1.0))).max())
    return env


def outside_columns(found: list[tuple[str, float, str]]) -> tuple[str, str]:
    """The ``outside`` and ``outside_by`` cells of one pose: names and distances joined by ``;`` (empty inside)."""
    return ";".join(n for n, _, _ in found), ";".join(f"{d:.3f} {u}" for _, d, u in found)
