"""Models that stay physical: which fitted parameters lie outside what real robots have.

Every effect declares a plausible range per display unit (:attr:`kinematics.effects.base.Effect.plausible`):
geometry a few mm and tenths of a degree, joint offsets a few degrees, harmonics and tables hundredths to tenths
of a degree, compliance ≥ 0 up to what a UR10's joints have, thermal α 0…40 ppm/K. :func:`implausible` lists the
fitted parameters of a model outside their range, each with its value, σ and whether the data determine it
(σ smaller than the range: the fit put it there) or not (σ wider: the value is arbitrary, the fit did not care).
:func:`unidentified` says why training data cannot determine an effect at all (its variable does not vary enough).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, TypeVar

import numpy as np

from .measurements import Dataset
from .model import FlexibleModel
from .robot import Robot
from .spec import EffectInstance


class _Fit(Protocol):
    rms: float


R = TypeVar("R", bound=_Fit)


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


def clamp_implausible(model: FlexibleModel) -> list[dict]:
    """Hold each fitted parameter that lies outside its plausible range at the range's nearest edge (fixed there,
    no longer fitted) — a fit bounded by what real robots have, as a bounded least squares holds a bound it
    presses against. A table judged about its mean (the mean trades against the joint offset) with values outside
    gets instead a prior on its values less their mean, σ the range's half-width (``held``: ``"prior"``).
    Returns ``name``, ``fitted`` (value less nominal, display unit), ``held`` (the edge) and ``unit`` of each."""
    from .params import Penalty

    reg, robot = model.registry, model.robot
    found = {f["name"]: f for f in implausible(model)}
    held = []
    for inst in model.effects:
        if inst.kind.plausible_about_mean:
            idx = model.indices(inst)
            out = [found[reg.params[i].name] for i in idx.tolist() if reg.params[i].name in found]
            name = f"plausible.{inst.effect}.{inst.location}"
            if out and not any(p.name == name for p in reg.penalties):
                d = inst.kind.declare(robot, inst)[0]
                lo, hi = out[0]["plausible"]
                n = len(idx)
                reg.add_penalty(Penalty(name, idx, np.eye(n) - 1.0 / n, (2 * d.scale / (hi - lo)) ** 2))
                held += [{"name": f["name"], "fitted": f["value"], "held": "prior", "unit": f["unit"]} for f in out]
            continue
        for i, d in zip(model.indices(inst).tolist(), inst.kind.declare(robot, inst), strict=True):
            f = found.get(reg.params[i].name)
            if f is None:
                continue
            lo, hi = f["plausible"]
            edge = min(max(f["value"], lo), hi)
            reg.values[i] = reg.params[i].nominal + edge / d.scale
            reg.active[i] = False
            held.append({"name": f["name"], "fitted": f["value"], "held": edge, "unit": f["unit"]})
    return held


HOLD_ROUNDS = 4
"""At most this many refits of :func:`hold_physical` after the first fit."""
CLAMP_RMS_RISE = 1.05
"""A clamp that raises the training RMS by more than this factor is undone (the data insist on a value no robot
has: the model lacks something, and the report lists the parameter as ``implausible`` instead)."""


def hold_physical(model: FlexibleModel, result: R, refit: Callable[[], R], failed: Callable[[R], bool]
                  ) -> tuple[R, list[str], list[dict]]:
    """Keep a calibration where real robots are: after the first fit (``result``), a prior on what the data
    leave free (:func:`pin_undetermined`) and a refit, until nothing free is left outside; then what the data
    put outside is held at its range's edge (:func:`clamp_implausible`) and the rest refitted — undone when the
    training RMS rises by more than :data:`CLAMP_RMS_RISE`. Never for a fit that ``failed`` (one stopped with its
    cost still falling: a refit from its end must not pass). Returns the last fit, the names pinned and the
    parameters clamped."""
    pinned: list[str] = []
    clamped: list[dict] = []
    reg = model.registry
    for _ in range(HOLD_ROUNDS):
        if failed(result):
            break
        more = pin_undetermined(model)
        if more:
            pinned += more
            result = refit()
            continue
        saved = reg.values.copy(), reg.active.copy(), list(reg.penalties), reg.sigma.copy(), reg.covariance
        held = clamp_implausible(model)
        if not held:
            break
        trial = refit()
        if failed(trial) or not trial.rms <= CLAMP_RMS_RISE * result.rms:
            # back to the fit before the clamp, as it was: its values, σ and covariance (no refit to redo it)
            reg.values[:], reg.active[:], reg.penalties, reg.sigma[:], reg.covariance = saved
            break
        clamped += held
        result = trial
    return result, pinned, clamped


def describe_clamped(clamped: list[dict], limit: int = 3) -> str:
    """The warning of :func:`hold_physical`'s clamped parameters (the CLI's and the page's)."""
    txt = [f"{c['name']} {c['fitted']:.4g} -> {c['held'] if c['held'] == 'prior' else format(c['held'], 'g')} "
           f"{c['unit']}" for c in clamped[:limit]]
    return (f"{len(clamped)} parameters the data put outside what real robots have are held at the edge of their "
            f"plausible range, the rest refitted (REPORT.json clamped): {', '.join(txt)}"
            + (f" and {len(clamped) - limit} more" if len(clamped) > limit else ""))
