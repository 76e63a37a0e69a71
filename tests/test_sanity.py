"""Sanity checks around a fit (issue 11 #8, #10; issue 12 #2): too little data is refused before the solve with
how many poses the model needs and why; an absurd or non-converged fit is a failure with a hint, in the library,
the CLI (exit 3) and the server (a failed job)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from app.cli import main
from kinematics.calibrate import calibrate
from kinematics.errors import FitFailed, NotEnoughData
from kinematics.identifiability import analyse
from kinematics.measurements import Dataset, format_measurements, read_measurements
from kinematics.model import FlexibleModel
from kinematics.registration import register
from kinematics.sanity import ABSURD_RMS_MM, check_enough_data, hints
from kinematics.simulate import SimOptions, draw_truth, effects_for, random_poses, simulate


@pytest.fixture(scope="module")
def sim(kr360) -> Dataset:
    rng = np.random.default_rng(3)
    truth = draw_truth(kr360, effects_for(kr360, "rigid"), rng)
    q = random_poses(kr360, 40, rng)
    return simulate(kr360, q, truth, rng, SimOptions(noise=2e-5)).data


def _text(kr360, d: Dataset, q_file: np.ndarray | None = None, xyz_scale: float = 1.0) -> str:
    q = d.q if q_file is None else kr360.to_si(q_file)
    return format_measurements(kr360, d.pose_ids, q, d.obs_pose, [d.target_names[t] for t in d.obs_target],
                               d.xyz * xyz_scale)


def test_identifiability_with_fewer_residuals_than_parameters():
    J = np.random.default_rng(0).normal(size=(6, 10))
    ident = analyse(J, [f"link_geometry.l{i}.x" for i in range(10)])
    assert len(ident.keep) == 6 and len(ident.dependent) == 4


def test_too_few_poses_says_how_many(kr360, sim):
    few = sim.subset(np.arange(3))
    with pytest.raises(NotEnoughData) as exc:
        calibrate(FlexibleModel(kr360, "seed"), few, None)
    msg = str(exc.value)
    n_par = int(msg.split(" identifiable parameters")[0].split()[-1])
    need = int(msg.split("needs at least ")[1].split()[0])
    per_pose = few.n_obs / few.n_poses
    assert need == int(np.ceil((n_par + 1) / (3 * per_pose)))
    assert f"the model has {n_par} identifiable parameters" in msg and "has 3 poses" in msg
    # with as many poses as it asks for, the same model fits
    check_enough_data(FlexibleModel(kr360, "seed"), sim.subset(np.arange(min(need + 2, sim.n_poses))))


def test_one_reading_is_a_clean_error(kr360, sim):
    one = sim.subset(np.arange(1)).without_readings(np.arange(sim.subset(np.arange(1)).n_obs) > 0)
    with pytest.raises(NotEnoughData, match=r"registration of the tracker frame needs at least 3 readings"):
        register(FlexibleModel(kr360, "tracker_frame+smr_offset"), one)
    with pytest.raises(NotEnoughData):
        calibrate(FlexibleModel(kr360, "rigid"), one, None)


def test_identical_poses_are_refused(kr360, sim):
    same = read_measurements("zero.csv", kr360, text=_text(kr360, sim, np.zeros((sim.n_poses, kr360.dof))))
    with pytest.raises(NotEnoughData, match=r"zero.csv: every pose has the same joint values \(all zero\)"):
        calibrate(FlexibleModel(kr360, "rigid"), same, None)


def test_radians_fit_fails_with_the_unit_hint(kr360, sim):
    q_file = kr360.to_file(sim.q)
    q_file[:, 1:] = np.radians(q_file[:, 1:])  # revolute columns written in radians
    data = read_measurements("rad.csv", kr360, text=_text(kr360, sim, q_file))
    assert any("radians" in w for w in data.warnings)  # the reader warns; the fit must fail
    with pytest.raises(FitFailed) as exc:
        calibrate(FlexibleModel(kr360, "rigid"), data, None)
    assert "joint values look like radians: the file's columns are degrees" in str(exc.value)
    assert exc.value.report["status"] == "failed"
    assert exc.value.report["training"]["rms_mm"] > ABSURD_RMS_MM


def test_metres_fit_fails_with_the_unit_hint(kr360, sim):
    data = read_measurements("m.csv", kr360, text=_text(kr360, sim, xyz_scale=1e-3))
    assert any("x, y, z look like metres: the file's columns are mm" in h for h in hints(kr360, data))
    with pytest.raises(FitFailed, match=r"x, y, z look like metres: the file's columns are mm"):
        calibrate(FlexibleModel(kr360, "rigid"), data, None)


def test_good_data_has_no_hint_and_passes(kr360, sim):
    assert hints(kr360, sim) == []
    cal = calibrate(FlexibleModel(kr360, "rigid"), sim, None)
    assert cal.report["status"] == "ok" and cal.report["training"]["rms_mm"] < 0.1


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_cli_exit_codes(kr360, sim, tmp_path, capsys):
    q_file = kr360.to_file(sim.q)
    q_file[:, 1:] = np.radians(q_file[:, 1:])
    rad = _write(tmp_path, "rad.csv", _text(kr360, sim, q_file))
    rep = tmp_path / "rep.json"
    code = main(["calibrate", rad, "--model", "rigid", "--out", str(tmp_path / "p.json"), "--report", str(rep)])
    err = capsys.readouterr().err
    assert code == 3 and "cockpit calibrate: error: the fit failed" in err and "radians" in err
    assert "Traceback" not in err
    assert json.loads(rep.read_text())["status"] == "failed"  # the report is kept for a look
    assert not (tmp_path / "p.json").exists()  # no parameter file from a failed fit
    few = _write(tmp_path, "few.csv", _text(kr360, sim.subset(np.arange(2))))
    assert main(["calibrate", few, "--model", "seed", "--out", str(tmp_path / "p.json")]) == 2
    assert "identifiable parameters" in capsys.readouterr().err
    assert main(["diagnose", few, "--noise-mm", "0.02", "--out", str(tmp_path / "d.json")]) == 2
    err = capsys.readouterr().err
    assert "needs at least" in err and "Traceback" not in err


def test_server_marks_a_radians_fit_failed(kr360, sim, tmp_path):
    """Issue 12 #2: a radians file uploads (201, with the warning) and its calibration ends failed with the hint."""
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app

    q_file = kr360.to_file(sim.q)
    q_file[:, 1:] = np.radians(q_file[:, 1:])
    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        up = c.post("/api/datasets", files={"file": ("rad.csv", _text(kr360, sim, q_file).encode())},
                    data={"robot": "kr360-rail"})
        assert up.status_code == 201 and any("radians" in w for w in up.json()["warnings"])
        jid = c.post("/api/calibrations", json={"dataset": up.json()["id"], "robot": "kr360-rail",
                                                "model": "rigid"}).json()["id"]
        for _ in range(600):
            j = c.get(f"/api/calibrations/{jid}").json()
            if j["status"] in ("done", "failed", "cancelled"):
                break
            time.sleep(0.1)
        assert j["status"] == "failed", j
        assert "joint values look like radians: the file's columns are degrees" in j["error"]
        assert "Traceback" not in j["error"]


