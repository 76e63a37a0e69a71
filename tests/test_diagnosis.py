"""Diagnosis: noise floor from the data, the fast subset of the withheld-effect suite, the CLI and its report."""

import json
import re
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from kinematics.diagnosis import DiagnoseOptions, candidates, diagnose, noise_floor
from kinematics.model import FlexibleModel
from kinematics.poses import random_pose_set
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

REPO = Path(__file__).resolve().parents[1]
VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])


def _cell(kr360, truth_spec, seed, n_train=150, n_hold=150, **sim):
    rng = np.random.default_rng(seed)
    truth = draw_truth(kr360, effects_for(kr360, truth_spec), rng)
    q = random_pose_set(kr360, VOLUME, n_train + n_hold, np.radians(35), rng).q
    d = simulate(kr360, q, truth, rng, SimOptions(**sim)).data
    return d.subset(np.arange(n_train)), d.subset(np.arange(n_train, d.n_poses))


def test_noise_floor_from_target_distances(kr360):
    train, _ = _cell(kr360, "seed", 1, noise=0.02e-3, dropout=0.0)
    sigma, pairs = noise_floor(train)
    assert pairs == 3
    assert sigma == pytest.approx(0.02e-3, rel=0.12)


def test_candidates_cover_the_vocabulary(kr360):
    model = FlexibleModel(kr360, "rigid")
    cands = candidates(model, DiagnoseOptions())
    effects = {c.effect for c in cands}
    assert {"encoder_eccentricity", "joint_harmonic", "joint_error_map", "joint_compliance", "link_compliance",
            "payload", "thermal_expansion", "tracker_drift", "rail_straightness", "rail_local_anomaly"} <= effects
    orders = {int(c.options["orders"]) for c in cands if c.effect == "joint_harmonic" and c.location == "q2"}
    assert orders == set(range(2, 61))
    assert not any(c.effect == "axis_wobble" for c in cands)  # outside the vocabulary


def test_effect_free_data_raise_no_alarm(kr360):
    train, hold = _cell(kr360, "rigid", 2)
    rep = diagnose(kr360, train, hold, "rigid").report
    assert rep["steps"] == [] and rep["verdict"]["status"] == "none"


def test_withheld_joint_compliance_is_found_and_closes_the_gap(kr360):
    train, hold = _cell(kr360, "rigid+joint_compliance@q3", 3)
    rep = diagnose(kr360, train, hold, "rigid").report
    assert rep["steps"][0]["effect"] == "joint_compliance" and rep["steps"][0]["location"] == "q3"
    assert rep["verdict"]["status"] == "explained"
    assert rep["verdict"]["remaining_vs_floor"] < 1.3 < rep["verdict"]["baseline_vs_floor"]
    top = [w for w in rep["where"] if w["factor"] == "q3"][0]
    assert top["what"] == "gravity torque at q3" and top["p_value"] < 1e-12


@pytest.mark.slow
def test_bench_diagnosis_fast_subset(capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["bench/diagnosis.py", "--quick"])
    runpy.run_path(str(REPO / "bench" / "diagnosis.py"), run_name="__main__")
    out = capsys.readouterr().out
    m = re.search(r"right: (\d+) of (\d+).*false alarms on effect-free data: (\d+) of (\d+)", out)
    assert m, out
    right, total, fa = int(m.group(1)), int(m.group(2)), int(m.group(3))
    assert total == 5 and right == 5 and fa == 0, out


