"""The measurement file: real data parses; every kind of malformed file gets its exact message."""

import numpy as np
import pytest
from conftest import data_file

from kinematics.errors import DataFileError
from kinematics.measurements import format_measurements, read_measurements, read_poses

HEAD = "pose,e1,q1,q2,q3,q4,q5,q6,smr,x,y,z\n"
ROW = "1,100,10,20,30,0,40,0,S1,1000,2000,3000\n"


def _read(kr360, body: str, head: str = HEAD):
    return read_measurements("cell.csv", kr360, text=head + body)


@pytest.mark.parametrize("body,head,message", [
    (ROW, "pose,e1,q1,q2,q4,q5,q6,smr,x,y,z\n",
     "cell.csv:1: missing column 'q3' (header has: pose, e1, q1, q2, q4, q5, q6, smr, x, y, z)"),
    ("1,100,10,20,30,0,40,0,S1,1000,abc,3000\n", HEAD,
     "cell.csv:2: column 'y': 'abc' is not a number (give an ASCII decimal number such as -12.5 or 1e3)"),
    ("1,100,10,20,30,0,40,0,S1,1000,nan,3000\n", HEAD, "cell.csv:2: column 'y': value 'nan' is not finite (NaN or inf)"),
    (ROW + "# a comment\n" + ROW, HEAD, "cell.csv:4: pose 1 target S1 appears twice (first at line 2)"),
    ("1,100,10,20,30,0,40,0,S7,1000,2000,3000\n", HEAD, "cell.csv:2: unknown target 'S7': kr360-rail has S1, S2, S3"),
    (ROW + "1,100,10,20.5,30,0,40,0,S2,1000,2000,3000\n", HEAD,
     "cell.csv:3: pose 1 has q2 = 20.5 here but 20 at line 2: every row of a pose must carry the same joint values"),
    ("1,100,10,20,30,0,40,0,S1,1000,2000\n", HEAD, "cell.csv:2: 11 fields, but the header has 12"),
    ("", HEAD, "cell.csv: no data rows after the header"),
    ("", "", "cell.csv: the file is empty (no header row)"),
    (",100,10,20,30,0,40,0,S1,1000,2000,3000\n", HEAD, "cell.csv:2: column 'pose' is empty"),
    (ROW, "pose,e1,q1,q2,q3,q4,q5,q6,smr,x,x,z\n", "cell.csv:1: column 'x' appears twice in the header"),
])
def test_malformed_files(kr360, body, head, message):
    with pytest.raises(DataFileError) as exc:
        _read(kr360, body, head)
    assert str(exc.value) == message


def test_missing_file_message(kr360, tmp_path):
    with pytest.raises(DataFileError, match=r"nope\.csv: no such file"):
        read_measurements(tmp_path / "nope.csv", kr360)


def test_warnings_limits_and_radians(kr360):
    ds = _read(kr360, "1,100,10,120,30,0,40,0,S1,1000,2000,3000\n")
    assert ds.warnings == ["cell.csv:2: pose 1 joint q2 = 120 deg is outside its limits -60 … 110 deg"]
    rad = "".join(f"{i},100,{0.1 * i},{0.2 + 0.05 * i},0.3,0,0.4,0,S1,1,2,3\n" for i in range(1, 6))
    ds = _read(kr360, rad)
    assert any("look like radians" in w for w in ds.warnings)


def test_comments_optional_columns_and_units(kr360):
    text = ("# tracker file\n" + "pose,e1,q1,q2,q3,q4,q5,q6,smr,x,y,z,time_s,temp_c,payload_kg,note\n"
            "7,1000,90,0,0,0,0,0,S1,1,2,3,10,21.5,180,ok\n7,1000,90,0,0,0,0,0,S2,4,5,6,20,21.5,180,ok\n")
    ds = read_measurements("f.csv", kr360, text=text)
    assert ds.pose_ids == ["7"] and ds.n_obs == 2
    assert np.allclose(ds.q[0, :2], [1.0, np.pi / 2])
    assert np.allclose(ds.xyz[1], [0.004, 0.005, 0.006])
    assert ds.time_s[0] == 15.0 and ds.temp_c[0] == 21.5 and ds.payload_kg[0] == 180


def test_write_read_round_trip(kr360):
    rng = np.random.default_rng(0)
    q = rng.uniform(kr360.lower, kr360.upper, size=(4, 7))
    obs = np.repeat(np.arange(4), 2)
    xyz = rng.normal(size=(8, 3))
    text = format_measurements(kr360, ["a", "b", "c", "d"], q, obs, ["S1", "S3"] * 4, xyz,
                               time_s=np.arange(8.0), temp_c=np.full(4, 20.0))
    ds = read_measurements("rt.csv", kr360, text=text)
    assert ds.pose_ids == ["a", "b", "c", "d"]
    assert np.allclose(ds.q, q, atol=1e-8) and np.allclose(ds.xyz, xyz, atol=1e-9)
    assert [ds.target_names[t] for t in ds.obs_target] == ["S1", "S3"] * 4
    ids, q2, _ = read_poses("rt.csv", kr360, text=text)
    assert ids == ["a", "b", "c", "d"] and np.allclose(q2, q, atol=1e-8)


