"""Models that stay physical: which fitted parameters lie outside what real robots have.

Every effect declares a plausible range per display unit (:attr:`kinematics.effects.base.Effect.plausible`):
geometry a few mm and tenths of a degree, joint offsets a few degrees, harmonics and tables hundredths to tenths
of a degree, compliance ≥ 0 up to what a UR10's joints have, thermal α 0…40 ppm/K. :func:`implausible` lists the
fitted parameters of a model outside their range, each with its value, σ and whether the data determine it
(σ smaller than the range: the fit put it there) or not (σ wider: the value is arbitrary, the fit did not care).
:func:`unidentified` says why training data cannot determine an effect at all (its variable does not vary enough).
"""

from __future__ import annotations

import numpy as np

from .measurements import Dataset
from .model import FlexibleModel
from .robot import Robot
from .spec import EffectInstance


def implausible(model: FlexibleModel, insts: list[EffectInstance] | None = None) -> list[dict]:
    """The active parameters of ``insts`` (default: every effect of ``model``) outside their plausible range:
    ``name``, ``value`` (less nominal) and ``sigma`` in ``unit``, the ``plausible`` [low, high] and ``determined``."""
    reg, robot = model.registry, model.robot
    out = []
    for inst in model.effects if insts is None else insts:
        idx = model.indices(inst)
        decls = inst.kind.declare(robot, inst)
        act = reg.active[idx]
        if not act.any():
            continue
        dev = reg.values[idx] - np.array([reg.params[i].nominal for i in idx])
        if inst.kind.plausible_about_mean:
            dev = dev - dev[act].mean()
        for k, (i, d) in enumerate(zip(idx.tolist(), decls, strict=True)):
            rng = inst.kind.plausible_range(robot, inst, d) if act[k] else None
            if rng is None:
                continue
            v, s = float(dev[k] * d.scale), float(reg.sigma[i] * d.scale)
            if not rng[0] <= v <= rng[1]:
                out.append({"name": reg.params[i].name, "value": v, "unit": d.unit, "plausible": list(rng),
                            "sigma": s if np.isfinite(s) else None,
                            "determined": bool(np.isfinite(s) and s < rng[1] - rng[0])})
    return out


def unidentified(robot: Robot, insts: list[EffectInstance], train: Dataset) -> str | None:
    """Why the training data cannot determine one of ``insts`` (the first reason), or None."""
    for inst in insts:
        why = inst.kind.unidentified(robot, inst, train)
        if why is not None:
            return why
    return None


def describe(found: list[dict], limit: int = 3) -> str:
    """'thermal_expansion.q2.alpha = 698737 ppm/K (plausible 0…40), …' of the first few."""
    txt = [f"{f['name']} = {f['value']:.4g} {f['unit']} (plausible {f['plausible'][0]:g}…{f['plausible'][1]:g}"
           + ("" if f["determined"] else "; the data do not determine it") + ")" for f in found[:limit]]
    return ", ".join(txt) + (f" and {len(found) - limit} more" if len(found) > limit else "")



def pin_undetermined(model: FlexibleModel) -> list[str]:
    """A prior on each fitted parameter that lies outside its plausible range where the data do not determine it
    (:func:`implausible` with ``determined`` false: its σ is wider than the range, the value is arbitrary): mean the
    range's middle, σ its half-width — so that a refit holds it where a real robot has it, without moving what the
    data determine. Not for tables judged about their mean. Returns the names pinned."""
    reg, robot = model.registry, model.robot
    loose = {f["name"] for f in implausible(model) if not f["determined"]}
    pinned = []
    for inst in model.effects:
        if inst.kind.plausible_about_mean:
            continue
        for i, d in zip(model.indices(inst).tolist(), inst.kind.declare(robot, inst), strict=True):
            name = reg.params[i].name
            rng = inst.kind.plausible_range(robot, inst, d)
            if name not in loose or rng is None or np.isfinite(reg.prior_sigma[i]):
                continue
            lo, hi = rng
            reg.set_prior(name, (hi - lo) / 2 / d.scale, reg.params[i].nominal + (lo + hi) / 2 / d.scale)
            pinned.append(name)
    return pinned
