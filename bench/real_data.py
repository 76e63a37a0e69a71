"""Real data: calibrations of ../shared/data beside the reference figures of its README.

    python bench/real_data.py [--data ../shared/data]

- ur10-ipa series C: 1,000 random training poses, the other 1,773 held out (seeded split). Reference (an
  independent rigid fit): held-out RMS 0.99 mm nominal (tracker frame and target fitted), 0.49 mm rigid.
- tiago-figaroh: train 37 postures, validation 62 (another day), fitted and scored like FIGAROH on one marker,
  BL (position only), no re-registration on the validation day. Reference (FIGAROH, on its own URDF):
  registration only 3.37 / 4.87 mm, joint offsets 2.88 / 4.23 mm, 31 geometric parameters 1.64 / 3.07 mm; by
  validation posture group (repeated / new inside the training ranges / out of range) 2.34 / 2.84 / 5.31 mm.
  Beside them: rigid with 4 markers in the fit (scored on BL); rigid without arm_7's axis tilt (FIGAROH's parameter
  set, to compare); rigid with a prior towards nominal, σ a priori or chosen by a leave-range-out cross-validation
  inside the 37 training postures (folds: the 3 lowest / highest postures of each joint); rigid with the geometric
  parameters of poor coverage fixed (kinematics/extrapolation.py), the ratio chosen by the same cross-validation;
  `--extrapolation auto`: one of all those, chosen by a leave-block-out cross-validation (a quarter of the
  training postures at each end of each joint's range held back).
  The validation postures never choose anything.

- extrapolation check (only with --extrapolation-check): `--extrapolation auto` on the UR10 (rigid), series C's
  split (well spread: no harm) and series C → D (tracker refitted), vs rigid.
- coverage check (only with --coverage-check): `--coverage` 0.5 and auto on the UR10 (series C, rigid) vs none.
- diagnosis time (not with --quick; alone with --diagnosis-time): `cockpit diagnose --model rigid` on series C
  half held out, and on series C whole with series D held out (tracker refitted): CPU and wall seconds, load.

RMS = root mean square of the 3D error over all held-out target observations [mm] (gross errors included).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from kinematics.calibrate import calibrate
from kinematics.extrapolation import COVERAGE_RATIOS, N_END, extrapolate
from kinematics.measurements import read_measurements
from kinematics.model import FlexibleModel
from kinematics.registration import register
from kinematics.robot import load_robot
from kinematics.threads import available_cpus, keep_freed_memory, limit_blas_threads

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
FIGAROH_TOL_DEG = 2.0
"""A tolerance [deg] on the training joint ranges that reproduces FIGAROH's posture groups (37 / 16 / 9)."""


def _row(label: str, cal, t: float, ref: str) -> None:
    h = cal.report["holdout"]
    print(f"{label:<42}{cal.report['n_parameters_fitted']:>6}{cal.result.rms * 1e3:>10.3f}"
          f"{h['calibrated']['all_targets']['rms_mm']:>10.3f}{h['calibrated']['targets']['rms_mm']:>10.3f}"
          f"{t:>8.1f}   {ref}")


def _header() -> None:
    print(f"{'model':<42}{'fitted':>6}{'train':>10}{'held-out':>10}{'no gross':>10}{'s':>8}   reference")


def _series_c_split(root: Path):
    """(robot, training, held-out) of series C: 1,000 seeded random training poses, the rest held out; None (said)
    when the file is not there."""
    path = root / "ur10-ipa" / "series_C.csv"
    if not path.is_file():
        print(f"skipped: {path} is not present")
        return None
    robot = load_robot("ur10-tmac")
    data = read_measurements(path, robot)
    idx = np.random.default_rng(0).permutation(data.n_poses)
    return robot, data.subset(np.sort(idx[:1000])), data.subset(np.sort(idx[1000:]))


