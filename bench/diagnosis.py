"""Diagnosis checked on data whose effect was withheld: a suite of simulated cells, diagnosed blind.

    python bench/diagnosis.py [--quick] [--cases NAME,NAME] [--case SUBSTRING]

Each case simulates the default robot with the effects of the diagnosed model (random, realistic sizes) plus
one effect the model does not contain, at realistic magnitude (some at the edge of detectability: thermal growth
of 3.5 °C over a 3-hour collection), measured by a tracker with σ = 15 µm + 6 µm/m: 200 training poses, 300
held-out poses in a 4 m × 1.7 m × 2 m volume. Also: effect-free data (false alarms), an effect outside the
vocabulary (q1's axis tilting at twice the q3 angle: it must stay unexplained or partly explained, its rest placed
at q3), and the seed's own story (rigid, calibrated in a small volume, held out over the full volume: the diagnosis
must point at flexibility). The pose order is the collection's (training poses first): a backlash's side.

    python bench/diagnosis.py --case backlash       # the cases whose name contains it, seeded as in the whole run

Prints a confusion table (true effect@location against what the diagnosis added and its verdict), the
false-alarm count, and the held-out RMS before/after against the noise floor for each case.
Aim: ≥ 90 % right, zero false alarms, remaining RMS ≤ 1.3× the floor.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinematics.diagnosis import diagnose
from kinematics.poses import add_repeats, random_pose_set
from kinematics.robot import load_robot
from kinematics.simulate import SimOptions, apply_given, draw_truth, effects_for, simulate
from kinematics.threads import keep_freed_memory, limit_blas_threads

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])
SMALL = np.array([1.5, 1.8, 0.9, 2.5, 2.5, 1.5])  # 1 m × 0.7 m × 0.6 m inside it
RIGID = "tracker_frame+smr_offset+rail_geometry+link_geometry+joint_offset"


def rigid_without(item: str) -> str:
    """The rigid spec with one effect@location taken out."""
    effect, _, loc = item.partition("@")
    parts = {"tracker_frame": "tracker_frame", "smr_offset": "smr_offset", "rail_geometry": "rail_geometry",
             "link_geometry": "link_geometry", "joint_offset": "joint_offset"}
    locs = {"smr_offset": ["S1", "S2", "S3"], "link_geometry": ["q1", "q2", "q3", "q4", "q5", "q6"],
            "joint_offset": ["e1", "q1", "q2", "q3", "q4", "q5", "q6"]}
    if effect in locs and loc:
        keep = [x for x in locs[effect] if x != loc]
        parts[effect] = f"{effect}@{','.join(keep)}"
    else:
        del parts[effect]
    return "+".join(parts.values())


@dataclass
class Case:
    name: str
    truth: str
    """Effects of the hidden robot (beside the tracker frame and nests, always present)."""
    model: str
    """The diagnosed model."""
    expect: set[str]
    """Effect@location labels that count as the right answer ('effect@*' any location); {'none'}; {'unexplained'}."""
    given: dict[str, float] = field(default_factory=dict)
    magnitude: float = 1.0
    small_volume: bool = False
    temp_rise: float = 1.0
    motor_rise: float = 0.0
    """Each axis' motor-side warm-up above the air [K] (the data then carry ``temp_<joint>_c``)."""
    repeatability_deg: float = 0.0
    """The robot's repeatability per joint and visit; the held-out set then revisits 6 configurations 5 times, and
    the case is right when no effect is added and the remaining-gap breakdown measures it within ±40 %."""


