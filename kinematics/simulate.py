"""A simulated cell: a hidden "real" robot (model + effects of realistic random size) measured by a tracker.

The hidden robot is a :class:`FlexibleModel` with the chosen effects and random parameter values drawn with
the magnitudes below (scaled to the robot by its reach and gravity load). The tracker adds noise (isotropic σ,
or the laser-tracker model σ = 15 µm + 6 µm/m of range), cannot see targets more than the acceptance angle
off their nest axis, drops a few readings at random and may produce gross outliers. A collection clock runs
from pose to pose (moves at half the joint speed limits, settling, one reading per target), with a slowly
rising shop temperature.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .effects import T_world_tracker, World
from .effects.backlash import approach
from .gravity import gravity_wrench, nominal_chain
from .measurements import Dataset, dataset_from_arrays
from .model import FlexibleModel
from .robot import Robot
from .spec import EffectInstance, parse_spec
from .transforms import Array

TRACKER_SIGMA0 = 15e-6
"""Tracker noise at zero range [m]."""
TRACKER_SIGMA_PER_M = 6e-6
"""Tracker noise growth per metre of range [m/m]."""
MOTOR_TAU_S = 1200.0
"""Time constant of the simulated motors' warm-up [s]."""


@dataclass
class SimOptions:
    """How the simulated collection behaves."""

    noise: float | str = "tracker"
    """Isotropic σ [m], or ``"tracker"`` for σ = 15 µm + 6 µm/m."""
    dropout: float = 0.02
    """Probability that a visible target is not read."""
    outliers: float = 0.0
    """Fraction of readings with a gross error (mis-seated SMR), 0.3–2 mm."""
    temp_start_c: float = 20.5
    temp_rise_c: float = 1.0
    """Temperature rise over three hours of collection [°C]."""
    settle_s: float = 5.0
    read_s: float = 8.0
    magnitude: float = 1.0
    """Scale of every random effect size."""
    given: dict[str, float] = field(default_factory=dict)
    """Parameter values in display units that override the random draw (``name → value``)."""
    repeatability_deg: float = 0.0
    motor_rise_c: float = 0.0
    """How far each axis' motor side warms above the air over the collection [K]: a first-order rise with time
    constant :data:`MOTOR_TAU_S`, each axis 0.5–1.5× it (the data's ``temp_<joint>_c``); 0: no motor temperatures."""
    """The robot's repeatability: at each visit every joint lands off its command by N(0, σ) [deg; mm for a
    prismatic joint] (the file records the command)."""


def typical_wrench(robot: Robot, rng: np.random.Generator, n: int = 400) -> Array:
    """RMS gravity wrench per link (dof, 6) over random poses: scales compliance magnitudes."""
    q = rng.uniform(robot.lower, robot.upper, size=(n, robot.dof))
    w = gravity_wrench(robot, nominal_chain(robot, q), robot.payload_mass, robot.payload_com)
    return np.sqrt(np.mean(w.F**2, axis=0))


def draw_truth(robot: Robot, effects: list[EffectInstance], rng: np.random.Generator,
               magnitude: float = 1.0) -> FlexibleModel:
    """A hidden robot: ``effects`` with random values of realistic size [SI] (each effect's ``draw``)."""
    truth = FlexibleModel(robot, effects)
    reg = truth.registry
    wr = typical_wrench(robot, rng) if any(e.kind.needs_wrench for e in effects) else None
    world = World(robot, magnitude, wr)
    for e in truth.effects:
        idx = truth.indices(e)
        for i in idx:
            reg.values[i] = e.kind.draw(world, e, truth.decls[i], rng)
        vals = reg.values[idx]
        e.kind.finish_truth(world, e, vals)
        reg.values[idx] = vals
    return truth


def random_poses(robot: Robot, n: int, rng: np.random.Generator, T_world_tracker: Array | None = None,
                 min_visible: int = 2, max_batches: int = 200) -> Array:
    """``n`` random joint configurations (n, dof) [SI] inside the limits with the TCP above the floor and at
    least ``min_visible`` targets facing the tracker."""
    T_wt = robot.T_world_tracker if T_world_tracker is None else T_world_tracker
    out: list[Array] = []
    model = FlexibleModel(robot, [])
    got = 0
    for _ in range(max_batches):
        q = rng.uniform(robot.lower, robot.upper, size=(4000, robot.dof))
        pred = model.predict(q, frame="world")
        ok = pred.points[:, -1, 2] > 0.2 + robot.T_world_base[2, 3] * 0
        vis = visible(robot, pred.points[:, :-1], pred.R_tcp @ robot.T_flange_tcp[:3, :3].T, T_wt[:3, 3])
        ok &= vis.sum(axis=1) >= min(min_visible, len(robot.targets))
        out.append(q[ok])
        got += int(ok.sum())
        if got >= n:
            break
    q_all = np.concatenate(out)
    if len(q_all) < n:
        raise ValueError(f"only {len(q_all)} of {n} random poses of {robot.name} show targets to the tracker")
    return q_all[:n]


def visible(robot: Robot, p_world: Array, R_world_flange: Array, p_tracker: Array) -> np.ndarray:
    """(N, M) whether each target faces the tracker within its acceptance angle."""
    axes = np.stack([t.axis for t in robot.targets])  # (M, 3)
    a_world = np.einsum("nij,mj->nmi", R_world_flange, axes)
    to_tracker = p_tracker[None, None, :] - p_world
    to_tracker /= np.linalg.norm(to_tracker, axis=-1, keepdims=True)
    return np.einsum("nmi,nmi->nm", a_world, to_tracker) >= np.cos(robot.smr_acceptance) - 1e-12


