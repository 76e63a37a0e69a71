"""Shared fixtures: robots are loaded once; shared simulated cells are built once per session (a test that edits
one copies it first: the arrays are not frozen, since read-only arrays make numba compile its kernels again);
real data is read from ../shared/data when it is there."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from kinematics.robot import load_robot
from kinematics.threads import limit_blas_threads

limit_blas_threads()  # one BLAS thread, as in the product (kinematics/threads.py)

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def pytest_xdist_auto_num_workers(config) -> int:
    """Workers for ``-n auto`` (pyproject's addopts): the whole suite (or a folder of it) runs on one pytest-xdist
    worker per CPU, at most 4; a run of named files or tests stays in this process (no workers to start, ``-x`` and
    ``--pdb`` as usual). ``-n N`` or $PYTEST_XDIST_AUTO_NUM_WORKERS choose for themselves."""
    if "PYTEST_XDIST_AUTO_NUM_WORKERS" in os.environ:
        return int(os.environ["PYTEST_XDIST_AUTO_NUM_WORKERS"])
    named = [a for a in config.args if "::" in a or not Path(a.split("::")[0]).is_dir()]
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return 0 if named or cpus < 2 else min(cpus, 4)


def pytest_configure(config) -> None:
    """Before the xdist workers start (in the controller, once): compile every numba kernel into the on-disk cache
    (:func:`kinematics.warmup.compile_kernels`), so that the workers and the servers they start load the kernels
    instead of each compiling the same ones at the same time on a fresh clone."""
    n = getattr(config.option, "numprocesses", None)
    if hasattr(config, "workerinput") or not n:
        return
    from kinematics.warmup import compile_kernels
    compile_kernels(parallel=False)


@pytest.fixture(scope="session")
def kr360():
    return load_robot("kr360-rail")


@pytest.fixture(scope="session")
def ur10():
    return load_robot("ur10-tmac")


@pytest.fixture(scope="session")
def tiago():
    return load_robot("tiago-hand")


VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])
"""The default robot's working volume in the tests [m] (world x0 y0 z0 x1 y1 z1)."""


@pytest.fixture(scope="session")
def kr360_rigid_cell(kr360):
    """(truth model, data): the default robot with rigid errors, 80 random poses, σ = 15 µm, no dropout."""
    from kinematics.poses import random_pose_set
    from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate
    rng = np.random.default_rng(21)
    ps = random_pose_set(kr360, VOLUME, 80, np.radians(30), rng)
    truth = draw_truth(kr360, effects_for(kr360, "rigid"), rng)
    return truth, simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6, dropout=0.0)).data


def data_file(rel: str) -> Path:
    path = DATA / rel
    if not path.is_file():
        pytest.skip(f"real data {path} is not present")
    return path
