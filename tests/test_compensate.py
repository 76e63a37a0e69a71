"""Compensated kinematics: IK to 1 µm / 1 µrad on the calibrated model, URDF export, the CLI round trip."""

import json
import re

import numpy as np
import pinocchio as pin
import pytest

from app.cli import main
from kinematics.compensate import compensated_ik, tcp_error
from kinematics.errors import DataFileError
from kinematics.measurements import read_measurements, read_targets
from kinematics.model import Context, FlexibleModel
from kinematics.poses import random_pose_set
from kinematics.simulate import draw_truth, effects_for
from kinematics.transforms import make_T
from kinematics.urdf_export import export_urdf

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])


def test_compensated_ik_meets_tolerance_across_the_volume(kr360):
    rng = np.random.default_rng(21)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)  # stands for a calibrated model
    ps = random_pose_set(kr360, VOLUME, 300, np.radians(40), rng)
    nominal = FlexibleModel(kr360, []).predict(ps.q, frame="world")
    # targets across the volume: where the nominal robot would put the TCP
    T = make_T(nominal.R_tcp, nominal.points[:, -1])
    seed = np.zeros_like(ps.q)
    seed[:, 0] = ps.q[:, 0]
    ctx = Context(payload_kg=np.full(len(T), 180.0))
    res = compensated_ik(truth, T, seed, ["e1"], ctx)
    assert res.converged.all() and res.within_limits.all()
    # independent check: the calibrated model at the returned joints puts the TCP on target
    e, _ = tcp_error(truth, res.q, T, ctx)
    assert np.linalg.norm(e[:, :3], axis=1).max() <= 1e-6
    assert np.linalg.norm(e[:, 3:], axis=1).max() <= 1e-6
    # and compensation mattered: the nominal joints miss by tenths of a millimetre or more
    e_nom, _ = tcp_error(truth, ps.q, T, ctx)
    assert np.median(np.linalg.norm(e_nom[:, :3], axis=1)) > 1e-4
    assert np.allclose(res.q[:, 0], ps.q[:, 0])  # the rail is held


def test_urdf_export_carries_the_geometry(kr360, tmp_path):
    rng = np.random.default_rng(2)
    model = FlexibleModel(kr360, "rigid")
    geo = [i for i, p in enumerate(model.registry.params) if p.effect in ("link_geometry", "rail_geometry",
                                                                          "joint_offset")]
    model.registry.values[geo] = rng.normal(0, 1e-3, len(geo))
    path = tmp_path / "cal.urdf"
    missing = export_urdf(model, path)
    assert missing == []
    m = pin.buildModelFromUrdf(str(path))
    d = m.createData()
    q = rng.uniform(kr360.lower, kr360.upper, size=(5, kr360.dof))
    ours = model.predict(q, frame="world")
    fid = m.getFrameId("flange")
    for k in range(5):
        pin.framesForwardKinematics(m, d, q[k])
        p = d.oMf[fid].act(kr360.T_flange_tcp[:3, 3])
        assert np.allclose(p, ours.points[k, -1], atol=1e-9)


def test_target_file_errors(kr360):
    with pytest.raises(DataFileError, match="t.csv:1: give the TCP orientation as columns rx, ry, rz"):
        read_targets("t.csv", kr360, text="pose,x,y,z\n1,1,2,3\n")
    with pytest.raises(DataFileError, match="t.csv:3: pose 1 appears twice"):
        read_targets("t.csv", kr360, text="pose,x,y,z,rx,ry,rz\n1,1,2,3,0,0,0\n1,1,2,3,0,0,0\n")
    with pytest.raises(DataFileError, match="quaternion .* is not of unit length"):
        read_targets("t.csv", kr360, text="pose,x,y,z,qw,qx,qy,qz\n1,1,2,3,1,1,0,0\n")