def test_cli_diagnose_report_schema(tmp_path, capsys):
    meas = tmp_path / "m.csv"
    assert main(["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "300", "--seed", "4",
                 "--out", str(tmp_path / "p.csv")]) == 0
    assert main(["simulate", "--poses", str(tmp_path / "p.csv"), "--effects", "rigid+joint_compliance@q2",
                 "--seed", "5", "--out", str(meas)]) == 0
    rep_path, html, params = tmp_path / "r.json", tmp_path / "r.html", tmp_path / "final.json"
    assert main(["diagnose", str(meas), "--model", "rigid", "--out", str(rep_path), "--html", str(html),
                 "--params-out", str(params)]) == 0
    rep = json.loads(rep_path.read_text())
    assert {"noise_floor_mm", "baseline", "where", "candidates", "steps", "verdict"} <= set(rep)
    assert {"model", "calibration_rms_mm", "holdout_rms_mm"} <= set(rep["baseline"])
    assert {"factor", "what", "strength", "p_value"} <= set(rep["where"][0])
    assert {"effect", "location", "holdout_rms_mm", "p_value"} <= set(rep["candidates"][0])
    step = rep["steps"][0]
    assert (step["effect"], step["location"]) == ("joint_compliance", "q2")
    assert step["holdout_rms_mm_after"] < step["holdout_rms_mm_before"]
    assert rep["verdict"]["status"] in ("none", "explained", "partly_explained", "unexplained")
    assert len(rep["holdout_pose_ids"]) > 0
    page = html.read_text()
    assert page.startswith("<!doctype html>") and "<svg" in page and "http" not in page.replace(
        "http://www.w3.org/2000/svg", "")
    # the final model loads in predict
    assert main(["predict", str(tmp_path / "p.csv"), "--params", str(params), "--out", str(tmp_path / "o.csv")]) == 0
    doc = json.loads(params.read_text())
    assert any(e["effect"] == "joint_compliance" for e in doc["model"]["effects"])


def test_cli_diagnose_needs_noise_when_the_data_cannot_give_it(tmp_path, capsys):
    meas = tmp_path / "m.csv"
    assert main(["simulate", "--robot", "ur10-tmac", "--poses", "40", "--effects", "rigid", "--out", str(meas)]) == 0
    text = meas.read_text().splitlines()
    # keep only the T target: one target per pose, no distances to read the noise from
    keep = [ln for ln in text if ln.startswith("#") or ln.startswith("pose") or ",T," in ln]
    meas.write_text("\n".join(keep) + "\n")
    assert main(["diagnose", str(meas), "--robot", "ur10-tmac", "--out", str(tmp_path / "r.json")]) == 2
    assert "give --noise-mm (σ per axis of a reading, mm)" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()


@pytest.mark.slow
def test_candidate_refits_on_an_executor_give_the_same_diagnosis(kr360):
    from kinematics.diagnosis import DiagnoseOptions
    from kinematics.engine import open_engine

    train, hold = _cell(kr360, "rigid+joint_compliance@q3", 3)
    here = diagnose(kr360, train, hold, "rigid", DiagnoseOptions(max_steps=2)).report
    with open_engine(workers=2) as engine:
        there = diagnose(kr360, train, hold, "rigid", DiagnoseOptions(max_steps=2, engine=engine)).report
    assert here["steps"] and [s["label"] for s in there["steps"]] == [s["label"] for s in here["steps"]]
    assert there["verdict"]["remaining_rms_mm"] == pytest.approx(here["verdict"]["remaining_rms_mm"], rel=1e-9)
    assert [c["cv_rms_mm"] for c in there["candidates"]] == pytest.approx([c["cv_rms_mm"] for c in here["candidates"]],
                                                                          rel=1e-9)


def _linearised_step(kr360, truth: str, model: str, seed: int):
    """A calibrated model, its linearisation, the pose folds and σ on a simulated cell."""
    from kinematics.calibrate import calibrate
    from kinematics.crossval import pose_folds
    from kinematics.diagnosis.fit import linearise_base

    train, _ = _cell(kr360, truth, seed)
    sigma = noise_floor(train)[0]
    assert sigma is not None
    cal = calibrate(FlexibleModel(kr360, model), train, None)
    return train, linearise_base(cal.model, train, sigma), pose_folds(train, 5, 0), sigma


def _solver_fit(base, c, train, sigma):
    from kinematics.solver import SolveOptions, solve

    ref = base.model.with_effects(c.instances)
    solve(ref, train, SolveOptions(sigma_ref=sigma, robust=False))
    return ref


