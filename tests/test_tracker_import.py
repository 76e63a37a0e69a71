"""Tracker exports in (kinematics/tracker_import.py, tracker_mapping.py, ``cockpit import``): variants of one
simulated collection written as a tracker would export them import back to the dataset they came from."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from kinematics.errors import DataFileError, MappingError
from kinematics.measurements import Dataset, format_measurements, read_measurements, read_poses
from kinematics.robot import load_robot
from kinematics.simulate import SimOptions, draw_truth, effects_for, random_poses, simulate
from kinematics.tracker_import import import_export, schedule
from kinematics.tracker_mapping import load_mapping, parse_mapping

ROBOT = load_robot("kr360-rail")


@dataclass
class Collection:
    ids: list[str]
    q: np.ndarray
    """The pose set the robot ran (P, dof) [rad, m]."""
    ref: Dataset
    """The measurement CSV the simulator wrote, read back."""
    csv: str
    t_obs: np.ndarray


def _collect(dropout: float, seed: int) -> Collection:
    rng = np.random.default_rng(seed)
    q = random_poses(ROBOT, 7, rng)
    ids = [str(k + 1) for k in range(len(q))]
    sim = simulate(ROBOT, q, draw_truth(ROBOT, effects_for(ROBOT, "seed"), rng), rng, SimOptions(dropout=dropout), ids)
    d = sim.data
    csv = format_measurements(ROBOT, d.pose_ids, d.q, d.obs_pose, [d.target_names[i] for i in d.obs_target], d.xyz,
                              time_s=sim.time_obs, temp_c=d.temp_c)
    return Collection(ids, q, read_measurements("sim.csv", ROBOT, text=csv), csv, sim.time_obs)


@pytest.fixture(scope="module")
def gappy() -> Collection:
    """Some readings dropped (20 %): only time or id can place the rest."""
    return _collect(0.2, 3)


@pytest.fixture(scope="module")
def full() -> Collection:
    """Every visible target read (at least two per pose)."""
    return _collect(0.0, 5)


def export(c: Collection, sep: str = ";", decimal: str = ".", per_mm: float = 1.0, header: bool = True,
           offset: float = 0.0, pose: str | None = None, junk: dict[int, str] | None = None) -> str:
    """The collection as a tracker export: target, x, y, z (in a unit ``per_mm``), time + ``offset``, temp, and
    (``pose``: a format such as ``"{:03d}"``) the pose id; ``junk``: lines inserted before data row k."""
    d = c.ref
    def num(v: float, digits: int) -> str:
        return f"{v:.{digits}f}".replace(".", decimal)
    lines = [sep.join(["Pose"] * (pose is not None) + ["Point", "X", "Y", "Z", "Time", "Temp"])] if header else []
    for k in range(d.n_obs):
        for_pose = [pose.format(int(d.pose_ids[d.obs_pose[k]]))] if pose is not None else []
        lines.extend((junk or {}).get(k, "").splitlines())
        lines.append(sep.join(for_pose + [d.target_names[d.obs_target[k]],
                              *(num(v * 1000 * per_mm, 10) for v in d.xyz[k]), num(c.t_obs[k] + offset, 3),
                              num(float(d.temp_c[d.obs_pose[k]]), 3)]))  # type: ignore[index]
    return "\n".join(lines) + "\n"


def same_dataset(a: Dataset, b: Dataset, times: bool = True) -> None:
    assert a.pose_ids == b.pose_ids
    np.testing.assert_array_equal(a.q, b.q)
    assert [a.target_names[i] for i in a.obs_target] == [b.target_names[i] for i in b.obs_target]
    np.testing.assert_array_equal(a.obs_pose, b.obs_pose)
    np.testing.assert_allclose(a.xyz, b.xyz, atol=1e-9, rtol=0)  # 1 nm
    np.testing.assert_allclose(a.temp_c, b.temp_c, atol=1e-9)  # type: ignore[arg-type]
    if times:
        np.testing.assert_allclose(a.time_s, b.time_s, atol=1e-9)  # type: ignore[arg-type]


TIME_MAPPING = """
name = "AT960"
delimiter = ";"
decimal = ","
units = "m"
match = "time"
[columns]
target = "Point"
x = "X"
y = "Y"
z = "Z"
time = "Time"
temp = "Temp"
"""


def test_comma_decimals_metres_and_time_stamps_import_to_the_csv_they_came_from(gappy: Collection) -> None:
    assert gappy.ref.n_obs < 3 * gappy.ref.n_poses  # readings are missing: order could not place them
    text = export(gappy, ";", ",", 1e-3, offset=86_400.0 * 3, junk={4: "Mean;1;2;3;4;5"})
    imp = import_export("at960.txt", ROBOT, gappy.ids, gappy.q, parse_mapping(TIME_MAPPING, "at960.toml"), text=text)
    same_dataset(imp.dataset, gappy.ref)
    same_dataset(read_measurements("again.csv", ROBOT, text=imp.text), gappy.ref)  # what cockpit calibrate reads
    assert imp.unmatched == ["at960.txt:6: target 'Mean' is not one of kr360-rail's targets (S1, S2, S3): map it "
                             "under [targets]"]
    assert imp.text.startswith("# imported by cockpit import: robot kr360-rail, export at960.txt, mapping AT960, "
                               f"match time; {gappy.ref.n_obs} readings, 1 rows unmatched\n")


def test_the_schedule_is_the_simulators_clock(gappy: Collection) -> None:
    """Every simulated reading lies in its own pose's still window, after its settle time."""
    arrive, leave = schedule(ROBOT, gappy.q)
    t = gappy.t_obs
    k = np.array([gappy.ids.index(p) for p in np.array(gappy.ref.pose_ids)[gappy.ref.obs_pose]])
    assert np.all(t >= arrive[k] + 5.0 - 1e-9) and np.all(t < leave[k])
    assert np.all(arrive[1:] > leave[:-1])