@dataclass
class Simulation:
    """A simulated collection and what made it."""

    data: Dataset
    truth: FlexibleModel
    outliers: list[tuple[str, str]]
    """(pose id, target) of readings given a gross error."""
    time_obs: Array
    """(K,) time of each reading [s]."""


def simulate(robot: Robot, q: Array, truth: FlexibleModel, rng: np.random.Generator, opts: SimOptions,
             pose_ids: list[str] | None = None, t0: float = 0.0, q_before: Array | None = None) -> Simulation:
    """Measure poses ``q`` (N, dof) [SI], in that order, on the hidden robot ``truth``.

    ``t0`` [s] and ``q_before`` (the robot's configuration before the first pose) continue an earlier
    collection, so a cell can be measured pose by pose on one clock; ``q_before`` also gives the first pose's
    direction of approach (a backlash's side; without it that direction is unknown, for the truth as for the
    model: :func:`~kinematics.effects.backlash.approach`)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n = len(q)
    ids = pose_ids or [str(i + 1) for i in range(n)]
    # Collection clock: move at half the speed limits, settle, then read each target.
    vmax = np.array([j.velocity for j in robot.joints]) * 0.5
    dq = np.abs(np.diff(np.vstack([q[:1] if q_before is None else np.atleast_2d(q_before), q]), axis=0))
    move = np.max(dq / vmax, axis=1) + 2.0
    n_t = len(robot.targets)
    pose_start = t0 + np.cumsum(move + opts.settle_s + n_t * opts.read_s) - (n_t * opts.read_s)
    # shop temperature: a slow rise plus the air conditioning's cycle (±0.4 °C, about 50 min)
    temp = (opts.temp_start_c + opts.temp_rise_c * pose_start / (3 * 3600.0)
            + 0.4 * np.sin(2 * np.pi * pose_start / 3000.0 + 0.7))
    from .model import Context
    direction = approach(q, q_before=None if q_before is None else np.ravel(q_before))
    motor = None
    if opts.motor_rise_c > 0:
        rise = opts.motor_rise_c * rng.uniform(0.5, 1.5, robot.dof)
        motor = temp[:, None] + rise[None] * (1.0 - np.exp(-pose_start / MOTOR_TAU_S))[:, None]
    q_true = q
    if opts.repeatability_deg > 0:
        rev = np.array([j.kind == "revolute" for j in robot.joints])
        q_true = q + rng.normal(size=q.shape) * np.where(rev, np.radians(opts.repeatability_deg),
                                                          opts.repeatability_deg * 1e-3)
    # Visibility from the hidden robot's pose and the true tracker position.
    truth_world = truth.predict(q_true, Context(time_s=pose_start, temp_c=temp, direction=direction,
                                                temp_joint_c=motor), frame="world")
    T_wt = T_world_tracker(truth)
    R_wf = truth_world.R_tcp @ robot.T_flange_tcp[:3, :3].T
    vis = visible(robot, truth_world.points[:, :-1], R_wf, T_wt[:3, 3])
    vis &= rng.random(vis.shape) >= opts.dropout
    pose_idx, targ_idx = np.nonzero(vis)
    order_in_pose = np.cumsum(vis, axis=1)[pose_idx, targ_idx] - 1
    t_obs = pose_start[pose_idx] + order_in_pose * opts.read_s
    # Each reading at its own time (tracker drift acts per reading).
    meas = truth.predict(q_true[pose_idx], Context(time_s=t_obs, temp_c=temp[pose_idx], direction=direction[pose_idx],
                                                   temp_joint_c=None if motor is None else motor[pose_idx]),
                         frame="tracker")
    xyz = meas.points[np.arange(len(pose_idx)), targ_idx]
    rng_dist = np.linalg.norm(truth_world.points[pose_idx, targ_idx] - T_wt[:3, 3], axis=1)
    sigma = (TRACKER_SIGMA0 + TRACKER_SIGMA_PER_M * rng_dist) if opts.noise == "tracker" else \
        np.full(len(xyz), float(opts.noise))
    xyz = xyz + rng.normal(size=xyz.shape) * sigma[:, None]
    outl: list[tuple[str, str]] = []
    if opts.outliers > 0 and len(xyz):
        k = rng.random(len(xyz)) < opts.outliers
        dirs = rng.normal(size=(int(k.sum()), 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        xyz[k] += dirs * rng.uniform(0.3e-3, 2e-3, size=(int(k.sum()), 1))
        outl = [(ids[pose_idx[i]], robot.targets[targ_idx[i]].name) for i in np.flatnonzero(k)]
    data = dataset_from_arrays(robot, ids, q, pose_idx, targ_idx, xyz, time_s=pose_start, temp_c=temp,
                               direction=direction, temp_joint_c=motor)
    used = np.unique(pose_idx)
    if len(used) < n:
        data = data.subset(used)
    return Simulation(data, truth, outl, t_obs)


def effects_for(robot: Robot, text: str) -> list[EffectInstance]:
    """The hidden robot's effects: ``none`` (a perfect robot, only the tracker placement), a preset, or a spec;
    the tracker frame and target offsets are always part of a real cell."""
    base = "tracker_frame+smr_offset"
    spec = base if text.strip() == "none" else f"{base}+{text}"
    return parse_spec(robot, spec)


def apply_given(truth: FlexibleModel, given: dict[str, float]) -> None:
    """Override truth values from display units."""
    reg = truth.registry
    for name, v in given.items():
        if name not in reg:
            raise KeyError(f"parameter {name!r} is not in the simulated model (e.g. {reg.names[0]})")
        i = reg.index(name)
        reg.values[i] = v / reg.params[i].scale
