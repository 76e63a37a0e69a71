"""Run-time accuracy round trip: calibrate, compensate target TCP poses, put the simulated true robot there.

    python bench/compensation.py [--quick] [--targets 200] [--seed 3]

A simulated true robot (the default cell, seed-like errors: geometry, joint offsets, eccentricity, joint and
link compliance under the 200 kg end effector, tracker placement; its three SMR nests off their nominal
positions by σ per axis) is measured on 200 poses with tracker noise σ = 15 µm; the ``seed`` model is
calibrated on them (100 more poses held out). Target TCP poses in the tracker frame come from other poses
the nominal robot reaches inside its joint limits (rail position given), placed in the real cell; compensated
IK on the calibrated model gives the joints; the true robot is put at those joints and its TCP (each named
TCP of the cell: ``TCP`` and ``TCP2`` 150 mm beside it) is compared with the target: position and
orientation error.

Three cases: nests known to ~0.2 mm and nothing stated in the cell file; the same with
``nest_tolerance_mm = 0.2``; nests measured on a CMM (true error σ 20 µm) with ``nest_tolerance_mm = 0.02``.
For each, what the calibration report says it cannot determine at the TCP, and how uncertain that is.

Then targets at the edge of the reach: the true robot's own TCP poses at configurations inside its limits with the
elbow 0.2-3 deg from straight (reachable by construction, many beyond the *nominal* arm's reach), compensated on
the calibrated model: the share reached, the true TCP error there, and why the others are not reached.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from kinematics.calibrate import calibrate
from kinematics.compensate import compensated_ik, model_for_tcp, tcp_error, tracker_placement
from kinematics.effects.smr_offset import SmrOffset
from kinematics.model import FlexibleModel
from kinematics.poses import random_pose_set
from kinematics.robot import Robot, load_robot
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate
from kinematics.threads import limit_blas_threads
from kinematics.transforms import make_T

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])
ORIENT = np.radians(40.0)
CASES = [("free nests (0.2 mm), no tolerance stated", 0.2, None),
         ("free nests (0.2 mm), nest_tolerance_mm = 0.2", 0.2, 0.2),
         ("CMM-measured nests (20 µm), nest_tolerance_mm = 0.02", 0.02, 0.02)]


def run_case(name: str, true_nest_mm: float, tol_mm: float | None, n_cal: int, n_targets: int, seed: int) -> dict:
    base = load_robot("kr360-rail")
    robot = base if tol_mm is None else replace(base, nest_sigma=(tol_mm * 1e-3,) * len(base.targets))
    rng = np.random.default_rng(seed)
    truth = draw_truth(robot, effects_for(robot, "seed"), rng)
    reg = truth.registry
    smr = np.concatenate([reg.select(SmrOffset.name, t) for t in robot.target_names])
    reg.values[smr] = rng.normal(0.0, true_nest_mm * 1e-3, len(smr))
    ps = random_pose_set(robot, VOLUME, n_cal + n_cal // 2, ORIENT, rng)
    data = simulate(robot, ps.q[:n_cal], truth, rng, SimOptions(noise=15e-6)).data
    hold = simulate(robot, ps.q[n_cal:], truth, rng, SimOptions(noise=15e-6)).data
    t0 = time.perf_counter()
    cal = calibrate(FlexibleModel(robot, "seed"), data, hold)
    t_cal = time.perf_counter() - t0
    rep = cal.report
    # targets: TCP poses of the nominal robot at poses inside its limits, the rail position given
    tg = random_pose_set(robot, VOLUME, n_targets, ORIENT, np.random.default_rng(seed + 1000))
    seed_q = np.zeros_like(tg.q)
    seed_q[:, 0] = tg.q[:, 0]
    # in the cell's tracker frame: where the nominal robot's TCP would be in the real cell
    T_tw = np.linalg.inv(tracker_placement(truth))
    out = {"name": name, "calibration_s": t_cal, "holdout_rms_mm": rep["holdout"]["calibrated"]["targets"]["rms_mm"],
           "tcps": {}, "uncertainty": rep["tcp_uncertainty"]}
    for tcp in [t.name for t in robot.tcps]:
        nom = model_for_tcp(FlexibleModel(robot, []), tcp).predict(tg.q, frame="world")
        T = T_tw[None] @ make_T(nom.R_tcp, nom.points[:, -1])
        model = model_for_tcp(cal.model, tcp)
        t0 = time.perf_counter()
        res = compensated_ik(model, T, seed_q, ["e1"], frame="tracker")
        dt = time.perf_counter() - t0
        e, _ = tcp_error(model_for_tcp(truth, tcp), res.q, T, frame="tracker")
        ok = res.reached
        pe = np.linalg.norm(e[ok, :3], axis=1) * 1e3
        re = np.degrees(np.linalg.norm(e[ok, 3:], axis=1))
        out["tcps"][tcp] = {"reached": int(ok.sum()), "targets": len(T), "reasons": [r for r in res.reason if r],
                            "pos_rms_mm": float(np.sqrt(np.mean(pe**2))), "pos_max_mm": float(pe.max()),
                            "rot_rms_deg": float(np.sqrt(np.mean(re**2))), "rot_max_deg": float(re.max()),
                            "model_residual_um": float(res.pos_err[ok].max() * 1e6), "ik_s": dt}
    out["stretched"] = _stretched(robot, truth, cal.model, n_targets, seed)
    return out


def _stretched(robot: Robot, truth: FlexibleModel, model: FlexibleModel, n: int, seed: int) -> dict:
    """Compensation of the true robot's own TCP poses with the elbow nearly straight (TCP ``TCP``)."""
    from kinematics.analytic_ik import arm_of, near_stretched, solve_branches

    arm = arm_of(robot)
    assert arm is not None
    q = near_stretched(robot, arm, n, np.random.default_rng(seed + 2000))
    p = truth.predict(q, frame="tracker")
    T = make_T(p.R_tcp, p.points[:, -1])
    T_w = truth.predict(q, frame="world")
    br = solve_branches(robot, arm, make_T(T_w.R_tcp, T_w.points[:, -1]) @ np.linalg.inv(robot.T_flange_tcp),
                        q[:, :arm.n_pre], q)
    seed_q = np.zeros_like(q)
    seed_q[:, :arm.n_pre] = q[:, :arm.n_pre]
    res = compensated_ik(model, T, seed_q, [j.name for j in robot.joints[:arm.n_pre]], frame="tracker")
    e, _ = tcp_error(truth, res.q, T, frame="tracker")
    pe = np.linalg.norm(e[:, :3], axis=1) * 1e3
    p_w = T_w.points[:, -1]
    inside = np.all((p_w >= VOLUME[:3]) & (p_w <= VOLUME[3:]), axis=1) & res.reached
    rms = lambda m: float(np.sqrt(np.mean(pe[m] ** 2))) if m.any() else float("nan")  # noqa: E731
    return {"targets": n, "nominal_none": int((~br.exists.any(axis=1)).sum()), "reached": int(res.reached.sum()),
            "pos_rms_mm": rms(res.reached), "inside": int(inside.sum()), "inside_rms_mm": rms(inside),
            "reasons": [r for r in res.reason if r]}


