"""The ``cockpit`` command line: every job of the cockpit as a subcommand.

    cockpit robots                      the robots it knows
    cockpit simulate ...                a simulated laser-tracker collection on a hidden "real" robot
    cockpit predict POSES.csv ...       predicted target and TCP positions (what a tracker operator aims at)
    cockpit poses ...                   a pose set in a working volume (random or D-optimal, ordered for travel)
    cockpit calibrate DATA.csv ...      solve the model's parameters, validate on held-out poses
    cockpit compensate TARGETS.csv ...  joint commands that put the real TCP on target poses
    cockpit diagnose DATA.csv ...       where the sim-to-real gap lies, which unmodelled effect causes it, how far it shrinks
    cockpit export ...                  the calibrated model as a URDF (geometry folded into the joint origins)
    cockpit study ...                   a Monte-Carlo study: accuracy vs pose count and design, and where it is worst
    cockpit fleet MANIFEST.toml ...     calibrate and diagnose many (robot, data, model) entries, one summary table
    cockpit serve ...                   the web cockpit (REST API, browser page, 3D scene); --headless: REST only
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from kinematics.effects.tracker import TrackerFrame
from kinematics.errors import CockpitError, FitFailed
from kinematics.measurements import Dataset, atomic_write, format_measurements, read_poses
from kinematics.model import Context, FlexibleModel
from kinematics.params_io import load_params, save_params
from kinematics.robot import BUILTIN, Robot, load_robot
from kinematics.simulate import SimOptions, apply_given, draw_truth, effects_for, random_poses, simulate
from kinematics.spec import EffectInstance
from kinematics.threads import available_cpus, keep_freed_memory, limit_blas_threads


def _warn(msgs: list[str]) -> None:
    for m in msgs:
        print(f"warning: {m}", file=sys.stderr)


def cmd_robots(args: argparse.Namespace) -> int:
    rows = [load_robot(n).summary() for n in BUILTIN]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    for s in rows:
        joints = ", ".join(f"{j['name']} ({j['unit']})" for j in s["joints"])
        targets = ", ".join(t["name"] + ("" if t["known"] else "?") for t in s["targets"])
        print(f"{s['name']:<12} {s['description']}")
        print(f"{'':<12} joints: {joints}")
        print(f"{'':<12} targets: {targets}   (? = position solved)   payload {s['payload']['mass_kg']:g} kg")
    print("Any other robot: --robot CELL.toml (a cell file naming its URDF, base_link, tool_link and targets).")
    return 0


def _parse_set(items: list[str]) -> dict[str, float]:
    out = {}
    for it in items:
        name, eq, val = it.partition("=")
        try:
            if not eq:
                raise ValueError
            out[name.strip()] = float(val)
        except ValueError:
            raise CockpitError(f"--set {it!r}: expected NAME=VALUE with VALUE in the parameter's display unit") from None
    return out


def cmd_simulate(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    rng = np.random.default_rng(args.seed)
    if args.noise_mm == "tracker":
        noise: float | str = "tracker"
    else:
        try:
            noise = float(args.noise_mm) / 1000.0
        except ValueError:
            raise CockpitError(f"--noise-mm {args.noise_mm!r}: give σ in mm or 'tracker' (15 µm + 6 µm/m)") from None
        if noise < 0:
            raise CockpitError("--noise-mm must not be negative")
    if not 0 <= args.repeatability_deg <= 1:
        raise CockpitError(f"--repeatability-deg {args.repeatability_deg:g}: give σ per joint and visit in degrees, "
                           "0 … 1 (mm for a prismatic joint)")
    opts = SimOptions(noise=noise, dropout=args.dropout, outliers=args.outliers, magnitude=args.magnitude,
                      temp_start_c=args.temp_start, temp_rise_c=args.temp_rise, given=_parse_set(args.set),
                      repeatability_deg=args.repeatability_deg)
    truth = draw_truth(robot, effects_for(robot, args.effects), rng, opts.magnitude)
    try:
        apply_given(truth, opts.given)
    except KeyError as exc:
        raise CockpitError(f"--set: {exc.args[0]}") from None
    if args.poses.isdigit():
        n = int(args.poses)
        if n < 1:
            raise CockpitError("--poses must be at least 1")
        q = random_poses(robot, n, rng)
        ids = None
    else:
        ids, q, warns = read_poses(args.poses, robot)
        _warn(warns)
    sim = simulate(robot, q, truth, rng, opts, ids)
    d = sim.data
    t_obs = sim.time_obs
    comments = [f"simulated by cockpit simulate: robot {robot.name}, effects {args.effects}, seed {args.seed}, "
                f"noise {args.noise_mm} mm", "x, y, z in mm in the tracker frame; joints in deg / mm"]
    text = format_measurements(robot, d.pose_ids, d.q, d.obs_pose, [d.target_names[i] for i in d.obs_target],
                               d.xyz, time_s=t_obs, temp_c=d.temp_c, comments=comments)
    atomic_write(args.out, text)
    if args.truth:
        save_params(sim.truth, args.truth, truth=True, seed=args.seed,
                    noise_mm=args.noise_mm, outliers=[{"pose": p, "smr": s} for p, s in sim.outliers])
    dropped = (len(q) - d.n_poses)
    print(f"{args.out}: {d.n_poses} poses, {d.n_obs} readings"
          + (f" ({dropped} poses with no visible target dropped)" if dropped else "")
          + f", {t_obs[-1] / 3600:.2f} h of collection, {len(sim.outliers)} outliers")
    if args.truth:
        print(f"{args.truth}: {len(sim.truth.registry)} truth parameters")
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    robot = load_robot(args.robot)
    if args.params:
        model, _ = load_params(args.params, robot)
    else:
        model = FlexibleModel(robot, [])
    ids, q, warns = read_poses(args.poses, robot)
    _warn(warns)
    pred = model.predict(q, Context(), frame=args.frame)
    n, m = pred.points.shape[:2]
    obs_pose = np.repeat(np.arange(n), m)
    names = pred.names * n
    text = format_measurements(robot, ids, q, obs_pose, names, pred.points.reshape(-1, 3),
                               comments=[f"predicted by cockpit predict: robot {robot.name}, frame {args.frame}, "
                                         f"params {args.params or 'nominal'}"])
    atomic_write(args.out, text)
    print(f"{args.out}: {n} poses × {m} targets ({', '.join(pred.names)}) in the {args.frame} frame")
    return 0


def _floats(text: str, n: int, flag: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise CockpitError(f"{flag} {text!r}: expected {n} comma-separated numbers")
    return vals


def cmd_poses(args: argparse.Namespace) -> int:
    from kinematics.poses import add_repeats, optimal_pose_set, pose_ids, random_pose_set

    robot = load_robot(args.robot)
    volume = np.array(_floats(args.volume, 6, "--volume")) / 1000.0
    if np.any(np.abs(volume[3:] - volume[:3]) < 1e-6):
        raise CockpitError("--volume: X0,Y0,Z0,X1,Y1,Z1 must span a box (every side longer than zero)")
    if args.count < 1:
        raise CockpitError("--count must be at least 1")
    rail = None
    if args.rail:
        a, b = _floats(args.rail, 2, "--rail")
        j = robot.joints[0]
        if j.kind != "prismatic":
            raise CockpitError(f"--rail: {robot.name} has no rail (its first joint {j.name} is {j.kind})")
        rail = (max(min(a, b) / 1000.0, j.lower), min(max(a, b) / 1000.0, j.upper))
    rng = np.random.default_rng(args.seed)
    orient = float(np.radians(args.orientation_deg))
    try:
        if args.method == "optimal":
            ps = optimal_pose_set(robot, volume, args.count, orient, rng, spec=args.model, rail=rail,
                                  criterion=args.criterion)
        else:
            ps = random_pose_set(robot, volume, args.count, orient, rng, rail)
        ps = add_repeats(robot, ps, args.repeats, args.repeat_visits)
    except ValueError as exc:
        raise CockpitError(str(exc)) from None
    ids = pose_ids(ps)
    q_file = robot.to_file(ps.q)
    lines = [f"# cockpit poses: robot {robot.name}, volume {args.volume} mm, ±{args.orientation_deg:g} deg, "
             f"method {args.method}, seed {args.seed}",
             f"# estimated collection time {ps.collection_time_s / 3600:.2f} h",
             ",".join(["pose", *robot.joint_names, "visible"])]
    for k in range(len(ids)):
        vis = ";".join(t.name for t, v in zip(robot.targets, ps.visible[k], strict=True) if v)
        lines.append(",".join([ids[k], *(f"{v:.6f}" for v in q_file[k]), vis]))
    atomic_write(args.out, "\n".join(lines) + "\n")
    n_rev = 0 if ps.repeat_of is None else int(np.sum(ps.repeat_of >= 0))
    n_conf = 0 if ps.repeat_of is None else len(np.unique(ps.repeat_of[ps.repeat_of >= 0]))
    msg = f"{args.out}: {len(ids) - n_rev} poses ({args.method})" \
          + (f" + {n_rev} revisits of {n_conf} configurations (repeatability)" if n_rev else "") \
          + f", {int(ps.visible.sum())} targets visible, " \
          f"estimated collection time {ps.collection_time_s / 3600:.2f} h"
    if ps.condition_number is not None:
        msg += f", condition number {ps.condition_number:.1f} ({args.model} model)"
    print(msg)
    return 0


def _load_data(path: str, robot):
    from kinematics.measurements import read_measurements

    data = read_measurements(path, robot)
    _warn(data.warnings)
    return data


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


def _coverage_arg(text: str) -> float | str:
    """``--coverage``: ``auto`` or a ratio ≥ 0."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a ratio >= 0, got {text!r}")
    return value


