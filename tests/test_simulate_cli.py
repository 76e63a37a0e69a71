"""Simulator, registration, PARAMS.json and the CLI round trip."""

import json

import numpy as np
import pytest

from app.cli import main
from kinematics.measurements import read_measurements
from kinematics.model import FlexibleModel
from kinematics.params_io import load_params
from kinematics.registration import register
from kinematics.simulate import SimOptions, draw_truth, effects_for, random_poses, simulate


def test_noise_free_simulation_is_the_truth_model(kr360):
    rng = np.random.default_rng(4)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    q = random_poses(kr360, 30, rng)
    sim = simulate(kr360, q, truth, rng, SimOptions(noise=0.0, dropout=0.0))
    d = sim.data
    pred = truth.predict(d.q, d.context(), frame="tracker")
    assert np.allclose(pred.points[d.obs_pose, d.obs_target], d.xyz, atol=1e-12)
    # every reading faces the tracker; at least two per pose
    assert np.all(np.bincount(d.obs_pose) >= 2)
    assert np.all(np.diff(d.time_s) > 0)


def test_drawn_joint_compliance_is_realistic_on_axes_that_carry_no_gravity_load(kr360):
    """The KR360's rail (along the floor), vertical q1 and flange axis q6 (through the payload's centre of mass)
    carry ~0 typical gravity load: their drawn compliance used to be target / 1e-6 (q1, q6 400–800 rad/(N·m)),
    twisting the TCP of a ``full`` truth by ~90° (median) under the small loads they do get (a tilted base, a
    payload off the axis). Drawn as if they carried a tenth of their link's typical load, they deflect the TCP
    by at most hundredths of a degree and a fraction of a millimetre."""
    from kinematics.compensate import tcp_error
    from kinematics.transforms import make_T

    for seed in (1, 2):
        spec = effects_for(kr360, "rigid+payload+joint_compliance@e1,q1,q6")
        truth = draw_truth(kr360, spec, np.random.default_rng(seed))
        q = random_poses(kr360, 100, np.random.default_rng(9))
        p = truth.predict(q, frame="world")
        reg = truth.registry
        for j in ("e1", "q1", "q6"):
            reg.values[reg.select("joint_compliance", j)] = 0.0
        e, _ = tcp_error(truth, q, make_T(p.R_tcp, p.points[:, -1]))  # the compliance's share of the TCP pose
        assert np.degrees(np.linalg.norm(e[:, 3:], axis=1)).max() < 0.1
        assert np.linalg.norm(e[:, :3], axis=1).max() < 1e-3


def test_tracker_noise_model_scatter(kr360):
    rng = np.random.default_rng(8)
    truth = draw_truth(kr360, effects_for(kr360, "none"), rng)
    q = np.repeat(random_poses(kr360, 1, rng), 400, axis=0)
    sim = simulate(kr360, q, truth, rng, SimOptions(noise="tracker", dropout=0.0))
    d = sim.data
    first = d.obs_target == d.obs_target[0]
    spread = d.xyz[first].std(axis=0).mean()
    dist = np.linalg.norm(truth.predict(q[:1], frame="tracker").points[0, d.obs_target[0]])
    assert spread == pytest.approx(15e-6 + 6e-6 * dist, rel=0.12)


def test_registration_recovers_tracker_and_unknown_targets(tiago):
    rng = np.random.default_rng(2)
    truth = draw_truth(tiago, effects_for(tiago, "none"), rng)
    q = random_poses(tiago, 60, rng)
    sim = simulate(tiago, q, truth, rng, SimOptions(noise=0.0, dropout=0.0))
    model = FlexibleModel(tiago, "rigid")
    rms = register(model, sim.data)
    assert rms < 1e-9
    for name in ("BL", "TR"):
        for c in "xyz":
            key = f"smr_offset.{name}.{c}"
            assert model.registry.values[model.registry.index(key)] == pytest.approx(
                truth.registry.values[truth.registry.index(key)], abs=1e-8)