def _fmt(v: float | None, unit: str) -> str:
    return "unbounded" if v is None else f"{v:.4f} {unit}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--targets", type=int, default=200)
    ap.add_argument("--seed", type=int, default=3)
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "compensation", argv) as rec:
        _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> None:
    n_cal, n_t = (60, 20) if args.quick else (200, args.targets)
    print(f"== compensation round trip: seed-like true robot, `seed` calibrated on {n_cal} poses (σ = 15 µm), "
          f"{n_t} target TCP poses the nominal robot reaches inside its limits (rail given)")
    limit_blas_threads()
    for case in CASES:
        r = run_case(*case, n_cal, n_t, args.seed)
        print(f"\n-- {r['name']}: held-out SMR RMS {r['holdout_rms_mm']:.4f} mm "
              f"(calibration {r['calibration_s']:.1f} s)")
        print(f"{'TCP':<6}{'reached':>10}{'pos RMS mm':>12}{'pos max mm':>12}{'rot RMS deg':>13}"
              f"{'rot max deg':>13}{'model µm':>10}{'IK s':>8}")
        for tcp, s in r["tcps"].items():
            print(f"{tcp:<6}{s['reached']:>5}/{s['targets']:<4}{s['pos_rms_mm']:>12.4f}{s['pos_max_mm']:>12.4f}"
                  f"{s['rot_rms_deg']:>13.5f}{s['rot_max_deg']:>13.5f}{s['model_residual_um']:>10.4f}"
                  f"{s['ik_s']:>8.2f}")
            for why in s["reasons"][:5]:
                print(f"      not reached: {why}")
        st = r["stretched"]
        print(f"  edge of the reach (elbow 0.2-3 deg from straight, the true robot's own TCP poses; "
              f"{st['nominal_none']} of them beyond the nominal arm on every branch): reached {st['reached']}/"
              f"{st['targets']} ({100 * st['reached'] / st['targets']:.0f} %); true TCP error RMS "
              f"{st['pos_rms_mm']:.4f} mm ({st['inside_rms_mm']:.4f} mm for the {st['inside']} inside the "
              "calibrated volume, the rest extrapolate)")
        for why in st["reasons"][:5]:
            print(f"      not reached: {why}")
        u = r["uncertainty"]
        for t in u["tcps"]:
            for d in t["undetermined"]:
                sig = _fmt(d.get("sigma_mm"), "mm") if d["kind"] == "translation" else _fmt(d.get("sigma_deg"),
                                                                                              "deg")
                print(f"  report, {t['tcp']}: undetermined {d['what']}; σ {sig}")
            sp, sr = t["sigma_position_mm"], t["sigma_rotation_deg"]
            print(f"  report, {t['tcp']}: σ position x/y/z " + " / ".join(_fmt(sp[a], "mm") for a in "xyz")
                  + "; rotation rx/ry/rz " + " / ".join(_fmt(sr[a], "deg") for a in ("rx", "ry", "rz")))


if __name__ == "__main__":
    main()
