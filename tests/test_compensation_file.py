"""The compensation file every path writes (``app.services.compensate_targets``: ``cockpit compensate``, the REST
API and the page): an unreached target never reads as a command; targets in the wrong frame are named as such."""

import csv
import io

import numpy as np

from app.services import compensate_targets
from kinematics.compensate import tracker_placement
from kinematics.measurements import read_targets
from kinematics.model import FlexibleModel
from kinematics.poses import random_pose_set
from kinematics.simulate import draw_truth, effects_for
from kinematics.transforms import xyz_from_rot


def _target_text(T, ids=None):
    """A target file (pose, x, y, z [mm], rx, ry, rz [deg]) of TCP poses T (N, 4, 4)."""
    rows = ["pose,x,y,z,rx,ry,rz"]
    eul = np.degrees(xyz_from_rot(T[:, :3, :3]))
    for k in range(len(T)):
        p = T[k, :3, 3] * 1e3
        rows.append(",".join([ids[k] if ids else f"t{k}", *(f"{v:.6f}" for v in p), *(f"{v:.6f}" for v in eul[k])]))
    return "\n".join(rows) + "\n"


def _world_targets(robot, n, volume, seed):
    """TCP poses (world frame) the nominal robot reaches inside ``volume`` [m]."""
    ps = random_pose_set(robot, np.array(volume), n, np.radians(30), np.random.default_rng(seed))
    p = FlexibleModel(robot, []).predict(ps.q, frame="world")
    T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    T[:, :3, :3], T[:, :3, 3] = p.R_tcp, p.points[:, -1]
    return T


def _table(lines):
    return list(csv.reader(io.StringIO("\n".join(x for x in lines if not x.startswith("#")))))


def test_unreached_targets_have_empty_joint_cells(kr360):
    """Issue 22 item 2: a target not reached was written with 0.000000 in every joint (the rail clamped): a program
    importer would drive the robot there."""
    truth = draw_truth(kr360, effects_for(kr360, "seed"), np.random.default_rng(1))  # stands for a calibration
    T_world = _world_targets(kr360, 3, [0.5, 1.6, 0.5, 3.5, 2.8, 2.0], 4)
    T_world[1, :3, 3] += [0.0, 9.0, 0.0]  # 9 m further out: out of reach
    T = np.linalg.inv(tracker_placement(truth))[None] @ T_world
    tg = read_targets("targets.csv", kr360, text=_target_text(T))
    res, lines, _ = compensate_targets(truth, tg, "tracker", None, "test")
    assert list(res.reached) == [True, False, True]
    rows = _table(lines)
    head, body = rows[0], rows[1:]
    joints = [head.index(j) for j in kr360.joint_names]
    assert [body[1][c] for c in joints] == [""] * kr360.dof
    assert body[1][head.index("converged")] == "false"
    assert body[1][head.index("reason")].startswith("out of reach by ")
    q_file = kr360.to_file(res.q)
    for k in (0, 2):  # the reached rows are the commands, to the 6 decimals written
        assert np.allclose([float(body[k][c]) for c in joints], q_file[k], atol=5e-7)
        assert body[k][head.index("reason")] == ""
    assert "its joint cells are empty" in lines[0]


def test_targets_written_in_the_other_frame_are_named(kr360):
    """Issue 22 item 10: five targets written in world coordinates and read in the default tracker frame all came
    back 'out of reach' with no hint."""
    truth = draw_truth(kr360, effects_for(kr360, "seed"), np.random.default_rng(1))
    T_world = _world_targets(kr360, 5, [0.3, 2.0, 0.8, 1.5, 2.6, 1.8], 5)
    tg = read_targets("targets.csv", kr360, text=_target_text(T_world))
    res, lines, _ = compensate_targets(truth, tg, "tracker", None, "test")
    hint = ("every target is out of reach in the tracker frame and within reach in the world frame (every one "
            "reached): the targets look written in world coordinates; choose the world frame")
    assert not res.reached.any()
    assert all(r.startswith("out of reach by ") and r.endswith("; " + hint) for r in res.reason)
    assert f"# {hint}" in lines
    ok, ok_lines, _ = compensate_targets(truth, tg, "world", None, "test")
    assert ok.reached.all() and not any(x.startswith("# every target") for x in ok_lines)
    # one target reachable in the chosen frame: no hint (the frame is plausible)
    T_mixed = np.concatenate([T_world, np.linalg.inv(tracker_placement(truth))[None] @ T_world[:1]])
    tg2 = read_targets("targets.csv", kr360, text=_target_text(T_mixed))
    res2, lines2, _ = compensate_targets(truth, tg2, "tracker", None, "test")
    assert res2.reached[-1] and not any(hint in r for r in res2.reason)


def test_cockpit_compensate_says_the_targets_look_written_in_world_coordinates(kr360, tmp_path, capsys):
    from app.cli import main
    from kinematics.params_io import save_params

    truth = draw_truth(kr360, effects_for(kr360, "seed"), np.random.default_rng(1))
    params = tmp_path / "params.json"
    save_params(truth, params)
    targets = tmp_path / "targets.csv"
    targets.write_text(_target_text(_world_targets(kr360, 5, [0.3, 2.0, 0.8, 1.5, 2.6, 1.8], 5)))
    out = tmp_path / "joints.csv"
    assert main(["compensate", str(targets), "--params", str(params), "--out", str(out)]) == 1
    printed = capsys.readouterr().out
    assert "5 not reached:" in printed and printed.count("choose the world frame") == 5
    rows = _table(out.read_text().splitlines())
    assert all(r[1:1 + kr360.dof] == [""] * kr360.dof for r in rows[1:])  # no joint command in any row
    assert main(["compensate", str(targets), "--params", str(params), "--frame", "world", "--out", str(out)]) == 0