def test_candidate_fit_from_the_shared_linearisation_equals_the_solvers(kr360):
    from kinematics.crossval import cv_rms
    from kinematics.diagnosis import Candidate
    from kinematics.diagnosis.fit import fit_candidate, start_linearised
    from kinematics.diagnosis.floor import rss_at
    from kinematics.residuals import residuals

    train, base, folds, sigma = _linearised_step(kr360, "rigid+joint_compliance@q3", "rigid", 3)
    c = Candidate("joint_compliance", "q3")
    m2 = base.model.with_effects(c.instances)
    shared, full = start_linearised(base, m2, train), residuals(m2, train)
    # the base's columns reused, the candidate's evaluated alone: the full Jacobian of the candidate model
    assert np.allclose(shared.J, full.J, rtol=0, atol=1e-12 * np.abs(full.J).max())
    m, _, fit, rss = fit_candidate(base, c, train, sigma, folds)
    ref = _solver_fit(base, c, train, sigma)
    assert rss == pytest.approx(rss_at(ref, train), rel=1e-3) and rss < 0.2 * base.rss
    assert fit.cv_rms == pytest.approx(cv_rms(ref, train, folds, sigma), rel=1e-3)
    k = m.registry.index("joint_compliance.q3.c")
    assert m.registry.values[k] == pytest.approx(ref.registry.values[k], rel=1e-3)


def test_candidate_far_from_linear_is_walked_to_the_solvers_fit(kr360):
    from kinematics.crossval import cv_rms
    from kinematics.diagnosis import Candidate
    from kinematics.diagnosis.fit import fit_candidate
    from kinematics.diagnosis.floor import rss_at

    # the tracker frame withheld: a rigid transform at the root of millimetres and milliradians, which a first
    # Gauss–Newton step from the base does not reach (the fit is walked on, the figures taken there)
    train, base, folds, sigma = _linearised_step(kr360, "rigid", "smr_offset+link_geometry+joint_offset", 5)
    c = Candidate("rail_geometry", "e1")
    _, _, fit, rss = fit_candidate(base, c, train, sigma, folds)
    ref = _solver_fit(base, c, train, sigma)
    assert rss == pytest.approx(rss_at(ref, train), rel=1e-3) and rss < 0.01 * base.rss
    assert fit.cv_rms == pytest.approx(cv_rms(ref, train, folds, sigma), rel=1e-3)


def test_near_dependent_parameters_are_held_for_the_search(ur10):
    """On the UR10 the T-Mac point sits millimetres from the wrist_3 axis: parameters whose column lies within
    NEAR_TOL of the span of the others (but not within the solver's exact-dependence tolerance) are held at their
    calibrated values for the search, and the calibrated model itself is left as it was."""
    from conftest import data_file

    from kinematics.calibrate import calibrate
    from kinematics.diagnosis.fit import NEAR_TOL, hold_near_dependent
    from kinematics.measurements import read_measurements
    from kinematics.residuals import residuals

    data = read_measurements(data_file("ur10-ipa/series_C.csv"), ur10)
    train = data.subset(np.arange(400))
    cal = calibrate(FlexibleModel(ur10, "rigid"), train, None)
    n_before = int(cal.model.registry.active.sum())
    model, held = hold_near_dependent(cal.model, train, 1e-5)
    assert held and int(cal.model.registry.active.sum()) == n_before  # the calibration's model untouched
    reg = model.registry
    assert np.array_equal(reg.values, cal.model.registry.values)
    assert not any(reg.active[reg.index(n)] for n in held) and int(reg.active.sum()) == n_before - len(held)
    # each held column, as a unit vector, is nearly in the span of the kept ones — but not exactly (the solver's
    # analysis keeps it)
    full = cal.model.registry
    J = residuals(cal.model, train).J
    assert J is not None
    names = [full.params[i].name for i in full.active_indices]
    kept = J[:, [names.index(reg.params[i].name) for i in reg.active_indices]]
    kept = kept / np.linalg.norm(kept, axis=0)
    for n in held:
        col = J[:, names.index(n)] / np.linalg.norm(J[:, names.index(n)])
        part = np.linalg.norm(col - kept @ np.linalg.lstsq(kept, col, rcond=None)[0])
        assert 1e-7 < part < NEAR_TOL, (n, part)