@pytest.mark.parametrize("sep, per_mm, units", [("\t", 1.0, "mm"), ("   ", 1 / 25.4, "in")])
def test_a_headerless_tab_or_space_export_by_order(full: Collection, sep: str, per_mm: float, units: str) -> None:
    ids, q, _ = read_poses("sim.csv", ROBOT, text=full.csv)  # the poses measured, in order
    mapping = parse_mapping(f'header = false\nunits = "{units}"\ndelimiter = "{"tab" if sep == chr(9) else "space"}"\n'
                            "[columns]\ntarget = 1\nx = 2\ny = 3\nz = 4\ntemp = 6\n", "plain.toml")
    imp = import_export("plain.txt", ROBOT, ids, q, mapping, text=export(full, sep, per_mm=per_mm, header=False))
    assert imp.unmatched == []
    same_dataset(imp.dataset, full.ref, times=False)
    assert imp.dataset.time_s is None


def test_pose_ids_match_whatever_the_row_order(gappy: Collection) -> None:
    text = export(gappy, ",", pose="{:03d}")
    head, *rows = text.splitlines()
    blocks: dict[str, list[str]] = {}
    for r in rows:
        blocks.setdefault(r.split(",")[0], []).append(r)
    shuffled = [head, *[r for b in reversed(blocks.values()) for r in b], "099,S1,1,2,3,4,5"]
    mapping = parse_mapping('match = "id"\n[columns]\npose = "Pose"\ntarget = "Point"\nx = "X"\ny = "Y"\nz = "Z"\n'
                            'temp = "Temp"\n', "ids.toml")
    imp = import_export("ids.csv", ROBOT, gappy.ids, gappy.q, mapping, text="\n".join(shuffled) + "\n")
    same_dataset(imp.dataset, gappy.ref, times=False)
    assert imp.unmatched == [f"ids.csv:{len(shuffled)}: pose '099' is not in the pose set (7 poses: 1, 2, 3, 4, 5, …)"]


