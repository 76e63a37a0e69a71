"""The cell drivers (app/cells/): the entry point group ``cockpit.cells``, and the file-exchange cell measuring
through the server's jobs against a fake tracker thread that watches the exchange folder."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.cells import cell_factory, installed, parse_cell_spec
from app.cells.file_exchange import CellConfigError, load_config
from app.server import Settings, create_app
from kinematics.errors import CockpitError
from kinematics.measurements import read_measurements
from kinematics.model import FlexibleModel
from kinematics.robot import load_robot

LOOPBACK = "http://127.0.0.1:8000"
ROBOT = load_robot("kr360-rail")
MAPPING = """# the fake tracker's exports: tab-separated, no header, decimal commas, metres, its own clock
header = false
decimal = ","
units = "m"
columns = { target = 1, x = 2, y = 3, z = 4, time = 5, temp = 6 }
"""


def test_the_entry_points_list_both_cells_and_a_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    found = installed()
    assert {n: ep.value for n, ep in found.items() if n in ("simulated", "file-exchange")} == {
        "simulated": "app.cells.simulated:make", "file-exchange": "app.cells.file_exchange:make"}
    assert cell_factory("simulated")(ROBOT, "3").description == "simulated cell with a laser tracker"
    # a plugin: any installed distribution with an entry point in the group
    dist = tmp_path / "fake_cell-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-cell\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[cockpit.cells]\nfake = fake_cell_driver:make\n")
    (tmp_path / "fake_cell_driver.py").write_text(
        "class Cell:\n    description = 'fake'\n    def __init__(self, robot, config):\n        self.robot = robot\n"
        "        self.config = config\n    def measure(self, q, pose_id, should_stop):\n        return []\n"
        "def make(robot, config):\n    return Cell(robot, config)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert {"simulated", "file-exchange", "fake"} <= set(installed())
    cell = cell_factory("fake")(ROBOT, "x=1")
    assert cell.config == "x=1" and cell.measure(np.zeros(7), "1", lambda: False) == []  # type: ignore[attr-defined]
    assert parse_cell_spec("file-exchange:C:/cells/a.toml") == ("file-exchange", "C:/cells/a.toml")
    assert parse_cell_spec("simulated") == ("simulated", None)
    with pytest.raises(CockpitError, match=r"^no cell driver 'nope' is installed \(entry point group 'cockpit.cells': "
                       r"fake, file-exchange, simulated\); is its package installed\?$"):
        cell_factory("nope")
    with pytest.raises(CockpitError, match="whole number"):
        cell_factory("simulated")(ROBOT, "-2")


def _cell_files(tmp_path: Path, **extra: object) -> Path:
    (tmp_path / "exchange").mkdir()
    (tmp_path / "tracker.toml").write_text(MAPPING)
    lines = ['exchange_dir = "exchange"', 'mapping = "tracker.toml"', "poll_s = 0.02",
             *(f"{k} = {json.dumps(v)}" for k, v in extra.items())]
    (tmp_path / "cell.toml").write_text("\n".join(lines) + "\n")
    return tmp_path / "cell.toml"


class FakeTracker(threading.Thread):
    """Watches the exchange folder: for each pose file, the nominal robot's targets in the tracker frame exported
    as the tracker software would (tabs, decimal commas, metres, its own clock); ``answer`` poses, then silence."""

    def __init__(self, folder: Path, answer: int):
        super().__init__(daemon=True)
        self.folder, self.answer = folder, answer
        self.poses: list[dict] = []
        self.written: list[np.ndarray] = []
        self.stop = threading.Event()

    def run(self) -> None:
        model = FlexibleModel(ROBOT, [])
        seen = -1
        while not self.stop.is_set():
            try:  # the cockpit may remove the last pose's file between a look and a read
                doc = json.loads((self.folder / "pose.json").read_text())
            except FileNotFoundError:
                doc = None
            if doc is None or doc["sequence"] == seen or (self.folder / "export.txt").exists():
                time.sleep(0.01)
                continue
            seen = doc["sequence"]
            self.poses.append(doc)
            if len(self.poses) > self.answer:
                continue
            time.sleep(0.1)  # the robot drives there, the tracker reads
            q = ROBOT.to_si(np.array([[doc["joints"][n] for n in ROBOT.joint_names]]))
            p = model.predict(q, frame="tracker").points[0, :-1]
            self.written.append(p)
            rows = ["\t".join([t, *(f"{v:.9f}".replace(".", ",") for v in p[k]), f"{1000 + 30 * seen},5", "21,5"])
                    for k, t in enumerate(ROBOT.target_names)]
            tmp = self.folder / ".export.tmp"
            tmp.write_text("\n".join(rows) + "\n")
            os.replace(tmp, self.folder / "export.txt")


def _wait(c: TestClient, jid: str, until: tuple[str, ...], timeout: float = 60.0) -> dict:
    t0 = time.time()
    while time.time() - t0 < timeout:
        j = c.get(f"/api/measurements/{jid}").json()
        if j["status"] in until or any(j["message"].startswith(u) for u in until):
            return j
        time.sleep(0.02)
    raise AssertionError(f"measurement {jid} never reached {until}: {j}")


def test_the_file_exchange_cell_measures_a_pose_set_with_a_fake_tracker(tmp_path: Path) -> None:
    cfg = _cell_files(tmp_path)
    tracker = FakeTracker(tmp_path / "exchange", answer=3)
    tracker.start()
    app = create_app(Settings(data_dir=tmp_path / "data", headless=True, cell=f"file-exchange:{cfg}"))
    try:
        with TestClient(app, base_url=LOOPBACK) as c:
            info = c.get("/api/cell").json()
            assert info["cell"] == "file-exchange" and not info["simulated"]
            assert info["description"] == f"file-exchange cell ({(tmp_path / 'exchange').resolve()}, mapping tracker.toml)"
            ps = c.post("/api/posesets", json={"count": 3, "seed": 2, "repeats": 0}).json()
            j = _wait(c, c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"], ("done", "failed"))
            assert j["status"] == "done", j
            assert j["result"]["poses"] == 3 and j["result"]["readings"] == 9
            text = c.get(f"/api/datasets/{j['result']['dataset']}/csv").text
    finally:
        tracker.stop.set()
    assert text.startswith(f"# measured on the file-exchange cell ({(tmp_path / 'exchange').resolve()}, mapping "
                           "tracker.toml) from pose set ")
    d = read_measurements("measured.csv", ROBOT, text=text)
    assert d.pose_ids == [doc["pose"] for doc in tracker.poses] == [p["pose"] for p in ps["poses"]]
    q_sent = ROBOT.to_si(np.array([[doc["joints"][n] for n in ROBOT.joint_names] for doc in tracker.poses]))
    np.testing.assert_allclose(d.q, q_sent, atol=1e-9)
    np.testing.assert_allclose(d.xyz, np.concatenate(tracker.written), atol=1e-9)  # 1 nm: metres and commas read
    np.testing.assert_allclose(d.time_s, [0.0, 30.0, 60.0])  # the export's clock, its first reading at zero
    np.testing.assert_allclose(d.temp_c, 21.5)
    assert tracker.poses[0]["units"] == {"e1": "mm", **{f"q{k}": "deg" for k in range(1, 7)}}
    assert sorted(p.name for p in (tmp_path / "exchange" / "read").iterdir()) == [
        "0001-export.txt", "0002-export.txt", "0003-export.txt"]
    assert not (tmp_path / "exchange" / "pose.json").exists() and not (tmp_path / "exchange" / "export.txt").exists()


def test_a_measurement_on_the_file_exchange_cell_cancels_cleanly(tmp_path: Path) -> None:
    cfg = _cell_files(tmp_path)
    tracker = FakeTracker(tmp_path / "exchange", answer=1)  # answers the first pose, then never again
    tracker.start()
    app = create_app(Settings(data_dir=tmp_path / "data", headless=True, cell=f"file-exchange:{cfg}"))
    try:
        with TestClient(app, base_url=LOOPBACK) as c:
            ps = c.post("/api/posesets", json={"count": 3, "seed": 2, "repeats": 0}).json()
            jid = c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"]
            j = _wait(c, jid, ("pose 2 of 3: measuring",))
            assert 0.3 < j["progress"] < 0.7
            t0 = time.time()
            assert c.delete(f"/api/measurements/{jid}").json() == {"id": jid, "status": "cancelling"}
            j = _wait(c, jid, ("cancelled",), timeout=5)
            # the wait looks at the flag every poll (0.02 s here; a timeout of 600 s would be the other way out)
            assert j["status"] == "cancelled" and time.time() - t0 < 3.0
            assert c.get("/api/datasets").json() == []
    finally:
        tracker.stop.set()
    assert len(tracker.poses) == 2  # the second pose was sent, never answered
    assert not (tmp_path / "exchange" / "pose.json").exists()  # nothing left to drive to
    assert [p.name for p in (tmp_path / "exchange" / "read").iterdir()] == ["0001-export.txt"]


def test_a_cell_that_never_answers_fails_the_job_by_name(tmp_path: Path) -> None:
    cfg = _cell_files(tmp_path, timeout_s=0.2)
    app = create_app(Settings(data_dir=tmp_path / "data", headless=True, cell=f"file-exchange:{cfg}"))
    with TestClient(app, base_url=LOOPBACK) as c:
        ps = c.post("/api/posesets", json={"count": 3, "seed": 2, "repeats": 0}).json()
        j = _wait(c, c.post("/api/measurements", json={"poseset": ps["id"]}).json()["id"], ("done", "failed"))
    export = (tmp_path / "exchange").resolve() / "export.txt"
    assert j["status"] == "failed"
    assert j["error"] == (f"file-exchange cell: no export {export} within 0.2 s of pose {ps['poses'][0]['pose']} "
                          f"(sequence 1): is the tracker software exporting there? ({cfg}: timeout_s)")


def test_a_bad_cell_file_is_refused_by_key_and_at_start(tmp_path: Path) -> None:
    cfg = _cell_files(tmp_path)
    cases = {
        'mapping = "tracker.toml"\n': f"{cfg}: missing 'exchange_dir'",
        'exchange_dir = "nowhere"\nmapping = "tracker.toml"\n': f"{cfg}: exchange_dir: {tmp_path / 'nowhere'} is not a "
                                                                 "folder",
        'exchange_dir = "exchange"\nmapping = "tracker.toml"\nexport_file = "../x.txt"\n':
            f"{cfg}: export_file: Value error, a file name in exchange_dir, not a path, got '../x.txt'".replace(
                "Value error, ", ""),
        'exchange_dir = "exchange"\nmapping = "tracker.toml"\ntimeout_s = 0\n':
            f"{cfg}: timeout_s: Input should be greater than 0, got 0",
        'exchange_dir = "exchange"\nmapping = "none.toml"\n': f"{tmp_path / 'none.toml'}: no such file",
    }
    for text, message in cases.items():
        cfg.write_text(text)
        with pytest.raises(CockpitError) as e:
            load_config(cfg)
        assert str(e.value) == message
    with pytest.raises(CellConfigError, match=r"^--cell file-exchange needs its TOML: --cell file-exchange:CELL.toml$"):
        create_app(Settings(data_dir=tmp_path / "data", headless=True, cell="file-exchange"))
    with pytest.raises(CockpitError, match=r"^no cell driver 'robodk' is installed"):
        create_app(Settings(data_dir=tmp_path / "data", headless=True, cell="robodk:x"))
