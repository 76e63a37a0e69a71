"""PARAMS.json: a model (robot, effects) and every parameter with name, effect, location, unit, value and σ.

Written by the simulator (as the truth file) and by calibration; read by ``predict`` and ``compensate``.
Values are in display units (mm, deg, kg, ppm/K, …) as the record's ``unit`` says. A parameter with a prior
carries ``prior_sigma`` and ``prior_mean`` (display units); quadratic penalties (smoothness of a map, …) are
listed under ``penalties`` (``name``, ``parameters`` by name, ``L`` and ``target`` in SI, ``weight`` in 1/SI²).
A fitted model carries its posterior ``covariance`` (``parameters`` by name, ``upper``: the upper triangle row by
row, display units), what a prediction's ``sigma_mm`` is propagated from, and its ``envelope``
(:mod:`kinematics.envelope`: what the training data cover).
"""

from __future__ import annotations

import json
from pathlib import Path

from .errors import ParamsFileError
from .measurements import atomic_write
from .model import FlexibleModel
from .robot import Robot
from .robot_record import check_record, robot_record
from .spec import EffectInstance, sort_instances

FORMAT = "accurate-robot-cockpit/params/1"

PARAMS_KEYS = {
    "format": "the file's format and version: `accurate-robot-cockpit/params/1`",
    "robot": "the robot's name",
    "model": "`effects`: the model's effects, each `{effect, location, options}` (the vocabulary's names)",
    "parameters": "every parameter: `name` (`effect.location.component`), `effect`, `location`, `component`, `unit`, "
                  "`value`, `sigma` (null where not estimated), `nominal`, `active`; `prior_sigma`, `prior_mean` "
                  "where it has a prior (display units)",
    "penalties": "quadratic penalties (a map's smoothness): `name`, `parameters` by name, `L` and `target` in SI, "
                 "`weight` in 1/SI²",
    "covariance": "a fitted model's posterior covariance: `parameters` by name, `upper` (the upper triangle row by "
                  "row, display units)",
    "envelope": "what the training data cover (kinematics.envelope): joint intervals, context, TCP box, tool axis",
    "model_error": "the model's own error inside and outside the envelope (kinematics.model_error)",
    "cell": "a robot loaded from a cell file, carried whole: `file`, `text`, `sha256`, `urdf`, `urdf_text`, "
            "`urdf_sha256`",
    "calibration": "written by a calibration: `data` (the file, or the server's `dataset`), `holdout` (the file or "
                   "the held-out pose ids), `training_rms_mm`",
    "diagnosis": "written by `cockpit diagnose --params-out`: `data` (the file) and `steps` (the added effects)",
    "truth": "`true` in the truth file of `cockpit simulate --truth`, with `seed`, `noise_mm` and `outliers` "
             "(`[{pose, smr}]`: the readings given gross errors)",
    "seed": "the truth file's simulation seed",
    "noise_mm": "the truth file's tracker noise (σ in mm, or `tracker`)",
    "outliers": "the truth file's readings given gross errors",
}
"""PARAMS.json's top-level keys and what each holds (the reference's schema; a test compares a written file)."""
PARAMS_OPTIONAL = frozenset(PARAMS_KEYS) - {"format", "robot", "model", "parameters"}
"""The keys of PARAMS_KEYS written only where they apply."""


def params_document(model: FlexibleModel, **extra: object) -> dict:
    """The JSON document of a model and its parameter values."""
    return {
        "format": FORMAT,
        "robot": model.robot.name,
        "model": {"effects": [e.to_json() for e in model.effects]},
        "parameters": model.registry.to_records(),
        **({"penalties": model.registry.penalty_records()} if model.registry.penalties else {}),
        **({"covariance": cov} if (cov := model.registry.covariance_record()) is not None else {}),
        **({"envelope": model.envelope} if model.envelope is not None else {}),
        **({"model_error": model.model_error} if model.model_error is not None else {}),
        **({"cell": rec} if (rec := robot_record(model.robot)) is not None else {}),  # a robot from a cell file
        **extra,
    }


def save_params(model: FlexibleModel, path: str | Path, **extra: object) -> None:
    """Write PARAMS.json atomically."""
    atomic_write(path, params_text(params_document(model, **extra)))


def params_text(doc: dict) -> str:
    """PARAMS.json's text: indented, the covariance's numbers on one line (a table's thousand parameters: half a
    million numbers, one a line would be tens of MB)."""
    cov = doc.get("covariance")
    if cov is None:
        return json.dumps(doc, indent=1) + "\n"
    text = json.dumps({**doc, "covariance": "@COVARIANCE@"}, indent=1)
    return text.replace('"@COVARIANCE@"', json.dumps(cov, separators=(",", ":"))) + "\n"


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
    check_record(doc, robot, path)  # the same cell and URDF as calibrated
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
    model.registry.load_covariance(doc.get("covariance"), path)
    env = doc.get("envelope")
    if env is not None:
        from .envelope import check_envelope

        check_envelope(env, path)
    model.envelope = env
    me = doc.get("model_error")
    if me is not None and not (isinstance(me, dict) and all(isinstance(me.get(k), (int, float)) and me[k] >= 0
                                                              for k in ("a_mm2", "b_mm2_per_unit2"))):
        raise ParamsFileError(f"{path}: model_error needs a_mm2 and b_mm2_per_unit2, numbers >= 0")
    per_joint = None if me is None else me.get("b_joint_mm2_per_unit2")
    if per_joint is not None and not (isinstance(per_joint, dict) and all(
            isinstance(v, (int, float)) and v >= 0 for v in per_joint.values())):
        raise ParamsFileError(f"{path}: model_error b_joint_mm2_per_unit2 needs a number >= 0 per joint")
    model.model_error = me
    return model, doc
