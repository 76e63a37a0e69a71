"""What a diagnosis is asked to do (:class:`DiagnoseOptions`), its limits and the errors it raises."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

AT_FLOOR = 1.15
"""Held-out RMS within this factor of the noise floor counts as at the floor."""


Progress = Callable[[float, str], None]


class NoNoiseFloor(ValueError):
    """The data cannot give the noise floor (fewer than two independently measured targets per pose) and no
    noise sigma was given."""


NOISE_MM_MAX = 10.0
"""Largest σ per axis a user may give [mm] (``--noise-mm``, ``noise_mm``): the fits refuse a training RMS above
10 mm as absurd."""


@dataclass
class DiagnoseOptions:
    noise_mm: float | None = None
    """σ per axis [mm] when the data cannot give the floor (fewer than two independent targets)."""
    max_steps: int = 6
    refit_top: int = 4
    alpha: float = 1e-3
    """Family-wise false-alarm rate of one step (Bonferroni over the candidates)."""
    min_gain: float = 0.01
    """A kept effect must lower the cross-validated RMS over the training poses by at least this fraction."""
    harmonic_orders: tuple[int, int] = (2, 60)
    map_knots: tuple[int, ...] = (5, 9, 17)
    anomaly_knots: tuple[int, ...] = (11, 21, 41)
    folds: int = 5
    """k of the k-fold cross-validation over training poses that chooses effects and prior weights."""
    cv_seed: int = 0
    data_sized: bool = True
    """Also propose effects sized from the training data (fine transmission tables over the exercised range,
    one joint or every joint at once)."""
    engine: Any = None
    """An executor (:mod:`kinematics.engine`) the candidate refits of a step run on (None: in this process)."""
    threads: int = 1
    """Threads this process computes on: the compiled chain kernel splits the observed rows' Jacobian over them
    (:func:`kinematics.tape.parallel_kernels`) and the score test's large products run on as many BLAS threads
    (:func:`kinematics.threads.blas_threads`). The same results on any number (each pose alone; the products
    to rounding). 1 in the server's job processes (several jobs share the cores); the ``cockpit diagnose``
    command: the CPUs it may run on."""
    holdout_tracker: str = "same"
    """``refit``: the held-out poses were measured from another tracker station (another day): every held-out
    figure is taken after fitting only the tracker frame again on them (the robot's parameters kept)."""