@pytest.mark.parametrize("rel,robot,poses,obs", [
    ("ur10-ipa/series_C.csv", "ur10", 2773, 2773), ("ur10-ipa/series_D.csv", "ur10", 632, 632),
    ("ur10-ipa/series_C_6d.csv", "ur10", 2773, 8319), ("ur10-ipa/series_D_6d.csv", "ur10", 632, 1896),
    ("tiago-figaroh/train.csv", "tiago", 37, 148), ("tiago-figaroh/validation.csv", "tiago", 62, 248),
])
def test_every_real_file_parses(request, rel, robot, poses, obs):
    ds = read_measurements(data_file(rel), request.getfixturevalue(robot))
    assert ds.n_poses == poses and ds.n_obs == obs
    assert np.all(np.isfinite(ds.xyz)) and np.all(np.isfinite(ds.q))
    # no file in ../shared/data is in radians
    assert not any("radians" in w for w in ds.warnings)


# --- hardening (issue 11 #9, #10, #13): every bad file is a clean DataFileError naming file and line

@pytest.mark.parametrize("body,message", [
    ('1,100,10,20,30,0,40,0,"S1,1000,2000,3000\n',
     "cell.csv:2: a quoted field does not end on its line (an unbalanced quote? fields cannot span lines)"),
    ('1,100,10,20,30,0,40,0,"S1\nx",1000,2000,3000\n',
     "cell.csv:2: a quoted field does not end on its line (an unbalanced quote? fields cannot span lines)"),
    ('1,100,10,20,30,0,40,0,"S1"x,1000,2000,3000\n', "cell.csv:2: not a valid CSV row: ',' expected after '\"'"),
    ("1,100,10,20,30,0,40,0,S1,1000,2000,30\x0000\n", "cell.csv:2: the line contains a NUL character"),
])
def test_csv_syntax_errors(kr360, body, message):
    with pytest.raises(DataFileError) as exc:
        _read(kr360, body)
    assert str(exc.value) == message


@pytest.mark.parametrize("value", ["١٢٣", "１２３", "𝟏𝟐𝟑", "2662_0.47", "1_000", "0x10", "infinity", "1e", "--1",
                                   "1.2.3", "+", "", " 1 2"])
def test_only_ascii_decimal_numbers(kr360, value):
    with pytest.raises(DataFileError) as exc:
        _read(kr360, f"1,100,10,20,30,0,40,0,S1,{value},2000,3000\n")
    assert exc.value.line == 2 and exc.value.path == "cell.csv"
    assert "column 'x'" in exc.value.problem and ("not a number" in exc.value.problem
                                                    or "not finite" in exc.value.problem)


@pytest.mark.parametrize("value", ["12", "-12.5", "+3.", ".5", "1e3", "1E-3", "-0.0e+0"])
def test_accepted_number_forms(kr360, value):
    ds = _read(kr360, f"1,100,10,20,30,0,40,0,S1,{value},2000,3000\n")
    assert ds.xyz[0, 0] == float(value) / 1000.0


@pytest.mark.parametrize("column,row,message", [
    ("x", "1,100,10,20,30,0,40,0,S1,1.797e308,2000,3000",
     "cell.csv:2: column 'x': 1.797e308 mm is outside the plausible range ±100000 mm"),
    ("q2", "1,100,10,1e9,30,0,40,0,S1,1000,2000,3000",
     "cell.csv:2: column 'q2': 1e9 deg is outside the plausible range ±3600 deg"),
    ("e1", "1,-2e7,10,20,30,0,40,0,S1,1000,2000,3000",
     "cell.csv:2: column 'e1': -2e7 mm is outside the plausible range ±100000 mm"),
])
def test_plausible_range(kr360, column, row, message):
    with pytest.raises(DataFileError) as exc:
        _read(kr360, row + "\n")
    assert str(exc.value) == message


def test_optional_column_ranges(kr360):
    head = HEAD.strip() + ",temp_c\n"
    with pytest.raises(DataFileError, match=r"cell.csv:2: column 'temp_c': 5000 °C is outside the plausible range "
                                            r"-100 … 200 °C"):
        _read(kr360, ROW.strip() + ",5000\n", head)


def test_long_field_is_refused_by_line(kr360):
    body = ROW + "2,100,10,20,30,0,40,0,S1,1000,2000," + "3" * 140_000 + "\n"
    with pytest.raises(DataFileError) as exc:
        _read(kr360, body)
    assert str(exc.value) == "cell.csv:3: the line is longer than 65536 characters"