CASES = [
    Case("effect-free (rigid)", RIGID, RIGID, {"none"}),
    Case("effect-free (seed)", "seed", "seed", {"none"}),
    Case("effect-free (rigid, 2)", RIGID, RIGID, {"none"}),
    Case("tracker_frame", RIGID, rigid_without("tracker_frame").replace("rail_geometry+", ""),
         {"tracker_frame@-", "rail_geometry@e1"}),
    Case("smr_offset@S2", RIGID, rigid_without("smr_offset@S2"), {"smr_offset@S2"}, magnitude=4.0),
    Case("link_geometry@q3", RIGID, rigid_without("link_geometry@q3"), {"link_geometry@q3"}),
    # A joint offset is a rotation about the joint axis; the next link's ΔA (a rotation about a parallel axis and a
    # translation) represents it exactly, so the model without it has no gap: the right answer is "none".
    Case("joint_offset@q1 (absorbed by link q2's geometry)", RIGID,
         rigid_without("joint_offset@q1").replace("link_geometry", "link_geometry@q2,q3,q4,q5,q6"),
         {"none", "joint_offset@q1", "link_geometry@q1"},
         given={f"link_geometry.q1.{c}": 0.0 for c in ("x", "y", "z", "rx", "ry", "rz")}, magnitude=2.0),
    Case("encoder_eccentricity@q1", RIGID + "+encoder_eccentricity@q1", RIGID, {"encoder_eccentricity@q1"},
         magnitude=2.0),
    Case("encoder_eccentricity@q4", RIGID + "+encoder_eccentricity@q4", RIGID, {"encoder_eccentricity@q4"}),
    Case("joint_harmonic@q2 (31/turn)", RIGID + "+joint_harmonic@q2(orders=31)", RIGID, {"joint_harmonic@q2"}),
    Case("joint_harmonic@q3 (3/turn)", RIGID + "+joint_harmonic@q3(orders=3)", RIGID, {"joint_harmonic@q3"},
         magnitude=2.0),
    Case("joint_error_map@q3", RIGID + "+joint_error_map@q3(knots=9)", RIGID, {"joint_error_map@q3"}),
    Case("joint_compliance@q2", RIGID + "+joint_compliance@q2", RIGID, {"joint_compliance@q2", "link_compliance@q2"}),
    Case("joint_compliance@q3", RIGID + "+joint_compliance@q3", RIGID, {"joint_compliance@q3", "link_compliance@q3"}),
    Case("link_compliance@q1", RIGID + "+link_compliance@q1(entries=rx_mx,ry_my)", RIGID, {"link_compliance@q1"},
         magnitude=3.0),
    Case("payload (centre of mass)", RIGID + "+joint_compliance@q2,q3+payload", RIGID + "+joint_compliance@q2,q3",
         {"payload@-", "none"}, given={"payload.-.x": 280.0, "payload.-.z": 30.0}),
    Case("thermal_expansion (3.5 °C / 3 h)", RIGID + "+thermal_expansion", RIGID, {"thermal_expansion@*"},
         temp_rise=3.5),
    Case("tracker_drift", RIGID + "+tracker_drift", RIGID, {"tracker_drift@-"}),
    Case("rail_straightness@e1", RIGID + "+rail_straightness@e1", RIGID, {"rail_straightness@e1",
                                                                          "rail_local_anomaly@e1"}),
    Case("rail_local_anomaly@e1", RIGID + "+rail_local_anomaly@e1", RIGID, {"rail_local_anomaly@e1"}),
    # a rail joint alone: a 0.15 mm bump over 400 mm (one hat of the 21-knot table) of the 4 m rail, nothing else
    Case("rail_local_anomaly@e1 (a 0.15 mm bump over 400 mm)", RIGID + "+rail_local_anomaly@e1(components=z)", RIGID,
         {"rail_local_anomaly@e1"}, given={f"rail_local_anomaly.e1.z.k{k:02d}": 0.15 if k == 7 else 0.0
                                           for k in range(21)}),
    Case("rail_geometry@e1 (absorbed by the tracker frame)", RIGID, rigid_without("rail_geometry"), {"none"}),
    Case("transmission_error@q2 (gear error: 3 orders + a local defect)", RIGID + "+transmission_error@q2", RIGID,
         {"transmission_error@q2", "transmission_error@*", "joint_harmonic@q2", "joint_error_map@q2",
          "harmonic_spectrum@q2"}, magnitude=2.0),
    Case("transmission_error at q3 and q5 (gear errors at two joints)", RIGID + "+transmission_error@q3,q5", RIGID,
         {"transmission_error@q3", "transmission_error@q5", "transmission_error@*", "joint_harmonic@q3",
          "joint_harmonic@q5", "joint_error_map@q3", "joint_error_map@q5", "harmonic_spectrum@q3",
          "harmonic_spectrum@q5"}, magnitude=2.0),
    Case("harmonic_spectrum@q3 (gear error: orders 2-40 and a mesh order)", RIGID + "+harmonic_spectrum@q3", RIGID,
         {"harmonic_spectrum@q3", "transmission_error@q3", "joint_harmonic@q3"}, magnitude=2.0),
    Case("repeatability 0.002° per joint (revisited configurations)", RIGID, RIGID, {"none"},
         repeatability_deg=0.002),
    # the axis tilt turning at 2θ in the turning frame is a joint error motion (tilt, order 1 counter-rotating)
    Case("axis wobble 2θ at q3 (an error motion)", RIGID + "+axis_wobble@q3(order=2)", RIGID,
         {"joint_error_motion@q3"}, magnitude=3.0),
    Case("joint_error_motion@q3 (radial, axial, tilt; orders 1, 2)", RIGID + "+joint_error_motion@q3(orders=1,2)",
         RIGID, {"joint_error_motion@q3"}, magnitude=3.0),
    Case("backlash@q4 (0.5 arcmin)", RIGID + "+backlash@q4", RIGID, {"backlash@q4"}),
    Case("thermal_gradient@q3 (upper arm warming, τ 30 min)", RIGID + "+thermal_gradient@q3(tau=1800)", RIGID,
         {"thermal_gradient@q3", "thermal_gradient@*"}),
    Case("thermal_gradient@q3 read from the motor temperatures (12 K)", RIGID + "+thermal_gradient@q3(tau=motor)",
         RIGID, {"thermal_gradient@q3", "thermal_gradient@*"}, motor_rise=12.0),
    Case("outside the vocabulary: q1 axis tilt at 2× the q3 angle", RIGID + "+cross_tilt@q1(by=q3;order=2)", RIGID,
         {"unexplained"}, magnitude=3.0),
    Case("seed story: rigid in a small volume", "seed", RIGID, {"joint_compliance@*", "link_compliance@*"},
         small_volume=True),
]
QUICK = ("effect-free (rigid)", "joint_compliance@q2", "joint_harmonic@q2 (31/turn)",
         "outside the vocabulary: q1 axis tilt at 2× the q3 angle", "seed story: rigid in a small volume")