def cmd_calibrate(args: argparse.Namespace) -> int:
    from kinematics.calibrate import calibrate
    from kinematics.registration import register
    from kinematics.validation import table

    from .services import seen_holdout, train_holdout

    robot = load_robot(args.robot)
    data = _load_data(args.data, robot)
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
    given = _load_data(args.holdout, robot) if args.holdout else None
    train, hold, hold_ids = train_holdout(data, given, args.holdout_fraction, args.seed)
    if given is not None and hold is not None and (seen := seen_holdout(train, hold, args.holdout)[1]):
        _warn([seen])
    extrapolation = _extrapolation(args, model, train)
    coverage = _coverage(args, model, train)

    def progress(it: int, cost: float, step: float) -> None:
        if args.verbose:
            print(f"  iteration {it:3d}  cost {cost:.6e} m²  step {step:.3e}", file=sys.stderr)

    try:
        cal = calibrate(model, train, hold, register_first=not args.from_params, select=args.select,
                        progress=progress, holdout_ids=hold_ids, holdout_tracker=args.holdout_tracker)
    except FitFailed as exc:  # keep the failed fit's report for a look; no parameter file
        if args.report and exc.report is not None:
            atomic_write(args.report, json.dumps(exc.report, indent=1, default=float) + "\n")
        raise
    rep = cal.report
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