def test_cli_round_trip_poses_simulate_calibrate_predict_compensate(tmp_path, capsys):
    d = tmp_path
    assert main(["poses", "--robot", "kr360-rail", "--volume", "0,1500,300,4000,3200,2300", "--count", "120",
                 "--orientation-deg", "35", "--seed", "1", "--out", str(d / "poses.csv")]) == 0
    assert main(["simulate", "--poses", str(d / "poses.csv"), "--effects", "seed", "--seed", "2",
                 "--noise-mm", "0.015", "--outliers", "0.01", "--out", str(d / "meas.csv"),
                 "--truth", str(d / "truth.json")]) == 0
    assert main(["calibrate", str(d / "meas.csv"), "--model", "seed", "--out", str(d / "params.json"),
                 "--report", str(d / "report.json")]) == 0
    out = capsys.readouterr().out
    assert "held-out error [mm]" in out and "SMR 3D 3σ" in out
    rep = json.loads((d / "report.json").read_text())
    hold = rep["holdout"]
    assert hold["calibrated"]["targets"]["rms_mm"] < 0.05 < hold["nominal"]["targets"]["rms_mm"]
    assert len(hold["pose_ids"]) == hold["poses"]
    params = json.loads((d / "params.json").read_text())
    fitted = [p for p in params["parameters"] if p["active"]]
    assert fitted and all(p["sigma"] is not None for p in fitted)
    # predict with the calibration reproduces the measurements in the tracker frame
    assert main(["predict", str(d / "meas.csv"), "--params", str(d / "params.json"), "--frame", "tracker",
                 "--out", str(d / "pred.csv")]) == 0
    from kinematics.robot import load_robot
    r = load_robot("kr360-rail")
    meas = read_measurements(d / "meas.csv", r)
    pred = read_measurements(d / "pred.csv", r, allow_tcp=True)
    lookup = {(pred.pose_ids[a], pred.target_names[b]): pred.xyz[k]
              for k, (a, b) in enumerate(zip(pred.obs_pose, pred.obs_target, strict=True))}
    err = np.array([np.linalg.norm(lookup[(meas.pose_ids[a], meas.target_names[b])] - meas.xyz[k])
                    for k, (a, b) in enumerate(zip(meas.obs_pose, meas.obs_target, strict=True))])
    assert np.median(err) < 0.05e-3
    # compensate targets, then check them on the truth: the real robot reaches them to calibration accuracy
    # targets in the tracker frame (where the cell's part is measured): three poses of the nominal robot
    nominal_pred = FlexibleModel(r, []).predict(r.to_si(np.array([[2000, 90, 30, 30, 0, -60, 0],
                                                                  [1500, 95, 20, 40, 15, -70, -5],
                                                                  [3000, 85, 50, 10, -15, -60, -12]])),
                                                frame="tracker")
    from kinematics.transforms import rot_to_wxyz
    qs = rot_to_wxyz(nominal_pred.R_tcp)
    rows_t = [f"{n},{','.join(f'{v * 1000:.6f}' for v in nominal_pred.points[k, -1])},"
              f"{','.join(f'{v:.12f}' for v in qs[k])}" for k, n in enumerate("ABC")]
    (d / "targets.csv").write_text("pose,x,y,z,qw,qx,qy,qz\n" + "\n".join(rows_t) + "\n")
    assert main(["compensate", str(d / "targets.csv"), "--params", str(d / "params.json"),
                 "--out", str(d / "joints.csv")]) == 0
    lines = [ln.split(",") for ln in (d / "joints.csv").read_text().splitlines() if not ln.startswith("#")]
    head, rows = lines[0], lines[1:]
    assert head[:8] == ["pose", *r.joint_names] and len(rows) == 3
    assert all(row[head.index("within_limits")] == "true" and float(row[head.index("pos_err_um")]) <= 1.0
               for row in rows)
    from kinematics.params_io import load_params
    truth, _ = load_params(d / "truth.json", r)
    q = r.to_si(np.array([[float(v) for v in row[1:8]] for row in rows]))
    tg = read_targets(d / "targets.csv", r)
    e, _ = tcp_error(truth, q, tg.T_tcp, frame="tracker")
    assert np.linalg.norm(e[:, :3], axis=1).max() < 0.1e-3  # the real robot lands within 0.1 mm
    # --threads: a batch split over two of numba's threads gives the same file, byte for byte
    many = FlexibleModel(r, []).predict(r.to_si(np.array([[2000, 90, 30, 30, 0, -60, 0]]))
                                        + np.random.default_rng(5).normal(0.0, 0.05, size=(150, r.dof)), frame="tracker")
    qm = rot_to_wxyz(many.R_tcp)
    (d / "many.csv").write_text("pose,x,y,z,qw,qx,qy,qz\n" + "".join(
        f"P{k},{','.join(f'{v * 1000:.6f}' for v in many.points[k, -1])},{','.join(f'{v:.12f}' for v in qm[k])}\n"
        for k in range(150)))
    for n, out in ((1, "one.csv"), (2, "two.csv")):
        assert main(["compensate", str(d / "many.csv"), "--params", str(d / "params.json"), "--threads", str(n),
                     "--out", str(d / out)]) == 0
    assert (d / "one.csv").read_bytes() == (d / "two.csv").read_bytes()
    assert main(["export", "--params", str(d / "params.json"), "--urdf", str(d / "cal.urdf")]) == 0
    assert "not in a URDF: encoder_eccentricity, joint_compliance, link_compliance" in capsys.readouterr().out


# ------------------------------------------------------------------------------ branches, reasons, named TCPs
def _nominal_targets(robot, q):
    nominal = FlexibleModel(robot, []).predict(q, frame="world")
    return make_T(nominal.R_tcp, nominal.points[:, -1])


