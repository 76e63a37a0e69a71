"""Pose sets that cover the work (issue 21): ``cockpit poses --cover PROGRAM.csv``."""

from __future__ import annotations

import numpy as np

from app.cli import main
from kinematics.measurements import dataset_from_arrays, read_poses
from kinematics.model import FlexibleModel
from kinematics.transforms import rot_to_wxyz


def _share_outside(robot, program_q, cover_q):
    from kinematics.cover import outside_share
    from kinematics.envelope import envelope_of

    n = len(cover_q)
    env = envelope_of(robot, dataset_from_arrays(robot, [str(i) for i in range(n)], cover_q, np.arange(n),
                                                 np.zeros(n, dtype=int), np.zeros((n, 3))))
    return outside_share(env, robot, program_q)


def test_a_pose_set_covering_a_program_of_joint_rows(kr360, tmp_path, capsys):
    prog = tmp_path / "prog.csv"
    assert main(["poses", "--volume", "2000,1800,800,3000,2600,1600", "--count", "12", "--repeats", "0", "--seed",
                 "4", "--out", str(prog)]) == 0
    out = tmp_path / "cover.csv"
    assert main(["poses", "--cover", str(prog), "--count", "20", "--repeats", "0", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"{out}: 20 poses covering {prog}: 12 configurations, 0 % of them outside the new pose set's envelope" in said
    _, q_prog, _ = read_poses(prog, kr360)
    _, q_cov, _ = read_poses(out, kr360)
    assert _share_outside(kr360, q_prog, q_cov) == 0.0
    # a random set of the same size in a wider volume does not cover it
    rnd = tmp_path / "rnd.csv"
    assert main(["poses", "--volume", "0,1500,300,4000,3200,2300", "--count", "20", "--repeats", "0", "--seed", "5",
                 "--out", str(rnd)]) == 0
    assert _share_outside(kr360, q_prog, read_poses(rnd, kr360)[1]) > 0.3


def test_a_program_of_targets_and_the_calibration_it_leaves(kr360, tmp_path, capsys):
    prog = tmp_path / "joints.csv"
    assert main(["poses", "--volume", "2200,1900,900,2800,2500,1500", "--count", "8", "--repeats", "0", "--seed", "2",
                 "--out", str(prog)]) == 0
    _, q, _ = read_poses(prog, kr360)
    nom = FlexibleModel(kr360, []).predict(q, frame="world")
    wxyz = rot_to_wxyz(nom.R_tcp)
    rows = [f"t{k},{','.join(f'{v * 1000:.6f}' for v in nom.points[k, -1])},{','.join(f'{v:.12f}' for v in wxyz[k])}"
            for k in range(len(q))]
    targets = tmp_path / "targets.csv"
    targets.write_text("pose,x,y,z,qw,qx,qy,qz\n" + "\n".join(rows) + "\n")
    meas, params = tmp_path / "m.csv", tmp_path / "p.json"
    assert main(["simulate", "--poses", "40", "--seed", "1", "--effects", "rigid", "--out", str(meas)]) == 0
    assert main(["calibrate", str(meas), "--model", "rigid", "--out", str(params)]) == 0
    capsys.readouterr()
    out = tmp_path / "cover.csv"
    assert main(["poses", "--cover", str(targets), "--count", "16", "--repeats", "0", "--params", str(params),
                 "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "16 poses covering" in said and "8 configurations" in said
    assert "% outside the calibration's envelope (" in said and "measure these 16 poses there" in said


def test_poses_needs_a_volume_or_a_program(tmp_path, capsys):
    assert main(["poses", "--count", "5", "--out", str(tmp_path / "x.csv")]) == 2
    assert "--volume X0,Y0,Z0,X1,Y1,Z1 is required (or --cover PROGRAM.csv)" in capsys.readouterr().err
    far = tmp_path / "far.csv"
    far.write_text("pose,x,y,z,rx,ry,rz\na,90000,0,0,0,0,0\n")
    assert main(["poses", "--cover", str(far), "--count", "5", "--out", str(tmp_path / "y.csv")]) == 2
    assert "none of the program's 1 targets is within the nominal robot's reach" in capsys.readouterr().err




def test_a_program_that_cannot_be_read_is_named(tmp_path, capsys):
    assert main(["poses", "--cover", str(tmp_path / "nope.csv"), "--count", "5", "--out", str(tmp_path / "x.csv")]) == 2
    assert f"{tmp_path / 'nope.csv'}: cannot read the program (No such file or directory)" in capsys.readouterr().err
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 10)
    assert main(["poses", "--cover", str(binary), "--count", "5", "--out", str(tmp_path / "x.csv")]) == 2
    assert "not a text file (a CSV of targets or joint rows)" in capsys.readouterr().err