def _params_model(args: argparse.Namespace):
    """The robot (``--robot``, else the one PARAMS.json names) and the model of ``--params``."""
    doc_robot = None
    try:
        doc_robot = json.loads(Path(args.params).read_text()).get("robot")
    except (OSError, ValueError, AttributeError):
        pass  # load_params below gives the file's own error
    robot = load_robot(args.robot or doc_robot or "kr360-rail")
    model, _ = load_params(args.params, robot)
    return robot, model


def cmd_compensate(args: argparse.Namespace) -> int:
    from kinematics.measurements import read_targets
    from kinematics.tape import parallel_kernels

    from .services import compensate_targets

    robot, model = _params_model(args)
    tg = read_targets(args.targets, robot)
    with parallel_kernels(args.threads):
        res, lines = compensate_targets(model, tg, args.frame, args.tcp, str(args.params))
    tcp = args.tcp or (robot.tcps[0].name if robot.tcps else "TCP")
    atomic_write(args.out, "\n".join(lines) + "\n")
    bad = np.flatnonzero(~res.reached)
    ok = res.reached
    print(f"{args.out}: {len(tg.pose_ids)} targets (TCP {tcp}), max residual "
          f"{res.pos_err[ok].max(initial=0) * 1e6:.3f} µm / {res.rot_err[ok].max(initial=0) * 1e6:.3f} µrad"
          + (f"; {len(bad)} not reached:" if len(bad) else ""))
    for k in bad[:20]:
        print(f"  {tg.pose_ids[k]}: {res.reason[k]}")
    return 0 if len(bad) == 0 else 1


def cmd_export(args: argparse.Namespace) -> int:
    from kinematics.compensate import export_urdf

    robot, model = _params_model(args)
    missing = export_urdf(model, args.urdf)
    print(f"{args.urdf}: geometry and joint offsets folded into the joint origins"
          + (f"; not in a URDF: {', '.join(missing)} (keep using {args.params})" if missing else ""))
    return 0