def ur10(root: Path, quick: bool) -> None:
    split = _series_c_split(root)
    if split is None:
        return
    robot, train, hold = split
    print(f"== ur10-ipa series C: {train.n_poses} training poses, {hold.n_poses} held out (RMS 3D, mm)")
    _header()
    specs = [("rigid", "none", "0.49 (rigid)"), ("seed", "none", ""), ("full", "none", "")]
    if not quick:
        specs.append(("seed", "bic", ""))
    first = True
    for spec, sel, ref in specs:
        t0 = time.perf_counter()
        cal = calibrate(FlexibleModel(robot, spec), train, hold, select=sel)
        if first:
            nominal = cal.report["holdout"]["nominal"]["all_targets"]["rms_mm"]
            print(f"{'nominal (tracker frame + target fitted)':<42}{'':>6}{'':>10}{nominal:>10.3f}{'':>10}{'':>8}"
                  "   0.99")
            first = False
        _row(spec + (" + BIC term selection" if sel == "bic" else ""), cal, time.perf_counter() - t0, ref)
        if sel == "bic":
            dropped = [s["term"] for s in cal.selection if s["action"] == "dropped"]
            print(f"  dropped by BIC: {', '.join(dropped) if dropped else 'none'}")


PRIOR_MM = (0.3, 1.0, 3.0, 10.0)
PRIOR_DEG = (0.03, 0.1, 0.3, 1.0)
"""The grid of prior σ (lengths [mm] × angles [deg]) the leave-range-out cross-validation chooses from."""
ARM_7_TILT = ("link_geometry.arm_7_joint.rx", "link_geometry.arm_7_joint.ry")
"""What FIGAROH's parameter set lacks: its QR looks at the tool frame's origin, which lies on arm_7's axis, so the
tilt of that axis (seen only through the marker's lever arm) is not in its parameter set."""


def _bl_rms(model, data, poses: np.ndarray | None = None) -> float:
    from kinematics.residuals import residuals

    e = np.linalg.norm(residuals(model, data, jacobian=False).r.reshape(-1, 3), axis=1)
    if poses is not None:
        e = e[np.isin(data.obs_pose, np.flatnonzero(poses))]
    return float(np.sqrt(np.mean(e**2)) * 1e3) if len(e) else float("nan")


def _label(prior: tuple[float, float] | None) -> str:
    return "none" if prior is None else f"{prior[0] * 1e3:g} mm, {np.degrees(prior[1]):g}°"


def _prior(robot, prior: tuple[float, float] | None):
    """A candidate: rigid with a prior towards nominal of σ (length [m], angle [rad]) on the geometry."""
    from kinematics.extrapolation import geometric_prior

    return lambda _d: FlexibleModel(robot, "rigid") if prior is None else \
        geometric_prior(FlexibleModel(robot, "rigid"), *prior)


def _choices(robot, train, quick: bool = False) -> tuple[dict, dict]:
    """Leave-range-out CV over the training postures (BL): the prior σ, and the coverage ratio (validation: none).
    ``quick``: two values of each (a smoke run of the code path, not the figures)."""
    from kinematics.extrapolation import choose, covered, range_folds

    folds = range_folds(train.q, N_END)
    priors = [None] + ([(1e-3, np.radians(0.1))] if quick else
                       [(mm * 1e-3, np.radians(dg)) for mm in PRIOR_MM for dg in PRIOR_DEG])
    ratios = (0.0, 0.5) if quick else COVERAGE_RATIOS
    best_p, s_p = choose({p: _prior(robot, p) for p in priors}, train, folds)  # type: ignore[misc]
    best_c, s_c = choose({r: (lambda d, r=r: covered(robot, "rigid", d, r)) for r in ratios},  # type: ignore[misc]
                         train, folds)
    return {"best": best_p, "scores": s_p}, {"best": best_c, "scores": s_c}


def _tiago_rows(robot, train, train4, chosen_p, chosen_c) -> list[tuple]:
    """(label, data to fit, candidate, FIGAROH's figures)."""
    from kinematics.extrapolation import covered

    def spec(s, drop=()):
        def make(_d):
            m = FlexibleModel(robot, s)
            m.registry.active[[m.registry.index(n) for n in drop]] = False
            return m
        return make
    return [("registration (frame + marker)", train, spec("tracker_frame+smr_offset"), "3.37 / 4.87"),
            ("+ joint offsets", train, spec("tracker_frame+smr_offset+joint_offset"), "2.88 / 4.23"),
            ("rigid (complete geometric)", train, spec("rigid"), "1.64 / 3.07; 2.34 / 2.84 / 5.31"),
            ("rigid, 4 markers in the fit", train4, spec("rigid"), ""),
            ("rigid without arm_7's tilt (FIGAROH's set)", train, spec("rigid", ARM_7_TILT), "(its rule, not ours)"),
            ("rigid, prior towards nominal (1 mm, 0.1°)", train, _prior(robot, (1e-3, np.radians(0.1))),
             "(a priori σ)"),
            (f"rigid, prior by CV ({_label(chosen_p)})", train, _prior(robot, chosen_p), "(σ chosen on train)"),
            (f"rigid, coverage ≥ {chosen_c:g} (by CV)", train, lambda d: covered(robot, "rigid", d, chosen_c),
             "(ratio chosen on train)")]


