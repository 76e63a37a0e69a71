"""Pose sets that cover the work (issue 21): poses whose envelope covers the joints and the volume a program uses,
chosen for the prediction variance at the program's own poses.

A program is a file of targets (``pose, x, y, z`` + orientation, world frame, as ``compensate`` reads them) or of
joint rows (``pose`` + every joint). Its configurations — the joint rows, or the nominal IK of its targets —
give the volume (the box of its TCP positions, widened by :data:`MARGIN_M`), the rail range and the orientation
spread a calibration must cover. The program's own configurations that the tracker sees are taken first (spread
over the program, at most ``count``); the rest are drawn from a pool of measurable poses there (targets facing
the tracker, away from singularities: :func:`kinematics.poses.random_pose_set`) by greedy I-optimal design with
the program's TCP rows as the weight (:func:`kinematics.poses.i_optimal`: the integrated prediction variance at
the program's poses, not the pool's); all ordered for travel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .compensate import nominal_ik
from .envelope import Envelope, envelope_of, tcp_pose_world
from .identifiability import analyse
from .measurements import Targets, dataset_from_arrays
from .model import FlexibleModel
from .poses import PoseSet, collection_time, i_optimal, identification_rows, order_for_travel, random_pose_set
from .robot import Robot
from .simulate import visible
from .spec import parse_spec
from .transforms import Array

MARGIN_M = 0.1
"""How far the pool's volume reaches beyond the program's TCP box [m] on every side."""
POOL_FACTOR = 5
COVER_MIN, COVER_MAX = 6, 60
"""The bounds of :func:`cover_count`."""


@dataclass
class Program:
    """A program's configurations [rad, m] and what they span."""

    q: Array
    envelope: Envelope


def program_configurations(robot: Robot, targets: Targets | None, q: Array | None) -> Program:
    """The program's configurations: its joint rows, or the nominal IK of its world-frame targets (a target the
    nominal robot cannot reach is left out; none reached is an error naming how many)."""
    if q is None:
        assert targets is not None
        hold = [j.name for j in robot.joints if j.kind == "prismatic"]
        seed = np.zeros((len(targets.pose_ids), robot.dof)) if targets.q_seed is None else targets.q_seed
        ik = nominal_ik(robot, targets.T_tcp, seed, hold if targets.q_seed is not None else None)
        ok = ik.converged & ik.within_limits
        if not ok.any():
            raise ValueError(f"none of the program's {len(ok)} targets is within the nominal robot's reach "
                             "(targets in the world frame, mm and deg)")
        q = ik.q[ok]
    data = dataset_from_arrays(robot, [str(i) for i in range(len(q))], q, np.arange(len(q)),
                               np.zeros(len(q), dtype=int), np.zeros((len(q), 3)))
    return Program(np.asarray(q, dtype=float), envelope_of(robot, data))


def _tcp_rows(model: FlexibleModel, q: Array) -> Array:
    """The program's TCP Jacobian rows (N, 3, P): where the prediction variance is weighed."""
    J = model.predict(q, frame="tracker", jacobian=True).J
    assert J is not None
    return J[:, -1]


def cover_pose_set(robot: Robot, program: Program, count: int, rng: np.random.Generator, spec: str = "seed",
                   orientation: float | None = None) -> PoseSet:
    """``count`` measurable poses covering the program (see the module docstring)."""
    env = program.envelope
    assert env.tcp_box_mm is not None
    lo, hi = np.asarray(env.tcp_box_mm[0]) / 1e3 - MARGIN_M, np.asarray(env.tcp_box_mm[1]) / 1e3 + MARGIN_M
    rail = None
    if robot.joints[0].kind == "prismatic":
        ivs = env.joints[robot.joints[0].name]["intervals"]
        j = robot.joints[0]
        rail = (max(ivs[0][0] / 1e3 - MARGIN_M, j.lower), min(ivs[-1][1] / 1e3 + MARGIN_M, j.upper))
    spread = np.radians(min(max(env.tool_axis_spread_deg or 0.0, 15.0), 60.0)) if orientation is None else orientation
    pool = random_pose_set(robot, np.concatenate([lo, hi]), POOL_FACTOR * count, spread, rng, rail)
    nominal = FlexibleModel(robot, [])
    pred = nominal.predict(program.q, frame="world")
    R_wf = pred.R_tcp @ robot.T_flange_tcp[:3, :3].T
    vis = visible(robot, pred.points[:, :-1], R_wf, robot.T_world_tracker[:3, 3])
    own = np.flatnonzero(vis.sum(axis=1) >= min(2, len(robot.targets)))
    # the program's own configurations the tracker sees are measured first (where it runs: its joints' values
    # exactly); the rest chosen from the pool for the prediction variance at the program's poses
    own = own[np.round(np.linspace(0, len(own) - 1, min(len(own), count))).astype(int)] if len(own) else own
    q, v = program.q[own], vis[own]
    if count > len(own):
        model = FlexibleModel(robot, parse_spec(robot, spec))
        rows = identification_rows(model, pool.q, pool.visible)
        ident = analyse(rows.reshape(-1, rows.shape[-1]), model.registry.names)
        weight = _tcp_rows(model, program.q)[:, :, ident.keep]
        idx, _ = i_optimal(rows[:, :, ident.keep], count - len(own), weight)
        q, v = np.vstack([q, pool.q[idx]]), np.vstack([v, pool.visible[idx]])
    order = order_for_travel(robot, q)
    q, v = q[order], v[order]
    return PoseSet(q, v, collection_time(robot, q, v.sum(axis=1)), method="cover")


def outside_share(envelope: Envelope, robot: Robot, q: Array) -> float:
    """The share of configurations ``q`` outside ``envelope`` (joints, TCP volume, tool axis)."""
    found = envelope.outside(robot, q, None, *tcp_pose_world(robot, q), context=())
    return float(np.mean([bool(o) for o in found])) if len(found) else 0.0


def cover_count(model: FlexibleModel) -> int:
    """How many poses to measure where a program leaves a calibration's envelope (the page's "measure N more
    poses there"): three readings per parameter of the calibration's model, so that the new poses alone would
    determine it there — ⌈P / t⌉ poses of ``t`` targets (3 coordinates each) for ``P`` parameters — within
    [:data:`COVER_MIN`, :data:`COVER_MAX`]."""
    per_pose = max(len(model.robot.targets), 1)
    return int(min(max(-(-len(model.registry.names) // per_pose), COVER_MIN), COVER_MAX))
