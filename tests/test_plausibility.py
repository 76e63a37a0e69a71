"""Models that stay physical (issue 21): every effect's plausible range, the fitted parameters outside it named,
and the effects the training data cannot determine (their variable does not vary enough)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kinematics.measurements import dataset_from_arrays
from kinematics.model import FlexibleModel
from kinematics.plausibility import describe, implausible, unidentified
from kinematics.spec import parse_spec


def test_a_thermal_alpha_no_metal_has_is_named(kr360):
    m = FlexibleModel(kr360, "rigid+thermal_expansion@q2,q3")
    reg = m.registry
    reg.values[reg.index("thermal_expansion.q2.alpha")] = 698737e-6
    reg.values[reg.index("thermal_expansion.q3.alpha")] = 11.7e-6
    reg.sigma[reg.index("thermal_expansion.q2.alpha")] = 5e-6
    found = implausible(m)
    assert found == [{"name": "thermal_expansion.q2.alpha", "value": pytest.approx(698737.0), "unit": "ppm/K",
                      "plausible": [0.0, 40.0], "sigma": pytest.approx(5.0), "determined": True}]
    assert describe(found) == "thermal_expansion.q2.alpha = 6.987e+05 ppm/K (plausible 0…40)"
    reg.active[reg.index("thermal_expansion.q2.alpha")] = False  # a fixed parameter is not the fit's
    assert implausible(m) == []


def test_tables_are_judged_about_their_mean_and_unknown_targets_anywhere(kr360, tiago):
    m = FlexibleModel(kr360, "joint_error_map@q2(knots=5)")
    reg = m.registry
    idx = m.indices(m.effects[0])
    reg.values[idx] = np.radians([3.0, 3.05, 3.1, 3.05, 3.0])  # a 3° mean (the offset's), 0.1° of shape
    assert implausible(m) == []
    reg.values[idx[2]] = np.radians(3.5)
    assert [f["name"] for f in implausible(m)] == ["joint_error_map.q2.k02"]
    # TIAGo's markers are solved (unknown): their offsets may be anywhere
    t = FlexibleModel(tiago, "smr_offset")
    t.registry.values[:] = 0.3
    assert implausible(t) == []


def _data(robot, q, temp=None, time=None):
    n = len(q)
    return dataset_from_arrays(robot, [str(i) for i in range(n)], q, np.arange(n), np.zeros(n, dtype=int),
                               np.zeros((n, 3)), temp_c=temp, time_s=time)


def test_what_the_training_data_cannot_determine(kr360):
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.5, 0.5, size=(40, kr360.dof))
    q[:, 3] = np.radians(np.linspace(0.0, 95.0, 40))  # q3 moves 95°
    flat = _data(kr360, q, temp=20.0 + np.linspace(0, 0.44, 40), time=np.linspace(0, 300, 40))
    thermal = parse_spec(kr360, "thermal_expansion@q2")
    assert unidentified(kr360, thermal, flat) == ("the temperature spans 0.44 K in the training data; a thermal "
                                                  "expansion needs at least 1 K")
    assert unidentified(kr360, parse_spec(kr360, "tracker_drift"), flat) == (
        "the time spans 300 s in the training data; a drift needs at least 10 min")
    assert unidentified(kr360, parse_spec(kr360, "joint_harmonic@q3(orders=2)"), flat) == (
        "q3 is exercised over 95.0° in the training data, less than the 180.0° a harmonic of order 2 needs")
    assert unidentified(kr360, parse_spec(kr360, "joint_harmonic@q3(orders=4)"), flat) is None
    assert unidentified(kr360, parse_spec(kr360, "encoder_eccentricity@q3"), flat) is None
    # the exercised angles, not the extremes: 64° and one pose 32° beyond is 64° of a turn (UR10 series C's
    # shoulder_lift), too little for an error motion of order 1 (a quarter turn); 0…80° and one pose at 180° is
    # 80°, less than a period of order 2. The eccentricity's range bounds it (the calibration's guard judges it)
    q[:, 3] = np.radians(np.r_[np.linspace(-186.0, -122.0, 39), -90.0])
    short = _data(kr360, q)
    assert unidentified(kr360, parse_spec(kr360, "joint_error_motion@q3(orders=1)"), short) == (
        "q3 is exercised over 64.0° in the training data, less than the 90.0° an error motion of order 1 needs")
    assert unidentified(kr360, parse_spec(kr360, "encoder_eccentricity@q3"), short) is None
    q[:, 3] = np.radians(np.r_[np.linspace(0.0, 80.0, 39), 180.0])
    assert unidentified(kr360, parse_spec(kr360, "joint_harmonic@q3(orders=2)"), _data(kr360, q)) == (
        "q3 is exercised over 80.0° in the training data, less than the 180.0° a harmonic of order 2 needs")
    warm = _data(kr360, q, temp=20.0 + np.linspace(0, 3.5, 40), time=np.linspace(0, 3 * 3600, 40))
    assert unidentified(kr360, thermal + parse_spec(kr360, "tracker_drift"), warm) is None


def test_calibrate_warns_of_parameters_no_robot_has(tmp_path, capsys):
    from app.cli import main

    meas, truth = tmp_path / "m.csv", tmp_path / "t.json"
    assert main(["simulate", "--poses", "40", "--seed", "3", "--effects", "rigid", "--out", str(meas),
                 "--truth", str(truth)]) == 0
    out = tmp_path / "p.json"
    assert main(["calibrate", str(meas), "--model", "rigid", "--out", str(out), "--report",
                 str(tmp_path / "r.json")]) == 0
    import json
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["implausible"] == [] and "outside what real robots have" not in capsys.readouterr().err


def test_calibrate_leaves_out_what_its_data_cannot_determine(tmp_path, capsys, kr360):
    """A thermal expansion asked of a collection whose temperature moved 0.58 K (the simulator's): `cockpit calibrate`
    leaves it out before the fit, says why (REPORT.json ``held_unidentified``, a warning) and writes a model
    without it; ``--keep-all`` fits it as asked."""
    import json

    from app.cli import main
    from kinematics.params_io import load_params

    meas = tmp_path / "m.csv"
    assert main(["simulate", "--poses", "40", "--seed", "3", "--effects", "rigid", "--out", str(meas)]) == 0
    capsys.readouterr()
    run = ["calibrate", str(meas), "--model", "rigid+thermal_expansion@q2", "--out", str(tmp_path / "p.json"),
           "--report", str(tmp_path / "r.json")]
    assert main(run) == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    why = "the temperature spans 0.58 K in the training data; a thermal expansion needs at least 1 K"
    assert rep["held_unidentified"] == [{"effect": "thermal_expansion@q2", "why": why}]
    assert "thermal_expansion@q2" not in rep["model"]
    text = ("left out 1 effects the training data cannot determine (thermal_expansion@q2: " + why
            + "; REPORT.json held_unidentified); measure over the ranges they need, or `cockpit calibrate "
            "--keep-all` fits them")
    assert text in rep["warnings"] and f"warning: {text}" in capsys.readouterr().err
    model, _ = load_params(tmp_path / "p.json", kr360)
    assert not model.has("thermal_expansion")
    assert main([*run, "--keep-all"]) == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    assert "held_unidentified" not in rep and "thermal_expansion@q2" in rep["model"]


def test_a_ur10_rigid_calibration_pins_the_offset_the_data_leave_free(tmp_path, capsys, ur10):
    """Series C's T-Mac point sits millimetres from the wrist_3 axis: the data leave its offset free, and a first
    fit puts it outside what real robots have (the library without ``pin`` says so); `cockpit calibrate` refits it
    under a prior of its plausible range (the middle, σ the half-width), says so, and nothing is left outside."""
    from conftest import data_file

    from app.cli import main
    from kinematics.calibrate import calibrate
    from kinematics.measurements import read_measurements

    path = data_file("ur10-ipa/series_C.csv")
    free = calibrate(FlexibleModel(ur10, "rigid"), read_measurements(path, ur10), None).report
    assert [(f["name"], f["determined"]) for f in free["implausible"]] == [("joint_offset.wrist_3_joint.offset", False)]
    assert free["pinned"] == []
    rep = tmp_path / "r.json"
    assert main(["calibrate", str(path), "--robot", "ur10-tmac", "--model", "rigid", "--holdout-fraction", "0",
                 "--out", str(tmp_path / "p.json"), "--report", str(rep)]) == 0
    err = capsys.readouterr().err
    assert ("warning: 1 parameters the data leave free had gone outside what real robots have and are held within "
            "it by a prior, refitted (REPORT.json pinned): joint_offset.wrist_3_joint.offset") in err
    written = json.loads(rep.read_text())
    assert written["pinned"] == ["joint_offset.wrist_3_joint.offset"] and written["implausible"] == []
    assert "fitted parameters lie outside" not in err
    # what the data determine did not move: the training RMS is the free fit's
    assert written["training"]["rms_mm"] == pytest.approx(free["training"]["rms_mm"], rel=1e-3)


def test_a_failed_fit_is_not_pinned_into_passing(ur10):
    """Pinning refits only a fit that passes: one stopped at its iteration cap with its cost still falling stays a
    failure (`full` on series C; refitted from there it had converged, 604 mm off on series D)."""
    from conftest import data_file

    from kinematics.calibrate import calibrate
    from kinematics.errors import FitFailed
    from kinematics.measurements import read_measurements
    from kinematics.solver import SolveOptions

    c = read_measurements(data_file("ur10-ipa/series_C.csv"), ur10)
    sub = c.subset(np.arange(0, c.n_poses, 8))
    with pytest.raises(FitFailed, match="without converging") as failed:
        calibrate(FlexibleModel(ur10, "rigid"), sub, None, opts=SolveOptions(max_iterations=2), pin=True)
    assert failed.value.report["pinned"] == []


def _fit(rms: float):
    from types import SimpleNamespace

    return SimpleNamespace(rms=rms)


def test_what_the_data_put_where_no_robot_is_is_held_at_the_edge_unless_the_data_insist(kr360):
    """hold_physical: a determined eccentricity of 0.3° (plausible ±0.1°) is held at 0.1° and no longer fitted;
    when the refit with it held raises the training RMS by more than 5 %, the clamp is undone."""
    from kinematics.plausibility import CLAMP_RMS_RISE, hold_physical

    def model():
        m = FlexibleModel(kr360, "rigid+encoder_eccentricity@q2")
        i = m.registry.index("encoder_eccentricity.q2.sin1")
        m.registry.values[i], m.registry.sigma[i] = np.radians(0.3), np.radians(0.01)
        return m, i

    m, i = model()
    refits = []
    res, pinned, clamped = hold_physical(m, _fit(1.0), lambda: refits.append(1) or _fit(1.01), lambda r: False)
    assert pinned == [] and clamped == [{"name": "encoder_eccentricity.q2.sin1", "fitted": pytest.approx(0.3),
                                         "held": 0.1, "unit": "deg"}]
    assert np.degrees(m.registry.values[i]) == pytest.approx(0.1) and not m.registry.active[i]
    assert res.rms == 1.01 and implausible(m) == [] and len(refits) == 1
    m, i = model()
    first, refits = _fit(1.0), []
    res, _, clamped = hold_physical(m, first, lambda: refits.append(1) or _fit(1.0 * CLAMP_RMS_RISE * 1.01),
                                    lambda r: False)
    assert clamped == [] and m.registry.active[i] and np.degrees(m.registry.values[i]) == pytest.approx(0.3)
    # undone as it was, σ included: the first fit is kept, not fitted again
    assert res is first and len(refits) == 1 and np.degrees(m.registry.sigma[i]) == pytest.approx(0.01)
    m, i = model()
    assert hold_physical(m, _fit(1.0), lambda: _fit(0.5), lambda r: True)[2] == []  # a failed fit: left alone


@pytest.mark.parametrize("truth", ["seed", "full"])
def test_every_preset_on_a_simulated_cell_keeps_its_parameters_where_robots_have_them(kr360, truth):
    """The presets calibrated as `cockpit calibrate` fits them (``pin``) on simulated cells leave no parameter
    outside its plausible range (the list is the assertion's message); `full` fitted freely does (its
    eccentricities, harmonics and tables at one joint trade against each other)."""
    from kinematics.calibrate import calibrate
    from kinematics.poses import random_pose_set
    from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

    rng = np.random.default_rng(1)
    truth_values = draw_truth(kr360, effects_for(kr360, truth), rng)
    q = random_pose_set(kr360, np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3]), 120, np.radians(35), rng).q
    data = simulate(kr360, q, truth_values, rng, SimOptions(noise="tracker")).data
    found = {}
    for spec in ("rigid", "seed", "full"):
        cal = calibrate(FlexibleModel(kr360, spec), data, None, pin=True)
        found[spec] = describe(cal.report["implausible"], 10)
        assert cal.report["implausible"] == implausible(cal.model)
    assert all(v == "" for v in found.values()), found
    if truth == "seed":
        free = calibrate(FlexibleModel(kr360, "full"), data, None)
        assert len(free.report["implausible"]) >= 3 and free.report["clamped"] == []


@pytest.mark.slow
def test_the_seed_preset_on_ur10_series_c_holds_the_eccentricity_the_data_push_past_a_robots(ur10):
    """Series C fitted with `seed`: the shoulder_lift eccentricity goes past 0.1° (plausible ±0.1°), determined by
    the data (0.105° and 0.134° once the free wrist_3 parameters are pinned); held at 0.1° the training RMS moves
    by less than 1 %, and nothing is left outside."""
    from conftest import data_file

    from kinematics.calibrate import calibrate
    from kinematics.measurements import read_measurements

    c = read_measurements(data_file("ur10-ipa/series_C.csv"), ur10)
    free = calibrate(FlexibleModel(ur10, "seed"), c, None).report
    held = calibrate(FlexibleModel(ur10, "seed"), c, None, pin=True).report
    names = {"encoder_eccentricity.shoulder_lift_joint.sin1", "encoder_eccentricity.shoulder_lift_joint.cos1"}
    assert "encoder_eccentricity.shoulder_lift_joint.cos1" in {f["name"] for f in free["implausible"] if f["determined"]}
    assert {c["name"]: c["held"] for c in held["clamped"]} == dict.fromkeys(names, 0.1)
    assert held["implausible"] == [] and any("REPORT.json clamped" in w for w in held["warnings"])
    assert held["training"]["rms_mm"] == pytest.approx(free["training"]["rms_mm"], rel=0.01)