def cmd_diagnose(args: argparse.Namespace) -> int:
    from kinematics.diagnosis import DiagnoseOptions, NoNoiseFloor, diagnose

    from .report_html import render
    from .services import note_seen_holdout, train_holdout

    robot = load_robot(args.robot)
    data = _load_data(args.data, robot)
    given = _load_data(args.holdout, robot) if args.holdout else None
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
        _warn([seen])
    rep["data"]["file"] = args.data
    rep["holdout_file"] = args.holdout
    if hold_ids is not None:
        rep["holdout_pose_ids"] = hold_ids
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
    print(f"{args.out}" + (f", {args.html}" if args.html else "") + (f", {args.params_out}" if args.params_out else ""))
    return 0


def _diagnose_engine(args: argparse.Namespace):
    """The executor of the diagnosis' candidate refits: in this process unless --workers or --scheduler is given."""
    if args.workers is None and args.scheduler is None:
        return contextlib.nullcontext(None)
    return _engine_args(args)


def _engine_args(args: argparse.Namespace):
    from kinematics.engine import open_engine

    return open_engine(workers=args.workers, scheduler=args.scheduler)


def cmd_study(args: argparse.Namespace) -> int:
    from kinematics.study import StudyConfig, run_study, validate

    from .study_report import render_study

    try:
        counts = [int(v) for v in args.count.split(",")]
    except ValueError:
        raise CockpitError(f"--count {args.count!r}: expected whole numbers of poses, e.g. 40,60,100") from None
    noise: float | str = "tracker" if args.noise_mm == "tracker" else _floats(args.noise_mm, 1, "--noise-mm")[0] / 1e3
    grid = [int(v) for v in _floats(args.grid, 3, "--grid")]
    cfg = StudyConfig(robot=args.robot, volume=tuple(v / 1e3 for v in _floats(args.volume, 6, "--volume")),
                      counts=tuple(counts), methods=tuple(m.strip() for m in args.method.split(",")),
                      model=args.model, truth=args.truth, runs=args.runs, seed=args.seed,
                      orientation_deg=args.orientation_deg, grid=(grid[0], grid[1], grid[2]), noise=noise,
                      dropout=args.dropout)
    validate(cfg)  # before any worker is started
    step = [0.0]

    def progress(done: int, total: int) -> None:
        if done == total or done / total >= step[0]:
            step[0] = done / total + 0.05
            print(f"[{done:>5} / {total} runs]", file=sys.stderr)

    with _engine_args(args) as engine:
        print(f"engine: {engine.description}", file=sys.stderr)
        study = run_study(cfg, engine, progress)
    doc = study.document
    atomic_write(args.out, json.dumps(doc, indent=1) + "\n")
    if args.html:
        atomic_write(args.html, render_study(doc))
    print(f"{'design':<14}{'runs':>6}{'failed':>7}{'mean RMS':>10}{'p50 3σ':>9}{'p95 3σ':>9}  [mm, test grid vs truth]")
    for s in doc["summary"]:
        vals = "".join(f"{s[k]:>{w}.4f}" if k in s else f"{'-':>{w}}"
                       for k, w in (("mean_rms_mm", 10), ("p50_three_sigma_mm", 9), ("p95_three_sigma_mm", 9)))
        print(f"{s['design']:<14}{s['runs']:>6}{s['failed']:>7}{vals}")
    print(f"{args.out}" + (f", {args.html}" if args.html else "") + f": {doc['done']} runs in {doc['wall_time_s']:.1f} s "
          f"on {doc['engine']['kind']} ({doc['engine']['workers']} workers)")
    return 0


