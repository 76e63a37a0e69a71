"""bench/ur10_series.py's converter of the ipa-robot-accuracy files: the cockpit reads what it writes, in the
cockpit's units (a small file in the dataset's own layout; the dataset itself is not needed)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from kinematics.measurements import read_measurements
from kinematics.robot import load_robot

REPO = Path(__file__).resolve().parents[1]

HEADER = ("Timestamp;Goal x;Goal y;Goal z;Goal roll;Goal pitch;Goal yaw;shoulder_pan_joint;shoulder_lift_joint;"
          "elbow_joint;wrist_1_joint;wrist_2_joint;wrist_3_joint;measurement_temperature;measurement_x;"
          "measurement_y;measurement_z;measurement_rx;measurement_ry;measurement_rz")
ROWS = ["20200714163904;0,36;0,0;1,42;1,57;1,57;1,57;-1,5708;-1,5708;0,0;-1,5708;0,0;0,0;23,68;2361,9831;-1368,5474;"
        "119,39713;-90,4;-59,8;-90,8",
        "20200714163924;0,8;0,6;0,9;1,74;1,57;1,57;-2,14055;-2,08493;-0,837441;-0,218756;0,393594;-0,00187856;23,5;"
        "1685,2797;-1665,3456;-415,81103;-90,2;-49,6;-90,9"]


def _bench():
    spec = importlib.util.spec_from_file_location("ur10_series", REPO / "bench" / "ur10_series.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("stamps, has_time", [(("20200714163904", "20200714163924"), True),
                                               (("2,02011E+13", "2,02011E+13"), False)])
def test_convert_round_trip(tmp_path: Path, stamps: tuple[str, str], has_time: bool) -> None:
    src = tmp_path / "measurements.csv"
    rows = [stamps[i] + r[r.index(";"):] for i, r in enumerate(ROWS)]
    src.write_text("\n".join([HEADER, *rows]) + "\n", encoding="utf-8")
    dst = tmp_path / "series.csv"
    assert _bench().convert(src, dst, None) == 2
    data = read_measurements(dst, load_robot("ur10-tmac"))
    assert data.n_poses == 2
    np.testing.assert_allclose(data.q[1], [-2.14055, -2.08493, -0.837441, -0.218756, 0.393594, -0.00187856],
                               atol=1e-8)  # read back in rad (the file holds degrees)
    np.testing.assert_allclose(data.xyz[0], [2.3619831, -1.3685474, 0.11939713], atol=1e-9)  # mm → m
    assert data.temp_c is not None and np.allclose(data.temp_c, [23.68, 23.5])
    if has_time:
        assert data.time_s is not None and np.allclose(data.time_s, [0.0, 20.0])
    else:
        assert data.time_s is None


def test_max_poses_is_a_seeded_subset(tmp_path: Path) -> None:
    src = tmp_path / "measurements.csv"
    src.write_text("\n".join([HEADER, *ROWS]) + "\n", encoding="utf-8")
    mod = _bench()
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert mod.convert(src, a, 1) == 1 and mod.convert(src, b, 1) == 1
    assert a.read_text() == b.read_text()