def test_cli_round_trip(tmp_path, capsys):
    meas, truth, pred = tmp_path / "m.csv", tmp_path / "truth.json", tmp_path / "p.csv"
    assert main(["simulate", "--robot", "kr360-rail", "--poses", "25", "--seed", "3", "--effects", "seed",
                 "--noise-mm", "0", "--dropout", "0", "--out", str(meas), "--truth", str(truth)]) == 0
    doc = json.loads(truth.read_text())
    assert doc["robot"] == "kr360-rail" and {"name", "effect", "location", "unit", "value", "sigma"} <= set(
        doc["parameters"][0])
    assert main(["predict", str(meas), "--params", str(truth), "--frame", "tracker", "--out", str(pred)]) == 0
    from kinematics.robot import load_robot
    r = load_robot("kr360-rail")
    m = read_measurements(meas, r)
    p = read_measurements(pred, r, allow_tcp=True)
    # predicted (truth model, no time/temperature) vs measured (noise-free): equal up to drift/thermal (absent in seed)
    pairs = zip(p.obs_pose, p.obs_target, strict=True)
    key = {(p.pose_ids[a], p.target_names[b]): p.xyz[k] for k, (a, b) in enumerate(pairs)}
    got = np.array([key[(m.pose_ids[a], m.target_names[b])] for a, b in zip(m.obs_pose, m.obs_target, strict=True)])
    assert np.allclose(got, m.xyz, atol=1e-8)
    model, _ = load_params(truth, r)
    assert len(model.registry) == len(doc["parameters"])


def test_cli_simulate_from_pose_file_keeps_order(tmp_path):
    poses = tmp_path / "poses.csv"
    poses.write_text("pose,e1,q1,q2,q3,q4,q5,q6\nB,1000,80,10,10,0,-10,0\nA,2000,100,0,20,0,-20,0\n")
    out = tmp_path / "m.csv"
    assert main(["simulate", "--poses", str(poses), "--effects", "rigid", "--out", str(out), "--dropout", "0"]) == 0
    from kinematics.robot import load_robot
    ds = read_measurements(out, load_robot("kr360-rail"))
    assert ds.pose_ids == ["B", "A"]


def test_cli_errors(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("pose,e1\n1,2\n")
    assert main(["predict", str(bad), "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv:1: missing columns 'q1', 'q2', 'q3', 'q4', 'q5', 'q6'" in err
    assert not (tmp_path / "o.csv").exists()
    assert main(["simulate", "--effects", "rigid+joint_harmonic@q9", "--out", str(tmp_path / "x.csv")]) == 2
    assert "joint_harmonic cannot sit at 'q9'" in capsys.readouterr().err
    assert main(["robots"]) == 0
    assert "kr360-rail" in capsys.readouterr().out


def test_full_truth_link_compliance_stays_physical(kr360):
    """Link compliance is drawn from the link's typical gravity wrench; a component that load never has (the moment
    about the flange axis through the payload) was drawn as target / 1e-6, so a `full` truth's payload turned the
    TCP by tens of degrees (median 80°) through link compliance alone. Now it stays at a realistic size."""
    truth = draw_truth(kr360, effects_for(kr360, "full"), np.random.default_rng(1))
    q = np.random.default_rng(2).uniform(kr360.lower, kr360.upper, size=(100, kr360.dof))
    q[:, 0] = np.clip(q[:, 0], 0.0, 4.0)
    stiff = truth.with_effects([])
    for i, p in enumerate(stiff.registry.params):
        if p.effect == "link_compliance":
            stiff.registry.values[i] = 0.0
    a, b = truth.predict(q, frame="world"), stiff.predict(q, frame="world")
    turn = np.degrees(np.arccos(np.clip((np.einsum("nij,nij->n", a.R_tcp, b.R_tcp) - 1) / 2, -1, 1)))
    assert turn.max() < 0.5
    assert np.linalg.norm(a.points[:, -1] - b.points[:, -1], axis=1).max() < 10e-3


def test_cli_simulate_robot_repeatability_measured_by_the_diagnosis(tmp_path, capsys):
    """Review of issue 10: `cockpit simulate` could not give the simulated robot a repeatability (only the bench
    could), so `poses` + `simulate` + `diagnose` could not check the breakdown's repeatability against a truth."""
    import json

    poses, rep = tmp_path / "p.csv", tmp_path / "d.json"
    assert main(["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "60", "--seed", "2", "--repeats", "6",
                 "--repeat-visits", "4", "--out", str(poses)]) == 0
    got = {}
    for sigma in ("0", "0.01"):
        meas = tmp_path / f"m{sigma}.csv"
        assert main(["simulate", "--poses", str(poses), "--effects", "rigid", "--seed", "2", "--noise-mm", "0.01",
                     "--repeatability-deg", sigma, "--out", str(meas)]) == 0
        assert main(["diagnose", str(meas), "--model", "rigid", "--max-steps", "0", "--out", str(rep)]) == 0
        got[sigma] = json.loads(rep.read_text())["verdict"]["remaining_breakdown"]["repeatability_mm"]
    assert got["0"] is not None and got["0.01"] is not None
    assert got["0.01"] > 3 * got["0"] + 0.02, got  # 0.01° per joint moves the SMRs by ~0.1-0.5 mm
    assert main(["simulate", "--repeatability-deg", "-1", "--out", str(tmp_path / "x.csv")]) == 2
    assert "--repeatability-deg" in capsys.readouterr().err
