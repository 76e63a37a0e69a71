"""PARAMS.json: a model (robot, effects) and every parameter with name, effect, location, unit, value and σ.

Written by the simulator (as the truth file) and by calibration; read by ``predict`` and ``compensate``.
Values are in display units (mm, deg, kg, ppm/K, …) as the record's ``unit`` says. A parameter with a prior
carries ``prior_sigma`` and ``prior_mean`` (display units); quadratic penalties (smoothness of a map, …) are
listed under ``penalties`` (``name``, ``parameters`` by name, ``L`` and ``target`` in SI, ``weight`` in 1/SI²).
"""

from __future__ import annotations

import json
from pathlib import Path

from .errors import ParamsFileError
from .measurements import atomic_write
from .model import FlexibleModel
from .robot import Robot
from .spec import EffectInstance, sort_instances

FORMAT = "accurate-robot-cockpit/params/1"


def params_document(model: FlexibleModel, **extra: object) -> dict:
    """The JSON document of a model and its parameter values."""
    return {
        "format": FORMAT,
        "robot": model.robot.name,
        "model": {"effects": [e.to_json() for e in model.effects]},
        "parameters": model.registry.to_records(),
        **({"penalties": model.registry.penalty_records()} if model.registry.penalties else {}),
        **extra,
    }


def save_params(model: FlexibleModel, path: str | Path, **extra: object) -> None:
    """Write PARAMS.json atomically."""
    atomic_write(path, json.dumps(params_document(model, **extra), indent=1) + "\n")


def load_params(path: str | Path, robot: Robot) -> tuple[FlexibleModel, dict]:
    """Read PARAMS.json for ``robot`` → (model with its values, the whole document)."""
    path = str(path)
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ParamsFileError(f"{path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise ParamsFileError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    if not isinstance(doc, dict) or "parameters" not in doc or "model" not in doc:
        raise ParamsFileError(f"{path}: not a parameter file (needs 'model' and 'parameters')")
    if doc.get("robot") not in (None, robot.name):
        raise ParamsFileError(f"{path}: parameters are for robot {doc.get('robot')!r}, not {robot.name!r}")
    try:
        insts = [EffectInstance(e["effect"], e["location"], tuple(sorted((e.get("options") or {}).items())))
                 for e in doc["model"]["effects"]]
    except (KeyError, TypeError) as exc:
        raise ParamsFileError(f"{path}: model.effects must be a list of {{effect, location, options}}") from exc
    from .spec import parse_spec
    # Re-validate through the spec parser (locations, options) and keep the file's order of precedence.
    text = "+".join(i.label for i in insts)
    checked = parse_spec(robot, text) if text else []
    model = FlexibleModel(robot, sort_instances(robot, checked))
    model.registry.load_records(doc["parameters"], path)
    if not isinstance(doc.get("penalties", []), list):
        raise ParamsFileError(f"{path}: penalties must be a list of {{name, parameters, L, weight}}")
    model.registry.load_penalties(doc.get("penalties", []), path)
    for rec in doc["parameters"]:
        if "active" in rec and rec["name"] in model.registry:
            model.registry.active[model.registry.index(rec["name"])] = bool(rec["active"])
    return model, doc