def _repeatability_mm(robot, truth, q: np.ndarray, sigma_deg: float, rng: np.random.Generator) -> float:
    """RMS 3D move of the targets [mm] when every joint lands off by N(0, σ): what the breakdown should see."""
    rev = np.array([j.kind == "revolute" for j in robot.joints])
    d = rng.normal(size=q.shape) * np.where(rev, np.radians(sigma_deg), sigma_deg * 1e-3)
    a, b = truth.predict(q, frame="world").points[:, :-1], truth.predict(q + d, frame="world").points[:, :-1]
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))) * 1e3)


def run_case(robot, case: Case, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    truth = draw_truth(robot, effects_for(robot, case.truth), rng, case.magnitude)
    if case.given:
        apply_given(truth, case.given)
    q_train = random_pose_set(robot, SMALL if case.small_volume else VOLUME, 200, np.radians(35), rng).q
    hold_set = random_pose_set(robot, VOLUME, 300, np.radians(35), rng)
    if case.repeatability_deg:
        hold_set = add_repeats(robot, hold_set, configs=6, visits=5)
    q_hold = hold_set.q
    opts = SimOptions(noise="tracker", temp_rise_c=case.temp_rise, repeatability_deg=case.repeatability_deg,
                      motor_rise_c=case.motor_rise)
    sim = simulate(robot, np.vstack([q_train, q_hold]), truth, rng, opts)
    n_tr = int(np.sum(np.unique(sim.data.obs_pose) < len(q_train)))
    train, hold = sim.data.subset(np.arange(n_tr)), sim.data.subset(np.arange(n_tr, sim.data.n_poses))
    t0 = time.perf_counter()
    rep = diagnose(robot, train, hold, case.model).report
    dt = time.perf_counter() - t0
    added = [f"{s['effect']}@{s['location']}" for s in rep["steps"]]
    status = rep["verdict"]["status"]

    def match(label: str) -> bool:
        e, _, loc = label.partition("@")
        return any((x == label) or (x == f"{e}@*") for x in case.expect)

    rep_check = ""
    if case.repeatability_deg:
        got = rep["verdict"]["remaining_breakdown"]["repeatability_mm"]
        want = _repeatability_mm(robot, truth, q_hold, case.repeatability_deg, rng)
        rep_check = f"; repeatability {got if got is None else round(got, 4)} mm measured, {want:.4f} mm simulated"
    if case.repeatability_deg:
        # nothing to add (no effect stands in for scatter) and the breakdown measures it
        right = not added and got is not None and abs(got - want) < 0.4 * want
    elif case.expect == {"unexplained"}:
        right = status in ("unexplained", "partly_explained")
    elif "none" in case.expect and not added:
        right = status == "none"
    else:
        right = any(match(a) for a in added) and status != "unexplained"
    return {"case": case.name, "added": added, "status": status, "right": right,
            "false_alarm": case.expect == {"none"} and bool(added) and not any(match(a) for a in added),
            "floor": rep["noise_floor_mm"], "before": rep["baseline"]["holdout_rms_mm"],
            "after": rep["verdict"]["remaining_rms_mm"], "seconds": dt,
            "gap_at": [w["factor"] for w in (rep["verdict"].get("remaining_breakdown") or {}).get(
                "pose_dependent_where", [])],
            "carrier": ((rep["verdict"].get("remaining_breakdown") or {}).get("pose_dependent_carrier") or {}).get("joint"),
            "where": (rep["where"][0]["factor"] + ": " + rep["where"][0]["what"] if rep["where"] else "") + rep_check}


def main(argv: list[str] | None = None) -> list[dict]:
    limit_blas_threads()
    keep_freed_memory()  # as `cockpit diagnose` does (kinematics/threads.py)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the fast subset run in the tests")
    ap.add_argument("--cases", help="comma-separated case names")
    ap.add_argument("--case", help="the cases whose name contains SUBSTRING, each with the seed the whole bench gives "
                    "it", metavar="SUBSTRING")
    ap.add_argument("--seed", type=int, default=1)
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "diagnosis", argv) as rec:
        return _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> list[dict]:
    robot = load_robot("kr360-rail")
    cases = CASES
    if args.quick:
        cases = [c for c in CASES if c.name in QUICK]
    if args.cases:
        want = set(args.cases.split(","))
        cases = [c for c in CASES if c.name in want]
    if args.case:
        cases = [c for c in cases if args.case in c.name]
    rows = []
    print(f"{'true effect':<48} {'diagnosis added':<44} {'verdict':<17} {'before':>8} {'after':>8} {'floor':>7} "
          f"{'after/floor':>11}  right")
    for k, case in enumerate(cases):
        row = run_case(robot, case, args.seed + 17 * (CASES.index(case) if args.case else k))
        rows.append(row)
        print(f"{case.name:<48} {', '.join(row['added']) or '-':<44} {row['status']:<17} {row['before']:>8.4f} "
              f"{row['after']:>8.4f} {row['floor']:>7.4f} {row['after'] / row['floor']:>11.2f}  "
              f"{'yes' if row['right'] else 'NO'}", flush=True)
    n_right = sum(r["right"] for r in rows)
    free = [r for r in rows if r["case"].startswith("effect-free")]
    fa = sum(bool(r["added"]) for r in free)
    ratio = [r["after"] / r["floor"] for r in rows if r["status"] in ("explained", "none")]
    print(f"right: {n_right} of {len(rows)} ({100 * n_right / max(len(rows), 1):.0f} %, aim ≥ 90 %); false alarms on "
          f"effect-free data: {fa} of {len(free)} (aim 0); remaining / floor where explained: max "
          f"{max(ratio) if ratio else float('nan'):.2f} (aim ≤ 1.3); {sum(r['seconds'] for r in rows):.0f} s of diagnosis")
    for r in rows:
        if "repeatability" in r["where"] and r["right"]:
            print(f"checked: {r['case']}: {r['where']}")
        if r["case"].startswith("outside the vocabulary"):
            carried = f", carried by {r['carrier']}'s link" if r["carrier"] else ""
            print(f"checked: {r['case']}: the pose-dependent rest lies at {', '.join(r['gap_at']) or 'no joint'}{carried}")
        if not r["right"]:
            print(f"wrong: {r['case']}: added {r['added'] or 'nothing'}, verdict {r['status']}; top finding {r['where']}")
    return rows


if __name__ == "__main__":
    main()
