"""Extrapolation (kinematics/extrapolation.py): posture groups, leave-range-out folds and CV, coverage of the
parameters by the training poses against the joint limits — data-free on the TIAGo model, then on the real
TIAGo postures (skipped without ../shared/data)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from kinematics.calibrate import calibrate
from kinematics.extrapolation import (
    choose,
    coverage,
    covered,
    cv_rms,
    geometric_prior,
    limit_poses,
    posture_groups,
    range_folds,
    restrict,
)
from kinematics.measurements import Dataset, read_measurements
from kinematics.model import FlexibleModel
from kinematics.registration import register
from tests.conftest import data_file


def _measured(robot, q, seed=0, noise=0.0):
    """Readings of the BL marker at configurations q by a rigid truth (tracker frame, geometry off by ~1 mm)."""
    truth = FlexibleModel(robot, "rigid")
    reg = truth.registry
    rng = np.random.default_rng(seed)
    scale = np.array([1e-3 if not d.rotation else 2e-3 for d in truth.decls])
    reg.values[:] = reg.values + rng.normal(0, 1, len(reg.values)) * scale
    like = limit_poses(robot, _bl_only(robot), n=len(q))
    data = replace(like, q=q, pose_ids=[f"p{i}" for i in range(len(q))])
    pts = truth.predict(q, data.context()).points[data.obs_pose, data.obs_target]
    return replace(data, xyz=pts + rng.normal(0, noise, pts.shape))


def _measurement_file(robot, q, seed, path):
    """:func:`_measured` (10 µm noise) written as the measurement file ``path``."""
    from kinematics.measurements import format_measurements

    data = _measured(robot, q, seed=seed, noise=10e-6)
    names = [data.target_names[t] for t in data.obs_target]
    path.write_text(format_measurements(robot, data.pose_ids, q, data.obs_pose, names, data.xyz))
    return path


def _bl_only(robot):
    """A one-pose dataset observing only BL (what limit_poses copies the targets from)."""
    bl = robot.target_names.index("BL")
    names = robot.target_names + ["TCP"]
    return Dataset(robot.name, robot.joint_names, ["x"], np.zeros((1, robot.dof)), names, np.array([0]),
                   np.array([bl]), np.zeros((1, 3)))


def test_range_folds_lie_outside_the_range_of_the_rest():
    q = np.random.default_rng(1).uniform(-1, 1, size=(30, 4))
    folds = range_folds(q, 3)
    assert len(folds) == 8 and all(len(f) == 3 for f in folds)
    for i, f in enumerate(folds):
        k, rest = i // 2, np.setdiff1d(np.arange(30), f)
        if i % 2 == 0:
            assert q[f, k].max() <= q[rest, k].min()
        else:
            assert q[f, k].min() >= q[rest, k].max()


def test_posture_groups(tiago):
    rng = np.random.default_rng(2)
    train = rng.uniform(tiago.lower, tiago.upper, size=(20, tiago.dof)) * 0.5
    lo, hi = train.min(axis=0), train.max(axis=0)
    inside = (lo + hi) / 2
    outside = inside.copy()
    outside[3] = hi[3] + np.radians(1.0)  # 1° beyond the training range of arm_3
    hold = np.vstack([train[4] + np.radians(0.1), inside, outside])
    g = posture_groups(tiago, train, hold)
    assert g["repeated"].tolist() == [True, False, False]
    assert g["new in range"].tolist() == [False, True, False]
    assert g["out of range"].tolist() == [False, False, True]
    assert posture_groups(tiago, train, hold, tol=np.radians(2.0))["new in range"].tolist() == [False, True, True]


def test_coverage_is_one_over_the_limits_and_flags_a_joint_that_barely_moves(tiago):
    model = FlexibleModel(tiago, "rigid")
    spread = limit_poses(tiago, _bl_only(tiago), n=400, seed=5)
    cov = coverage(model, spread, n=400, seed=6)
    ratios = {n: cov.ratio(n) for n in cov.limits if cov.limits[n] > 1e-7}
    assert len(ratios) == 33 and 0.4 < min(ratios.values()) and max(ratios.values()) < 1.6  # another draw
    strong = [r for n, r in ratios.items() if cov.limits[n] > 1e-2]  # (near-dependent ones vary more)
    assert len(strong) == 26 and 0.8 < min(strong) and max(strong) < 1.25
    narrow = replace(spread, q=spread.q.copy())
    narrow.q[:, 7] = np.radians(10) + np.radians(1.0) * np.sin(np.arange(400))  # arm_7 within ±1°
    cov_narrow = coverage(model, narrow)
    worst = [c["parameter"] for c in cov_narrow.to_json(3)]
    assert cov_narrow.ratio(worst[0]) < 0.1 and any("arm_7" in n or "BL" in n for n in worst)
    assert sorted(cov.dependent()) == sorted(cov_narrow.dependent())  # dependence is structural: no data in it


def test_restrict_fixes_the_dependent_and_the_uncovered(tiago):
    model = FlexibleModel(tiago, "rigid")
    spread = limit_poses(tiago, _bl_only(tiago), n=200, seed=7)
    cov = coverage(model, spread)
    assert "rail_geometry.torso_lift_joint.x" in cov.dependent()  # the tracker's x shift
    assert "smr_offset.TR.x" in cov.dependent()  # TR is not observed: a zero column
    fixed = restrict(model, cov, ratio=2.0)  # every geometric parameter counts as uncovered
    reg = model.registry
    assert set(fixed) >= set(cov.dependent())
    left = {reg.params[i].name.split(".")[0] for i in reg.active_indices}
    assert left == {"tracker_frame", "smr_offset"}


def test_cv_rms_of_the_true_model_is_the_noise_and_choose_prefers_it(tiago):
    q = np.random.default_rng(8).uniform(tiago.lower, tiago.upper, size=(40, tiago.dof))
    data = _measured(tiago, q, seed=9, noise=10e-6)
    folds = range_folds(data.q, 2)
    best, scores = choose({"rigid": lambda d: FlexibleModel(tiago, "rigid"),
                           "registration": lambda d: FlexibleModel(tiago, "tracker_frame+smr_offset")}, data, folds)
    assert best == "rigid"
    assert scores["rigid"] < 3 * np.sqrt(3) * 10e-6 < 1e-4 < scores["registration"]
    assert cv_rms(lambda d: covered(tiago, "rigid", d, None), data, folds[:2]) < 1e-4  # only the dependent fixed


def test_geometric_prior_sets_sigma_by_kind(tiago):
    model = geometric_prior(FlexibleModel(tiago, "rigid"), 1e-3, np.radians(0.1))
    reg = model.registry
    assert reg.prior_sigma[reg.index("link_geometry.arm_3_joint.x")] == pytest.approx(1e-3)
    assert reg.prior_sigma[reg.index("joint_offset.arm_3_joint.offset")] == pytest.approx(np.radians(0.1))
    assert not np.isfinite(reg.prior_sigma[reg.index("tracker_frame.-.x")])


def test_real_tiago_coverage_flags_the_wrist_and_four_markers_cover_it(tiago):
    train4 = read_measurements(data_file("tiago-figaroh/train.csv"), tiago)
    bl = tiago.target_names.index("BL")
    train = train4.without_readings(train4.obs_target != bl)
    ratios = {}
    for key, data in (("BL", train), ("all", train4)):
        model = FlexibleModel(tiago, "rigid")
        register(model, data)
        ratios[key] = coverage(model, data).ratio("link_geometry.arm_7_joint.rx")
    assert ratios["BL"] < 0.1 < 0.2 < ratios["all"]  # one marker: arm_7's tilt only through a corner of the range


def test_real_tiago_without_arm_7_tilt_reproduces_figaroh(tiago):
    """FIGAROH's published 1.64 / 3.07 mm (train / validation, BL) with its parameter set: ours without arm_7's tilt."""
    train, hold = (read_measurements(data_file(f"tiago-figaroh/{n}.csv"), tiago) for n in ("train", "validation"))
    bl = tiago.target_names.index("BL")
    train, hold = (d.without_readings(d.obs_target != bl) for d in (train, hold))
    model = FlexibleModel(tiago, "rigid")
    for n in ("link_geometry.arm_7_joint.rx", "link_geometry.arm_7_joint.ry"):
        model.registry.active[model.registry.index(n)] = False
    cal = calibrate(model, train, hold)
    assert cal.result.rms * 1e3 == pytest.approx(1.64, abs=0.01)
    assert cal.report["holdout"]["calibrated"]["all_targets"]["rms_mm"] == pytest.approx(3.07, abs=0.02)


def test_cli_calibrate_coverage_fixes_what_a_narrow_pose_set_does_not_cover(tiago, tmp_path, capsys):
    from app.cli import main

    q = np.random.default_rng(11).uniform(tiago.lower, tiago.upper, size=(40, tiago.dof))
    q[:, 7] = np.radians(10) + np.radians(2.0) * np.sin(np.arange(40))  # arm_7 within ±2°
    path = _measurement_file(tiago, q, 12, tmp_path / "meas.csv")
    args = ["calibrate", str(path), "--robot", "tiago-hand", "--model", "rigid", "--out", str(tmp_path / "p.json")]
    assert main([*args, "--report", str(tmp_path / "r0.json")]) == 0
    assert main([*args, "--coverage", "0.1", "--report", str(tmp_path / "r1.json")]) == 0
    out = capsys.readouterr().out
    r0, r1 = (json.loads((tmp_path / f"r{i}.json").read_text()) for i in (0, 1))
    assert "coverage" not in r0
    cov = r1["coverage"]
    assert cov["ratio"] == 0.1 and cov["uncovered"] and f"fixed for poor coverage: {cov['uncovered'][0]}" in out
    assert all(c["ratio"] < 0.1 for c in cov["lowest"] if c["parameter"] in cov["uncovered"])
    # fixed for coverage before the fit; what the fit then put outside a robot's range is held at its edge
    held = [{c["name"] for c in r["clamped"]} for r in (r0, r1)]
    assert r1["n_parameters_fitted"] + len(held[1]) == r0["n_parameters_fitted"] + len(held[0]) - len(cov["uncovered"])
    with pytest.raises(SystemExit):
        main([*args, "--coverage", "-1"])
    assert "expected 'auto' or a ratio >= 0" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_coverage_auto_on_real_tiago(tiago, tmp_path):
    from app.cli import main

    train = data_file("tiago-figaroh/train.csv")
    rep = tmp_path / "r.json"
    assert main(["calibrate", str(train), "--robot", "tiago-hand", "--model", "rigid", "--coverage", "auto",
                 "--out", str(tmp_path / "p.json"), "--report", str(rep)]) == 0
    cov = json.loads(rep.read_text())["coverage"]
    assert set(cov["cv_rms_mm"]) == {"0", "0.03", "0.1", "0.2", "0.3", "0.5", "0.7"}
    assert cov["ratio"] == float(min(cov["cv_rms_mm"], key=cov["cv_rms_mm"].get))


def test_coverage_auto_with_too_few_poses_for_its_folds_says_so(tiago):
    """14 training poses fit the rigid TIAGo (a fixed ratio works), but auto's refits without each fold (3 poses)
    have 11: the error names the cross-validation and its pose counts, not a fold's count as if it were the data's."""
    from kinematics.errors import NotEnoughData
    from kinematics.extrapolation import fix_uncovered

    q = np.random.default_rng(11).uniform(tiago.lower, tiago.upper, size=(14, tiago.dof))
    data = _measured(tiago, q, seed=12, noise=10e-6)
    fix_uncovered(FlexibleModel(tiago, "rigid"), data, 0.3)  # a fixed ratio: no cross-validation, fine
    with pytest.raises(NotEnoughData, match=r"coverage 'auto'.*11 of the 14 training poses.*--coverage R"):
        fix_uncovered(FlexibleModel(tiago, "rigid"), data, "auto")


def test_block_folds_hold_back_a_quarter_beyond_the_rest_of_each_joint():
    from kinematics.extrapolation import block_folds, fold_reach

    q = np.random.default_rng(21).uniform(-np.pi, np.pi, size=(37, 3))
    folds = block_folds(q)
    assert len(folds) == 6 and all(len(f) == 9 for f in folds)  # ⌊37 / 4⌋ at each end of each joint
    reach = fold_reach(q, folds)
    for i, f in enumerate(folds):
        k, rest = i // 2, np.setdiff1d(np.arange(37), f)
        if i % 2 == 0:
            assert q[f, k].max() <= q[rest, k].min()
            beyond = q[rest, k].min() - q[f, k]
        else:
            assert q[f, k].min() >= q[rest, k].max()
            beyond = q[f, k] - q[rest, k].max()
        assert reach[i] == pytest.approx(beyond.max())
    assert np.degrees(reach.min()) > 40  # a quarter of a uniform 360° range: tens of degrees of extrapolation
    assert np.all(fold_reach(q, range_folds(q, 3)) < reach)  # the 3-pose folds extrapolate far less
    with pytest.raises(ValueError, match="fraction"):
        block_folds(q, 0.5)


def test_candidates_apply_a_prior_or_fix_by_coverage(tiago):
    from kinematics.extrapolation import extrapolation_candidates

    cands = {c.label: c for c in extrapolation_candidates()}
    assert len(cands) == 1 + 16 + 7 and list(cands)[0] == "none"
    q = np.random.default_rng(22).uniform(tiago.lower, tiago.upper, size=(30, tiago.dof))
    q[:, 7] = np.radians(10) + np.radians(1.0) * np.sin(np.arange(30))  # arm_7 within ±1°
    data = _measured(tiago, q, seed=23)
    m = FlexibleModel(tiago, "rigid")
    assert cands["prior 1 mm, 0.1°"].apply(m, data) == []
    reg = m.registry
    assert reg.prior_sigma[reg.index("link_geometry.arm_3_joint.x")] == pytest.approx(1e-3)
    m = FlexibleModel(tiago, "rigid")
    fixed = cands["coverage 0.1"].apply(m, data)
    assert any("arm_7" in n for n in fixed) and not any(m.registry.active[m.registry.index(n)] for n in fixed)
    assert not np.isfinite(m.registry.prior_sigma).any()


@pytest.mark.slow
def test_cli_extrapolation_auto_chooses_the_argmin_and_does_no_harm_on_a_well_spread_cell(tiago, tmp_path, capsys):
    """A simulated cell measured over the whole joint limits (rigid truth, 10 µm noise): ``--extrapolation auto``
    reports the CV RMS of every candidate, chooses its argmin, and its held-out error is no worse than rigid's."""
    from app.cli import main

    q = np.random.default_rng(24).uniform(tiago.lower, tiago.upper, size=(100, tiago.dof))
    path = _measurement_file(tiago, q, 25, tmp_path / "meas.csv")
    args = ["calibrate", str(path), "--robot", "tiago-hand", "--model", "rigid", "--out", str(tmp_path / "p.json"),
            "--holdout-fraction", "0.4"]
    assert main([*args, "--report", str(tmp_path / "r0.json")]) == 0
    assert main([*args, "--extrapolation", "auto", "--report", str(tmp_path / "r1.json")]) == 0
    out = capsys.readouterr().out
    r0, r1 = (json.loads((tmp_path / f"r{i}.json").read_text()) for i in (0, 1))
    assert "extrapolation" not in r0
    ext = r1["extrapolation"]
    cv = ext["cv_rms_mm"]
    assert len(cv) == 24 and ext["chosen"] == min(cv, key=cv.get)
    assert f"extrapolation: chose {ext['chosen']} (leave-block-out CV RMS {cv[ext['chosen']]:.4f} mm" in out
    assert ext["folds"] == 16 and ext["fold_poses"] == 15  # ⌊60 training poses / 4⌋
    assert {r["joint"] for r in ext["fold_reach"]} == set(tiago.joint_names)
    assert all(r["beyond"] >= 0 for r in ext["fold_reach"])
    assert cv["none"] < 0.05  # the true model family extrapolates at the noise (10 µm per axis)
    held = [r["holdout"]["calibrated"]["all_targets"]["rms_mm"] for r in (r0, r1)]
    assert held[1] <= 1.1 * held[0]
    assert main([*args, "--extrapolation", "auto", "--coverage", "0.1"]) != 0
    assert "cannot be combined with --from or --coverage" in capsys.readouterr().err