def cmd_fleet(args: argparse.Namespace) -> int:
    from kinematics.fleet import read_manifest, run_fleet

    from .study_report import render_fleet

    read_manifest(args.manifest)  # every manifest error before any worker is started

    def progress(done: int, total: int, row: dict) -> None:
        print(f"[{done} / {total}] {row['name']}: {row['status']}" + (f" ({row['error']})" if "error" in row else ""),
              file=sys.stderr)

    with _engine_args(args) as engine:
        doc = run_fleet(args.manifest, engine, progress)
    atomic_write(args.out, json.dumps(doc, indent=1, default=float) + "\n")
    if args.html:
        atomic_write(args.html, render_fleet(doc))
    print(f"{'entry':<22}{'robot':<12}{'model':<10}{'nominal':>9}{'before':>9}{'after':>9}  {'verdict':<17}top effect")
    for r in doc["entries"]:
        if r["status"] != "done":
            print(f"{r['name']:<22}{r['robot']:<12}{r['model']:<10}  failed: {r['error']}")
            continue
        print(f"{r['name']:<22}{r['robot']:<12}{r['model']:<10}{r['holdout_nominal_mm']:>9.4f}"
              f"{r['holdout_before_mm']:>9.4f}{r['holdout_after_mm']:>9.4f}  {r['verdict']:<17}{r['top_effect'] or '-'}")
    print(f"held-out RMS [mm]: nominal, calibrated --model, after the diagnosis' added effects; {args.out}"
          + (f", {args.html}" if args.html else "") + f": {doc['done']} entries in {doc['wall_time_s']:.1f} s")
    return 1 if doc["failed"] else 0


def cmd_serve(args: argparse.Namespace) -> int:
    import os

    from .server import Settings, run

    token = args.token or os.environ.get("COCKPIT_TOKEN")
    data_dir = Path(args.data_dir) if args.data_dir else Settings().data_dir
    hosts = [*args.allowed_host, *filter(None, os.environ.get("COCKPIT_ALLOWED_HOSTS", "").split(","))]
    run(Settings(data_dir=data_dir, host=args.host, port=args.port, token=token, headless=args.headless,
                 viser_port=args.viser_port, allowed_hosts=tuple(h.strip() for h in hosts)))
    # (create_app refuses a non-loopback host without a token: context.check_binding)
    return 0


def _engine_flags(s: argparse.ArgumentParser, default: str = "one per CPU") -> None:
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help=f"local dask workers (default: {default}; 0: in this process)")
    g.add_argument("--scheduler", help="address of a dask scheduler (tcp://HOST:8786) whose workers do the work")


def _robots_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("robots", help="list the built-in robots")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=cmd_robots)


def _simulate_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("simulate", help="simulate a laser-tracker collection on a hidden 'real' robot")
    s.add_argument("--robot", default="kr360-rail", help="built-in name or cell file (.toml)")
    s.add_argument("--poses", default="200", help="a number of random poses, or a pose file (CSV) measured in order")
    s.add_argument("--seed", type=_count_arg, default=0)
    s.add_argument("--effects", default="seed",
                   help="effects of the hidden robot: none, a preset (rigid, seed, full) or a spec")
    s.add_argument("--noise-mm", default="tracker", help="isotropic σ [mm], or 'tracker' (15 µm + 6 µm/m)")
    s.add_argument("--dropout", type=float, default=0.02, help="chance a visible target is not read")
    s.add_argument("--outliers", type=float, default=0.0, help="fraction of gross-error readings")
    s.add_argument("--magnitude", type=float, default=1.0, help="scale of the random effect sizes")
    s.add_argument("--temp-start", type=float, default=20.5, help="temperature at the start [°C]")
    s.add_argument("--temp-rise", type=float, default=1.0, help="temperature rise over 3 h [°C]")
    s.add_argument("--repeatability-deg", type=float, default=0.0,
                   help="the robot's repeatability: at each visit every joint lands off its command by N(0, σ) "
                        "[deg; mm for a prismatic joint] (the file records the command)")
    s.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="give a truth parameter (display units), e.g. joint_compliance.q2.c=0.003")
    s.add_argument("--out", required=True, help="measurement file to write")
    s.add_argument("--truth", help="truth parameter file (PARAMS.json format) to write")
    s.set_defaults(func=cmd_simulate)


def _predict_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("predict", help="predicted target and TCP positions for a pose file")
    s.add_argument("poses", help="pose file: pose + joint columns (a measurement file works too)")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--params", help="PARAMS.json (calibration or simulator truth); default: nominal robot")
    s.add_argument("--frame", choices=("world", "tracker"), default="world")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_predict)