def _extrapolation(robot, train, quick: bool) -> tuple:
    """``--extrapolation auto`` on the training postures (BL): the rigid model made the chosen candidate, the
    report entry, wall and CPU seconds (``quick``: two candidates, a smoke run)."""
    from kinematics.extrapolation import extrapolation_candidates

    cands = extrapolation_candidates()
    t0, c0 = time.perf_counter(), time.process_time()
    model = FlexibleModel(robot, "rigid")
    ext = extrapolate(model, train, cands=[cands[0], cands[6]] if quick else None)
    return model, ext, time.perf_counter() - t0, time.process_time() - c0


def _print_extrapolation(ext: dict, wall: float, cpu: float) -> None:
    cv = ext["cv_rms_mm"]
    reach = [r["beyond"] for r in ext["fold_reach"] if r["unit"] == "deg"]
    print(f"   --extrapolation auto: leave-block-out CV ({ext['folds']} folds of {ext['fold_poses']} postures, a "
          f"quarter at each end of each joint; they lie {np.median(reach):.0f}° (median), up to {max(reach):.0f}° "
          f"beyond the fold's range; {wall:.0f} s wall, {cpu:.0f} s CPU, load {os.getloadavg()[0]:.1f}): chose "
          f"{ext['chosen']}; CV RMS " + ", ".join(_mm(k, v) for k, v in sorted(cv.items(), key=_by_cv)))


def _by_cv(kv: tuple[str, float | None]) -> float:
    """Candidates by CV RMS, those whose fold refit failed (None) last."""
    return float("inf") if kv[1] is None else kv[1]


def _mm(label: str, v: float | None, digits: int = 2) -> str:
    return f"{label}: " + ("refit failed" if v is None else f"{v:.{digits}f}")


def tiago(root: Path, quick: bool = False) -> None:
    """Like for like with FIGAROH: fitted and scored on ONE marker, BL (position), train / validation (``quick``:
    the cross-validated choices from two values each)."""
    from kinematics.extrapolation import coverage, posture_groups

    tr, va = root / "tiago-figaroh" / "train.csv", root / "tiago-figaroh" / "validation.csv"
    if not tr.is_file() or not va.is_file():
        print(f"skipped: {tr.parent} is not present")
        return
    robot = load_robot("tiago-hand")
    train4, hold = read_measurements(tr, robot), read_measurements(va, robot)
    bl = robot.target_names.index("BL")
    train, hold = (d.without_readings(d.obs_target != bl) for d in (train4, hold))
    groups = posture_groups(robot, train.q, hold.q)
    figaroh = posture_groups(robot, train.q, hold.q, np.radians(FIGAROH_TOL_DEG))["out of range"]
    t0, c0 = time.perf_counter(), time.process_time()
    cp, cc = _choices(robot, train, quick)
    t_cv, c_cv = time.perf_counter() - t0, time.process_time() - c0
    ext_model, ext, t_ext, c_ext = _extrapolation(robot, train, quick)
    print(f"== tiago-figaroh, marker BL only (like for like with FIGAROH): train {train.n_poses} postures, "
          f"validation {hold.n_poses} ({', '.join(f'{int(g.sum())} {k}' for k, g in groups.items())}); RMS 3D, mm")
    print(f"   leave-range-out CV over the training postures ({2 * train.q.shape[1]} folds of the {N_END} lowest / "
          f"highest postures of each joint; {t_cv:.0f} s wall, {c_cv:.0f} s CPU, load {os.getloadavg()[0]:.1f}):")
    print(f"   prior σ {_label(cp['best'])} (CV RMS {cp['scores'][cp['best']] * 1e3:.2f} mm; none "
          f"{cp['scores'][None] * 1e3:.2f}; 1 mm, 0.1°: {cp['scores'][(1e-3, np.radians(0.1))] * 1e3:.2f}); "
          f"coverage ratio {cc['best']:g} (CV RMS "
          + ", ".join(f"{r:g}: {v * 1e3:.2f}" for r, v in cc["scores"].items()) + ")")
    _print_extrapolation(ext, t_ext, c_ext)
    print(f"{'model':<46}{'fitted':>7}{'train':>8}{'valid.':>8}{'repeated':>10}{'new in':>8}{'out of':>8}"
          f"{'out (9)':>9}   FIGAROH (train / valid. / groups)")
    rows = _tiago_rows(robot, train, train4, cp["best"], cc["best"])
    rows.append((f"rigid, --extrapolation auto ({ext['chosen']})", train, lambda _d: ext_model,
                 "(chosen on train, block CV)"))
    for label, data, make, ref in rows:
        model = make(data)
        cal = calibrate(model, data, None)
        g = [_bl_rms(model, hold, m) for m in groups.values()]
        print(f"{label:<46}{cal.report['n_parameters_fitted']:>7}{_bl_rms(model, train):>8.3f}"
              f"{_bl_rms(model, hold):>8.3f}{g[0]:>10.3f}{g[1]:>8.3f}{g[2]:>8.3f}{_bl_rms(model, hold, figaroh):>9.3f}"
              f"   {ref}")
    print(f"   out (9): the {int(figaroh.sum())} postures more than {FIGAROH_TOL_DEG:g}° outside the training ranges "
          "(that tolerance reproduces FIGAROH's 37 / 16 / 9 split; any value in 1.9–3.9° does)")
    reg = FlexibleModel(robot, "rigid")
    register(reg, train)
    print("   coverage (training pivot / pivot over the joint limits), lowest: " + ", ".join(
        f"{c['parameter'].split('.', 1)[1]} {c['ratio']:.3f}" for c in coverage(reg, train).to_json(6)))


