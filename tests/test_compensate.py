"""Compensated kinematics: IK to 1 µm / 1 µrad on the calibrated model, URDF export, the CLI round trip."""

import json

import numpy as np
import pinocchio as pin
import pytest

from app.cli import main
from kinematics.compensate import compensated_ik, export_urdf, tcp_error
from kinematics.errors import DataFileError
from kinematics.measurements import read_measurements, read_targets
from kinematics.model import Context, FlexibleModel
from kinematics.poses import random_pose_set
from kinematics.simulate import draw_truth, effects_for
from kinematics.transforms import make_T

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
    assert all(row[-2] == "true" and float(row[head.index("pos_err_um")]) <= 1.0 for row in rows)
    from kinematics.params_io import load_params
    truth, _ = load_params(d / "truth.json", r)
    q = r.to_si(np.array([[float(v) for v in row[1:8]] for row in rows]))
    tg = read_targets(d / "targets.csv", r)
    e, _ = tcp_error(truth, q, tg.T_tcp, frame="tracker")
    assert np.linalg.norm(e[:, :3], axis=1).max() < 0.1e-3  # the real robot lands within 0.1 mm
    assert main(["export", "--params", str(d / "params.json"), "--urdf", str(d / "cal.urdf")]) == 0
    assert "not in a URDF: encoder_eccentricity, joint_compliance, link_compliance" in capsys.readouterr().out