def _poses_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("poses", help="generate a pose set in a working volume")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--volume", required=True, help="X0,Y0,Z0,X1,Y1,Z1 in mm, world frame")
    s.add_argument("--count", type=int, required=True)
    s.add_argument("--orientation-deg", type=float, default=30.0, help="spread of the tool orientation [deg]")
    s.add_argument("--rail", help="A,B: rail positions to use [mm]")
    s.add_argument("--method", choices=("random", "optimal"), default="random")
    s.add_argument("--model", default="seed", help="model spec the optimal set is chosen for")
    s.add_argument("--criterion", choices=("d", "i"), default="d",
                   help="optimal design: d = D-optimal (log det), i = I-optimal (prediction variance over the volume)")
    s.add_argument("--repeats", type=int, default=3,
                   help="configurations visited several times, spread over the collection (ISO 9283 repeatability; "
                        "0: none)")
    s.add_argument("--repeat-visits", type=int, default=3, help="visits of each repeated configuration in all")
    s.add_argument("--seed", type=_count_arg, default=0)
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_poses)


def _calibrate_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    s.add_argument("--seed", type=_count_arg, default=0, help="seed of the held-out split")
    s.add_argument("--select", choices=("none", "bic"), default="none",
                   help="automatic term selection (backward elimination by BIC)")
    s.add_argument("--coverage", metavar="R|auto", type=_coverage_arg,
                   help="fix the geometric parameters whose coverage ratio (training poses / poses over the joint "
                        "limits) is below R, or choose R by a leave-range-out cross-validation (auto); for models that "
                        "must extrapolate beyond the training joint ranges")
    s.add_argument("--extrapolation", choices=("auto",),
                   help="auto: choose among none, priors towards nominal and coverage ratios by a leave-block-out "
                        "cross-validation (a quarter of the training poses at each end of each joint's range held "
                        "back); for models that must extrapolate beyond the training joint ranges")
    s.add_argument("--from", dest="from_params", help="start from an earlier PARAMS.json; refit only --model's effects")
    s.add_argument("--out", required=True, help="PARAMS.json to write")
    s.add_argument("--report", help="REPORT.json to write")
    s.add_argument("--verbose", action="store_true", help="print solver progress")
    s.set_defaults(func=cmd_calibrate)


def _compensate_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("compensate", help="joint commands that put the real TCP on target poses")
    s.add_argument("targets", help="TARGETS.csv: pose, x, y, z [mm] + rx, ry, rz [deg] or qw, qx, qy, qz")
    s.add_argument("--params", required=True)
    s.add_argument("--robot", help="default: the robot named in PARAMS.json")
    s.add_argument("--frame", choices=("tracker", "world"), default="tracker",
                   help="frame of the targets: the tracker (cell measurement) frame the calibration is tied to, "
                        "or the calibrated model's world frame")
    s.add_argument("--tcp", help="the named TCP of the cell file to put on the targets (default: the first, TCP)")
    s.add_argument("--threads", type=_threads_arg, default=1,
                   help="split batches of targets over N of numba's threads (default 1; the same joints bit for bit)")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_compensate)


def _noise_mm_arg(text: str) -> float:
    """``--noise-mm``: σ per axis [mm], finite, > 0 and ≤ 10 mm (0 divided by zero, a negative or NaN σ gave a
    report with a negative or NaN floor)."""
    from kinematics.diagnosis import NOISE_MM_MAX

    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= NOISE_MM_MAX:
        raise argparse.ArgumentTypeError(f"expected σ per axis in mm, > 0 and <= {NOISE_MM_MAX:g}, got {text!r}")
    return value


def _whole_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: a whole number ≥ ``low`` (``--seed``: numpy refuses a negative seed with a traceback;
    ``--max-steps`` ≥ 0; ``--threads`` ≥ 1)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = low - 1
        if n < low:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got {text!r}")
        return n
    return parse


_count_arg, _threads_arg = _whole_at_least(0), _whole_at_least(1)


def _diagnose_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("diagnose", help="diagnose the sim-to-real gap of a model on measurements")
    s.add_argument("data", help="measurement file (CSV)")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--model", default="rigid", help="the current model: preset or spec")
    s.add_argument("--holdout", help="held-out measurement file (default: a seeded half of the poses, recorded)")
    s.add_argument("--noise-mm", type=_noise_mm_arg, help="σ per axis of a reading [mm] when the data cannot give the floor")
    s.add_argument("--holdout-tracker", choices=("same", "refit"), default="same",
                   help="refit: the held-out file was measured from another tracker station; its tracker frame (only) "
                        "is fitted again before each held-out figure")
    s.add_argument("--seed", type=_count_arg, default=0, help="seed of the held-out split")
    s.add_argument("--max-steps", type=_count_arg, default=6, help="most effects to add (each must pass its test)")
    s.add_argument("--out", required=True, help="REPORT.json")
    s.add_argument("--html", help="REPORT.html with plots")
    s.add_argument("--params-out", help="PARAMS.json of the final model (baseline + added effects, calibrated)")
    s.add_argument("--threads", type=_threads_arg,
                   help="threads of this process: the chain kernel's Jacobian and the score test's large products "
                        "(default: the CPUs it may run on; the same effects chosen on any number)")
    _engine_flags(s, "none, the refits run in this process")  # each step's candidate refits
    s.set_defaults(func=cmd_diagnose)


