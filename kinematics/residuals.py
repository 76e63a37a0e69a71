"""Residuals of a model against measurements, and their Jacobian: what the solver, the identifiability
analysis and the diagnosis consume.

``r = p_model(q, θ) − p_measured`` [m] for every observation, stacked as (K·3,) in x, y, z order per
observation; ``J = ∂r/∂θ_active`` (K·3, P).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .measurements import Dataset
from .model import FlexibleModel
from .transforms import Array


class Residuals(NamedTuple):
    r: Array
    """(K·3,) residuals [m]."""
    J: Array | None
    """(K·3, P) Jacobian with respect to the active parameters [m per SI unit], or None."""


def residuals(model: FlexibleModel, data: Dataset, values: Array | None = None, jacobian: bool = True) -> Residuals:
    """Model minus measurement for every observation of ``data`` (tracker frame)."""
    if not jacobian:
        pred = model.predict(data.q, data.context(), frame="tracker", values=values)
        return Residuals((pred.points[data.obs_pose, data.obs_target] - data.xyz).reshape(-1), None)
    rows = model.observed(data.q, data.context(), data.obs_pose, data.obs_target, values=values)
    return Residuals((rows.points[data.obs_pose, data.obs_target] - data.xyz).reshape(-1), rows.J)


def rms_3d(r: Array) -> float:
    """Root mean square of the 3D error [m] of stacked residuals (K·3,)."""
    e = np.asarray(r).reshape(-1, 3)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
