"""Calibrations that know their limits (issue 21): the envelope of the training data, each prediction's σ from
the posterior covariance, the context columns read by predict, and poses outside the envelope said."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from app.cli import main
from kinematics.calibrate import calibrate
from kinematics.envelope import Envelope, distance, intervals
from kinematics.measurements import format_measurements
from kinematics.model import Context, FlexibleModel
from kinematics.params_io import load_params, save_params
from kinematics.poses import random_pose_set
from kinematics.prediction import point_sigma
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])


def test_intervals_split_at_gaps_and_distance_is_to_the_nearest():
    assert intervals(np.array([5.0, -300.0, -180.0, -250.0, 0.0, 40.0, 20.0]), 10.0) == [[-300.0, -300.0],
                                                                                   [-250.0, -250.0],
                                                                                   [-180.0, -180.0],
                                                                                   [0.0, 5.0], [20.0, 20.0],
                                                                                   [40.0, 40.0]]
    ivs = intervals(np.arange(-308.0, -179.0, 2.0), 10.0)
    assert ivs == [[-308.0, -180.0]]
    assert distance(-200.0, ivs) == 0.0 and distance(-82.0, ivs) == pytest.approx(98.0)
    assert distance(-320.0, ivs) == pytest.approx(12.0)
    assert distance(1.0, [[0.0, 2.0], [10.0, 20.0]]) == 0.0 and distance(6.0, [[0.0, 2.0], [10.0, 20.0]]) == 4.0


@pytest.fixture(scope="module")
def small_cell(kr360):
    """A rigid robot calibrated in a small volume at 20…21 °C, and poses over the whole volume."""
    rng = np.random.default_rng(5)
    truth = draw_truth(kr360, effects_for(kr360, "rigid"), rng)
    small = np.array([1.5, 1.8, 0.9, 2.5, 2.5, 1.5])
    q_train = random_pose_set(kr360, small, 60, np.radians(20), rng).q
    sim = simulate(kr360, q_train, truth, rng, SimOptions(noise="tracker", temp_rise_c=1.0))
    cal = calibrate(FlexibleModel(kr360, "rigid"), sim.data, None)
    q_all = random_pose_set(kr360, VOLUME, 40, np.radians(35), rng).q
    return truth, sim.data, cal, q_all


def test_calibration_records_its_envelope_and_flags_poses_outside(kr360, small_cell):
    truth, train, cal, q_all = small_cell
    env = Envelope.from_json(cal.model.envelope)
    assert env.poses == train.n_poses and cal.report["envelope"] == cal.model.envelope
    qf = kr360.to_file(train.q)
    for k, j in enumerate(kr360.joints):
        ivs = env.joints[j.name]["intervals"]
        assert ivs[0][0] == pytest.approx(qf[:, k].min()) and ivs[-1][1] == pytest.approx(qf[:, k].max())
    assert env.context["temp_c"][0] < env.context["temp_c"][1] and "time_s" in env.context
    # the training poses are all inside; a pose 30° beyond q1's range is outside by 30° at q1
    from kinematics.envelope import tcp_pose_world
    inside = env.outside(kr360, train.q, train.context(), *tcp_pose_world(kr360, train.q, train.context()))
    assert inside == [[] for _ in range(train.n_poses)]
    far = train.q[:1].copy()
    far[0, 1] = np.radians(env.joints["q1"]["intervals"][-1][1] + 30.0)
    (got,) = env.outside(kr360, far, Context(temp_c=np.array([25.0])))
    names = {n: (d, u) for n, d, u in got}
    assert names["q1"][0] == pytest.approx(30.0, abs=1e-6) and names["q1"][1] == "deg"
    assert names["temp_c"][0] == pytest.approx(25.0 - env.context["temp_c"][1]) and names["temp_c"][1] == "°C"
    # over the whole volume most poses leave the small one
    out = env.outside(kr360, q_all)
    assert sum(bool(o) for o in out) > 30


def test_sigma_is_the_parameters_covariance_propagated(kr360, small_cell):
    """σ of a predicted point = the spread of that point over parameter draws from the posterior."""
    truth, train, cal, q_all = small_cell
    model = cal.model
    sig = point_sigma(model, q_all[:5], None, "world")
    assert sig is not None and sig.shape == (5, len(kr360.target_names) + 1)
    names, cov = model.registry.covariance
    reg = model.registry
    idx = np.array([reg.index(n) for n in names])
    rng = np.random.default_rng(0)
    draws = rng.multivariate_normal(reg.values[idx], cov, size=400, method="eigh")
    pts = []
    for d in draws:
        x = reg.values.copy()
        x[idx] = d
        pts.append(model.predict(q_all[:5], frame="world", values=x).points)
    mc = np.sqrt(np.var(np.array(pts), axis=0).sum(axis=-1) / 3.0)
    assert np.allclose(sig, mc, rtol=0.15)
    # the small volume's σ is smaller inside it than at the far ends of the whole volume
    inside = point_sigma(model, train.q, None, "world")[:, -1]
    assert np.median(inside) < np.median(point_sigma(model, q_all, None, "world")[:, -1])


def test_params_json_round_trips_covariance_and_envelope(kr360, small_cell, tmp_path):
    _, _, cal, q_all = small_cell
    path = tmp_path / "p.json"
    save_params(cal.model, path)
    doc = json.loads(path.read_text())
    assert doc["envelope"] == cal.model.envelope and len(doc["covariance"]["parameters"]) == cal.model.registry.active.sum()
    model, _ = load_params(path, kr360)
    assert model.envelope == cal.model.envelope
    a, b = cal.model.registry.covariance, model.registry.covariance
    assert a is not None and b is not None and a[0] == b[0] and np.allclose(a[1], b[1], rtol=1e-12, atol=0)
    assert np.allclose(point_sigma(model, q_all[:3]), point_sigma(cal.model, q_all[:3]), rtol=1e-9)
    bad = dict(doc, covariance={"parameters": doc["covariance"]["parameters"], "upper": [1.0, 2.0]})
    path.write_text(json.dumps(bad))
    from kinematics.errors import ParamsFileError
    n = len(doc["covariance"]["parameters"])
    with pytest.raises(ParamsFileError, match=rf"covariance does not match the model's parameters \(needs "
                                              rf"{n * (n + 1) // 2} finite numbers for {n} parameters\)"):
        load_params(path, kr360)


def _pose_file(path, robot, q, temp=None):
    ids = [str(i + 1) for i in range(len(q))]
    obs = np.arange(len(q))
    text = format_measurements(robot, ids, q, obs, ["S1"] * len(q), np.zeros((len(q), 3)), temp_c=temp)
    path.write_text(text)
    return ids


def _rows(path):
    return list(csv.DictReader(line for line in path.read_text().splitlines() if not line.startswith("#")))


def test_predict_reads_the_context_and_refuses_a_missing_column(kr360, small_cell, tmp_path, capsys):
    _, train, cal, q_all = small_cell
    thermal = cal.model.with_effects("thermal_expansion@q2")
    thermal.registry.values[thermal.registry.index("thermal_expansion.q2.alpha")] = 11.7e-6
    thermal.registry.covariance = None
    params = tmp_path / "thermal.json"
    save_params(thermal, params)
    bare, warm = tmp_path / "bare.csv", tmp_path / "warm.csv"
    _pose_file(bare, kr360, train.q[:4])
    _pose_file(warm, kr360, train.q[:4], temp=np.full(4, 30.0))
    out = tmp_path / "pred.csv"
    assert main(["predict", str(bare), "--params", str(params), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert (f"{bare}: the model has thermal_expansion, which reads column 'temp_c', and the file has none: add the "
            "column, or give --temp-c for every pose") in err and not out.exists()
    assert main(["predict", str(warm), "--params", str(params), "--out", str(out)]) == 0
    hot = _rows(out)
    assert main(["predict", str(bare), "--params", str(params), "--temp-c", "30", "--out", str(out)]) == 0
    given = _rows(out)
    assert [r["x"] for r in hot] == [r["x"] for r in given] and hot[0]["temp_c"] == "30.000"
    assert main(["predict", str(bare), "--params", str(params), "--temp-c", "20", "--out", str(out)]) == 0
    cold = _rows(out)
    moved = [abs(float(a["x"]) - float(b["x"])) for a, b in zip(hot, cold, strict=True)]
    assert min(moved) > 1e-4  # 10 K of a steel link's growth moves the points
    with pytest.raises(SystemExit) as exc:
        main(["predict", str(bare), "--params", str(params), "--temp-c", "nan", "--out", str(out)])
    assert exc.value.code == 2 and "argument --temp-c: 'nan' is not a finite number" in capsys.readouterr().err


def test_predict_marks_poses_outside_and_refuses_them_when_asked(kr360, small_cell, tmp_path, capsys):
    _, train, cal, q_all = small_cell
    params = tmp_path / "p.json"
    save_params(cal.model, params)
    q = np.vstack([train.q[:2], q_all[:3]])
    poses = tmp_path / "poses.csv"
    ids = _pose_file(poses, kr360, q)
    out = tmp_path / "pred.csv"
    assert main(["predict", str(poses), "--params", str(params), "--out", str(out)]) == 0
    rows = _rows(out)
    env = Envelope.from_json(cal.model.envelope)
    expect = env.outside(kr360, q)
    by_pose = {r["pose"]: r for r in rows if r["smr"] == "TCP"}
    for pid, o in zip(ids, expect, strict=True):
        assert by_pose[pid]["outside"].split(";")[:1] == ([o[0][0]] if o else [""])
        assert float(by_pose[pid]["sigma_mm"]) > 0
    n_out = sum(bool(o) for o in env.outside(kr360, q, None, *_tcp(kr360, q)))
    assert n_out >= 3 and f"warning: {n_out} of 5 poses lie outside the calibration's envelope" in capsys.readouterr().err
    out.unlink()
    assert main(["predict", str(poses), "--params", str(params), "--outside", "refuse", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    first = next(pid for pid, o in zip(ids, env.outside(kr360, q, None, *_tcp(kr360, q)), strict=True) if o)
    assert f"(first: pose {first}: " in err and "(--outside refuse)" in err and not out.exists()


def _tcp(robot, q):
    from kinematics.envelope import tcp_pose_world
    return tcp_pose_world(robot, q)


def test_compensate_marks_targets_outside_gives_sigma_and_reads_the_context(kr360, small_cell, tmp_path, capsys):
    from kinematics.transforms import rot_to_wxyz

    _, train, cal, q_all = small_cell
    params = tmp_path / "p.json"
    save_params(cal.model, params)
    q = np.vstack([train.q[:2], q_all[:2]])
    nom = FlexibleModel(kr360, []).predict(q, frame="world")
    wxyz = rot_to_wxyz(nom.R_tcp)
    rows = [f"{k},{','.join(f'{v * 1000:.6f}' for v in nom.points[k, -1])},{','.join(f'{v:.12f}' for v in wxyz[k])},"
            f"{q[k, 0] * 1000:.3f}" for k in range(len(q))]
    targets = tmp_path / "t.csv"
    targets.write_text("pose,x,y,z,qw,qx,qy,qz,e1\n" + "\n".join(rows) + "\n")
    out = tmp_path / "j.csv"
    assert main(["compensate", str(targets), "--params", str(params), "--frame", "world", "--out", str(out)]) == 0
    got = _rows(out)
    assert [bool(r["outside"]) for r in got[:2]] == [False, False] and all(float(r["sigma_mm"]) > 0 for r in got)
    env = Envelope.from_json(cal.model.envelope)
    q_sol = kr360.to_si(np.array([[float(r[j]) for j in kr360.joint_names] for r in got]))
    from kinematics.envelope import tcp_pose_world
    expect = env.outside(kr360, q_sol, None, *tcp_pose_world(kr360, q_sol))
    assert [r["outside"] for r in got] == [";".join(n for n, _, _ in o) for o in expect]
    n_out = sum(bool(o) for o in expect)
    assert n_out and f"{n_out} of 4 targets lie outside the calibration's envelope" in capsys.readouterr().err
    out.unlink()
    assert main(["compensate", str(targets), "--params", str(params), "--frame", "world", "--outside", "refuse",
                 "--out", str(out)]) == 2
    assert "(--outside refuse)" in capsys.readouterr().err and not out.exists()
    thermal = cal.model.with_effects("thermal_expansion@q2")
    save_params(thermal, params)
    assert main(["compensate", str(targets), "--params", str(params), "--frame", "world", "--out", str(out)]) == 2
    assert "reads column 'temp_c', and the file has none: add the column, or give --temp-c" in capsys.readouterr().err
    assert main(["compensate", str(targets), "--params", str(params), "--frame", "world", "--temp-c", "20.5",
                 "--out", str(out)]) == 0


def test_rest_compensation_rows_say_outside_and_give_no_joints_to_an_unreached_target(tmp_path):
    """POST /api/compensations: a target far beyond the arm has joints null (no command), as its CSV row has
    empty joint cells; each row says what of it lies outside the calibration's envelope; the count is given."""
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app
    from tests.test_api import LOOPBACK, _wait

    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url=LOOPBACK) as c:
        ps = c.post("/api/posesets", json={"count": 40, "seed": 3}).json()
        meas = _wait(c, "measurements", c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"])
        cal = _wait(c, "calibrations", c.post("/api/calibrations", json={"dataset": meas["result"]["dataset"],
                                                                          "model": "rigid"}).json()["id"])
        assert cal["status"] == "done", cal
        text = "pose,x,y,z,rx,ry,rz\nnear,2500,2000,1200,0,90,0\nfar,9000,9000,9000,0,90,0\n"
        r = c.post("/api/compensations", files={"file": ("t.csv", text, "text/csv")},
                   data={"calibration": cal["id"], "frame": "world"})
        assert r.status_code == 200, r.text
        out = r.json()
        far = next(row for row in out["rows"] if row["pose"] == "far")
        assert far["joints"] is None and far["reason"].startswith("out of reach")
        assert "far," + "," * (len(out["joints"]) - 1) in out["csv"]  # its joint cells empty
        assert out["outside"] == sum(bool(row["outside"]) for row in out["rows"]) and far["outside"]
        header = next(ln for ln in out["csv"].splitlines() if ln.startswith("pose,"))
        assert header.endswith("reason,sigma_mm,outside,outside_by")


def test_the_scene_shows_the_open_calibrations_envelope(tmp_path):
    """Issue 21: focusing a calibration draws its TCP box and names each joint's calibrated range on its slider."""
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app
    from tests.test_api import LOOPBACK, _wait
    from tests.test_scene import _free_port

    app = create_app(Settings(data_dir=tmp_path, viser_port=_free_port()))
    with TestClient(app, base_url=LOOPBACK) as c:
        assert c.get("/api/scene/state").json()["envelope"] is None
        ps = c.post("/api/posesets", json={"count": 30, "seed": 2}).json()
        meas = _wait(c, "measurements", c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"])
        cal = _wait(c, "calibrations", c.post("/api/calibrations", json={"dataset": meas["result"]["dataset"],
                                                                          "model": "rigid"}).json()["id"])
        assert c.post("/api/scene/focus", json={"kind": "calibration", "id": cal["id"]}).status_code == 200
        st = c.get("/api/scene/state").json()
        env = cal["result"]["report"]["envelope"]
        assert st["envelope"]["tcp_box_mm"] == env["tcp_box_mm"]
        q1 = env["joints"]["q1"]["intervals"]
        label = next(s for s in st["envelope"]["sliders"] if s.startswith("q1 [deg]"))
        assert label.startswith(f"q1 [deg] · calibrated {q1[0][0]:.0f}…{q1[-1][1]:.0f}")
        assert c.post("/api/scene/focus", json={"kind": "robot", "id": "ur10-tmac"}).status_code == 200
        assert c.get("/api/scene/state").json()["envelope"] is None  # another robot: none of it left


def test_a_hand_edited_envelope_is_refused_naming_its_key(kr360, small_cell, tmp_path, capsys):
    _, train, cal, _ = small_cell
    params = tmp_path / "p.json"
    save_params(cal.model, params)
    doc = json.loads(params.read_text())
    doc["envelope"]["joints"]["q1"]["intervals"] = "x"
    params.write_text(json.dumps(doc))
    poses = tmp_path / "poses.csv"
    _pose_file(poses, kr360, train.q[:2])
    assert main(["predict", str(poses), "--params", str(params), "--out", str(tmp_path / "o.csv")]) == 2
    assert (f"{params}: envelope.joints.q1 is not as the cockpit writes it (a unit, deg or mm, and intervals "
            "[[low, high], …])") in capsys.readouterr().err