def test_non_converged_fit_fails_while_still_improving(kr360, sim):
    from types import SimpleNamespace

    from kinematics.sanity import check_fit

    falling = SimpleNamespace(rms=0.5e-3, converged=False, iterations=100,
                              history=[(i, 2.0 - 0.01 * i, 0.0) for i in range(1, 101)])
    with pytest.raises(FitFailed, match=r"the solver stopped after 100 iterations without converging \(the cost "
                                        r"still fell 10 % over its last 10 iterations\)"):
        check_fit(kr360, sim, falling, {})  # type: ignore[arg-type]
    flat = SimpleNamespace(rms=0.5e-3, converged=False, iterations=100,
                           history=[(i, 1.0 - 1e-5 * i, 0.0) for i in range(1, 101)])
    rep: dict = {}
    check_fit(kr360, sim, flat, rep)  # type: ignore[arg-type]
    assert rep["status"] == "ok" and "levelled off" in rep["warnings"][0]
    # an infinite RMS (1.797e308 in a file once gave RMS inf and converged: true) is a failure
    inf = SimpleNamespace(rms=float("inf"), converged=True, iterations=3, history=[])
    with pytest.raises(FitFailed, match=r"the training RMS is not finite"):
        check_fit(kr360, sim, inf, {})  # type: ignore[arg-type]