def coverage_check(root: Path) -> None:
    """`--coverage` on a well-spread calibration (UR10 series C, the split of :func:`ur10`, rigid): what a fixed
    ratio and `auto` fix and what they cost held out (a general method must not damage a calibration it does not
    help). CPU and wall seconds of `auto`, with the load."""
    from kinematics.extrapolation import covered, fix_uncovered

    split = _series_c_split(root)
    if split is None:
        return
    robot, train, hold = split
    print(f"== ur10-ipa series C, rigid, --coverage: {train.n_poses} training poses, {hold.n_poses} held out")
    for ratio in (None, 0.5, "auto"):
        load0, t0, c0 = os.getloadavg()[0], time.perf_counter(), time.process_time()
        if isinstance(ratio, str):
            model = FlexibleModel(robot, "rigid")
            cov = fix_uncovered(model, train, "auto")
            label = f"auto (chose {cov['ratio']:g}; {len(cov['uncovered'])} fixed)"
        else:
            model = covered(robot, "rigid", train, ratio)
            label = "none" if ratio is None else f"{ratio:g}"
        cal = calibrate(model, train, hold)
        print(f"   coverage {label:<28} fitted {cal.report['n_parameters_fitted']:>3}   held-out "
              f"{cal.report['holdout']['calibrated']['all_targets']['rms_mm']:.3f} mm   {time.perf_counter() - t0:.0f} s "
              f"wall, {time.process_time() - c0:.0f} s CPU, load {(load0 + os.getloadavg()[0]) / 2:.1f}", flush=True)


def extrapolation_check(root: Path) -> None:
    """`--extrapolation auto` on the UR10 (rigid): series C's seeded 1,000 / 1,773 split (well spread: it must do
    no harm) and series C → series D (another day, the tracker frame refitted: D's joints go beyond C's ranges),
    beside rigid. CPU and wall seconds of auto, with the load."""
    split = _series_c_split(root)
    d_path = root / "ur10-ipa" / "series_D.csv"
    if split is None or not d_path.is_file():
        print(f"skipped: {d_path} is not present")
        return
    robot, train, hold = split
    c = read_measurements(root / "ur10-ipa" / "series_C.csv", robot)
    d = read_measurements(d_path, robot)
    print("== ur10-ipa, rigid, --extrapolation auto (leave-block-out CV over the training poses) vs none")
    for case, tr, ho, tracker in (("series C 1,000 → 1,773 (well spread)", train, hold, "same"),
                                  ("series C → series D, tracker refitted", c, d, "refit")):
        for auto in (False, True):
            load0, t0, c0 = os.getloadavg()[0], time.perf_counter(), time.process_time()
            model = FlexibleModel(robot, "rigid")
            label = "rigid"
            if auto:
                ext = extrapolate(model, tr)
                cv = ext["cv_rms_mm"]
                label = f"auto: {ext['chosen']} (CV {cv[ext['chosen']]:.3f}; {_mm('none', cv['none'], 3)} mm)"
            cal = calibrate(model, tr, ho, holdout_tracker=tracker)
            print(f"   {case:<40}{label:<52} fitted {cal.report['n_parameters_fitted']:>3}   held-out "
                  f"{cal.report['holdout']['calibrated']['all_targets']['rms_mm']:.3f} mm   "
                  f"{time.perf_counter() - t0:.0f} s wall, {time.process_time() - c0:.0f} s CPU, load "
                  f"{(load0 + os.getloadavg()[0]) / 2:.1f}", flush=True)


