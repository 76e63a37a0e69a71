"""The model's own error measured on its training data (issue 21): a leave-block-out cross-validation over the
training poses, growing with the distance outside the envelope, so that a prediction's σ covers what the
parameters' covariance cannot (an effect the model lacks)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.stats

from kinematics.calibrate import calibrate
from kinematics.envelope import Envelope
from kinematics.model import FlexibleModel
from kinematics.model_error import attach, distance_out, joint_distances, model_sigma
from kinematics.params_io import load_params, save_params
from kinematics.poses import random_pose_set
from kinematics.prediction import limits, point_sigma
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])
SMALL = np.array([1.5, 1.8, 0.9, 2.5, 2.5, 1.5])


@pytest.fixture(scope="module")
def flexible_robot_rigid_model(kr360):
    """A seed-like robot (compliance, eccentricity) calibrated as rigid in a small volume; poses over the whole."""
    rng = np.random.default_rng(11)
    truth = draw_truth(kr360, effects_for(kr360, "seed"), rng)
    q_train = random_pose_set(kr360, SMALL, 80, np.radians(35), rng).q
    q_hold = random_pose_set(kr360, VOLUME, 80, np.radians(35), rng).q
    s = simulate(kr360, np.vstack([q_train, q_hold]), truth, rng, SimOptions(noise=15e-6))
    n_tr = int(np.sum(np.unique(s.data.obs_pose) < len(q_train)))
    train, hold = s.data.subset(np.arange(n_tr)), s.data.subset(np.arange(n_tr, s.data.n_poses))
    cal = calibrate(FlexibleModel(kr360, "rigid"), train, None)
    return cal.model, train, hold


def test_the_model_error_grows_outside_and_its_sigma_covers_what_the_parameters_do_not(flexible_robot_rigid_model):
    model, train, hold = flexible_robot_rigid_model
    rec = attach(model, train, 15e-6)
    assert rec is not None and rec["folds"] == 2 * model.robot.dof and rec["a_mm2"] >= 0 and rec["b_mm2_per_unit2"] > 0
    env = Envelope.from_json(model.envelope)
    d = joint_distances(env, model, hold.q)
    s_mod = model_sigma(rec, env, model, hold.q)
    assert s_mod is not None and (d > 0).any()
    # grows with each joint's distance: a pose at least as far out along every joint has at least its σ
    farther = np.all(d[:, None, :] >= d[None, :, :], axis=2)
    assert np.all((s_mod[:, None] >= s_mod[None, :] - 1e-15)[farther])
    b = np.array([rec["b_joint_mm2_per_unit2"][n] for n in model.robot.joint_names])
    assert np.all(b >= 0) and rec["b_mm2_per_unit2"] == b.max() > 0 and 0 < rec["cv_coverage_95"] <= 1
    assert np.allclose(s_mod**2 * 1e6, rec["a_mm2"] + d**2 @ b)
    assert np.allclose(distance_out(env, model, hold.q), d.max(axis=1))
    e3 = np.linalg.norm(model.predict(hold.q, hold.context(), frame="tracker").points[hold.obs_pose, hold.obs_target]
                        - hold.xyz, axis=1)
    s_par = point_sigma(model, hold.q, hold.context(), "tracker")[hold.obs_pose, hold.obs_target]
    chi = scipy.stats.chi2.ppf(0.95, 3)
    covered_par = np.mean(e3**2 / (s_par**2 + 15e-6**2) <= chi)
    s_tot = limits(model, hold.q, hold.context(), env, "tracker").sigma[hold.obs_pose, hold.obs_target]
    covered_tot = np.mean(e3**2 / (s_tot**2 + 15e-6**2) <= chi)
    # the rigid model lacks the flexibility: the parameters' σ covers few of the errors (this cell 6 %), the model
    # error most of them (62 %; bench/limits.py: 67 % on 200 poses, where the held-out poses lie up to 1 m of rail
    # beyond the envelope and the folds 0.6 m; the UR10's C -> D 95 %)
    assert covered_par < 0.3 and covered_tot > covered_par + 0.4 and covered_tot > 0.55
    assert np.allclose(s_tot, np.sqrt(s_par**2 + s_mod[hold.obs_pose] ** 2))


def test_the_model_error_round_trips_and_another_model_drops_it(flexible_robot_rigid_model, kr360, tmp_path):
    model, train, hold = flexible_robot_rigid_model
    attach(model, train, 15e-6)
    path = tmp_path / "p.json"
    save_params(model, path)
    back, doc = load_params(path, kr360)
    assert back.model_error == model.model_error == doc["model_error"]
    assert model.with_effects([]).model_error == model.model_error
    assert model.with_effects("joint_compliance@q2").model_error is None
    doc["model_error"] = {"a_mm2": -1.0, "b_mm2_per_unit2": 0.0}
    path.write_text(json.dumps(doc))
    from kinematics.errors import ParamsFileError
    with pytest.raises(ParamsFileError, match="model_error needs a_mm2 and b_mm2_per_unit2, numbers >= 0"):
        load_params(path, kr360)
    doc["model_error"] = {"a_mm2": 0.01, "b_mm2_per_unit2": 1e-4, "b_joint_mm2_per_unit2": {"q1": -1e-4}}
    path.write_text(json.dumps(doc))
    with pytest.raises(ParamsFileError, match="model_error b_joint_mm2_per_unit2 needs a number >= 0 per joint"):
        load_params(path, kr360)


def test_an_older_record_grows_with_the_largest_distance_and_a_newer_one_per_joint(flexible_robot_rigid_model):
    """A model_error written before the per-joint rates (``b_mm2_per_unit2`` alone) still gives σ, on the largest
    joint distance; with ``b_joint_mm2_per_unit2`` each joint at its own rate (a joint missing there: the largest)."""
    model, _, hold = flexible_robot_rigid_model
    env = Envelope.from_json(model.envelope)
    d = joint_distances(env, model, hold.q)
    old = {"a_mm2": 0.01, "b_mm2_per_unit2": 1e-4}
    assert np.allclose(model_sigma(old, env, model, hold.q) ** 2 * 1e6, 0.01 + 1e-4 * d.max(axis=1) ** 2)
    names = model.robot.joint_names
    new = old | {"b_joint_mm2_per_unit2": {n: (2e-4 if n == "q2" else 0.0) for n in names if n != "q3"}}
    want = 0.01 + 2e-4 * d[:, names.index("q2")] ** 2 + 1e-4 * d[:, names.index("q3")] ** 2
    assert np.allclose(model_sigma(new, env, model, hold.q) ** 2 * 1e6, want)


def test_too_few_poses_measure_no_model_error(kr360, flexible_robot_rigid_model):
    model, train, _ = flexible_robot_rigid_model
    few = train.subset(np.arange(10))
    assert attach(model.with_effects([]), few, 15e-6) is None


@pytest.mark.slow
def test_a_model_that_extrapolates_worse_than_rigid_on_its_training_data_is_said_so(ur10, tmp_path, capsys):
    """UR10 series C (every 8th pose): ``seed`` predicts each quarter of the poses at one end of a joint's range
    from the rest 1.2x worse than rigid does (on series D, another day, it is 1.63 mm against rigid's 0.80); rigid
    + joint compliance extrapolates as rigid does and is not flagged; a rigid model is not compared with itself.
    ``cockpit calibrate --keep-all`` writes the figures in REPORT.json (``against_rigid``) and says the warning;
    without it, the effects that make it so are held (``held_extrapolating``) and the model left is no longer
    worse; shoulder_lift's eccentricity (the joint exercised over 64°) is left out before the fit."""
    from conftest import data_file

    from app.cli import main
    from kinematics.measurements import read_measurements
    from kinematics.model_error import WORSE_THAN_RIGID, against_rigid

    c = read_measurements(data_file("ur10-ipa/series_C.csv"), ur10)
    sub = c.subset(np.arange(0, c.n_poses, 8))
    found = {}
    for spec in ("seed", "rigid+joint_compliance", "rigid"):
        cal = calibrate(FlexibleModel(ur10, spec), sub, None, pin=True)  # as cockpit calibrate --keep-all fits
        found[spec] = against_rigid(cal.model, sub, attach(cal.model, sub, cal.result.sigma_hat))
    assert found["rigid"] is None
    assert found["seed"]["worse"] and found["seed"]["ratio"] > 1.1 and "text" in found["seed"]
    assert found["seed"]["rigid_cv_block_rms_mm"] == pytest.approx(found["rigid+joint_compliance"]["rigid_cv_block_rms_mm"])
    assert not found["rigid+joint_compliance"]["worse"] and found["rigid+joint_compliance"]["ratio"] < WORSE_THAN_RIGID
    assert "text" not in found["rigid+joint_compliance"]
    assert found["seed"]["text"].startswith("this model extrapolates worse than rigid on its own training data: "
                                            "leave-block-out RMS ")
    lines = data_file("ur10-ipa/series_C.csv").read_text().splitlines()  # one reading per pose: every 8th pose
    path = tmp_path / "c.csv"
    path.write_text("\n".join([lines[0], *lines[1::8]]) + "\n")
    rep = tmp_path / "r.json"
    run = ["calibrate", str(path), "--robot", "ur10-tmac", "--model", "seed", "--holdout-fraction", "0",
           "--out", str(tmp_path / "p.json"), "--report", str(rep)]
    assert main([*run, "--keep-all"]) == 0
    written = json.loads(rep.read_text())
    assert written["against_rigid"]["worse"] and written["against_rigid"]["text"] in written["warnings"]
    assert "held_extrapolating" not in written and "held_unidentified" not in written
    assert f"warning: {written['against_rigid']['text']}" in capsys.readouterr().err
    assert main(run) == 0
    written, out = json.loads(rep.read_text()), capsys.readouterr()
    held = written["held_extrapolating"]
    assert held["held"] and held["final_cv_block_rms_mm"] < held["cv_block_rms_mm"] and held["text"] in written["warnings"]
    assert not written["against_rigid"]["worse"]
    assert written["against_rigid"]["cv_block_rms_mm"] == pytest.approx(held["final_cv_block_rms_mm"], rel=0.02)
    assert set(held["held"]).isdisjoint(written["model"])
    # shoulder_lift exercised over 64°: its eccentricity is left out before the fit, a calibration would carry it
    # over the whole turn
    assert [u["effect"] for u in written["held_unidentified"]] == ["encoder_eccentricity@shoulder_lift_joint"]
    assert "encoder_eccentricity@shoulder_lift_joint" not in written["model"]
    assert "the model extrapolates worse than rigid on its own training data: fitting it without" in out.out
    assert f"warning: {held['text']}" in out.err


def test_the_effects_that_extrapolate_worse_are_held_kind_first_then_one_by_one(ur10, monkeypatch):
    """:func:`kinematics.guard.hold_extrapolating` on a table of leave-block-out figures: the kind whose absence
    helps most is held, the instance of it that helps alone given back; then each instance whose absence stays
    within 1 % of the best figure seen is held too (the simplest model as good as the best); a figure that rises
    more stops it. Every fit tried is recorded once."""
    import kinematics.guard as guard
    from kinematics.calibrate import Calibration
    from kinematics.solver import Cancelled

    model = FlexibleModel(ur10, "rigid+encoder_eccentricity@shoulder_pan_joint,elbow_joint"
                                "+joint_compliance@shoulder_lift_joint,elbow_joint")
    ecc1, ecc3, jc2, jc3 = (e.label for e in model.effects if e.effect in ("encoder_eccentricity", "joint_compliance"))
    table = {(ecc1, ecc3, jc2, jc3): 0.60,  # as fitted: worse than rigid's 0.50
             (jc2, jc3): 0.52, (ecc1, ecc3): 0.58,  # without the eccentricities; without the compliances
             (ecc1, jc2, jc3): 0.49, (ecc3, jc2, jc3): 0.53,  # one eccentricity given back
             (ecc1, jc3): 0.492, (ecc1, jc2): 0.51, (ecc1,): 0.53, (jc3,): 0.55}  # then one at a time
    table = {tuple(sorted(k)): v for k, v in table.items()}

    def fake_fit(insts):
        key = tuple(sorted(i.label for i in insts if i.effect in ("encoder_eccentricity", "joint_compliance")))
        m = FlexibleModel(ur10, insts)
        m.cv = table[key]
        return Calibration(m, m, type("R", (), {"sigma_hat": 1e-5})(), {})

    monkeypatch.setattr(guard, "estimate", lambda m, train, s: {"cv_block_rms_mm": m.cv})
    kept, rec = guard.hold_extrapolating(model, None, fake_fit, 0.60, 0.50)
    assert sorted(i.label for i in kept if i.effect not in guard.RIGID_EFFECTS) == sorted([ecc1, jc3])
    assert rec["held"] == [ecc3, jc2] and rec["final_cv_block_rms_mm"] == 0.492
    assert rec["cv_block_rms_mm"] == 0.60 and rec["rigid_cv_block_rms_mm"] == 0.50
    assert [t.get("without") or t.get("with") for t in rec["tried"]] == [
        "encoder_eccentricity", "joint_compliance", ecc1, ecc3, jc2, jc3, jc3, ecc1]
    assert [t["cv_block_rms_mm"] for t in rec["tried"]] == [0.52, 0.58, 0.49, 0.53, 0.492, 0.51, 0.53, 0.55]
    assert rec["text"].startswith(f"held at their nominal values 2 effects that extrapolate worse than the model "
                                  f"without them ({ecc3}, {jc2}): leave-block-out RMS 0.6000 mm with them, 0.4920 mm")
    assert not rec["budget_reached"]
    monkeypatch.setattr(guard, "MAX_FITS", 3)  # the search stops where it is after its fits
    kept, rec = guard.hold_extrapolating(model, None, fake_fit, 0.60, 0.50)
    assert rec["budget_reached"] and rec["held"] == [ecc1, ecc3] and rec["final_cv_block_rms_mm"] == 0.52
    assert len(rec["tried"]) == 3 and "; the search stopped after 3 fits;" in rec["text"]

    def cancelled(insts):
        raise Cancelled("cancelled")

    with pytest.raises(Cancelled):  # a cancelled calibration is not a fit that failed: the search stops with it
        guard.hold_extrapolating(model, None, cancelled, 0.60, 0.50)


def test_the_growth_fit_recovers_its_coefficients_at_the_scale_of_squared_errors_in_metres():
    """Squared errors in m² (~1e-9) against distances of a rail in mm and joints in degrees: the fit must find the
    coefficients, not stop where it started (an iterative least squares on these scales did), and hold them ≥ 0."""
    from kinematics.model_error import fit_growth

    rng = np.random.default_rng(3)
    d = np.abs(rng.normal(0.0, [400.0, 10.0, 20.0], (600, 3))) * (rng.random((600, 3)) < 0.4)
    a, b = 4e-10, np.array([2e-15, 0.0, 3e-12])  # (20 µm)², 0.045 µm/mm of rail, none, 1.7 µm/deg
    a_fit, b_fit = fit_growth(d, a + d**2 @ b)
    assert a_fit == pytest.approx(a, rel=1e-6) and np.allclose(b_fit, b, rtol=1e-6, atol=1e-20)
    a_fit, b_fit = fit_growth(d, a + d**2 @ b + rng.normal(0.0, 2e-10, 600))
    assert a_fit == pytest.approx(a, rel=0.1) and b_fit[1] < 1e-13 and b_fit[2] == pytest.approx(b[2], rel=0.1)