def test_closed_form_branches_reproduce_the_nominal_pose_and_contain_the_configuration(kr360):
    from kinematics.analytic_ik import arm_of, solve_branches

    rng = np.random.default_rng(4)
    q = rng.uniform(kr360.lower, kr360.upper, size=(400, kr360.dof))
    T = _nominal_targets(kr360, q)
    br = solve_branches(kr360, arm_of(kr360), T @ np.linalg.inv(kr360.T_flange_tcp), q[:, :1], q)
    n, nb, dof = br.q.shape
    back = FlexibleModel(kr360, []).predict(np.nan_to_num(br.q.reshape(-1, dof)), frame="world")
    pos = np.linalg.norm(back.points[:, -1].reshape(n, nb, 3) - T[:, None, :3, 3], axis=-1)
    rot = np.linalg.norm(back.R_tcp.reshape(n, nb, 3, 3) - T[:, None, :3, :3], axis=(-1, -2))
    assert pos[br.exists].max() < 1e-9 and rot[br.exists].max() < 1e-9
    d = np.abs(np.angle(np.exp(1j * (np.nan_to_num(br.q, nan=1e3) - q[:, None])))).max(axis=-1)
    assert (d.min(axis=1) < 1e-9).all()  # the configuration the target came from is one of the branches
    assert arm_of(load_robot_ur10()) is None  # no spherical wrist: numerical IK


def test_compiled_branches_equal_the_numpy_reference(kr360):
    from kinematics.analytic_ik import arm_of, solve_branches, solve_branches_numpy
    from kinematics.tape import numba_enabled

    if not numba_enabled():
        pytest.skip("the compiled branches need numba")
    rng = np.random.default_rng(9)
    q = rng.uniform(kr360.lower, kr360.upper, size=(300, kr360.dof))
    q[:20, 5] = 0.0  # wrist straight: q4 and q6 meet
    Tf = _nominal_targets(kr360, q) @ np.linalg.inv(kr360.T_flange_tcp)
    Tf[20:30, :3, 3] += [0.0, 0.0, 6.0]  # out of reach
    ref = q + rng.normal(size=q.shape) * 3.0  # whole turns chosen near it
    for r in (ref, None):
        a = solve_branches(kr360, arm_of(kr360), Tf, q[:, :1], r)
        b = solve_branches_numpy(kr360, arm_of(kr360), Tf, q[:, :1], r)
        assert np.array_equal(a.exists, b.exists) and np.array_equal(a.singular, b.singular)
        assert np.array_equal(a.within_limits, b.within_limits) and not a.exists[20:30].any()
        # a straight wrist fixes q4 + q6 only (each apart is rounding noise): there, compare the sum; angles
        # compare modulo whole turns (atan2 on its cut gives −π or π with the sign of a rounded zero)
        wrist = b.exists & (np.abs(np.sin(np.nan_to_num(b.q[..., 5]))) < 1e-6)
        assert wrist[:20].any()
        d = np.nan_to_num(a.q - b.q)
        d[..., 1:] = np.angle(np.exp(1j * d[..., 1:]))
        assert np.abs(d[~wrist]).max() < 1e-9 and np.abs(d[wrist][:, :4]).max() < 1e-9
        assert np.abs(np.angle(np.exp(1j * (d[..., 4] + d[..., 6]))))[wrist].max() < 1e-6
        assert np.array_equal(np.isnan(a.q), np.isnan(b.q))


def load_robot_ur10():
    from kinematics.robot import load_robot

    return load_robot("ur10-tmac")