def test_a_choice_that_fails_once_fitted_is_rejected_for_the_next(kr360):
    """The step's test is made again at the fit the step would keep: a candidate that passed at its linear fit and
    fails once fitted to convergence is recorded as rejected and the next choice is fitted; none passing, none.
    A fit that puts a parameter the data determine outside what real robots have is not taken either."""
    from kinematics.diagnosis import Candidate
    from kinematics.diagnosis.select import confirm, passes

    c = Candidate("joint_offset", "q2")
    model = FlexibleModel(kr360, "joint_offset@q2")

    def cand(label, cv, n=10, rss=1.0):
        return {"label": label, "cv_rms_mm": cv, "bic": 0.0, "n_parameters": n, "effect": "joint_offset",
                "log10_p": -20.0, "rss_over_noise": rss, "_model": model, "_candidate": c}

    bar = (-5.0, 1.0e-3)  # significant, and cross-validated below 1 mm
    assert passes(cand("a", 0.5), bar) and not passes(cand("a", 1.5), bar)
    a, b = cand("a", 0.5, n=5), cand("b", 0.6, n=50)
    fitted = {"a": cand("a", 24.0, n=5), "b": cand("b", 0.55, n=50)}
    tried = [a, b]
    best, rejected, unphysical = confirm([a, b], tried, bar, lambda t: fitted[t["label"]])
    assert best is fitted["b"] and tried == [fitted["a"], fitted["b"]] and unphysical == []
    assert rejected == [{"label": "a", "cv_rms_mm_linear": 0.5, "cv_rms_mm_fitted": 24.0, "log10_p_linear": -20.0,
                         "log10_p_fitted": -20.0, "rss_over_noise_linear": 1.0, "rss_over_noise_fitted": 1.0}]
    best, rejected, _ = confirm([a], [a], bar, lambda t: cand("a", 2.0))
    assert best is None and [r["label"] for r in rejected] == ["a"]
    # a joint offset of 8° the data determine (σ 0.01°): not a robot, the next choice is taken
    wild = FlexibleModel(kr360, "joint_offset@q2")
    i = wild.registry.index("joint_offset.q2.offset")
    wild.registry.values[i], wild.registry.sigma[i] = np.radians(8.0), np.radians(0.01)
    fitted["a"] = {**cand("a", 0.5, n=5), "_model": wild}
    best, rejected, unphysical = confirm([a, b], [a, b], bar, lambda t: fitted[t["label"]])
    assert best is fitted["b"] and rejected == [] and [u["label"] for u in unphysical] == ["a"]
    assert unphysical[0]["why"] == ("the fit leaves what real robots have: joint_offset.q2.offset = 8 deg "
                                    "(plausible -5…5)")


@pytest.mark.slow
def test_tiago_diagnosis_adds_no_map_that_interpolates_its_postures(tiago):
    """TIAGo's 37 postures (four markers of one body: 6 independent numbers each): a 246-parameter torso map
    interpolates them, where the linearised cross-validation sees nothing left out of fold (0.0001 mm). Fitted to
    convergence it is tested again and rejected (REPORT.json rejected_after_fit); every step added lowers the
    cross-validated RMS; the other day does not confirm what the 37 postures chose, and the verdict says so.
    Since issue 24 the map's knots are under a prior whose σ the cross-validation chooses: it then shrinks to
    nothing and fails the step's test before any fit to convergence (no gain out of fold). Since a refusal as
    implausible no longer ends a step, the map may be reached after the refused ones: taken then only as the
    prior shrinks it (45 effective parameters of 246), and the other day confirms it (held out 3.82 -> 3.47 mm)."""
    from conftest import data_file

    from kinematics.measurements import read_measurements

    train, hold = (read_measurements(data_file(f"tiago-figaroh/{n}.csv"), tiago) for n in ("train", "validation"))
    rep = diagnose(tiago, train, hold, "rigid", DiagnoseOptions(noise_mm=0.1)).report
    # once fitted, the torso map puts the column tens of mm off (issue 21: not a robot), or fails its test again
    torso = [r for r in rep["rejected_after_fit"] + rep["rejected_implausible"]
             if r["label"].startswith("rail_local_anomaly@torso_lift_joint")]
    tried = [c for c in rep["candidates"] if c["label"].startswith("rail_local_anomaly@torso_lift_joint")]
    if torso:
        assert torso[0].get("cv_rms_mm_fitted", 0.0) > 1.0 or "mm (plausible -2…2)" in torso[0]["why"]
    else:  # shrunk by its prior: no gain out of fold, so it never passed
        assert tried and tried[0]["cv_rms_mm"] > 0.99 * rep["baseline"]["cv_rms_mm"]
    # a map that is taken is one its prior has shrunk far below its knot count, and the other day confirms it
    for s in rep["steps"]:
        if s["effect"] == "rail_local_anomaly":
            assert s["n_effective"] < 0.25 * s["n_parameters"]
            assert s["holdout_rms_mm_after"] < s["holdout_rms_mm_before"]
    for s in rep["steps"]:
        assert s["cv_rms_mm_after"] < 0.99 * s["cv_rms_mm_before"]
    worse = rep["verdict"]["remaining_rms_mm"] > rep["baseline"]["holdout_rms_mm"]
    assert ("warning" in rep["verdict"]) == worse
    if worse:
        assert rep["verdict"]["warning"].startswith("the added effects raise the held-out RMS")


