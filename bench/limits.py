"""Calibrations that know their limits (issue 21): how models calibrated on one set of poses predict another —
another day and joint range (UR10 series C → D), a simulated cell calibrated in a small volume and held out over
the full one — what the envelope flags, and whether each prediction's σ covers its error.

    python bench/limits.py [--data ../shared/data] [--only ur10,sim]

Per model: held-out RMS 3D [mm] (the tracker frame alone fitted again on the held-out data where it is another
day); how many held-out poses lie outside the training envelope; the share of held-out readings whose error lies
inside the 95 % interval of its σ (σ_tot² = σ_pred² + σ_noise² per axis, σ_noise from the training data's target
distances or the tracker's stated σ, |e|² / σ_tot² ≤ χ²₃(0.95)), inside and
outside the envelope (aim: 90–98 % inside, ≥ 85 % outside); the fitted parameters outside what real robots have.
The held-out data choose nothing: every model is fitted on the training data alone (the diagnosis' model too:
its held-out set is only scored).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from kinematics.calibrate import RIGID_EFFECTS, calibrate, refit_tracker  # noqa: E402
from kinematics.diagnosis import DiagnoseOptions, diagnose, noise_floor  # noqa: E402
from kinematics.envelope import Envelope, tcp_pose_world  # noqa: E402
from kinematics.errors import CockpitError  # noqa: E402
from kinematics.guard import calibrate_for_use  # noqa: E402
from kinematics.measurements import Dataset, read_measurements  # noqa: E402
from kinematics.model import FlexibleModel  # noqa: E402
from kinematics.model_error import CHI2_3_95, attach, model_sigma  # noqa: E402
from kinematics.plausibility import implausible  # noqa: E402
from kinematics.prediction import needed_context, point_sigma  # noqa: E402
from kinematics.robot import Robot, load_robot  # noqa: E402
from kinematics.threads import keep_freed_memory, limit_blas_threads  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
CHI2_95 = CHI2_3_95
VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])
SMALL = np.array([1.5, 1.8, 0.9, 2.5, 2.5, 1.5])


def score(model: FlexibleModel, hold: Dataset, sigma_noise: float, refit: bool) -> dict:
    """Held-out RMS, envelope flags and σ coverage of ``model`` on ``hold``."""
    seen = refit_tracker(model, hold) if refit else model
    pred = seen.predict(hold.q, hold.context(), frame="tracker").points[hold.obs_pose, hold.obs_target]
    e = pred - hold.xyz
    e3 = np.linalg.norm(e, axis=1)
    out = {"rms_mm": float(np.sqrt(np.mean(e3**2)) * 1e3), "implausible": len(implausible(model))}
    env = Envelope.from_json(model.envelope) if model.envelope else None
    outside = np.zeros(hold.n_poses, dtype=bool)
    if env is not None:
        tcp, z = tcp_pose_world(model.robot, hold.q, hold.context())
        judged = ("temp_c", "payload_kg") + (("time_s",) if "time_s" in needed_context(model, "tracker") else ())
        outside = np.array([bool(o) for o in env.outside(model.robot, hold.q, hold.context(), tcp, z, judged)])
    out["outside_poses"] = int(outside.sum())
    sig = point_sigma(model, hold.q, hold.context(), "tracker")
    s_par = np.zeros(hold.n_obs) if sig is None else sig[hold.obs_pose, hold.obs_target]
    s_mod = model_sigma(model.model_error, env, model, hold.q)
    s_tot = s_par if s_mod is None else np.sqrt(s_par**2 + s_mod[hold.obs_pose] ** 2)
    o = outside[hold.obs_pose]
    for key, s in (("par", s_par), ("tot", s_tot)):
        covered = e3**2 / (s**2 + sigma_noise**2) <= CHI2_95
        out[f"cover_in_{key}"] = float(covered[~o].mean()) if (~o).any() else float("nan")
        out[f"cover_out_{key}"] = float(covered[o].mean()) if o.any() else float("nan")
        out[f"sigma_mm_{key}"] = float(np.median(s) * 1e3)
    return out


def fit(robot: Robot, spec: str, train: Dataset, noise: float, keep_all: bool = False) -> FlexibleModel | str:
    """The calibrated model, as `cockpit calibrate` fits it (:func:`kinematics.guard.calibrate_for_use`: ``pin``,
    the effects the data cannot determine left out, those that extrapolate worse than rigid held, unless
    ``keep_all``), with its own error measured on ``train`` at the tracker's σ ``noise``
    (:func:`kinematics.model_error.attach`). Says what was left out or held."""
    try:
        cal = calibrate_for_use(FlexibleModel(robot, spec), train, None, keep_all=keep_all)
    except CockpitError as exc:
        return f"failed: {str(exc).splitlines()[0][:90]}"
    out = [u["effect"] for u in cal.report.get("held_unidentified", [])]
    held = cal.report.get("held_extrapolating", {}).get("held", [])
    if out or held:
        print(f"  {spec}: left out (undetermined) {', '.join(out) or 'none'}; held (extrapolate worse) "
              f"{', '.join(held) or 'none'}; kept rigid + "
              f"{' + '.join(e.label for e in cal.model.effects if e.effect not in RIGID_EFFECTS) or 'nothing'}",
              flush=True)
    attach(cal.model, train, noise)
    return cal.model


def table(title: str, rows: list[tuple[str, dict | str]], n_hold: int) -> None:
    print(f"== {title}")
    print(f"{'':<73}{'σ of the parameters':^27}{'σ with the model error':^27}")
    print(f"{'model':<52}{'held-out mm':>12}{'outside':>9}{'median':>9}{'95 % in':>9}{'95 % out':>9}"
          f"{'median':>9}{'95 % in':>9}{'95 % out':>9}{'implaus.':>9}")
    for name, r in rows:
        if isinstance(r, str):
            print(f"{name:<52}{r}")
            continue
        print(f"{name:<52}{r['rms_mm']:>12.3f}{r['outside_poses']:>5}/{n_hold:<3}"
              + "".join(f"{r[f'sigma_mm_{k}']:>9.4f}{100 * r[f'cover_in_{k}']:>8.0f}%{100 * r[f'cover_out_{k}']:>8.0f}%"
                        for k in ("par", "tot")) + f"{r['implausible']:>9}", flush=True)


def present(root: Path, *rel: str) -> list[Path] | None:
    """The data files under ``root``, or None (and a line saying so) when one is not there."""
    paths = [root / r for r in rel]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        print(f"skipped: {', '.join(map(str, missing))} not present")
        return None
    return paths


def ur10(root: Path) -> None:
    paths = present(root, "ur10-ipa/series_C.csv", "ur10-ipa/series_D.csv")
    if paths is None:
        return
    c_path, d_path = paths
    robot = load_robot("ur10-tmac")
    c, d = read_measurements(c_path, robot), read_measurements(d_path, robot)
    noise = 0.01e-3  # the T-Mac's σ per axis (../shared/data/README.md)
    rows: list[tuple[str, dict | str]] = []
    nominal = FlexibleModel(robot, "tracker_frame+smr_offset")
    cal = calibrate(nominal, c, None)
    attach(cal.model, c, noise)
    rows.append(("nominal (tracker frame + target)", score(cal.model, d, noise, True)))
    for spec, keep in (("rigid", False), ("rigid+joint_compliance", False),
                       ("rigid+joint_compliance+joint_harmonic(orders=2)", False), ("seed", False), ("seed", True),
                       ("full", False)):
        t0 = time.perf_counter()
        m = fit(robot, spec, c, noise, keep)
        name = f"{spec}{' --keep-all' if keep else ''} ({time.perf_counter() - t0:.0f} s)"
        rows.append((name, m if isinstance(m, str) else score(m, d, noise, True)))
    t0 = time.perf_counter()
    diag = diagnose(robot, c, d, "rigid", DiagnoseOptions(noise_mm=0.01, holdout_tracker="refit"))
    attach(diag.model, c, noise)
    label = "diagnosis: rigid + " + ", ".join(s["label"] for s in diag.report["steps"])
    rows.append((f"{label[:44]}… ({time.perf_counter() - t0:.0f} s)", score(diag.model, d, noise, True)))
    table(f"UR10 trained on series C ({c.n_poses} poses), scored on series D ({d.n_poses}, tracker refitted)", rows,
          d.n_poses)


def sim() -> None:
    from kinematics.poses import random_pose_set
    from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

    robot = load_robot("kr360-rail")
    rows: list[tuple[str, dict | str]] = []
    for label, truth_spec, spec, volume in (("seed truth, rigid, small volume", "seed", "rigid", SMALL),
                                            ("seed truth, seed, small volume", "seed", "seed", SMALL),
                                            ("seed truth, seed, whole volume", "seed", "seed", VOLUME)):
        rng = np.random.default_rng(7)
        truth = draw_truth(robot, effects_for(robot, truth_spec), rng)
        q_train = random_pose_set(robot, volume, 200, np.radians(35), rng).q
        q_hold = random_pose_set(robot, VOLUME, 300, np.radians(35), rng).q
        s = simulate(robot, np.vstack([q_train, q_hold]), truth, rng, SimOptions(noise="tracker"))
        n_tr = int(np.sum(np.unique(s.data.obs_pose) < len(q_train)))
        train, hold = s.data.subset(np.arange(n_tr)), s.data.subset(np.arange(n_tr, s.data.n_poses))
        # the noise σ per axis as the data give it (the SMRs' mutual distances): what a user's tracker has
        noise = (noise_floor(train)[0] or 15e-6)
        m = fit(robot, spec, train, noise)
        rows.append((label, m if isinstance(m, str) else score(m, hold, noise, False)))
        if spec == "rigid":
            diag = diagnose(robot, train, hold, spec)
            attach(diag.model, train, noise)
            rows.append((f"  diagnosis: rigid + {', '.join(x['label'] for x in diag.report['steps'])}"[:52],
                         score(diag.model, hold, noise, False)))
    table("simulated KR360 cells: 200 training poses, 300 held out over the whole volume", rows, 300)


def tiago(root: Path) -> None:
    """TIAGo: trained on FIGAROH's 37 postures, scored on the 62 of another day (no re-registration, as FIGAROH
    scores): the postures outside the training envelope flagged, the σ against their error."""
    from kinematics.extrapolation import posture_groups

    paths = present(root, "tiago-figaroh/train.csv", "tiago-figaroh/validation.csv")
    if paths is None:
        return
    tr_path, va_path = paths
    robot = load_robot("tiago-hand")
    train, val = read_measurements(tr_path, robot), read_measurements(va_path, robot)
    noise = 0.1e-3  # assumed (the markers are virtual points of one body: the data cannot give the floor)
    m = fit(robot, "rigid", train, noise)
    assert not isinstance(m, str), m
    assert m.envelope is not None
    env = Envelope.from_json(m.envelope)
    tcp, z = tcp_pose_world(robot, val.q, val.context())
    outside = np.array([bool(o) for o in env.outside(robot, val.q, val.context(), tcp, z)])
    e3 = np.linalg.norm(m.predict(val.q, val.context(), frame="tracker").points[val.obs_pose, val.obs_target]
                        - val.xyz, axis=1)
    sig = point_sigma(m, val.q, val.context(), "tracker")
    assert sig is not None
    s_par = sig[val.obs_pose, val.obs_target]
    s_mod = model_sigma(m.model_error, env, m, val.q)
    s_tot = np.sqrt(s_par**2 + (0.0 if s_mod is None else s_mod[val.obs_pose]) ** 2)
    print(f"== TIAGo rigid, trained on {train.n_poses} postures, scored on the {val.n_poses} of another day "
          "(all markers; no re-registration)")
    print(f"{'postures':<16}{'count':>6}{'flagged outside':>17}{'RMS mm':>8}{'σ med mm':>10}{'95 % covered':>14}")
    for name, mask in posture_groups(robot, train.q, val.q).items():
        r = mask[val.obs_pose]
        cov = float(np.mean(e3[r] ** 2 / (s_tot[r] ** 2 + noise**2) <= CHI2_95)) if r.any() else float("nan")
        print(f"{name:<16}{int(mask.sum()):>6}{int(outside[mask].sum()):>17}"
              f"{float(np.sqrt(np.mean(e3[r] ** 2)) * 1e3) if r.any() else float('nan'):>8.3f}"
              f"{float(np.median(s_tot[r]) * 1e3) if r.any() else float('nan'):>10.3f}{100 * cov:>13.0f}%", flush=True)


def main(argv: list[str] | None = None) -> None:
    limit_blas_threads()
    keep_freed_memory()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--only", default="ur10,sim,tiago")
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "limits", argv) as rec:
        _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> None:
    parts = set(args.only.split(","))
    if "sim" in parts:
        sim()
    if "ur10" in parts:
        ur10(args.data)
    if "tiago" in parts:
        tiago(args.data)


if __name__ == "__main__":
    main()
