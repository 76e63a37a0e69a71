"""Many effects at once (issue 24): how close the diagnosis' model comes to the truth on poses it never saw.

    python bench/many_effects.py [--seeds 1,2,3] [--poses 200]

The hidden robot has the seed's effects (rigid errors, encoder eccentricity, joint compliance at q2 and q3, link
bending at q1 and q2) and, beside them, link bending at q3, gear errors of two orders (2 and 5 per turn) at q2 and
q3, a rail wave (straightness, cubic) and thermal growth over a 1 °C drift. It is diagnosed from the ``seed``
model on 200 training poses (300 held out, as bench/diagnosis.py). The figure is the RMS 3D distance between the
final model's and the truth's targets at 300 *new* poses (noise-free, the tracker frame, the held-out poses'
conditions): what the model would predict wrong. The same is printed for the truth = ``seed`` alone (the model
that has every effect of the truth: the figure then measures only what 200 noisy poses can determine). Beside the
diagnosis' model, the column *truth's effects* calibrates the truth's own effect set on the same training poses: what
the data can give when the structure is known, the floor under the diagnosis' figure; *no thermal* the same without
the thermal growth: the held-out and new poses lie up to ~1 °C above the training poses' temperatures, and a drift
of 1.2 °C over the training collection is too small for the diagnosis to find significant (it then extrapolates
the temperature as a model without it). Aim ≤ 0.015 mm (moonshot 0.010).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchjson  # noqa: E402
from diagnosis import VOLUME  # noqa: E402

from kinematics.calibrate import calibrate  # noqa: E402
from kinematics.diagnosis import diagnose  # noqa: E402
from kinematics.model import Context, FlexibleModel  # noqa: E402
from kinematics.poses import random_pose_set  # noqa: E402
from kinematics.robot import load_robot  # noqa: E402
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate  # noqa: E402
from kinematics.threads import keep_freed_memory, limit_blas_threads  # noqa: E402

MANY = "seed+link_compliance@q3+joint_harmonic@q2,q3(orders=2,5)+rail_straightness@e1+thermal_expansion"


def truth_distance_mm(model, truth, q: np.ndarray, ctx: Context) -> float:
    """RMS 3D distance [mm] of the targets the model and the truth predict at ``q`` (tracker frame)."""
    a = model.predict(q, ctx, frame="tracker").points[:, :-1]
    b = truth.predict(q, ctx, frame="tracker").points[:, :-1]
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))) * 1e3)


def run(robot, truth_spec: str, seed: int, n_train: int) -> dict:
    rng = np.random.default_rng(seed)
    truth = draw_truth(robot, effects_for(robot, truth_spec), rng, 1.0)
    q_train = random_pose_set(robot, VOLUME, n_train, np.radians(35), rng).q
    q_hold = random_pose_set(robot, VOLUME, 300, np.radians(35), rng).q
    q_new = random_pose_set(robot, VOLUME, 300, np.radians(35), rng).q
    sim = simulate(robot, np.vstack([q_train, q_hold]), truth, rng, SimOptions(noise="tracker", temp_rise_c=1.0))
    n_tr = int(np.sum(np.unique(sim.data.obs_pose) < len(q_train)))
    train, hold = sim.data.subset(np.arange(n_tr)), sim.data.subset(np.arange(n_tr, sim.data.n_poses))
    t0 = time.perf_counter()
    d = diagnose(robot, train, hold, "seed")
    dt = time.perf_counter() - t0
    # the new poses under the held-out poses' conditions (time and temperature of the collection's second part)
    k = np.arange(len(q_new)) % hold.n_poses
    ctx = Context(time_s=None if hold.time_s is None else hold.time_s[k],
                  temp_c=None if hold.temp_c is None else hold.temp_c[k])
    rep = d.report
    oracle = calibrate(FlexibleModel(robot, truth_spec), train, None, pin=True)
    cold = "+".join(x for x in truth_spec.split("+") if not x.startswith("thermal_expansion"))
    no_thermal = oracle if cold == truth_spec else calibrate(FlexibleModel(robot, cold), train, None, pin=True)
    return {"oracle_mm": truth_distance_mm(oracle.model, truth, q_new, ctx),
            "no_thermal_mm": truth_distance_mm(no_thermal.model, truth, q_new, ctx),
            "added": [f"{s['effect']}@{s['location']}" for s in rep["steps"]], "status": rep["verdict"]["status"],
            "truth_mm": truth_distance_mm(d.model, truth, q_new, ctx),
            "baseline_truth_mm": truth_distance_mm(d.baseline, truth, q_new, ctx),
            "holdout_mm": rep["verdict"]["remaining_rms_mm"], "floor_mm": rep["noise_floor_mm"], "seconds": dt}


def main(argv: list[str] | None = None) -> None:
    limit_blas_threads()
    keep_freed_memory()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--poses", type=int, default=200, help="training poses")
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "many_effects", argv) as rec:
        _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> None:
    robot = load_robot("kr360-rail")
    print(f"{'truth':<8} {'seed':>4}  {'model vs truth':>14} {'seed model':>10} {'held-out':>8} {'floor':>6} "
          f"{'truth fx':>8} {'no therm':>8} {'verdict':<17} added")
    for name, spec in (("many", MANY), ("seed", "seed")):
        got, best, cold = [], [], []
        for s in (int(x) for x in args.seeds.split(",")):
            r = run(robot, spec, s, args.poses)
            got.append(r["truth_mm"])
            best.append(r["oracle_mm"])
            cold.append(r["no_thermal_mm"])
            print(f"{name:<8} {s:>4}  {r['truth_mm']:>11.4f} mm {r['baseline_truth_mm']:>7.4f} mm "
                  f"{r['holdout_mm']:>8.4f} {r['floor_mm']:>6.4f} {r['oracle_mm']:>8.4f} {r['no_thermal_mm']:>8.4f} "
                  f"{r['status']:<17} "
                  f"{', '.join(r['added']) or '-'}"
                  f"  ({r['seconds']:.0f} s)", flush=True)
        aim = "≤ 0.015 mm (moonshot 0.010)" if name == "many" else None
        print(f"{name}: model vs truth on new poses, mean {np.mean(got):.4f} mm over {len(got)} seeds"
              + (f" (aim {aim})" if aim else ""))
        print(f"{name}: the truth's own effects calibrated on the same poses, mean {np.mean(best):.4f} mm "
              f"(what the data give with the structure known); without its thermal growth {np.mean(cold):.4f} mm")
        rec.figure(f"{name}: model vs truth on new poses (mean of {len(got)} seeds)", round(float(np.mean(got)), 4),
                   "mm", aim=aim)
        rec.figure(f"{name}: the truth's effects calibrated, vs truth (mean of {len(best)} seeds)",
                   round(float(np.mean(best)), 4), "mm")
        if cold != best:
            rec.figure(f"{name}: the truth's effects but thermal growth calibrated, vs truth (mean of {len(cold)} "
                       "seeds)", round(float(np.mean(cold)), 4), "mm")


if __name__ == "__main__":
    main()