def test_noise_free_data_with_a_stated_noise_find_the_withheld_effect(kr360):
    """Review: noise-free simulated data (``cockpit simulate --noise-mm 0``) diagnosed with a stated σ: the fit of
    the true effect leaves ~0 of the noise's RSS and is right, not an interpolation to be refused."""
    rng = np.random.default_rng(3)
    truth = draw_truth(kr360, effects_for(kr360, "rigid+joint_compliance@q3"), rng)
    q = random_pose_set(kr360, VOLUME, 300, np.radians(35), rng).q
    d = simulate(kr360, q, truth, rng, SimOptions(noise=0.0)).data
    train, hold = d.subset(np.arange(150)), d.subset(np.arange(150, d.n_poses))
    rep = diagnose(kr360, train, hold, "rigid", DiagnoseOptions(noise_mm=0.015, max_steps=1)).report
    assert [s["location"] for s in rep["steps"]] == ["q3"] and rep["steps"][0]["effect"].endswith("compliance")
    assert rep["verdict"]["status"] == "explained" and rep["verdict"]["remaining_rms_mm"] < 0.01


def test_the_settled_base_is_at_the_candidates_optimum(kr360):
    # the step's model comes from the robust solver; settled (walked on the candidates' objective, the MAP least
    # squares), a Gauss–Newton step from it promises nothing more: a candidate's first step moves what it adds
    from kinematics.crossval import linearise
    from kinematics.diagnosis.fit import settle
    from kinematics.residuals import residuals
    from kinematics.solver import map_objective

    train, base, folds, sigma = _linearised_step(kr360, "rigid+joint_compliance@q3", "rigid", 3)
    settled = settle(base.model, train, sigma)
    assert settled is not base.model
    before, after = (linearise(m, train, np.zeros(train.n_poses, dtype=int), sigma) for m in (base.model, settled))
    gain = [s.rss(s.step(s.A, s.g)) / s.rss(np.zeros(s.n)) for s in (before, after)]
    assert gain[1] > 1 - 1e-6 and gain[1] > gain[0]
    assert map_objective(settled, residuals(settled, train).r, sigma) <= map_objective(base.model, base.res.r, sigma)


@pytest.mark.slow
def test_threads_give_the_same_diagnosis(kr360):
    # --threads: the chain kernel's rows split over numba's threads, the score test's products on BLAS threads
    train, hold = _cell(kr360, "rigid+joint_compliance@q3", 3)
    one = diagnose(kr360, train, hold, "rigid", DiagnoseOptions(max_steps=2)).report
    two = diagnose(kr360, train, hold, "rigid", DiagnoseOptions(max_steps=2, threads=2)).report
    assert one["steps"] and [s["label"] for s in two["steps"]] == [s["label"] for s in one["steps"]]
    assert two["verdict"]["remaining_rms_mm"] == pytest.approx(one["verdict"]["remaining_rms_mm"], rel=1e-9)
    assert [c["cv_rms_mm"] for c in two["candidates"]] == pytest.approx([c["cv_rms_mm"] for c in one["candidates"]],
                                                                        rel=1e-9)