def _study_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("study", help="Monte-Carlo study: accuracy vs pose count and design over a volume")
    s.add_argument("--robot", default="kr360-rail")
    s.add_argument("--volume", required=True, help="X0,Y0,Z0,X1,Y1,Z1 in mm, world frame")
    s.add_argument("--count", required=True, help="pose counts N[,N…]")
    s.add_argument("--method", default="random", help="random|optimal[,…]")
    s.add_argument("--model", default="seed", help="the model calibrated in every run (preset or spec)")
    s.add_argument("--truth", default="seed", help="effects of the hidden robots (preset or spec), realistic sizes")
    s.add_argument("--runs", type=int, default=20, help="runs per design")
    s.add_argument("--seed", type=_count_arg, default=0)
    s.add_argument("--orientation-deg", type=float, default=30.0, help="spread of the tool orientation [deg]")
    s.add_argument("--grid", default="5,4,3", help="test poses per axis of the volume: NX,NY,NZ")
    s.add_argument("--noise-mm", default="tracker", help="tracker σ [mm] or 'tracker' (15 µm + 6 µm/m)")
    s.add_argument("--dropout", type=float, default=0.02, help="chance a visible target is not read")
    _engine_flags(s)
    s.add_argument("--out", required=True, help="STUDY.json")
    s.add_argument("--html", help="STUDY.html: the curve and the accuracy map (self-contained)")
    s.set_defaults(func=cmd_study)


def _fleet_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("fleet", help="calibrate and diagnose every entry of a fleet manifest")
    s.add_argument("manifest", help="MANIFEST.toml: [[entry]] tables with robot, data, model (see the README)")
    _engine_flags(s)
    s.add_argument("--out", required=True, help="FLEET.json")
    s.add_argument("--html", help="FLEET.html: the summary table")
    s.set_defaults(func=cmd_fleet)


def _serve_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("serve", help="the web cockpit: REST API, browser page and 3D scene")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (anything but loopback needs a token)")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--viser-port", type=int, default=8080, help="port of the 3D scene")
    s.add_argument("--headless", action="store_true", help="REST only: no 3D scene")
    s.add_argument("--data-dir", help="where the SQLite store lives (default ~/.local/share/cockpit or "
                                      "$COCKPIT_DATA_DIR)")
    s.add_argument("--token", help="API token (or $COCKPIT_TOKEN); required off loopback")
    s.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="a further name the server answers to in the Host header (repeatable; or $COCKPIT_ALLOWED_HOSTS, "
                        "comma-separated); loopback names and --host always")
    s.set_defaults(func=cmd_serve)


def _export_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("export", help="export the calibrated model as a URDF")
    s.add_argument("--params", required=True)
    s.add_argument("--robot", help="default: the robot named in PARAMS.json")
    s.add_argument("--urdf", required=True)
    s.set_defaults(func=cmd_export)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cockpit", description="Calibration cockpit for large serial robots.")
    sub = p.add_subparsers(dest="command", required=True)
    _robots_parser(sub)
    _simulate_parser(sub)
    _predict_parser(sub)
    _poses_parser(sub)
    _calibrate_parser(sub)
    _compensate_parser(sub)
    _diagnose_parser(sub)
    _study_parser(sub)
    _fleet_parser(sub)
    _serve_parser(sub)
    _export_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    limit_blas_threads()
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command != "serve":  # a command that computes and ends (the server's job processes do it themselves)
        keep_freed_memory()
    for attr in ("out", "truth", "report", "urdf", "html", "params_out"):
        val = getattr(args, attr, None)
        if val and Path(val).is_dir():
            parser.error(f"--{attr} {val} is a directory")
    try:
        return int(args.func(args))
    except FitFailed as exc:  # an absurd or non-converged fit: exit 3
        print(f"cockpit {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except CockpitError as exc:
        print(f"cockpit {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