def test_cli_on_garbage_and_on_a_valid_40_pose_file(kr360, sim, tmp_path, capsys):
    text = _text(kr360, sim)
    lines = text.splitlines()
    head = [i for i, ln in enumerate(lines) if ln.startswith("pose,")][0]
    row = lines[head + 1].split(",")
    row[-1] = "２６６２_0.47"
    lines[head + 1] = ",".join(row)
    bad = _write(tmp_path, "bad.csv", "\n".join(lines) + "\n")
    assert main(["calibrate", bad, "--out", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:{head + 2}: column 'z': '２６６２_0.47' is not a number" in err and "Traceback" not in err
    # a valid 40-pose file diagnoses (it crashed in the identifiability analysis with fewer rows than columns)
    good = _write(tmp_path, "good.csv", text)
    assert main(["diagnose", good, "--noise-mm", "0.02", "--max-steps", "1", "--out", str(tmp_path / "d.json")]) == 0
    assert json.loads((tmp_path / "d.json").read_text())["verdict"]["status"]


@pytest.mark.parametrize("argv, what", [
    (["diagnose", "D.csv", "--noise-mm", "0", "--out", "d.json"], "--noise-mm"),
    (["diagnose", "D.csv", "--noise-mm", "-1", "--out", "d.json"], "--noise-mm"),
    (["diagnose", "D.csv", "--noise-mm", "nan", "--out", "d.json"], "--noise-mm"),
    (["diagnose", "D.csv", "--noise-mm", "inf", "--out", "d.json"], "--noise-mm"),
    (["diagnose", "D.csv", "--noise-mm", "1e9", "--out", "d.json"], "--noise-mm"),
    (["diagnose", "D.csv", "--noise-mm", "0.02", "--max-steps", "-1", "--out", "d.json"], "--max-steps"),
    (["diagnose", "D.csv", "--noise-mm", "0.02", "--seed", "-5", "--out", "d.json"], "--seed"),
    (["calibrate", "D.csv", "--seed", "-1", "--out", "p.json"], "--seed"),
    (["simulate", "--poses", "3", "--seed", "-1", "--out", "s.csv"], "--seed"),
    (["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "3", "--seed", "-1", "--out", "p.csv"], "--seed"),
])
def test_bad_numeric_flags_are_usage_errors(argv, what, tmp_path, capsys, monkeypatch):
    """A σ of 0 crashed the diagnosis (ZeroDivisionError), a negative or NaN one gave a report with a negative or
    NaN floor, a negative seed a numpy traceback: each is refused by the parser, naming the flag."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "D.csv").write_text("pose,e1,q1,q2,q3,q4,q5,q6,smr,x,y,z\n")
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and what in err and "Traceback" not in err


def test_refit_on_one_held_out_configuration_is_refused(kr360, sim, tmp_path, capsys):
    """Review of issue 10: `diagnose --holdout SAME.csv --holdout-tracker refit` with every held-out pose the same
    configuration fitted the tracker frame onto that one place and reported held-out 0.0000 mm, verdict 'none'."""
    from kinematics.calibrate import refit_tracker

    one = np.tile(kr360.to_file(sim.q[:1]), (sim.n_poses, 1))
    same = read_measurements("same.csv", kr360, text=_text(kr360, sim, one))
    model = calibrate(FlexibleModel(kr360, "rigid"), sim, None).model
    with pytest.raises(NotEnoughData, match=r"same.csv: every pose has the same joint values"):
        refit_tracker(model, same)
    good = tmp_path / "good.csv"
    good.write_text(_text(kr360, sim))
    (tmp_path / "same.csv").write_text(_text(kr360, sim, one))
    code = main(["diagnose", str(good), "--holdout", str(tmp_path / "same.csv"), "--holdout-tracker", "refit",
                 "--noise-mm", "0.02", "--max-steps", "0", "--out", str(tmp_path / "d.json")])
    err = capsys.readouterr().err
    assert code == 2 and "every pose has the same joint values" in err and "Traceback" not in err


def test_held_out_poses_that_repeat_training_configurations_are_said(kr360, sim, tmp_path, capsys):
    """Review of issue 10: `diagnose A.csv --holdout A.csv` reported 'held-out' figures on the training poses
    themselves (UR10 series C, 400 poses: held-out 0.127 mm beside a cross-validated 0.229) without a word."""
    good = tmp_path / "good.csv"
    good.write_text(_text(kr360, sim))
    rep = tmp_path / "d.json"
    assert main(["diagnose", str(good), "--holdout", str(good), "--noise-mm", "0.02", "--max-steps", "0",
                 "--out", str(rep), "--html", str(tmp_path / "d.html")]) == 0
    err = capsys.readouterr().err
    assert f"warning: {good}: 40 of its 40 held-out poses repeat a training configuration" in err
    assert json.loads(rep.read_text())["data"]["holdout_poses_in_training"] == 40
    assert "40 of its 40 poses repeat a training configuration" in (tmp_path / "d.html").read_text()
    assert main(["diagnose", str(good), "--noise-mm", "0.02", "--max-steps", "0", "--out", str(rep)]) == 0
    assert "repeat a training configuration" not in capsys.readouterr().err
    assert json.loads(rep.read_text())["data"]["holdout_poses_in_training"] == 0
