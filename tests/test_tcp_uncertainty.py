"""What the data cannot determine at the TCPs: named directions, bounded by the nest tolerance (a prior)."""

from dataclasses import replace

import numpy as np
import pytest

from kinematics.calibrate import calibrate
from kinematics.compensate import model_for_tcp
from kinematics.model import FlexibleModel
from kinematics.poses import random_pose_set
from kinematics.simulate import SimOptions, draw_truth, effects_for, simulate

VOLUME = np.array([0.0, 1.5, 0.3, 4.0, 3.2, 2.3])


@pytest.fixture(scope="module")
def measured(kr360):
    rng = np.random.default_rng(11)
    truth = draw_truth(kr360, effects_for(kr360, "rigid"), rng)
    ps = random_pose_set(kr360, VOLUME, 80, np.radians(40), rng)
    return simulate(kr360, ps.q, truth, rng, SimOptions(noise=15e-6)).data


def _report(robot, data):
    cal = calibrate(FlexibleModel(robot, "rigid"), data, None)
    return cal, cal.report["tcp_uncertainty"]


def test_free_nests_leave_the_flange_axis_undetermined(kr360, measured):
    cal, rep = _report(kr360, measured)
    assert not rep["bounded"] and rep["nest_tolerance_mm"] == {"S1": None, "S2": None, "S3": None}
    tcp = next(t for t in rep["tcps"] if t["tcp"] == "TCP")
    kinds = {d["kind"]: d for d in tcp["undetermined"]}
    assert set(kinds) == {"translation", "rotation"}
    tr, rot = kinds["translation"], kinds["rotation"]
    assert np.allclose(np.abs(tr["direction_tool"]), [1, 0, 0], atol=1e-3) and tr["sigma_mm"] is None
    assert np.allclose(np.abs(rot["axis_tool"]), [1, 0, 0], atol=1e-3) and rot["sigma_deg"] is None
    assert tr["what"].startswith("translation along the tool x axis: the nests S1, S2, S3 shifted together")
    assert tcp["sigma_position_mm"]["x"] is None and tcp["sigma_position_mm"]["y"] < 0.01
    # the named combination really is invisible to the tracker and really moves the TCP along tool x
    model = cal.model
    reg = model.registry
    q = measured.q[:20]
    before = model.predict(q, frame="tracker")
    v = np.zeros(len(reg))
    for p in tr["parameters"]:
        v[reg.index(p["parameter"])] = p["coefficient"] * 1e-4
    reg.values += v
    after = model.predict(q, frame="tracker")
    reg.values -= v
    assert np.abs(after.points[:, :-1] - before.points[:, :-1]).max() < 1e-7  # coefficients rounded to 1e-4
    moved = np.einsum("nji,nj->ni", before.R_tcp, after.points[:, -1] - before.points[:, -1])
    assert np.allclose(np.abs(moved), [1e-4, 0, 0], atol=1e-7)
    # the second TCP, 150 mm beside the axis: the rotation also moves it (150 mm × angle)
    tcp2 = next(t for t in rep["tcps"] if t["tcp"] == "TCP2")
    rot2 = next(d for d in tcp2["undetermined"] if d["kind"] == "rotation")
    assert np.linalg.norm(rot2["translation_mm_per_deg"]) == pytest.approx(150 * np.pi / 180, rel=1e-3)
    assert tcp2["sigma_position_mm"]["z"] is None


@pytest.mark.parametrize("tol_mm", [0.2, 0.02])
def test_the_nest_tolerance_bounds_it(kr360, measured, tol_mm):
    robot = replace(kr360, nest_sigma=(tol_mm * 1e-3,) * 3)
    cal, rep = _report(robot, measured)
    assert rep["bounded"] and rep["nest_tolerance_mm"]["S2"] == pytest.approx(tol_mm)
    assert cal.model.registry.prior_sigma[cal.model.registry.index("smr_offset.S1.x")] == pytest.approx(tol_mm * 1e-3)
    tcp = next(t for t in rep["tcps"] if t["tcp"] == "TCP")
    tr = next(d for d in tcp["undetermined"] if d["kind"] == "translation")
    # the common shift of three nests, each known to σ: σ/√3 (the data add nothing along it)
    assert tr["sigma_mm"] == pytest.approx(tol_mm / np.sqrt(3), rel=0.05)
    assert tcp["sigma_position_mm"]["x"] == pytest.approx(tr["sigma_mm"], rel=0.05)
    rot = next(d for d in tcp["undetermined"] if d["kind"] == "rotation")
    assert 0 < rot["sigma_deg"] < np.degrees(tol_mm * 1e-3 / 0.1)
    assert model_for_tcp(cal.model, "TCP2").robot.T_flange_tcp[1, 3] == pytest.approx(0.15)


def test_a_target_at_the_tool_point_determines_that_tcp(tmp_path):
    from kinematics.robot import ROBOTS_DIR, load_robot

    cell = (ROBOTS_DIR / "kr360-rail.toml").read_text().replace('urdf = "kr360_rail.urdf"',
                                                                 f'urdf = "{ROBOTS_DIR / "kr360_rail.urdf"}"')
    cell += '\n[[targets]]\nname = "S4"\nposition_mm = [450.0, 0.0, 0.0]\naxis = [1.0, 0.0, 0.0]\n' \
            '\n[[tcps]]\nname = "probe"\ntarget = "S4"\n'
    (tmp_path / "cell.toml").write_text(cell)
    robot = load_robot(tmp_path / "cell.toml")
    rng = np.random.default_rng(12)
    truth = draw_truth(robot, effects_for(robot, "rigid"), rng)
    ps = random_pose_set(robot, VOLUME, 80, np.radians(30), rng)
    data = simulate(robot, ps.q, truth, rng, SimOptions(noise=15e-6)).data
    rep = calibrate(FlexibleModel(robot, "rigid"), data, None).report["tcp_uncertainty"]
    by = {t["tcp"]: t for t in rep["tcps"]}
    # the TCP defined on the flange is still undetermined along the axis; the one at the measured target is not
    assert any(d["kind"] == "translation" for d in by["TCP"]["undetermined"])
    assert by["probe"]["undetermined"] == [] or all(d["kind"] == "rotation" for d in by["probe"]["undetermined"])
    assert all(v is not None and v < 0.01 for v in by["probe"]["sigma_position_mm"].values())


def test_held_out_triad_error_at_every_named_tcp(kr360, measured):
    from kinematics.validation import evaluate

    ev = evaluate(FlexibleModel(kr360, "tracker_frame"), measured)
    assert set(ev["named_tcps"]) == {"TCP", "TCP2"}
    assert ev["named_tcps"]["TCP"] == ev["tcp"]
    assert ev["named_tcps"]["TCP2"]["rms_mm"] != ev["tcp"]["rms_mm"]