def test_a_diagnosis_without_held_out_readings_names_it(kr360):
    """Every held-out target hidden (issue 24's bench met it: a where() traceback on an empty array): refused with
    the file's name."""
    from kinematics.errors import NotEnoughData

    sim = simulate(kr360, random_pose_set(kr360, VOLUME, 12, np.radians(30), np.random.default_rng(3)).q,
                   draw_truth(kr360, effects_for(kr360, "rigid"), np.random.default_rng(4)), np.random.default_rng(5),
                   SimOptions(noise="tracker"))
    empty = sim.data.subset(np.arange(0))
    with pytest.raises(NotEnoughData, match="the diagnosis has no held-out readings"):
        diagnose(kr360, sim.data, empty, "rigid")


def test_the_leave_range_out_cv_is_what_refits_without_each_range_give(kr360):
    """The linearised leave-range-out CV (issue 21 #4: a quarter of the poses at each end of each joint's range, of
    each axis of the volume, of the collection's time and temperature) equals refitting the model without each
    such block and predicting it (kinematics.extrapolation.cv_rms)."""
    from kinematics.calibrate import calibrate
    from kinematics.diagnosis.fit import range_cv
    from kinematics.extrapolation import block_folds, cv_rms, range_cv_folds

    rng = np.random.default_rng(2)
    spec = "rigid+joint_compliance@q2"
    truth = draw_truth(kr360, effects_for(kr360, spec), rng)
    data = simulate(kr360, random_pose_set(kr360, VOLUME, 60, np.radians(30), rng).q, truth, rng,
                    SimOptions(noise="tracker")).data
    m = FlexibleModel(kr360, spec)
    calibrate(m, data, None)
    folds = range_cv_folds(data)
    assert len(folds) > len(block_folds(data.q))  # the volume's and the collection's ends as well
    refits = cv_rms(lambda d: FlexibleModel(kr360, spec), data, folds)
    assert range_cv(m, data, 15e-6) == pytest.approx(refits, rel=1e-3)
    assert range_cv(m, data, 15e-6) > 1.02 * cv_rms_kfold(m, data)  # extrapolating is harder than interpolating


