"""Predictions that know their limits: each predicted point with its σ and whether its pose lies outside the
calibration's envelope.

- ``sigma_mm``: the σ per axis [mm] of a predicted point, √(tr(J C Jᵀ)/3 + σ_model²) with J the point's Jacobian
  with respect to the fitted parameters and C their posterior covariance (priors included; PARAMS.json
  ``covariance``): what the parameters' uncertainty leaves at that pose; and σ_model, the model's own error
  (an effect it lacks) as a leave-block-out cross-validation over its training poses measured it, growing with
  the pose's distance outside the envelope (:mod:`kinematics.model_error`; PARAMS.json ``model_error``).
- ``outside`` / ``outside_by``: :meth:`kinematics.envelope.Envelope.outside` of the pose and its context.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .envelope import Envelope, tcp_pose_world
from .model import Context, FlexibleModel
from .transforms import Array


@dataclass
class Limits:
    """Per pose and point: σ [m] (None without a covariance) and per pose what lies outside the envelope."""

    sigma: Array | None
    """(N, M) σ per axis [m] of each point (targets, then the TCP), or None."""
    outside: list[list[tuple[str, float, str]]]
    """Per pose: (quantity, by how much, unit); [] inside (or without an envelope)."""


def point_sigma(model: FlexibleModel, q: Array, ctx: Context | None = None, frame: str = "world") -> Array | None:
    """(N, M) σ per axis [m] of every predicted point from the registry's posterior covariance; None without one
    (a nominal model, or a PARAMS.json written before it carried one)."""
    reg = model.registry
    if reg.covariance is None or not reg.active.any():
        return None
    names, cov = reg.covariance
    active = [reg.params[i].name for i in reg.active_indices.tolist()]
    pos = {n: k for k, n in enumerate(active)}
    cols = [pos.get(n, -1) for n in names]
    if min(cols, default=0) < 0:
        return None  # the covariance is not this model's (parameters fixed or freed since)
    J = model.predict(q, ctx, frame=frame, jacobian=True).J
    assert J is not None
    Jc = J[..., cols]  # (N, M, 3, n)
    var = np.einsum("nmai,ij,nmaj->nm", Jc, cov, Jc, optimize=True) / 3.0
    return np.sqrt(np.maximum(var, 0.0))


def limits(model: FlexibleModel, q: Array, ctx: Context | None, envelope: Envelope | None,
           frame: str = "world") -> Limits:
    """σ of every point and the envelope's verdict on every pose."""
    sigma = point_sigma(model, q, ctx, frame)
    if envelope is None:
        return Limits(sigma, [[] for _ in range(len(q))])
    if model.model_error is not None:
        from .model_error import model_sigma

        s_model = model_sigma(model.model_error, envelope, model, q)
        assert s_model is not None
        base = np.zeros((len(q), 1)) if sigma is None else sigma
        sigma = np.sqrt(base**2 + s_model[:, None] ** 2)
    tcp, z = tcp_pose_world(model.robot, q, ctx)
    judged = ("temp_c", "payload_kg") + (("time_s",) if "time_s" in needed_context(model, "tracker") else ())
    return Limits(sigma, envelope.outside(model.robot, q, ctx, tcp, z, judged))


def needed_context(model: FlexibleModel, frame: str) -> dict[str, str]:
    """Column → the effect that reads it (:attr:`Effect.reads`), for the effects of ``model`` that act in
    ``frame`` (the tracker's own effects, like its drift, not in the world frame)."""
    out: dict[str, str] = {}
    for e in model.effects:
        col = e.kind.reads
        if col is not None and not (e.kind.stage == "tracker" and frame == "world"):
            out.setdefault(col, e.effect)
    return out


def context_for(model: FlexibleModel, frame: str, columns: dict[str, Array], given: dict[str, float | None],
                n: int, source: str) -> Context:
    """The context of ``n`` poses from a file's ``columns`` (``time_s``, ``temp_c``, ``payload_kg``) and the
    values ``given`` once for every pose (a flag such as ``--temp-c``; the file's column wins where both are).
    A column the model reads that neither gives is refused, naming it (a thermal model evaluated at 20 °C
    without a word predicted series C's held-out poses 4× worse than its report)."""
    from .errors import CockpitError

    vals: dict[str, Array | None] = {}
    for col in ("time_s", "temp_c", "payload_kg"):
        if col in columns:
            vals[col] = np.asarray(columns[col], dtype=float)
        elif given.get(col) is not None:
            vals[col] = np.full(n, float(given[col]))  # type: ignore[arg-type]
        else:
            vals[col] = None
    for col, effect in needed_context(model, frame).items():
        if vals[col] is None:
            flag = "--" + col.replace("_", "-")
            raise CockpitError(f"{source}: the model has {effect}, which reads column '{col}', and the file has "
                               f"none: add the column, or give {flag} for every pose")
    return Context(time_s=vals["time_s"], temp_c=vals["temp_c"], payload_kg=vals["payload_kg"])
