"""The angles a joint was exercised over: its values split into intervals at the gaps, and how long they are.

The envelope records these intervals (:mod:`kinematics.envelope`); the effects ask how much of a turn the training
data exercised before a periodic term is fitted (:meth:`kinematics.effects.base.Effect.unidentified`): a joint
measured at −186…−122° and once at −90° moved over 64°, not the 96° between its extremes.
"""

from __future__ import annotations

import numpy as np

from .transforms import Array

GAP_DEG = 10.0
"""A revolute joint's training values split into two intervals where no pose lies within this many degrees."""
GAP_MM = 100.0
"""The same for a prismatic joint (the rail) [mm]."""


def intervals(values: Array, gap: float) -> list[list[float]]:
    """Sorted values split into [low, high] intervals wherever consecutive values lie more than ``gap`` apart."""
    v = np.sort(np.asarray(values, dtype=float))
    if len(v) == 0:
        return []
    cut = np.flatnonzero(np.diff(v) > gap)
    starts, ends = np.r_[0, cut + 1], np.r_[cut, len(v) - 1]
    return [[float(v[a]), float(v[b])] for a, b in zip(starts, ends, strict=True)]


def exercised(values: Array, gap: float) -> float:
    """The total length of the :func:`intervals` of ``values`` (the span between the extremes less the gaps)."""
    return float(sum(hi - lo for lo, hi in intervals(values, gap)))
