"""Repeated readings under new pose ids (issue 22 #8): a file made of copies of one file calibrated without a word.
Copies (the same joint values and readings) are counted and warned about, on the command line and on upload; a
file that mostly revisits configurations is said too; a few designed revisits are not. Every split keeps a
configuration's copies on one side: the training/held-out split and the cross-validation folds."""

from __future__ import annotations

import io

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.server import Settings, create_app
from kinematics.calibrate import split_holdout
from kinematics.copies import copies_warnings
from kinematics.crossval import pose_folds
from kinematics.measurements import read_measurements
from kinematics.robot import load_robot


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("copies")
    one = d / "one.csv"
    assert main(["simulate", "--poses", "40", "--seed", "4", "--effects", "rigid", "--out", str(one)]) == 0
    lines = one.read_text().splitlines()
    head = [ln for ln in lines if ln.startswith("#")]
    rows = [ln for ln in lines if not ln.startswith("#")]
    out = [*head, rows[0]]
    for c in range(5):
        out += [f"c{c}_{r}" for r in rows[1:]]  # the same rows under new pose ids
    copies = d / "copies.csv"
    copies.write_text("\n".join(out) + "\n")
    return one, copies


def test_copies_are_counted_and_warned(files, tmp_path, capsys):
    one, copies = files
    assert main(["calibrate", str(copies), "--model", "rigid", "--out", str(tmp_path / "p.json")]) == 0
    err = capsys.readouterr().err
    assert (f"warning: {copies}: 160 of its 200 poses repeat an earlier pose's joint values and readings exactly"
            in err), err
    assert "40 distinct configurations" in err and "pose 'c1_1' is a copy of 'c0_1'" in err
    assert main(["calibrate", str(one), "--model", "rigid", "--out", str(tmp_path / "q.json")]) == 0
    assert "repeat an earlier pose" not in capsys.readouterr().err


def test_revisits_warned_only_when_most_poses_are_revisits(files):
    robot = load_robot("kr360-rail")
    data = read_measurements(files[0], robot)
    few = data.subset(np.r_[np.arange(40), [0, 0, 5, 5, 9, 9]])  # 3 configurations visited 3 times (ISO 9283)
    few.xyz = few.xyz + 1e-5 * np.random.default_rng(0).standard_normal(few.xyz.shape)  # new readings
    assert copies_warnings(few, "f.csv") == []
    most = data.subset(np.repeat(np.arange(10), 4))
    most.xyz = most.xyz + 1e-5 * np.random.default_rng(1).standard_normal(most.xyz.shape)
    (w,) = copies_warnings(most, "m.csv")
    assert w.startswith("m.csv: 30 of its 40 poses revisit another pose's configuration") and "10 distinct" in w


def test_every_split_keeps_copies_on_one_side(files):
    data = read_measurements(files[1], load_robot("kr360-rail"))
    config = [pid.split("_", 1)[1] for pid in data.pose_ids]  # c3_17 → 17: the configuration it copies
    for seed in range(3):
        _, _, held = split_holdout(data, 0.2, seed)
        held_configs = {pid.split("_", 1)[1] for pid in held}
        assert held and all((c in held_configs) == (pid in held) for pid, c in zip(data.pose_ids, config, strict=True))
    folds = pose_folds(data, 5, 0)
    for c in set(config):
        assert len({int(f) for f, cc in zip(folds, config, strict=True) if cc == c}) == 1


def test_upload_warns_of_copies(files, tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        r = c.post("/api/datasets", files={"file": ("copies.csv", io.BytesIO(files[1].read_bytes()))})
    assert r.status_code == 201
    assert any(w.startswith("copies.csv: 160 of its 200 poses repeat") for w in r.json()["warnings"]), r.json()