def test_every_row_that_does_not_match_is_named_with_its_line(full: Collection) -> None:
    mapping = parse_mapping(TIME_MAPPING.replace('decimal = ","', "time_tolerance_s = 1.0")
                            + "[targets]\nSMR1 = \"S1\"\n", "at.toml")
    t = float(full.t_obs[0])
    rows = ["Point;X;Y;Z;Time;Temp",
            f"S1;2.5;0.1;0.3;{t};20",               # 2 matched (pose 1, the first reading)
            f"SMR1;2.5;0.1;0.3;{t + 1};20",         # 3 the same target again
            f"S9;2.5;0.1;0.3;{t + 2};20",           # 4
            f"S2;2,5;0.1;0.3;{t + 3};20",           # 5
            f"S3;2.5;0.1;0.3;{t + 30};20",          # 6 between the windows of poses 1 and 2
            f"S3;2.5;0.1;0.3;{t - 9};20",           # 7 before pose 1 is still
            "S3;2.5;0.1",                           # 8
            f"S3;2.5;0.1;200;{t + 8};20",           # 9 200 m
            f"S3;2.5;0.1;0.3;{t + 8};300",          # 10
            f"S3;2.5;0.1;0.3;{t + 8};20",           # 11 matched
            f"S3;2.5;0.1;0.3;{t + 2e9};20"]         # 12 a clock off by 63 years
    imp = import_export("e.txt", ROBOT, full.ids, full.q, mapping, text="\n".join(rows) + "\n")
    arrive, leave = schedule(ROBOT, full.q)
    assert [r.line for r in imp.readings] == [2, 11]
    assert imp.unmatched == [
        "e.txt:3: pose 1 target S1 again (first at line 2): the first is kept",
        "e.txt:4: target 'S9' is not one of kr360-rail's targets (S1, S2, S3): map it under [targets]",
        "e.txt:5: x '2,5' is not a number",
        f"e.txt:6: time 37.000 s on the program's clock is in no pose's window (±1 s): after pose 1 (still until "
        f"{leave[0]:.1f} s), before pose 2 (from {arrive[1]:.1f} s)",
        f"e.txt:7: time -2.000 s on the program's clock is in no pose's window (±1 s): before pose 1 (still from "
        f"{arrive[0]:.1f} s)",
        "e.txt:8: 3 fields: no column 4 (z)",
        "e.txt:9: z = 200000 mm is outside the plausible range ±100000 mm (units = 'm')",
        "e.txt:10: temp 300 °C is outside the plausible range -100 … 200 °C",
        "e.txt:12: time 2e+09 s on the program's clock is outside the plausible range ±1e+09 s (time_offset_s 0 s)",
    ]
    assert imp.warnings[-1].startswith(f"e.txt: {len(full.ids) - 1} of the pose set's {len(full.ids)} poses have no "
                                       "reading: 2, 3")


def test_an_export_with_nothing_to_match_and_a_header_without_the_column(full: Collection) -> None:
    m = parse_mapping(TIME_MAPPING, "at.toml")
    with pytest.raises(DataFileError) as e:
        import_export("e.txt", ROBOT, full.ids, full.q, m, text="Point;X;Y;Z;Time;Temp\nS9;1;2;3;4;5\n")
    assert str(e.value) == ("e.txt: no row matched a pose of the pose set (1 rows did not; the first: 2: target 'S9' "
                            "is not one of kr360-rail's targets (S1, S2, S3): map it under [targets])")
    with pytest.raises(DataFileError) as e:
        import_export("e.txt", ROBOT, full.ids, full.q, m, text="Point;X [m];Y;Z;Time;Temp\n")
    assert str(e.value) == ("e.txt:1: no column 'X' (the mapping at.toml gives it as columns.x); the header has: "
                            "'Point', 'X [m]', 'Y', 'Z', 'Time', 'Temp'")
    one = parse_mapping("[columns]\nx = 1\ny = 2\nz = 3\n", "xyz.toml")
    with pytest.raises(DataFileError, match=r"^e.txt: the mapping xyz.toml has no columns.target and kr360-rail "
                       r"carries 3 targets \(S1, S2, S3\): map the target column$"):
        import_export("e.txt", ROBOT, full.ids, full.q, one, text="1,2,3\n")


@pytest.mark.parametrize("toml, message", [
    ('units = "cm"\n[columns]\nx = 1\ny = 2\nz = 3\n', "t.toml: units: Input should be 'mm', 'm' or 'in', got 'cm'"),
    ('unit = "m"\n[columns]\nx = 1\ny = 2\nz = 3\n', "t.toml: unknown key 'unit' (known: name, delimiter, decimal, "
     "header, skip_rows, comment, units, match, time_format, time_offset_s, time_tolerance_s, settle_s, read_s, "
     "columns, targets)"),
    ("[columns]\nx = 1\ny = 2\nz = 3\nw = 4\n", "t.toml: unknown key 'columns.w' (known in [columns]: pose, target, x, "
     "y, z, time, temp)"),
    ('header = false\n[columns]\nx = "X"\ny = 2\nz = 3\n', "t.toml: header = false: give columns.x as a number "
     "(1 = the first column), not a name"),
    ("[columns]\nx = 1.5\ny = 2\nz = 3\n", "t.toml: columns.x: give a column name (text) or a column number (1 = the "
     "first), got 1.5"),
    ("[columns]\nx = 0\ny = 2\nz = 3\n", "t.toml: columns.x: a column number counts from 1 (the first column), got 0"),
    ("[columns]\nx = 1\ny = 2\n", "t.toml: columns: missing 'z'"),
    ("units = 'm'\n", "t.toml: missing 'columns'"),
    ('match = "time"\n[columns]\nx = 1\ny = 2\nz = 3\n', "t.toml: match = 'time' needs columns.time"),
    ('decimal = ","\ndelimiter = ","\n[columns]\nx = 1\ny = 2\nz = 3\n', "t.toml: decimal = ',' needs another "
     "delimiter (';', 'tab' or 'space'): a comma cannot be both"),
    ("skip_rows = -1\n[columns]\nx = 1\ny = 2\nz = 3\n", "t.toml: skip_rows: Input should be greater than or equal "
     "to 0, got -1"),
    ("[columns\n", "t.toml: not a valid TOML tracker mapping: Expected ']' at the end of a table declaration (at line "
     "1, column 9)"),
])
def test_a_bad_mapping_is_refused_naming_the_file_and_the_key(toml: str, message: str) -> None:
    with pytest.raises(MappingError) as e:
        parse_mapping(toml, "t.toml")
    assert str(e.value) == message


