"""``cockpit calibrate``: solve the model's parameters, validate on held-out poses."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from kinematics.calibrate import REPORT_KEYS, REPORT_OPTIONAL
from kinematics.effects.tracker import TrackerFrame
from kinematics.errors import CockpitError, FitFailed
from kinematics.measurements import Dataset, atomic_write
from kinematics.model import FlexibleModel
from kinematics.params_io import load_params, save_params
from kinematics.robot import Robot, load_robot
from kinematics.spec import EffectInstance

from .args import count_arg, coverage_arg, load_data, warn

REPORT_FILE_KEYS = {
    **REPORT_KEYS,
    "model_error": "the model's own error inside and outside the training envelope (kinematics.model_error)",
    "against_rigid": "a model beyond rigid: its leave-block-out RMS on the training poses against rigid's "
                     "(`cv_block_rms_mm`, `rigid_cv_block_rms_mm`, `ratio`, `worse`, `text` when worse)",
    "held_unidentified": "unless `--keep-all`: the effects the training data cannot determine, left out before the "
                         "fit (`effect`, `why`; kinematics.guard)",
    "held_extrapolating": "a model worse than rigid there, unless `--keep-all`: the effects held at their nominal "
                          "values and the fits tried (`cv_block_rms_mm`, `rigid_cv_block_rms_mm`, `tried`, `held`, "
                          "`final_cv_block_rms_mm`, `budget_reached`, `text`; kinematics.guard)",
    "coverage": "`--coverage R|auto`: `ratio`, `cv_rms_mm` per ratio (auto), `fixed`, `uncovered`, `lowest`",
    "extrapolation": "`--extrapolation auto`: `procedure`, `fraction`, `folds`, `fold_poses`, `fold_reach`, "
                     "`cv_rms_mm` per candidate, `failed`, `chosen`, `prior_sigma`, `coverage_ratio`, `fixed`",
    "data": "the measurement file",
    "holdout_file": "the held-out file (`--holdout`), else null",
}
"""REPORT.json as `cockpit calibrate --report` writes it: the library's keys and the command's."""
REPORT_FILE_OPTIONAL = REPORT_OPTIONAL | {"coverage", "extrapolation", "against_rigid", "held_unidentified",
                                          "held_extrapolating"}


def _spec(robot: Robot, text: str) -> list[EffectInstance]:
    """``--model``: a spec, or the path of a JSON spec file (the CLI's choice; the library never reads a spec
    string as a path)."""
    from kinematics.spec import parse_spec, parse_spec_file

    if text.strip().endswith(".json") and Path(text.strip()).is_file():
        return parse_spec_file(robot, text.strip())
    return parse_spec(robot, text)


def _coverage(args: argparse.Namespace, model: FlexibleModel, train: Dataset) -> dict | None:
    """``--coverage R|auto``: fix the geometric parameters the training poses cover poorly (kinematics/extrapolation.py)."""
    if args.coverage is None:
        return None
    from kinematics.extrapolation import fix_uncovered

    if args.from_params:
        raise CockpitError("--coverage starts from the nominal model: it cannot be combined with --from")
    cov = fix_uncovered(model, train, args.coverage)
    print(f"coverage: ratio {cov['ratio']:g}; fixed for poor coverage: {', '.join(cov['uncovered']) or 'none'}")
    return cov


def _extrapolation(args: argparse.Namespace, model: FlexibleModel, train: Dataset) -> dict | None:
    """``--extrapolation auto``: the model family chosen for extrapolation by a leave-block-out cross-validation
    over the training poses (kinematics/extrapolation.py)."""
    if args.extrapolation is None:
        return None
    from kinematics.extrapolation import extrapolate

    if args.from_params or args.coverage is not None:
        raise CockpitError("--extrapolation starts from the nominal model and chooses the coverage itself: it cannot "
                           "be combined with --from or --coverage")
    ext = extrapolate(model, train)
    cv = ext["cv_rms_mm"]
    none = "failed" if cv.get("none", 0.0) is None else f"{cv.get('none', float('nan')):.4f} mm"
    print(f"extrapolation: chose {ext['chosen']} (leave-block-out CV RMS {cv[ext['chosen']]:.4f} mm over "
          f"{ext['folds']} folds of {ext['fold_poses']} poses; none {none})"
          + (f"; {len(ext['failed'])} candidates not scored, a fold's refit failed: {', '.join(ext['failed'])}"
             if ext["failed"] else ""))
    return ext


def _warn_guard(rep: dict) -> None:
    """The warnings of :func:`kinematics.guard.calibrate_for_use`: effects left out, held, or a model still worse
    than rigid."""
    from kinematics.guard import unidentified_text

    texts = [unidentified_text(rep["held_unidentified"])] if rep.get("held_unidentified") else []
    if (held := rep.get("held_extrapolating")) and held["held"]:
        texts.append(held["text"])
    if (rigid := rep.get("against_rigid")) is not None and rigid["worse"]:
        texts.append(rigid["text"])
    if texts:
        warn(texts)


def _warn_implausible(found: list[dict], pinned: list[str], clamped: list[dict]) -> None:
    if clamped:
        from kinematics.plausibility import describe_clamped

        warn([describe_clamped(clamped)])
    if pinned:
        names = ", ".join(pinned[:3]) + (f" and {len(pinned) - 3} more" if len(pinned) > 3 else "")
        warn([f"{len(pinned)} parameters the data leave free had gone outside what real robots have and are held "
              f"within it by a prior, refitted (REPORT.json pinned): {names}"])
    if found:
        from kinematics.plausibility import describe

        warn([f"{len(found)} fitted parameters lie outside what real robots have: {describe(found)}; a model that "
              "is not a robot predicts badly outside the poses it was measured on (REPORT.json implausible)"])


class _Notes:
    """The guard's lines (:func:`kinematics.guard.calibrate_for_use`), under a heading said once."""

    def __init__(self, out: Callable[[str], None]) -> None:
        self.out, self.said = out, False

    def __call__(self, line: str) -> None:
        if not self.said:
            self.out("the model extrapolates worse than rigid on its own training data: fitting it without some "
                     "effects (--keep-all: keep them)")
            self.said = True
        self.out(line)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from kinematics.guard import calibrate_for_use
    from kinematics.registration import register
    from kinematics.validation import table

    from ..services import seen_holdout, train_holdout

    robot = load_robot(args.robot)
    data = load_data(args.data, robot)
    spec = _spec(robot, args.model)
    if args.from_params:
        model, _ = load_params(args.from_params, robot)
        model = model.with_effects(spec)
        names = {(e.effect, e.location) for e in spec}
        reg = model.registry
        reg.active[:] = [(p.effect, p.location) in names for p in reg.params]
        if model.has(TrackerFrame.name) and (TrackerFrame.name, "-") in names:
            register(model, data, solve_targets=False)
    else:
        model = FlexibleModel(robot, spec)
    given = load_data(args.holdout, robot) if args.holdout else None
    train, hold, hold_ids = train_holdout(data, given, args.holdout_fraction, args.seed)
    if given is not None and hold is not None and (seen := seen_holdout(train, hold, args.holdout)[1]):
        warn([seen])
    extrapolation = _extrapolation(args, model, train)
    coverage = _coverage(args, model, train)

    def progress(it: int, cost: float, step: float) -> None:
        if args.verbose:
            print(f"  iteration {it:3d}  cost {cost:.6e} m²  step {step:.3e}", file=sys.stderr)

    try:
        cal = calibrate_for_use(model, train, hold, keep_all=args.keep_all, note=_Notes(print),
                                register_first=not args.from_params, select=args.select, progress=progress,
                                holdout_ids=hold_ids, holdout_tracker=args.holdout_tracker)
    except FitFailed as exc:  # keep the failed fit's report for a look; no parameter file
        if args.report and exc.report is not None:
            atomic_write(args.report, json.dumps(exc.report, indent=1, default=float) + "\n")
        raise
    rep = cal.report
    _warn_guard(rep)
    if coverage is not None:
        rep["coverage"] = coverage
    if extrapolation is not None:
        rep["extrapolation"] = extrapolation
    rep["data"] = args.data
    rep["holdout_file"] = args.holdout
    save_params(cal.model, args.out, calibration={"data": args.data, "holdout": args.holdout or hold_ids,
                                                  "training_rms_mm": rep["training"]["rms_mm"]})
    if args.report:
        atomic_write(args.report, json.dumps(rep, indent=1, default=float) + "\n")
    _warn_implausible(rep["implausible"], rep["pinned"], rep["clamped"])
    t = rep["training"]
    print(f"{robot.name}: {rep['n_parameters_fitted']} parameters fitted on {t['poses']} poses "
          f"({t['readings']} readings), training RMS {t['rms_mm']:.4f} mm, {t['iterations']} iterations"
          + ("" if t["converged"] else " (not converged)"))
    ident = rep["identifiability"]
    if ident:
        print(f"identifiability: condition number {ident['condition_number']:.1f}, "
              f"{len(rep['fixed_parameters'])} dependent parameters fixed"
              + (f" (e.g. {', '.join(rep['fixed_parameters'][:3])})" if rep["fixed_parameters"] else ""))
    if rep["outliers"]:
        print(f"outliers flagged: {len(rep['outliers'])}: " + ", ".join(
            f"pose {o['pose']} {o['smr']} ({o['error_mm']:.3f} mm)" for o in rep["outliers"][:8]))
    if cal.selection:
        dropped = [s["term"] for s in cal.selection if s["action"] == "dropped"]
        kept = [s["term"] for s in cal.selection if s["action"] == "kept"]
        print(f"term selection (BIC): kept {len(kept)}, dropped {len(dropped)}"
              + (f": {', '.join(dropped)}" if dropped else ""))
    if "holdout" in rep:
        h = rep["holdout"]
        print(f"held-out: {h['poses']} poses, {h['readings']} readings"
              + (", tracker frame refitted on them" if h["tracker"] == "refit" else ""))
        if h["tracker"] == "same" and h["calibrated"]["all_targets"].get("rms_mm", 0) > 50 * max(t["rms_mm"], 1e-6):
            print("warning: the held-out error is far above the training error: if the held-out file was measured "
                  "from another tracker station, use --holdout-tracker refit", file=sys.stderr)
        print(table({"nominal": h["nominal"], "calibrated": h["calibrated"]}))
    print(f"{args.out}: {len(cal.model.registry)} parameters" + (f"; {args.report}: report" if args.report else ""))
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("calibrate", help="solve the model's parameters from measurements")
    s.add_argument("data", help="measurement file (CSV)")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--model", default="seed", help="preset (rigid, seed, full) or spec")
    s.add_argument("--holdout", help="held-out measurement file for validation")
    s.add_argument("--holdout-tracker", choices=("same", "refit"), default="same",
                   help="refit: the held-out file was measured from another tracker station; its tracker frame "
                        "(only) is fitted again before validation")
    s.add_argument("--holdout-fraction", type=float, default=0.2,
                   help="without --holdout: fraction of poses held out at random (recorded in the report)")
    s.add_argument("--seed", type=count_arg, default=0, help="seed of the held-out split")
    s.add_argument("--select", choices=("none", "bic"), default="none",
                   help="automatic term selection (backward elimination by BIC)")
    s.add_argument("--coverage", metavar="R|auto", type=coverage_arg,
                   help="fix the geometric parameters whose coverage ratio (training poses / poses over the joint "
                        "limits) is below R, or choose R by a leave-range-out cross-validation (auto); for models that "
                        "must extrapolate beyond the training joint ranges")
    s.add_argument("--extrapolation", choices=("auto",),
                   help="auto: choose among none, priors towards nominal and coverage ratios by a leave-block-out "
                        "cross-validation (a quarter of the training poses at each end of each joint's range held "
                        "back); for models that must extrapolate beyond the training joint ranges")
    s.add_argument("--keep-all", action="store_true",
                   help="fit every effect of --model even when the model extrapolates worse than rigid on its own "
                        "training data (by default the effects that make it so are held at their nominal values: "
                        "REPORT.json held_extrapolating)")
    s.add_argument("--from", dest="from_params", help="start from an earlier PARAMS.json; refit only --model's effects")
    s.add_argument("--out", required=True, help="PARAMS.json to write")
    s.add_argument("--report", help="REPORT.json to write")
    s.add_argument("--verbose", action="store_true", help="print solver progress")
    s.set_defaults(func=cmd_calibrate)