def test_the_leave_range_out_folds_leave_out_the_ends_of_the_volume_time_and_temperature(kr360):
    """Beyond the joints' ranges (issue 21 #4): per axis of the measured volume, of the collection's time and of its
    temperature, the quarter of the poses at each end, each beyond every pose the fold's fit keeps; a temperature
    that follows the clock gives no second pair of folds, and a span too short to extrapolate over gives none."""
    from dataclasses import replace

    from kinematics.extrapolation import CONTEXT_SPAN, context_folds

    rng = np.random.default_rng(8)
    data = simulate(kr360, random_pose_set(kr360, VOLUME, 41, np.radians(30), rng).q,
                    draw_truth(kr360, effects_for(kr360, "rigid"), rng), rng, SimOptions(noise="tracker")).data
    t = np.linspace(0.0, 3600.0, data.n_poses)
    centre = np.stack([np.bincount(data.obs_pose, data.xyz[:, a]) / np.bincount(data.obs_pose) for a in range(3)], 1)
    both = replace(data, time_s=t, temp_c=20.0 + np.cos(t / 600.0))  # temperature not monotone in time
    folds = context_folds(both)
    assert len(folds) == 10 and all(len(f) == 10 for f in folds)  # 3 axes, time, temperature; ⌊41 / 4⌋ poses each
    columns = [centre[:, 0], centre[:, 1], centre[:, 2], t, both.temp_c]
    for i, f in enumerate(folds):
        v, rest = columns[i // 2], np.setdiff1d(np.arange(data.n_poses), f)
        assert (v[f].max() <= v[rest].min()) if i % 2 == 0 else (v[f].min() >= v[rest].max())
    drift = replace(data, time_s=t, temp_c=20.0 + t / 3600.0)  # a thermal drift that follows the clock
    assert len(context_folds(drift)) == 8
    short = replace(data, time_s=t * (0.9 * CONTEXT_SPAN["time_s"] / 3600.0), temp_c=np.full(data.n_poses, 21.0))
    assert len(context_folds(short)) == 6
    assert context_folds(drift, after=context_folds(drift)) == []  # what an earlier fold holds is not held again


def test_the_leave_range_out_cv_of_a_candidate_is_computed_once_when_asked():
    """A fitted candidate's leave-range-out CV is computed when a rule first asks for it and kept ([m] -> mm; a fold
    only it determines, inf, is None); a record without one has none."""
    from kinematics.diagnosis.fit import range_of

    calls = []
    t = {"_range": lambda: calls.append(1) or 2.5e-4}
    assert range_of(t) == pytest.approx(0.25) and range_of(t) == pytest.approx(0.25) and len(calls) == 1
    assert "_range" not in t and t["cv_range_rms_mm"] == pytest.approx(0.25)
    assert range_of({"_range": lambda: float("inf")}) is None and range_of({}) is None


@pytest.mark.parametrize(("at", "by"), [("q1", "q3"), ("q3", "q5")])
def test_the_rest_of_a_tilt_another_joint_drives_is_carried_by_the_tilting_link(kr360, at, by):
    """Issue 24: a joint's axis tilting at twice another joint's angle (outside the vocabulary) is driven by that
    angle and carried by the tilting joint's link — the link whose frame's six motions, modulated by the driving
    angle, explain the held-out rest of a rigid calibration best out of fold (the next best clearly behind)."""
    from kinematics.calibrate import calibrate
    from kinematics.diagnosis.verdict import carrier
    from kinematics.residuals import residuals

    rng = np.random.default_rng(5)
    truth = draw_truth(kr360, effects_for(kr360, f"rigid+cross_tilt@{at}(by={by};order=2)"), rng, 3.0)
    sim = simulate(kr360, random_pose_set(kr360, VOLUME, 300, np.radians(35), rng).q, truth, rng,
                   SimOptions(noise="tracker"))
    train, hold = sim.data.subset(np.arange(150)), sim.data.subset(np.arange(150, 300))
    m = FlexibleModel(kr360, "rigid")
    calibrate(m, train, None)
    c = carrier(m, hold, residuals(m, hold, jacobian=False).r.reshape(-1, 3), by)
    assert c is not None and c["joint"] == at and c["driven_by"] == by
    assert c["share"] > 1.05 * max(v for k, v in c["shares"].items() if k != at)
    assert carrier(m, hold, np.random.default_rng(0).normal(size=(hold.n_obs, 3)) * 1e-5, by) is None  # noise


def cv_rms_kfold(m, data):
    from kinematics.crossval import cv_rms, pose_folds

    return cv_rms(m, data, pose_folds(data, 5), 15e-6)


def test_a_small_gain_in_range_for_a_large_loss_out_of_range_is_not_taken(kr360):
    """A candidate that lowers the k-fold CV by less than 5 % and raises the leave-range-out CV by more than 10 %
    interpolates the training poses (the bench's repeatability case: a fine table fitting the robot's scatter):
    rejected with both figures; with a large gain, or extrapolating as well, it is taken."""
    from kinematics.diagnosis import Candidate
    from kinematics.diagnosis.select import confirm

    model = FlexibleModel(kr360, "joint_offset@q2")

    def cand(cv, rng):
        return {"label": "t", "cv_rms_mm": cv, "cv_range_rms_mm": rng, "bic": 0.0, "n_parameters": 30,
                "effect": "joint_offset", "log10_p": -20.0, "rss_over_noise": 1.0, "_model": model,
                "_candidate": Candidate("joint_offset", "q2")}

    bar = (-5.0, 1.0)
    for got, taken in (((0.1358, 0.1693), False), ((0.0734, 0.1836), True), ((0.1358, 0.1450), True),
                       ((0.1358, None), False)):
        t = cand(*got)
        best, rejected, _ = confirm([t], [t], bar, lambda x, t=t: t, current=(0.1384, 0.1401))
        assert (best is t) == taken, got
        if not taken:
            assert rejected[0]["why"].startswith("a small gain inside the training ranges (0.1384 -> 0.1358 mm, "
                                                 "k-fold) for a large loss outside them (0.1401 -> ")
