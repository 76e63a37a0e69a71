"""The demo cell: a hidden "real" robot with seed-like effects and tracker noise (``--cell simulated[:SEED]``)."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from kinematics.errors import CockpitError
from kinematics.poses import move_time
from kinematics.robot import Robot
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

from . import Reading


class SimulatedCell:
    """A hidden "real" robot with seed-like effects and tracker noise, one collection clock."""

    description = "simulated cell with a laser tracker"

    def __init__(self, robot: Robot, seed: int = 7, effects: str = "seed"):
        self.robot = robot
        self.rng = np.random.default_rng(seed)
        self.truth = draw_truth(robot, effects_for(robot, effects), self.rng)
        self.opts = SimOptions(noise="tracker")
        self.clock = 0.0
        self.q_last: np.ndarray | None = None
        self.lock = threading.Lock()

    def measure(self, q: np.ndarray, pose_id: str = "", should_stop: Callable[[], bool] | None = None
                ) -> list[Reading]:
        with self.lock:
            sim = simulate(self.robot, q[None], self.truth, self.rng, self.opts, t0=self.clock, q_before=self.q_last)
            # the clock runs on as in one collection: move, settle, a reading's time for every target (seen or not)
            self.clock += float(move_time(self.robot, q if self.q_last is None else self.q_last, q)) + \
                self.opts.settle_s + len(self.robot.targets) * self.opts.read_s
            self.q_last = q.copy()
            d = sim.data
            temp = float(d.temp_c[0]) if d.temp_c is not None and d.n_poses else 20.0
            return [(d.target_names[d.obs_target[k]], d.xyz[k], float(sim.time_obs[k]), temp) for k in range(d.n_obs)]


def make(robot: Robot, config: str | None = None) -> SimulatedCell:
    """The entry point ``simulated``: ``config`` is the hidden robot's seed (default 7)."""
    if config is None or not config.strip():
        return SimulatedCell(robot)
    try:
        seed = int(config)
    except ValueError:
        seed = -1
    if seed < 0:
        raise CockpitError(f"--cell simulated:{config}: the simulated cell's config is its seed, a whole number ≥ 0")
    return SimulatedCell(robot, seed)
