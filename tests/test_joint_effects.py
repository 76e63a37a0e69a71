"""Issue 24's vocabulary: joint error motions, backlash (the direction of approach from the collection order) and
temperature gradients — each simulated, fitted and got back; the context they read, from files and the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics.calibrate import calibrate
from kinematics.effects.backlash import Backlash, approach
from kinematics.effects.cross_tilt import CrossTilt
from kinematics.effects.error_motion import JointErrorMotion
from kinematics.effects.thermal_gradient import ThermalGradient, motor_column
from kinematics.effects.wobble import AxisWobble
from kinematics.errors import DataFileError, SpecError
from kinematics.measurements import dataset_from_arrays, format_measurements, read_measurements
from kinematics.model import FlexibleModel
from kinematics.simulate import SimOptions, apply_given, draw_truth, random_poses, simulate
from kinematics.spec import parse_spec

EM, BL, TG = JointErrorMotion.name, Backlash.name, ThermalGradient.name


def _recover(robot, effect_spec: str, effect: str, n: int, seed: int, given: dict | None = None,
             magnitude: float = 3.0, sim: dict | None = None):
    """(true, fitted) values [SI] of ``effect``'s parameters: simulated on rigid + the effect (tracker noise
    0.1 µm), calibrated with the same model."""
    rng = np.random.default_rng(seed)
    spec = f"rigid+{effect_spec}"
    truth = draw_truth(robot, parse_spec(robot, "tracker_frame+smr_offset+" + spec), rng, magnitude)
    apply_given(truth, given or {})
    q = random_poses(robot, n, rng)
    data = simulate(robot, q, truth, rng, SimOptions(noise=1e-7, dropout=0.0, **(sim or {}))).data
    model = FlexibleModel(robot, spec)
    cal = calibrate(model, data, None)
    fitted = cal.model.registry
    names = [p.name for p in fitted.params if p.effect == effect]
    want = np.array([truth.registry.values[truth.registry.index(nm)] for nm in names])
    got = np.array([fitted.values[fitted.index(nm)] for nm in names])
    return want, got


def test_error_motion_recovered_kr360_and_ur10(kr360, ur10):
    for robot, joint in ((kr360, "q3"), (ur10, "elbow_joint")):
        want, got = _recover(robot, f"{EM}@{joint}(orders=1,2)", EM, 60, 3)
        assert len(want) == 16  # order 1: 3 pairs (counter-rotating radial and tilt, axial); order 2: 5 pairs
        assert np.abs(got - want).max() < 0.02 * np.abs(want).max(), (got, want)


def test_backlash_recovered_at_every_joint(kr360):
    want, got = _recover(kr360, BL, BL, 60, 5)
    assert np.all(want > 0)
    assert np.abs(got - want).max() < 0.02 * want.max(), (got, want)


def test_thermal_gradient_recovered_from_the_warm_up(kr360, ur10):
    for robot, joint in ((kr360, "q3"), (ur10, "wrist_1_joint")):
        want, got = _recover(robot, f"{TG}@{joint}(tau=600)", TG, 60, 7, magnitude=2.0)
        assert want[0] > 0 and got[0] == pytest.approx(want[0], rel=0.02)


def test_error_motion_leaves_out_what_the_geometry_holds(kr360):
    # the co-rotating order 1 (a constant tilt in the turning frame) adds nothing to the rigid model; the simulator's
    # wobble at 2θ (turning frame) is this effect's counter-rotating tilt of order 1: no rank beyond it
    q = random_poses(kr360, 150, np.random.default_rng(0))

    def rank(spec: str) -> int:
        m = FlexibleModel(kr360, spec)
        J = m.predict(q, jacobian=True).J[:, :-1].reshape(-1, len(m.registry))
        s = np.linalg.svd(J / np.linalg.norm(J, axis=0), compute_uv=False)
        return int(np.sum(s > 1e-7 * s[0]))

    rigid = rank("rigid")
    assert rank(f"rigid+{AxisWobble.name}@q3(order=1)") == rigid
    assert rank(f"rigid+{EM}@q3(orders=1,2)") == rigid + 16  # every parameter told apart from the geometry
    assert rank(f"rigid+{EM}@q3(orders=1)+{AxisWobble.name}@q3(order=2)") == rigid + 6
    assert rank(f"rigid+encoder_eccentricity@q3+{EM}@q3(orders=1)") == rigid + 8


def test_error_motion_and_gradient_options(kr360):
    with pytest.raises(SpecError, match="error-motion orders start at 1"):
        parse_spec(kr360, f"{EM}@q2(orders=0,1)")
    with pytest.raises(SpecError, match="motion 'twist' is not one of radial, axial, tilt"):
        parse_spec(kr360, f"{EM}@q2(motions=radial,twist)")
    only = FlexibleModel(kr360, f"{EM}@q2(orders=1,3;motions=axial)")
    assert only.registry.names == [f"{EM}.q2.z_{f}{k}" for k in (1, 3) for f in ("sin", "cos")]
    with pytest.raises(SpecError, match=r"tau must be a time constant in s from 60 to 36000 .* got '5'"):
        parse_spec(kr360, f"{TG}@q3(tau=5)")
    assert FlexibleModel(kr360, f"{TG}@q3(tau=motor)").registry.names == [f"{TG}.q3.alpha"]
    with pytest.raises(SpecError, match="cannot sit at 'q1'"):  # q1's origin is the rail carriage's: no link
        parse_spec(kr360, f"{TG}@q1")
    with pytest.raises(SpecError, match="by must name a joint of kr360-rail"):
        FlexibleModel(kr360, f"{CrossTilt.name}@q1(by=q9)")
    full = {e.effect for e in parse_spec(kr360, "full")}
    assert not full & {EM, BL, TG}  # a designed pose set has no collection order or time yet


def test_approach_direction_from_the_collection_order():
    q = np.array([[0.0, 1.0], [0.2, 1.0], [0.1, 1.0], [0.1, 0.5], [0.3, 0.5]])
    d = approach(q)
    assert d.tolist() == [[0, 0], [1, 0], [-1, 0], [-1, -1], [1, -1]]  # a joint that stays keeps its side
    back = approach(q[::-1])[::-1]  # the same poses collected in the reverse order
    assert back.tolist() == [[-1, 1], [1, 1], [-1, 1], [-1, 0], [0, 0]]
    assert np.array_equal(approach(q, order=np.arange(5)[::-1]), back)  # visited in that order: the same
    assert approach(q, q_before=np.array([0.5, 0.0]))[0].tolist() == [-1, 1]


def test_file_order_and_time_give_the_direction(kr360, tmp_path):
    # a sweep: every joint moves one way from pose to pose (some up, some down)
    lo, hi = kr360.lower + 0.1, kr360.upper - 0.1
    down = np.arange(kr360.dof) % 2 == 1
    q = np.linspace(np.where(down, hi, lo), np.where(down, lo, hi), 6) * 0.5
    d = dataset_from_arrays(kr360, [f"p{i}" for i in range(6)], q, np.arange(6), np.zeros(6, dtype=int),
                            np.ones((6, 3)))
    names = [d.target_names[t] for t in d.obs_target]
    text = format_measurements(kr360, d.pose_ids, d.q, d.obs_pose, names, d.xyz)
    fwd = read_measurements(tmp_path / "f.csv", kr360, text=text)
    sweep = np.where(down, -1.0, 1.0)
    assert np.all(fwd.direction[0] == 0) and np.all(fwd.direction[1:] == sweep)  # nothing before the first pose
    assert np.array_equal(fwd.direction, d.direction)  # the file's reader and the simulator's datasets agree
    header, *rows = text.splitlines()
    rev = read_measurements(tmp_path / "r.csv", kr360, text="\n".join([header, *rows[::-1]]) + "\n")
    assert rev.pose_ids == d.pose_ids[::-1]
    assert np.all(rev.direction[0] == 0) and np.all(rev.direction[1:] == -sweep)  # reversed: the other side
    # time_s orders the collection, whatever the rows' order
    timed = format_measurements(kr360, d.pose_ids, d.q, d.obs_pose, names, d.xyz, time_s=np.arange(6.0) * 30)
    header, *rows = timed.splitlines()
    back = read_measurements(tmp_path / "t.csv", kr360, text="\n".join([header, *rows[::-1]]) + "\n")
    assert np.array_equal(back.direction[::-1], fwd.direction)
    assert np.array_equal(back.context(np.array([0, 2])).direction, back.direction[[0, 2]])
    part = back.subset(np.array([1, 3]))
    assert np.array_equal(part.direction, back.direction[[1, 3]])  # a held-out half keeps the collection's sides


def test_simulator_truth_and_model_agree_on_the_sides(kr360):
    # a backlash-only robot measured noise-free: the model with the truth's values and the data's directions
    # predicts every reading exactly (the first pose at the middle of the band, for both)
    rng = np.random.default_rng(2)
    truth = draw_truth(kr360, parse_spec(kr360, f"tracker_frame+smr_offset+{BL}"), rng, 5.0)
    q = random_poses(kr360, 20, rng)
    sim = simulate(kr360, q, truth, rng, SimOptions(noise=0.0, dropout=0.0))
    data = sim.data
    pred = truth.predict(data.q, data.context()).points[data.obs_pose, data.obs_target]
    blind = truth.predict(data.q).points[data.obs_pose, data.obs_target]  # without the sides: b/2 off
    assert np.abs(blind - data.xyz).max() > 1e-5 and np.abs(pred - data.xyz).max() < 1e-12


def test_motor_temperature_columns(kr360, tmp_path):
    head = "pose,e1,q1,q2,q3,q4,q5,q6,smr,x,y,z,temp_c,temp_q2_c,temp_q3_c\n"
    row = "1,1000,0,10,20,0,30,0,S1,100,200,300,21.0,{},31.5\n"
    data = read_measurements(tmp_path / "m.csv", kr360, text=head + row.format("28.25"))
    k2, k3 = kr360.joint_names.index("q2"), kr360.joint_names.index("q3")
    assert data.temp_joint_c[0, k2] == 28.25 and data.temp_joint_c[0, k3] == 31.5
    assert np.isnan(data.temp_joint_c[0, kr360.joint_names.index("q1")])
    assert np.array_equal(data.context().temp_joint_c, data.temp_joint_c, equal_nan=True)
    with pytest.raises(DataFileError) as bad:
        read_measurements(tmp_path / "m.csv", kr360, text=head + row.format("warm"))
    assert str(bad.value) == (f"{tmp_path / 'm.csv'}:2: column 'temp_q2_c': 'warm' is not a number "
                              "(give an ASCII decimal number such as -12.5 or 1e3)")
    with pytest.raises(DataFileError) as hot:
        read_measurements(tmp_path / "m.csv", kr360, text=head + row.format("250"))
    assert "column 'temp_q2_c': 250 °C is outside the plausible range -100 … 200 °C" in str(hot.value)
    with pytest.raises(DataFileError) as typo:
        read_measurements(tmp_path / "m.csv", kr360, text=head.replace("temp_q3_c", "temp_q7_c") + row.format("1"))
    assert str(typo.value) == (f"{tmp_path / 'm.csv'}:1: column 'temp_q7_c' names no joint of kr360-rail: a "
                               "motor-side temperature column is temp_<joint>_c, the joints are e1, q1, q2, q3, q4, "
                               "q5, q6")
    assert motor_column("q2") == "temp_q2_c"


def test_gradient_reads_the_motor_temperature(kr360):
    # tau=motor: the link to q3 grows by α L (T_motor − T_air), along its origin offset
    model = FlexibleModel(kr360, f"{TG}@q3(tau=motor)")
    model.registry.values[:] = 10e-6
    q = np.zeros((2, kr360.dof))
    temps = np.full((2, kr360.dof), np.nan)
    temps[:, kr360.joint_names.index("q3")] = [20.0, 30.0]
    from kinematics.model import Context

    p = model.predict(q, Context(temp_c=np.full(2, 20.0), temp_joint_c=temps), frame="world").points[:, -1]
    L = float(np.linalg.norm(kr360.joints[kr360.joint_names.index("q3")].t_prev_joint))
    assert np.linalg.norm(p[1] - p[0]) == pytest.approx(10e-6 * L * 10.0, rel=1e-9)


def test_params_round_trip_keeps_the_new_effects(kr360, tmp_path):
    from kinematics.model import Context
    from kinematics.params_io import load_params, save_params

    spec = (f"rigid+{EM}@q3(orders=1,3;motions=tilt,axial)+{BL}@q4+{TG}@q3(tau=motor)+{TG}@q2(tau=600)")
    model = FlexibleModel(kr360, spec)
    model.registry.values += np.random.default_rng(0).normal(0, 1e-5, len(model.registry))
    save_params(model, tmp_path / "P.json")
    back, _ = load_params(tmp_path / "P.json", kr360)
    assert [e.label for e in back.effects] == [e.label for e in model.effects]
    q = np.random.default_rng(1).uniform(kr360.lower, kr360.upper, (5, kr360.dof))
    ctx = Context(time_s=np.arange(5.0) * 100, temp_c=np.full(5, 21.0), direction=np.ones((5, kr360.dof)),
                  temp_joint_c=np.full((5, kr360.dof), 30.0))
    assert np.array_equal(back.predict(q, ctx).points, model.predict(q, ctx).points)


def test_the_diagnosis_finds_a_backlash_from_the_collection_order(kr360):
    from kinematics.diagnosis import diagnose
    from kinematics.poses import random_pose_set

    rng = np.random.default_rng(4)
    truth = draw_truth(kr360, parse_spec(kr360, f"tracker_frame+smr_offset+rigid+{BL}@q4"), rng)
    q = random_pose_set(kr360, np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3]), 300, np.radians(35), rng).q
    d = simulate(kr360, q, truth, rng, SimOptions()).data
    rep = diagnose(kr360, d.subset(np.arange(150)), d.subset(np.arange(150, d.n_poses)), "rigid").report
    assert [(s["effect"], s["location"]) for s in rep["steps"]] == [(BL, "q4")]
    assert rep["where"][0]["what"] == "q4 direction of approach (backlash)"
    assert rep["verdict"]["status"] == "explained"


def test_what_the_training_data_cannot_determine(kr360):
    from dataclasses import replace

    from kinematics.spec import make_instance

    rng = np.random.default_rng(6)
    q = random_poses(kr360, 40, rng)
    data = dataset_from_arrays(kr360, [str(i) for i in range(40)], q, np.arange(40), np.zeros(40, dtype=int),
                               np.zeros((40, 3)), time_s=np.arange(40.0) * 30)
    bl, em = make_instance(BL, "q4"), make_instance(EM, "q3", {"orders": "2"})
    assert Backlash().unidentified(kr360, bl, data) is None
    one_side = replace(data, direction=np.ones_like(data.direction))
    assert Backlash().unidentified(kr360, bl, one_side) == (
        "q4 is approached 40 times from below and 0 times from above in the training data (in their collection "
        "order); backlash needs at least 5 of each")
    narrow = replace(data, q=np.where(np.arange(kr360.dof) == 3, np.radians(rng.uniform(0, 60, (40, 1))), q))
    assert JointErrorMotion().unidentified(kr360, em, narrow).endswith("less than the 180.0° an error motion of "
                                                                       "order 2 needs")
    warm, motor = make_instance(TG, "q3", {"tau": "600"}), make_instance(TG, "q3", {"tau": "motor"})
    assert ThermalGradient().unidentified(kr360, warm, data) is None  # 0 … 1170 s: the curve rises by 0.86
    late = replace(data, time_s=data.time_s + 20000)
    assert "the warm-up curve (τ = 600 s over t = 20000 … 21170 s) spans 0.00" in ThermalGradient().unidentified(
        kr360, warm, late)
    assert ThermalGradient().unidentified(kr360, warm, replace(data, time_s=None)).startswith(
        "the training data have no time_s")
    assert ThermalGradient().unidentified(kr360, motor, data) == (
        "the training data have no column temp_q3_c on every pose")


def test_simulated_motor_temperatures_round_trip_and_are_recovered(kr360, tmp_path):
    from app.cli import main

    out = tmp_path / "m.csv"
    assert main(["simulate", "--poses", "30", "--seed", "3", "--motor-rise", "12", "--effects",
                 f"rigid+{TG}@q3(tau=motor)", "--out", str(out)]) == 0
    data = read_measurements(out, kr360)
    warm = data.temp_joint_c - data.temp_c[:, None]
    assert warm.shape == (data.n_poses, kr360.dof) and np.all(np.isfinite(warm))
    assert 0.0 <= warm.min() and warm[-1].max() < 18.0 + 1e-3 and np.all(np.diff(warm[:, 3]) >= -2e-3)
    assert main(["simulate", "--poses", "3", "--motor-rise", "-1", "--out", str(out)]) == 2
    want, got = _recover(kr360, f"{TG}@q3(tau=motor)", TG, 50, 9, sim={"motor_rise_c": 12.0})
    assert want[0] > 0 and got[0] == pytest.approx(want[0], rel=0.02)


def test_a_new_direction_or_motor_temperature_is_a_new_tape(kr360):
    # the kept tape is keyed by every condition: the sides and the motor temperatures too (not a stale chain)
    from kinematics.model import Context

    model = FlexibleModel(kr360, f"{BL}@q4+{TG}@q3(tau=motor)")
    model.registry.values[:] = [np.radians(0.01), 10e-6]
    q = random_poses(kr360, 4, np.random.default_rng(1))
    up, temps = np.ones((4, kr360.dof)), np.full((4, kr360.dof), 30.0)
    a = model.predict(q, Context(direction=up, temp_joint_c=temps)).points
    b = model.predict(q, Context(direction=-up, temp_joint_c=temps)).points
    c = model.predict(q, Context(direction=-up, temp_joint_c=temps + 10)).points
    fresh = FlexibleModel(kr360, f"{BL}@q4+{TG}@q3(tau=motor)")
    fresh.registry.values[:] = model.registry.values
    assert np.array_equal(c, fresh.predict(q, Context(direction=-up, temp_joint_c=temps + 10)).points)
    assert np.abs(a - b).max() > 1e-5 and np.abs(b - c).max() > 1e-6