def test_32_mib_of_a(kr360, tmp_path):
    p = tmp_path / "a.csv"
    p.write_bytes(b"a" * (32 << 20))
    with pytest.raises(DataFileError) as exc:
        read_measurements(p, kr360)
    assert str(exc.value) == f"{p}:1: the line is longer than 65536 characters"


def test_bad_utf8_names_its_line(kr360, tmp_path):
    p = tmp_path / "latin1.csv"
    p.write_bytes(_rows_text(3).encode() + "4,100,10,20,30,0,40,0,S1,1000,2000,3000 # caf\xe9\n".encode("latin-1"))
    with pytest.raises(DataFileError) as exc:
        read_measurements(p, kr360)
    assert str(exc.value) == f"{p}:5: not UTF-8 text (invalid continuation byte at byte 46 of the line)"


def _rows_text(n: int, last: str | None = None) -> str:
    rows = [f"{i},100,10,20,30,0,40,0,S1,1000,2000,3000\n" for i in range(n)]
    if last is not None:
        rows[-1] = last
    return HEAD + "".join(rows)


def test_row_limit_stops_early(kr360, monkeypatch):
    import kinematics.measurements as m

    monkeypatch.setattr(m, "MAX_ROWS", 1000)
    with pytest.raises(DataFileError) as exc:
        read_measurements("big.csv", kr360, text=_rows_text(5000))
    assert str(exc.value) == ("big.csv:1002: more than 1000 data rows: the reader's limit (split the collection "
                              "into several files)")
    # exactly at the limit is fine
    assert read_measurements("ok.csv", kr360, text=_rows_text(1000)).n_obs == 1000


def test_streams_and_stops_at_first_bad_line(kr360, tmp_path, monkeypatch):
    """A file is read line by line: the first bad line ends the read, nothing after it is even decoded."""
    import kinematics.measurements as m

    p = tmp_path / "bad.csv"
    # the first bad line is 3; whatever follows (here a line too long to read) is never looked at
    lines = (HEAD + "0,100,10,20,30,0,40,0,S1,1000,2000,3000\n1,100,10,20,30,0,40,0,S1,1000,x,3000\n"
             + "z" * 200_000)
    p.write_text(lines)
    seen = []
    orig = m._decode_line

    def spy(raw, *a):
        seen.append(raw)
        return orig(raw, *a)

    monkeypatch.setattr(m, "_decode_line", spy)
    with pytest.raises(DataFileError, match=r"bad.csv:3: column 'y': 'x' is not a number"):
        read_measurements(p, kr360)
    assert len(seen) == 3


def test_metres_and_identical_poses_are_warned_about(kr360):
    met = "".join(f"{i},100,{10 * i},20,30,0,40,0,S1,{1.5 + i * 0.1},2.1,0.9\n" for i in range(1, 5))
    ds = _read(kr360, met)
    assert ds.warnings == ["cell.csv: every x, y, z is within ±100 mm of the tracker: they look like metres, but "
                           "the file must be in mm"]
    same = "".join(f"{i},0,0,0,0,0,0,0,S1,{1500 + i},2100,900\n" for i in range(1, 5))
    assert _read(kr360, same).warnings == ["cell.csv: every pose has the same joint values: the robot never moved"]


def test_lines_ended_by_cr_alone_are_named(kr360, tmp_path):
    """Review of issue 10: a file whose lines end in CR alone (Excel for Mac's 'CSV (Macintosh)') was one long line:
    "column '-90.000210' appears twice in the header", or, past 64 KiB, "the line is longer than 65536 characters".
    The server (universal newlines) read it; the file reader now says what it is."""
    for n in (3, 1000):
        p = tmp_path / f"mac{n}.csv"
        p.write_bytes(_rows_text(n).replace("\n", "\r").encode())
        with pytest.raises(DataFileError) as exc:
            read_measurements(p, kr360)
        assert str(exc.value).startswith(f"{p}:1: the lines end in a carriage return (CR) alone"), str(exc.value)
    assert read_measurements("mac.csv", kr360, text=_rows_text(3).replace("\n", "\r")).n_poses == 3


@pytest.mark.parametrize("sep, name", [(";", "semicolons"), ("\t", "tabs")])
def test_a_header_split_by_another_separator_is_named(kr360, sep, name):
    """Review of issue 10: a semicolon file (a European Excel's CSV) was 'missing columns' of the whole list."""
    with pytest.raises(DataFileError) as exc:
        _read(kr360, ROW.replace(",", sep), HEAD.replace(",", sep))
    assert f"the header is separated by {name}, not commas: save the file as comma-separated" in str(exc.value)
