"""Compile every numba kernel once, before the processes that need them start.

numba caches compiled machine code on disk (``__pycache__`` beside :mod:`kinematics.tape_kernel`, or
``NUMBA_CACHE_DIR``), so a later process loads a kernel instead of compiling it. Several processes that start
together on a fresh install (test workers, the server and its job processes) would otherwise each compile the same
kernels at the same moment. The Docker build and the test session run :func:`compile_kernels` first.
"""

from __future__ import annotations

import time

import numpy as np

from .transforms import make_T


def _ik_targets(model, q: np.ndarray) -> np.ndarray:
    pred = model.predict(q, frame="world")
    return make_T(pred.R_tcp, pred.points[:, -1])


def _gram_kernel() -> None:
    """The Gram matrices per fold of a mostly-zero Jacobian (:mod:`kinematics.gram_kernel`), on a matrix large
    enough to take it."""
    from .crossval import fold_grams

    J = np.zeros((700, 150))
    J[:, 0] = 1.0
    J[np.arange(700), 1 + np.arange(700) % 149] = 1.0
    fold_grams(J, np.ones(700), np.arange(700) % 2, 2)


def compile_kernels(parallel: bool = True) -> float:
    """Runs every compiled path on a few poses: the chain with its Jacobians (all points, the observed rows, the
    joint Jacobian), the gravity load, the closed-form IK, the tape of new poses from the chain's recipe, the frozen
    tape and its Newton (plain and first-order),
    the numerical IK of an arm without a closed form, the Gram matrices of a mostly-zero Jacobian, the observed
    rows split over threads (the diagnosis'), and
    (``parallel``) the other pose-parallel variants. Returns the
    seconds spent (0 without numba)."""
    from .compensate import compensated_ik
    from .model import FlexibleModel
    from .robot import load_robot
    from .tape import numba_enabled, parallel_kernels

    if not numba_enabled():
        return 0.0
    t0 = time.perf_counter()
    kr = load_robot("kr360-rail")
    model = FlexibleModel(kr, "seed")  # compliance: the gravity load
    rng = np.random.default_rng(0)
    q = kr.lower + (kr.upper - kr.lower) * (0.4 + 0.2 * rng.random((160, kr.dof)))
    model.predict(q[:2], jacobian=True, joint_jacobian=True)
    model.observed(q[:2], None, np.array([0, 1]), np.array([0, 0]))
    T = _ik_targets(model, q)
    compensated_ik(model, T[:1], q[:1], ["e1"])  # few poses: the first-order frozen tape
    compensated_ik(model, T[:40], q[:40], ["e1"])  # the plain frozen tape
    _gram_kernel()
    with parallel_kernels(2):  # the observed rows split over threads: what `cockpit diagnose` runs by default
        model.observed(q, None, np.arange(len(q)), np.zeros(len(q), dtype=int))
        if parallel:
            compensated_ik(model, T, q, ["e1"])
    ur = load_robot("ur10-tmac")
    um = FlexibleModel(ur, "rigid")
    qu = ur.lower * 0.2 + ur.upper * 0.3
    compensated_ik(um, _ik_targets(um, qu[None]), qu[None])
    return time.perf_counter() - t0