def test_real_tiago_block_folds_extrapolate_tens_of_degrees(tiago):
    """On the 37 training postures the leave-block-out folds lie tens of degrees beyond their refit's range, each at
    least as far as the 3-pose leave-range-out fold at the same end (a superset; training postures only)."""
    from kinematics.extrapolation import block_folds, fold_reach

    q = read_measurements(data_file("tiago-figaroh/train.csv"), tiago).q
    rev = np.repeat([j.kind == "revolute" for j in tiago.joints], 2)
    block, end = (np.degrees(fold_reach(q, f)[rev]) for f in (block_folds(q), range_folds(q, 3)))
    assert len(block_folds(q)[0]) == 9
    assert np.median(block) > 20 and block.max() > 60
    assert np.all(block >= end - 1e-9) and np.median(block) > np.median(end)


def test_extrapolation_auto_scores_a_candidate_whose_fold_refit_fails_as_none_not_a_failed_calibration(kr360, tmp_path):
    """6 poses of a simulated KR360 cell: the plain rigid fit converges, but without a prior the refit of a
    leave-block-out fold (5 poses) does not. That candidate gets no CV figure (null, and why in ``failed``) and
    cannot be chosen; the others are scored and the argmin chosen — the command does not fail as if the user's
    fit had. Only when every candidate's refit fails is it an error, naming the cross-validation."""
    from app.cli import main
    from kinematics.errors import FitFailed
    from kinematics.extrapolation import Candidate, extrapolate

    poses, meas = tmp_path / "p.csv", tmp_path / "m.csv"
    assert main(["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "12", "--seed", "1",
                 "--out", str(poses)]) == 0
    assert main(["simulate", "--poses", str(poses), "--effects", "seed", "--seed", "1", "--out", str(meas)]) == 0
    data = read_measurements(meas, kr360)
    data = data.subset(np.array([i for i, p in enumerate(data.pose_ids) if p in {"1", "4", "5", "7", "3r1", "3r2"}]))
    assert data.n_poses == 6
    calibrate(FlexibleModel(kr360, "rigid"), data, None)  # the data itself fits
    cands = [Candidate("none"), Candidate("prior 10 mm, 0.3°", prior=(10e-3, float(np.radians(0.3))))]
    ext = extrapolate(FlexibleModel(kr360, "rigid"), data, cands=cands)
    assert ext["cv_rms_mm"]["none"] is None and "without converging" in ext["failed"]["none"]
    assert ext["chosen"] == "prior 10 mm, 0.3°" and ext["cv_rms_mm"][ext["chosen"]] > 0
    json.dumps(ext, allow_nan=False)  # the report stays valid JSON
    with pytest.raises(FitFailed, match=r"extrapolation 'auto'.*failed for every candidate, e\.g\. none"):
        extrapolate(FlexibleModel(kr360, "rigid"), data, cands=cands[:1])