def diagnosis_time(root: Path) -> None:
    """Time of `cockpit diagnose --model rigid --noise-mm 0.01` on the UR10: series C half held out (seeded, as
    the CLI splits), and series C whole (2,773 training poses) with series D (632, another day) held out, tracker
    refitted — the size of the "3,000 + 3,000 poses" target of issue 10 on the training side, where the cost is.
    CPU seconds (this process) and wall seconds, with the load average: on a shared machine wall time says little."""
    from app.services import train_holdout
    from kinematics.diagnosis import DiagnoseOptions, diagnose
    from kinematics.warmup import compile_kernels

    c_path, d_path = root / "ur10-ipa" / "series_C.csv", root / "ur10-ipa" / "series_D.csv"
    if not (c_path.is_file() and d_path.is_file()):
        print(f"skipped: {c_path} or {d_path} is not present")
        return
    robot = load_robot("ur10-tmac")
    c, d = read_measurements(c_path, robot), read_measurements(d_path, robot)
    train, hold, _ = train_holdout(c, None, 0.5, 0)
    assert hold is not None
    print("== ur10-ipa diagnosis time (cockpit diagnose --model rigid --noise-mm 0.01; aim ≤ 60 s)")
    print(f"numba kernels compiled, or loaded from their cache, first (once per install; not in the times below): "
          f"{compile_kernels(parallel=False):.1f} s")
    print(f"{'case':<44}{'train':>6}{'held':>6}{'cpu s':>8}{'wall s':>8}{'load':>6}{'held-out mm':>13}   added")
    for label, tr, ho, tracker in (("series C, half held out (seeded)", train, hold, "same"),
                                   ("series C → series D, tracker refitted", c, d, "refit")):
        load0 = os.getloadavg()[0]
        t0, w0 = time.process_time(), time.perf_counter()
        opts = DiagnoseOptions(noise_mm=0.01, holdout_tracker=tracker, threads=available_cpus())  # as the CLI
        diag = diagnose(robot, tr, ho, "rigid", opts)
        cpu, wall = time.process_time() - t0, time.perf_counter() - w0
        rep = diag.report
        print(f"{label:<44}{tr.n_poses:>6}{ho.n_poses:>6}{cpu:>8.1f}{wall:>8.1f}{(load0 + os.getloadavg()[0]) / 2:>6.1f}"
              f"{rep['baseline']['holdout_rms_mm']:>6.3f} → {rep['verdict']['remaining_rms_mm']:.3f}   "
              f"{', '.join(s['label'] for s in rep['steps']) or '-'}", flush=True)


def main(argv: list[str] | None = None) -> None:
    limit_blas_threads()
    keep_freed_memory()  # as `cockpit diagnose` does (kinematics/threads.py)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--diagnosis-time", action="store_true",
                    help="only the UR10 diagnosis timing (series C half split, and C → D)")
    ap.add_argument("--coverage-check", action="store_true",
                    help="only `--coverage` on the UR10 (series C, rigid): fixed ratio and auto vs none")
    ap.add_argument("--extrapolation-check", action="store_true",
                    help="only `--extrapolation auto` on the UR10 (series C split, series C → D) vs rigid")
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "real_data", argv) as rec:
        _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> None:
    if args.coverage_check:
        coverage_check(args.data)
        return
    if args.extrapolation_check:
        extrapolation_check(args.data)
        return
    if args.diagnosis_time:
        diagnosis_time(args.data)
        return
    ur10(args.data, args.quick)
    tiago(args.data, args.quick)
    if not args.quick:
        diagnosis_time(args.data)


if __name__ == "__main__":
    main()
