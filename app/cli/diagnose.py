"""``cockpit diagnose``: where the sim-to-real gap lies, which unmodelled effect causes it, how far it shrinks."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

from kinematics.errors import CockpitError
from kinematics.measurements import atomic_write
from kinematics.model_error import attach
from kinematics.params_io import save_params
from kinematics.robot import load_robot
from kinematics.threads import available_cpus

from .args import count_arg, engine_args, engine_flags, load_data, noise_mm_arg, threads_arg, warn

REPORT_FILE_KEYS = {  # besides the library's (kinematics.diagnosis.verdict.REPORT_KEYS: not imported here, it is slow)
    "holdout_file": "the held-out file (`--holdout`), else null",
    "holdout_pose_ids": "without `--holdout`: the ids of the poses held out",
    "model_error": "with `--params-out`: the final model's own error (kinematics.model_error)",
}
"""The keys `cockpit diagnose --out` adds to the library's REPORT.json."""
REPORT_FILE_OPTIONAL = frozenset({"holdout_pose_ids", "model_error"})


def cmd_diagnose(args: argparse.Namespace) -> int:
    from kinematics.diagnosis import DiagnoseOptions, NoNoiseFloor, diagnose

    from ..report_html import render
    from ..services import note_seen_holdout, train_holdout

    robot = load_robot(args.robot)
    data = load_data(args.data, robot)
    given = load_data(args.holdout, robot) if args.holdout else None
    train, hold, hold_ids = train_holdout(data, given, 0.5, args.seed)
    assert hold is not None  # a fraction > 0 always holds out

    def progress(frac: float, msg: str) -> None:
        print(f"[{frac * 100:5.1f} %] {msg}", file=sys.stderr)

    try:
        with _diagnose_engine(args) as engine:
            diag = diagnose(robot, train, hold, args.model,
                            DiagnoseOptions(noise_mm=args.noise_mm, max_steps=args.max_steps,
                                            holdout_tracker=args.holdout_tracker, engine=engine,
                                            threads=args.threads or available_cpus()), progress)
    except NoNoiseFloor as exc:
        raise CockpitError(str(exc).replace("the noise sigma", "--noise-mm")) from None
    except ValueError as exc:
        raise CockpitError(str(exc)) from None
    rep = diag.report
    seen = note_seen_holdout(rep, train, hold, args.holdout or args.data)
    if seen:
        warn([seen])
    rep["data"]["file"] = args.data
    rep["holdout_file"] = args.holdout
    if hold_ids is not None:
        rep["holdout_pose_ids"] = hold_ids
    if args.params_out:  # the model's own error, for predict's and compensate's sigma_mm
        rep["model_error"] = attach(diag.model, train, rep["noise_sigma_axis_mm"] / 1e3)
    atomic_write(args.out, json.dumps(rep, indent=1, default=float) + "\n")
    if args.html:
        atomic_write(args.html, render(diag, hold, f"Diagnosis of {args.data} ({robot.name}, model {args.model})"))
    if args.params_out:
        save_params(diag.model, args.params_out, diagnosis={"data": args.data, "steps": rep["steps"]})
    b, v = rep["baseline"], rep["verdict"]
    print(f"noise floor {rep['noise_floor_mm']:.4f} mm ({rep['noise_floor_source']}); baseline {b['model']}: "
          f"calibration {b['calibration_rms_mm']:.4f} mm, held-out {b['holdout_rms_mm']:.4f} mm")
    for w in rep["where"][:5]:
        print(f"  where: {w['factor']:<10} {w['what']:<60} strength {w['strength']:.3f}  p {w['p_value']:.1e}")
    for s in rep["steps"]:
        print(f"  + {s['label']}: cross-validated {s['cv_rms_mm_before']:.4f} → {s['cv_rms_mm_after']:.4f} mm, "
              f"held-out {s['holdout_rms_mm_before']:.4f} → {s['holdout_rms_mm_after']:.4f} mm (p {s['p_value']:.1e}, "
              f"closes {s['gap_closed'] * 100:.0f} % of the gap)")
    print(f"verdict: {v['status']}; remaining {v['remaining_rms_mm']:.4f} mm = {v['remaining_vs_floor']:.2f} × floor")
    if v.get("remaining_text"):
        print(f"  {v['remaining_text']}")
    if v.get("warning"):
        print(f"  warning: {v['warning']}")
    _print_limits(rep)
    print(f"{args.out}" + (f", {args.html}" if args.html else "") + (f", {args.params_out}" if args.params_out else ""))
    return 0


def _print_limits(rep: dict) -> None:
    """What the diagnosis could not do: too few training poses, candidates the data cannot determine or whose fit
    is not a robot, and the effects it recommends (those up to the best held-out figure)."""
    enough = rep["data"].get("enough") or {}
    if enough.get("text"):
        warn([enough["text"]])
    unphysical = [r for r in rep.get("rejected_implausible", []) if "step" in r]
    for r in unphysical[:3]:
        print(f"  not taken: {r['label']}: {r['why']}")
    n_undetermined = sum(r.get("candidates", 0) for r in rep.get("rejected_implausible", []) if "step" not in r)
    if n_undetermined:
        print(f"  not tried: {n_undetermined} candidates whose variable the training data do not vary enough "
              "(REPORT.json rejected_implausible)")
    if rep["steps"]:
        rec = rep.get("recommended", [])
        print("  recommended: " + (" + ".join(rec) if rec else "none (no added effect lowers the held-out RMS)"))


def _diagnose_engine(args: argparse.Namespace):
    """The executor of the diagnosis' candidate refits: in this process unless --workers or --scheduler is given."""
    if args.workers is None and args.scheduler is None:
        return contextlib.nullcontext(None)
    return engine_args(args)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("diagnose", help="diagnose the sim-to-real gap of a model on measurements")
    s.add_argument("data", help="measurement file (CSV)")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--model", default="rigid", help="the current model: preset or spec")
    s.add_argument("--holdout", help="held-out measurement file (default: a seeded half of the poses, recorded)")
    s.add_argument("--noise-mm", type=noise_mm_arg, help="σ per axis of a reading [mm] when the data cannot give the floor")
    s.add_argument("--holdout-tracker", choices=("same", "refit"), default="same",
                   help="refit: the held-out file was measured from another tracker station; its tracker frame (only) "
                        "is fitted again before each held-out figure")
    s.add_argument("--seed", type=count_arg, default=0, help="seed of the held-out split")
    s.add_argument("--max-steps", type=count_arg, default=6, help="most effects to add (each must pass its test)")
    s.add_argument("--out", required=True, help="REPORT.json")
    s.add_argument("--html", help="REPORT.html with plots")
    s.add_argument("--params-out", help="PARAMS.json of the final model (baseline + added effects, calibrated)")
    s.add_argument("--threads", type=threads_arg,
                   help="threads of this process: the chain kernel's Jacobian and the score test's large products "
                        "(default: the CPUs it may run on; the same effects chosen on any number)")
    engine_flags(s, "none, the refits run in this process")  # each step's candidate refits
    s.set_defaults(func=cmd_diagnose)