def _regular_branch_targets(robot, model, n, rng):
    """Targets in the volume with every branch the robot allows there (inside limits, well away from
    singularities): (targets, the branch configurations as seeds)."""
    from kinematics.analytic_ik import arm_of, solve_branches

    q0 = np.concatenate([random_pose_set(robot, VOLUME, n, np.radians(40), rng).q,  # the work volume
                         rng.uniform(robot.lower, robot.upper, size=(n // 2, robot.dof))])  # the whole workspace
    T = _nominal_targets(robot, q0)
    br = solve_branches(robot, arm_of(robot), T @ np.linalg.inv(robot.T_flange_tcp), q0[:, :1], q0)
    k, b = np.nonzero(br.within_limits & ~br.singular)
    q = br.q[k, b]
    _, J = tcp_error(model, q, T[k], joint_jacobian=True)
    smin = np.linalg.svd(J[:, :, 1:], compute_uv=False)[:, -1]
    keep = smin > 0.05
    return T[k[keep]], q[keep], b[keep]


def test_compensation_reaches_every_target_on_every_branch(kr360):
    rng = np.random.default_rng(8)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)  # stands for a calibrated model
    T, q_branch, b = _regular_branch_targets(kr360, truth, 50, rng)
    assert len(np.unique(b)) == 8 and len(T) >= 150  # elbow up/down, wrist flipped, front/back
    ctx = Context(payload_kg=np.full(len(T), 200.0))
    res = compensated_ik(truth, T, q_branch, ["e1"], ctx)
    assert res.reached.all(), [r for r in res.reason if r]
    assert res.reason == [""] * len(T)
    assert (res.branch == b).all()  # seeded by a branch's joints, it stays on that branch
    e, _ = tcp_error(truth, res.q, T, ctx)
    assert np.linalg.norm(e[:, :3], axis=1).max() <= 1e-7 and np.linalg.norm(e[:, 3:], axis=1).max() <= 1e-7
    # without joint seeds (rail only) every target is reached too, on the branch nearest the zero pose
    seed = np.zeros_like(q_branch)
    seed[:, 0] = q_branch[:, 0]
    res0 = compensated_ik(truth, T, seed, ["e1"], ctx)
    assert res0.reached.all()


def test_the_issue_case_near_the_elbow_singularity_is_reached_on_its_branch(kr360):
    q = kr360.to_si(np.array([[292, 55, 51, -91, -103, -89, -8]]))
    T = _nominal_targets(kr360, q)
    for s in range(4):
        truth = draw_truth(kr360, effects_for(kr360, "seed"), np.random.default_rng(100 + s))
        res = compensated_ik(truth, T, q, ["e1"], Context(payload_kg=np.full(1, 200.0)))
        assert res.reached.all() and res.pos_err[0] <= 1e-7, res.reason
        assert abs(np.degrees(res.q[0, 3]) + 91) < 2  # the elbow stays on the seed's side of the singularity


def test_unreached_targets_say_why(kr360):
    from kinematics.analytic_ik import arm_of, solve_branches

    truth = draw_truth(kr360, effects_for(kr360, "seed"), np.random.default_rng(1))
    rng = np.random.default_rng(2)
    q = rng.uniform(kr360.lower - 0.6, kr360.upper + 0.6, size=(3000, kr360.dof))
    q[:, 0] = np.clip(q[:, 0], 0.0, 4.0)
    T = _nominal_targets(kr360, q)
    br = solve_branches(kr360, arm_of(kr360), T @ np.linalg.inv(kr360.T_flange_tcp), q[:, :1], q)
    k = int(np.flatnonzero(~br.within_limits.any(axis=1) & br.exists.any(axis=1))[0])
    far = T[:1].copy()
    far[0, :3, 3] += [0.0, 9.0, 0.0]  # 9 m away from the base
    res = compensated_ik(truth, np.concatenate([T[k:k + 1], far]), q[[k, 0]], ["e1"])
    assert not res.reached.any()
    assert res.reason[0].startswith("joint limit: ") and " outside [" in res.reason[0]
    m = re.fullmatch(r"out of reach by (\d+\.\d{3}) mm: the wrist centre is beyond the calibrated arm's reach on "
                     r"every branch", res.reason[1])
    assert m, res.reason[1]
    # the shortfall lies between the target's distance from the q1 axis' origin (the rail held) less the longest the
    # chain from there to the TCP can be, and that distance
    from kinematics.analytic_ik import arm_of
    arm, j0, j1 = arm_of(kr360), kr360.joints[0], kr360.joints[1]
    o = kr360.T_world_base[:3, 3] + kr360.T_world_base[:3, :3] @ (j0.t_prev_joint + j0.axis * q[0, 0] + j1.t_prev_joint)
    d = np.linalg.norm(far[0, :3, 3] - o)
    longest = sum(np.linalg.norm(v) for v in (arm.t2, arm.t3, arm.s, arm.t6, kr360.T_flange_tcp[:3, 3]))
    assert (d - longest) * 1e3 < float(m.group(1)) < d * 1e3


def _stretched_truth_targets(robot, truth, n, rng, bend_deg=(0.2, 3.0)):
    """n configurations with the elbow ``bend_deg`` from straight and the true robot's own TCP poses there:
    reachable by construction, many beyond the nominal arm's reach."""
    from kinematics.analytic_ik import arm_of, near_stretched

    q = near_stretched(robot, arm_of(robot), n, rng, bend_deg)
    p = truth.predict(q, frame="world")
    return q, make_T(p.R_tcp, p.points[:, -1])


def test_true_robot_targets_near_the_stretched_arm_are_all_reached(kr360):
    """Issue 23: a target the true robot reaches with its elbow nearly straight was refused 'out of reach' when the
    nominal closed form had no solution there; the calibrated model decides (here the truth itself: its own TCP
    poses are reachable by construction)."""
    from kinematics.analytic_ik import arm_of, solve_branches

    rng = np.random.default_rng(5)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    q, T = _stretched_truth_targets(kr360, truth, 60, rng)
    br = solve_branches(kr360, arm_of(kr360), T @ np.linalg.inv(kr360.T_flange_tcp), q[:, :1], q)
    assert (~br.exists.any(axis=1)).sum() >= 1  # the case of the issue: beyond the nominal arm on every branch
    seed = np.zeros_like(q)
    seed[:, 0] = q[:, 0]
    res = compensated_ik(truth, T, seed, ["e1"])
    assert res.reached.sum() == 60, [r for r in res.reason if r]
    e, _ = tcp_error(truth, res.q, T)
    assert np.linalg.norm(e[:, :3], axis=1).max() <= 1e-7 and np.linalg.norm(e[:, 3:], axis=1).max() <= 1e-7


def test_out_of_reach_says_by_how_much_the_calibrated_arm_misses(kr360):
    """The gap stated is the calibrated arm's shortfall: the target moved back by it + 0.1 mm is reached, by it −
    0.1 mm it is out of reach by 0.100 mm."""
    from kinematics.compensate import _solve_ik_reference

    rng = np.random.default_rng(5)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    q, T = _stretched_truth_targets(kr360, truth, 1, rng, (1.0, 1.0))
    out = T.copy()
    tool = T[0, :3, 3] - truth.predict(q, frame="world").points[0, 0]  # from the SMR S1 to the TCP
    out[0, :3, 3] += 0.03 * tool / np.linalg.norm(tool)  # 30 mm further out
    seed = np.zeros_like(q)
    seed[:, 0] = q[:, 0]
    res = compensated_ik(truth, out, seed, ["e1"])
    m = re.fullmatch(r"out of reach by (\d+\.\d{3}) mm: .*", res.reason[0])
    assert not res.reached[0] and m, res.reason
    gap = float(m.group(1)) * 1e-3
    assert 0.001 < gap < 0.03
    # the direction of the shortfall: the closest approach with the orientation held (the numpy reference solver)
    qc = res.q
    for w in (10.0, 100.0, 1000.0):
        qc = _solve_ik_reference(truth, out, qc, ["e1"], max_iter=2000, tol_pos=1e-10, tol_rot=1e-10,
                                 damping=1e-9, l_rot=w).q
    e, _ = tcp_error(truth, qc, out)
    u = e[0, :3] / np.linalg.norm(e[0, :3])
    for eps, reached in ((1e-4, True), (-1e-4, False)):
        back = out.copy()
        back[0, :3, 3] -= (gap + eps) * u
        r = compensated_ik(truth, back, seed, ["e1"])
        assert r.reached[0] == reached, r.reason
        if not reached:
            assert r.reason[0].startswith("out of reach by 0.100 mm: ")


CELL = """
name = "kr360-test"
urdf = "{urdf}"
base_link = "world"
tool_link = "flange"
nest_tolerance_mm = 0.02
[tcp]
position_mm = [450.0, 0.0, 0.0]
[[tcps]]
name = "side"
position_mm = [450.0, 150.0, 0.0]
rpy_deg = [0.0, 0.0, 90.0]
[[tcps]]
name = "probe"
target = "S4"
[[targets]]
name = "S1"
position_mm = [350.0, 0.0, 150.0]
[[targets]]
name = "S2"
position_mm = [350.0, 129.9, -75.0]
tolerance_mm = 0.2
[[targets]]
name = "S4"
position_mm = [450.0, -150.0, 0.0]
"""


def _cell(tmp_path, text):
    from kinematics.robot import ROBOTS_DIR, load_robot

    path = tmp_path / "cell.toml"
    path.write_text(text.replace("{urdf}", str(ROBOTS_DIR / "kr360_rail.urdf")))
    return load_robot(path)


def test_cell_file_named_tcps_and_nest_tolerance(tmp_path):
    from kinematics.compensate import model_for_tcp
    from kinematics.tcps import find_tcp

    r = _cell(tmp_path, CELL)
    assert [t.name for t in r.tcps] == ["TCP", "side", "probe"]
    assert np.allclose(r.T_flange_tcp[:3, 3], [0.45, 0, 0])
    side = find_tcp(r, "side")
    assert np.allclose(side.T_flange_tcp[:3, 3], [0.45, 0.15, 0]) and np.allclose(side.T_flange_tcp[:3, 0], [0, 1, 0])
    assert np.allclose(find_tcp(r, "probe").T_flange_tcp[:3, 3], [0.45, -0.15, 0])
    assert np.allclose(r.nest_sigma, [2e-5, 2e-4, 2e-5])
    assert r.summary()["tcps"][1] == {"name": "side", "position_mm": [450.0, 150.0, 0.0], "rpy_deg": [0.0, 0.0, 90.0],
                                      "target": None}
    # the TCP at a target takes the target's calibrated position; the others keep theirs
    model = FlexibleModel(r, "tracker_frame+smr_offset")
    reg = model.registry
    reg.values[reg.select("smr_offset", "S4")] = [1e-4, -2e-4, 3e-4]
    q = np.zeros((1, r.dof))
    probe = model_for_tcp(model, "probe").predict(q, frame="world")
    assert np.allclose(probe.points[0, -1], probe.points[0, r.target_names.index("S4")], atol=1e-12)
    assert model_for_tcp(model, None) is model
    with pytest.raises(Exception, match="kr360-test has no TCP 'nope'; its TCPs: TCP, side, probe"):
        model_for_tcp(model, "nope")


@pytest.mark.parametrize("edit, message", [
    ('name = "side"', "TCP name 'S1' is used twice"),
    ('target = "S4"', "'target' 'S9' is not a target of the cell"),
    ("nest_tolerance_mm = 0.02", "'nest_tolerance_mm' must be a positive number of mm, got -1"),
])
def test_cell_file_tcp_errors(tmp_path, edit, message):
    from kinematics.errors import RobotError

    bad = {'name = "side"': 'name = "S1"', 'target = "S4"': 'target = "S9"',
           "nest_tolerance_mm = 0.02": "nest_tolerance_mm = -1"}[edit]
    with pytest.raises(RobotError, match=message):
        _cell(tmp_path, CELL.replace(edit, bad))


def test_compensate_cli_chooses_the_tcp_by_name(tmp_path, capsys):
    from kinematics.params_io import save_params
    from kinematics.robot import load_robot

    r = load_robot("kr360-rail")
    truth = draw_truth(r, effects_for(r, "seed"), np.random.default_rng(5))
    save_params(truth, tmp_path / "params.json")
    q = r.to_si(np.array([[2000, 90, 30, 30, 0, -60, 0], [1500, 95, 20, 40, 15, -70, -5]]))
    from kinematics.compensate import model_for_tcp
    from kinematics.transforms import rot_to_wxyz

    nom2 = model_for_tcp(FlexibleModel(r, []), "TCP2").predict(q, frame="world")
    rows = [f"{k},{','.join(f'{v * 1000:.6f}' for v in nom2.points[k, -1])},"
            f"{','.join(f'{v:.12f}' for v in rot_to_wxyz(nom2.R_tcp)[k])},{q[k, 0] * 1000:.3f}" for k in range(2)]
    (tmp_path / "t.csv").write_text("pose,x,y,z,qw,qx,qy,qz,e1\n" + "\n".join(rows) + "\n")
    assert main(["compensate", str(tmp_path / "t.csv"), "--params", str(tmp_path / "params.json"), "--frame", "world",
                 "--tcp", "TCP2", "--out", str(tmp_path / "j.csv")]) == 0
    assert "2 targets (TCP TCP2)" in capsys.readouterr().out
    lines = [ln.split(",") for ln in (tmp_path / "j.csv").read_text().splitlines() if not ln.startswith("#")]
    why = lines[0].index("reason")
    assert all(row[why] == "" for row in lines[1:])
    qj = r.to_si(np.array([[float(v) for v in row[1:8]] for row in lines[1:]]))
    tg = read_targets(tmp_path / "t.csv", r)
    e, _ = tcp_error(model_for_tcp(truth, "TCP2"), qj, tg.T_tcp)
    assert np.linalg.norm(e[:, :3], axis=1).max() < 1e-6
    assert main(["compensate", str(tmp_path / "t.csv"), "--params", str(tmp_path / "params.json"),
                 "--tcp", "drill", "--out", str(tmp_path / "j2.csv")]) != 0
    assert "kr360-rail has no TCP 'drill'; its TCPs: TCP, TCP2" in capsys.readouterr().err


def test_bench_compensation_quick(capsys, monkeypatch):
    import runpy
    import sys
    from pathlib import Path

    monkeypatch.setattr(sys, "argv", ["bench/compensation.py", "--quick"])
    runpy.run_path(str(Path(__file__).resolve().parents[1] / "bench" / "compensation.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert out.count("undetermined translation along the tool x axis") == 6  # 3 cases × 2 TCPs
    assert "σ unbounded" in out and "σ 0.11" in out  # free nests: unbounded; 0.2 mm tolerance: 0.2/√3
    assert "not reached" not in out


@pytest.mark.parametrize("robot_name", ["ur10-tmac", "tiago-hand"])
def test_numerical_path_reaches_regular_targets(robot_name):
    """No closed form (UR10; TIAGo: redundant, tight limits), no joint seed: every regular target is reached."""
    from kinematics.robot import load_robot

    r = load_robot(robot_name)
    truth = draw_truth(r, effects_for(r, "rigid"), np.random.default_rng(1))
    rng = np.random.default_rng(3)
    q = rng.uniform(r.lower, r.upper, size=(150, r.dof))
    _, J = tcp_error(truth, q, _nominal_targets(r, q), joint_jacobian=True)
    held = [k for k, j in enumerate(r.joints) if j.kind == "prismatic"]
    free = [k for k in range(r.dof) if k not in held]
    q = q[np.linalg.svd(J[:, :, free], compute_uv=False)[:, -1] > 0.05][:60]  # away from singularities
    T = _nominal_targets(r, q)
    seed = np.zeros_like(q)
    seed[:, held] = q[:, held]  # a torso / rail position given, nothing else
    res = compensated_ik(truth, T, seed, [r.joints[k].name for k in held])
    assert res.reached.all(), [x for x in res.reason if x]
    e, _ = tcp_error(truth, res.q, T)
    assert np.linalg.norm(e[:, :3], axis=1).max() <= 1e-7


def _seed_truth_and_targets(robot, seed, n):
    """(rng, a drawn `seed` truth, n random poses in the volume, their nominal TCP poses as targets)."""
    rng = np.random.default_rng(seed)
    truth = draw_truth(robot, effects_for(robot, "seed"), rng)
    ps = random_pose_set(robot, VOLUME, n, np.radians(40), rng)
    return rng, truth, ps, _nominal_targets(robot, ps.q)


@pytest.mark.parametrize("clamp", [False, True])
def test_frozen_rounds_agree_with_full_evaluations_every_step(kr360, clamp):
    """solve_ik's compiled rounds on the frozen chain and the reference (a full evaluation every step, the path
    without numba) reach the same joints; every reached pose checked on a fresh evaluation."""
    from kinematics import compensate as cp
    from kinematics.tape import numba_enabled

    if not numba_enabled():
        pytest.skip("the compiled rounds need numba")
    rng, truth, ps, T = _seed_truth_and_targets(kr360, 8, 40)
    q0 = ps.q + rng.normal(size=ps.q.shape) * 0.02 * np.r_[0, np.ones(6)]
    ctx = Context(payload_kg=np.full(len(T), 120.0))
    ref = cp._solve_ik_reference(truth, T, q0, ["e1"], ctx, 1e-7, 1e-7, clamp=clamp)
    assert ref.converged.all()
    for n in (len(T), 3):  # frozen rounds; a few poses: frozen with the first-order pose dependence
        assert (n * 7 <= cp.LINEAR_POSES) == (n == 3)
        sub = Context(payload_kg=ctx.payload_kg[:n])
        new = cp.solve_ik(truth, T[:n], q0[:n], ["e1"], sub, 1e-7, 1e-7, clamp=clamp)
        assert new.converged.all() and np.allclose(new.q, ref.q[:n], atol=1e-6)
        e, _ = tcp_error(truth, new.q, T[:n], sub)
        assert np.allclose(np.linalg.norm(e[:, :3], axis=1), new.pos_err, atol=1e-12)
        assert np.linalg.norm(e[:, :3], axis=1).max() <= 1e-7 and np.linalg.norm(e[:, 3:], axis=1).max() <= 1e-7
        assert 2 <= new.evaluations <= cp.MAX_ROUNDS
    # a target out of reach: the frozen iteration gets stuck, the pose stops after one more exact evaluation
    far = T[:1].copy()
    far[0, :3, 3] += [0.0, 0.0, 9.0]
    bad = cp.solve_ik(truth, far, q0[:1], ["e1"], None, 1e-7, 1e-7)
    assert not bad.converged[0] and bad.pos_err[0] > 1.0 and 0 < bad.iterations <= cp.MAX_ROUNDS * 30
    assert np.isclose(np.linalg.norm(tcp_error(truth, bad.q, far)[0][0, :3]), bad.pos_err[0], atol=1e-12)


def test_pose_parallel_kernels_give_the_same_bits(kr360):
    """Two of numba's threads split the batch (frozen tape, its Newton, gravity load, closed form): each pose is
    computed alone, so the result is the one-thread result, bit for bit."""
    from kinematics.tape import chunks_for, kernel_threads, numba_enabled, parallel_kernels

    if not numba_enabled():
        pytest.skip("the parallel kernels need numba")
    _, truth, ps, T = _seed_truth_and_targets(kr360, 12, 200)
    seed = ps.q * np.eye(kr360.dof)[0]
    one = compensated_ik(truth, T, seed, ["e1"], Context(payload_kg=np.full(len(T), 90.0)))
    with parallel_kernels(2):
        assert chunks_for(len(T)) == kernel_threads() and chunks_for(10) == 1  # 2 where numba has 2 threads
        two = compensated_ik(truth, T, seed, ["e1"], Context(payload_kg=np.full(len(T), 90.0)))
    assert one.reached.all() and np.array_equal(one.q, two.q) and np.array_equal(one.pos_err, two.pos_err)
    assert chunks_for(len(T)) == 1


def test_wrap_to_limits_moves_revolute_joints_by_whole_turns_into_their_limits(kr360):
    from kinematics.compensate import wrap_to_limits

    rng = np.random.default_rng(13)
    q = rng.uniform(-12, 12, size=(2000, kr360.dof))
    w = wrap_to_limits(kr360, q)
    turns = (w - q) / (2 * np.pi)
    assert np.allclose(turns, np.round(turns), atol=1e-12) and np.array_equal(w[:, 0], q[:, 0])  # the rail stays
    inside = (w >= kr360.lower) & (w <= kr360.upper)
    could = np.any([(q + 2 * np.pi * s >= kr360.lower) & (q + 2 * np.pi * s <= kr360.upper) for s in (-1, 0, 1)], 0)
    assert np.array_equal(inside[:, 1:], could[:, 1:]) and (np.abs(turns) <= 1 + 1e-12).all()


def test_a_pose_shifted_by_a_whole_turn_is_solved_again_where_the_model_is_not_periodic(ur10, monkeypatch):
    """Newton ends outside the limits (seeded a turn beyond them); whole turns bring it back, where an error map
    has another value: the returned joints must still put the TCP on the target (evaluated independently)."""
    import kinematics.compensate as comp

    model = FlexibleModel(ur10, "rigid+joint_error_map@wrist_3_joint(knots=9)")
    idx = [i for i, n in enumerate(model.registry.names) if n.startswith("joint_error_map")]
    model.registry.values[idx] = np.random.default_rng(3).normal(size=len(idx)) * np.radians(0.05)
    q_true = np.array([[0.3, -1.2, 1.1, -1.4, 1.2, 5.9]])  # wrist_3 5.9 rad: inside ±2π, shifted 6.6 is not
    pred = model.predict(q_true, frame="world")
    T = make_T(pred.R_tcp, pred.points[:, -1])
    real = comp.solve_ik

    calls = []

    def beyond(m, T_, q0, *a, **k):  # the first Newton from a seed a turn beyond the limit: converges out there
        q0 = np.array(q0, dtype=float)
        if m is not model:  # the nominal IK that gives the start
            return real(m, T_, q0, *a, **k)
        if not calls:
            q0[:, 5] = np.where(q0[:, 5] > 0, q0[:, 5] + 2 * np.pi, q0[:, 5])
        calls.append(q0.copy())
        return real(m, T_, q0, *a, **k)

    monkeypatch.setattr(comp, "solve_ik", beyond)
    res = compensated_ik(model, T, q_true + 1e-3)
    monkeypatch.undo()
    assert calls[0][0, 5] > ur10.upper[5]  # the first Newton did start (and end) beyond the limit
    assert res.reached[0] and ur10.lower[5] <= res.q[0, 5] <= ur10.upper[5]
    e, _ = tcp_error(model, res.q, T, frame="world")
    assert np.linalg.norm(e[0, :3]) <= 1e-7 and np.linalg.norm(e[0, 3:]) <= 1e-7


@pytest.mark.parametrize("robot_name", ["ur10-tmac", "kr360-rail"])
def test_no_targets_and_every_joint_held_give_results_not_exceptions(robot_name):
    """Edge inputs of the library call: zero targets give an empty result; with every joint held, a nominal target
    the calibrated model misses is out of reach and says so (the failure analysis took the smallest singular value
    of a Jacobian with no column: IndexError)."""
    from kinematics.robot import load_robot

    robot = load_robot(robot_name)
    truth = draw_truth(robot, effects_for(robot, "rigid"), np.random.default_rng(3))
    empty = compensated_ik(truth, np.zeros((0, 4, 4)))
    assert empty.q.shape == (0, robot.dof) and empty.reason == [] and not empty.reached.any()
    q = np.random.default_rng(4).uniform(robot.lower, robot.upper, size=(1, robot.dof)) * 0.5
    res = compensated_ik(truth, _nominal_targets(robot, q), q, hold=list(robot.joint_names))
    assert not res.reached.any() and np.array_equal(res.q, q)
    assert res.reason[0].startswith("out of reach: every joint is held; ") and res.reason[0].endswith(" deg left")


def test_beyond_the_calibrated_arm_where_the_nominal_one_reaches_is_out_of_reach(kr360):
    """A target the nominal arm reaches (every closed-form branch exists) but the calibrated one, a little shorter,
    does not: its Newton stops with the elbow straight, and the reason is how far it is out of reach (it was called
    a singularity there)."""
    from kinematics.analytic_ik import arm_of, near_stretched, solve_branches

    rng = np.random.default_rng(7)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)  # stands for a calibrated model
    q = near_stretched(kr360, arm_of(kr360), 80, rng, (0.05, 0.5))
    p = truth.predict(q, frame="world")
    T = make_T(p.R_tcp, p.points[:, -1])
    out = T[:, :3, 3] - p.points[:, 0]
    T[:, :3, 3] += 0.003 * out / np.linalg.norm(out, axis=1, keepdims=True)  # 3 mm further out along the tool
    br = solve_branches(kr360, arm_of(kr360), T @ np.linalg.inv(kr360.T_flange_tcp), q[:, :1], q)
    seed = np.zeros_like(q)
    seed[:, 0] = q[:, 0]
    res = compensated_ik(truth, T, seed, ["e1"])
    nominal_reaches = br.exists.any(axis=1) & ~res.reached
    said = [res.reason[k] for k in np.flatnonzero(nominal_reaches)]
    assert sum(r.startswith("out of reach by ") for r in said) >= 2, said
    assert not any(r.startswith("not converged") for r in res.reason)
    for k in np.flatnonzero(~res.reached):  # the gap is what is left with the orientation held: below the push
        if res.reason[k].startswith("out of reach by "):
            assert 0 < float(res.reason[k].split()[4]) < 3.0