def test_a_mapping_file_that_cannot_be_read(tmp_path: Path) -> None:
    with pytest.raises(MappingError, match=r"nope.toml: no such file$"):
        load_mapping(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe")
    with pytest.raises(MappingError, match=r"bin.toml: not a UTF-8 text file$"):
        load_mapping(tmp_path / "bin.toml")


def test_cockpit_import_previews_then_writes(gappy: Collection, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ps = tmp_path / "ps.csv"
    ps.write_text("pose," + ",".join(ROBOT.joint_names) + "\n" + "".join(
        f"{i}," + ",".join(f"{v:.6f}" for v in row) + "\n" for i, row in zip(gappy.ids, ROBOT.to_file(gappy.q),
                                                                             strict=True)))
    (tmp_path / "at960.toml").write_text(TIME_MAPPING)
    (tmp_path / "e.txt").write_text(export(gappy, ";", ",", 1e-3, offset=1e5, junk={0: "Mean;1;2;3;4;5"}))
    args = ["import", str(tmp_path / "e.txt"), "--poses", str(ps), "--mapping", str(tmp_path / "at960.toml")]
    assert main([*args, "--preview"]) == 0
    out, err = capsys.readouterr()
    assert out.splitlines()[0].split() == ["line", "pose", "target", "x", "y", "z", "time_s", "temp_c"]
    assert out.splitlines()[1].split()[:3] == ["3", "1", gappy.ref.target_names[gappy.ref.obs_target[0]]]
    assert out.splitlines()[-1] == (f"{tmp_path / 'e.txt'}: {gappy.ref.n_poses} poses, {gappy.ref.n_obs} readings "
                                    "matched by time, 1 rows unmatched (preview: nothing written)")
    assert f"unmatched: {tmp_path / 'e.txt'}:2: target 'Mean'" in err
    assert list(tmp_path.iterdir()) and not (tmp_path / "d.csv").exists()
    assert main([*args, "--out", str(tmp_path / "d.csv")]) == 0
    same_dataset(read_measurements(tmp_path / "d.csv", ROBOT), gappy.ref)
    capsys.readouterr()
    assert main([*args[:-1], str(tmp_path / "none.toml"), "--out", str(tmp_path / "x.csv")]) == 2
    assert capsys.readouterr().err == f"cockpit import: error: {tmp_path / 'none.toml'}: no such file\n"


def test_the_rest_import_previews_then_stores(tmp_path: Path) -> None:
    """POST /api/datasets/import: a measurement of the simulated cell exported as a tracker would (time stamps on
    its own clock, metres, decimal commas) previews its rows and the unmatched one, then stores the same dataset."""
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app

    with TestClient(create_app(Settings(data_dir=tmp_path, headless=True)), base_url="http://127.0.0.1:8000") as c:
        ps = c.post("/api/posesets", json={"count": 6, "seed": 4, "repeats": 0}).json()
        job = c.post("/api/measurements", json={"poseset": ps["id"]}).json()
        for _ in range(600):
            j = c.get(f"/api/measurements/{job['id']}").json()
            if j["status"] not in ("queued", "running"):
                break
            time.sleep(0.05)
        assert j["status"] == "done", j
        measured = read_measurements("m.csv", ROBOT, text=c.get(f"/api/datasets/{j['result']['dataset']}/csv").text)
        rows = ["Point;X;Y;Z;Time;Temp", "<img src=x onerror=alert(1)>;1;2;3;4;5"] + [
            ";".join([measured.target_names[measured.obs_target[k]],
                      *(f"{v:.9f}".replace(".", ",") for v in measured.xyz[k]),
                      f"{measured.time_s[measured.obs_pose[k]] + 7e4:.3f}".replace(".", ","),  # type: ignore[index]
                      "20,5"]) for k in range(measured.n_obs)]
        files = {"file": ("at960.txt", "\n".join(rows) + "\n"), "mapping": ("at960.toml", TIME_MAPPING)}
        r = c.post("/api/datasets/import", files=files, data={"poseset": ps["id"]})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["preview"] is True and body["id"] is None and c.get("/api/datasets").json()[0]["source"] == "cell"
        assert (body["poses"], body["readings"], body["n_unmatched"]) == (measured.n_poses, measured.n_obs, 1)
        assert body["unmatched"] == ["at960.txt:2: target '<img src=x onerror=alert(1)>' is not one of kr360-rail's "
                                     "targets (S1, S2, S3): map it under [targets]"]
        first = body["rows"][0]
        assert first["line"] == 3 and first["pose"] == measured.pose_ids[0] and first["temp_c"] == 20.5
        np.testing.assert_allclose([first["x"], first["y"], first["z"]], measured.xyz[0] * 1000, atol=1e-4)
        r = c.post("/api/datasets/import", files=files, data={"poseset": ps["id"], "preview": "false"})
        assert r.status_code == 201 and r.json()["id"]
        row = c.get(f"/api/datasets/{r.json()['id']}").json()
        assert (row["source"], row["name"], row["n_readings"]) == ("import", "at960.txt", measured.n_obs)
        stored = read_measurements("s.csv", ROBOT, text=c.get(f"/api/datasets/{row['id']}/csv").text)
        assert stored.pose_ids == measured.pose_ids
        np.testing.assert_allclose(stored.xyz, measured.xyz, atol=1e-9)
        bad = c.post("/api/datasets/import", files={**files, "mapping": ("m.toml", "units = 'cm'\n")},
                     data={"poseset": ps["id"]})
        assert bad.status_code == 422 and bad.json() == {"detail": "m.toml: units: Input should be 'mm', 'm' or 'in', "
                                                                   "got 'cm'"}
        assert c.post("/api/datasets/import", files=files, data={"poseset": "nope"}).status_code == 404


def test_what_the_measurement_reader_refuses_stops_the_import(full: Collection, tmp_path: Path) -> None:
    m = parse_mapping('skip_rows = 2\n[columns]\ntarget = 1\nx = 2\ny = 3\nz = 4\n', "t.toml")
    (tmp_path / "mac.txt").write_bytes(b"title\rjob\rS1,1,2,3\r")
    with pytest.raises(DataFileError, match=r"mac.txt:1: the lines end in a carriage return \(CR\) alone"):
        import_export(tmp_path / "mac.txt", ROBOT, full.ids, full.q, m)
    with pytest.raises(DataFileError) as e:
        import_export("e.txt", ROBOT, full.ids, full.q, m, text="title\njob\n\n")
    assert str(e.value) == "e.txt: no rows to read after the 2 skipped lines"


def test_clock_time_stamps_with_a_time_format(gappy: Collection) -> None:
    """Time stamps as the tracker's wall clock (``2026-11-03 10:00:07.000``) through ``time_format``."""
    from datetime import datetime, timedelta

    start = datetime(2026, 11, 3, 10, 0, 0)
    lines = export(gappy, ";", ",", 1e-3).splitlines()
    clock = [lines[0]] + [";".join([*r.split(";")[:4], (start + timedelta(seconds=float(t))).strftime(
        "%Y-%m-%d %H:%M:%S.%f"), r.split(";")[5]]) for r, t in zip(lines[1:], gappy.t_obs, strict=True)]
    mapping = parse_mapping(TIME_MAPPING.replace('match = "time"', 'match = "time"\ntime_format = "%Y-%m-%d %H:%M:%S.%f"'),
                            "clock.toml")
    imp = import_export("clock.txt", ROBOT, gappy.ids, gappy.q, mapping, text="\n".join(clock) + "\n")
    assert imp.unmatched == []
    same_dataset(imp.dataset, gappy.ref)
    bad = import_export("clock.txt", ROBOT, gappy.ids, gappy.q, mapping, text="\n".join(clock) + "\nS1;1;2;3;10:00;4\n")
    assert bad.unmatched == [f"clock.txt:{len(clock) + 1}: time '10:00' does not fit time_format "
                             "'%Y-%m-%d %H:%M:%S.%f'"]
