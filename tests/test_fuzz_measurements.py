"""A bounded property-based fuzz of the file readers (issue 11): a valid measurement file, mutated (characters
inserted, deleted, replaced; lines duplicated, swapped, cut), is either refused with a clean ``DataFileError``
naming the file and a line that exists, or parsed into a data set that round-trips through the writer.

Deterministic (``derandomize``) and bounded: a few hundred examples, about a second or two."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kinematics.errors import DataFileError
from kinematics.measurements import Dataset, format_measurements, read_measurements, read_poses, read_targets

PIECES = [",", '"', "\n", "\r", "#", " ", ".", "-", "+", "e", "E", "0", "7", "_", "١٢٣", "１２３", "𝟏", "\x00",
          "\ufeff", "nan", "inf", "1e400", "1.797e308", "S1", "S2", "S9", "TCP", "\t", "é", "pose", "x", "q1",
          "1" * 20, "a" * 70_000]
"""Pieces a mutation inserts: CSV syntax, number look-alikes, names of the file's columns and targets, a long run."""

OPS = st.one_of(
    st.tuples(st.just("insert"), st.integers(0, 1 << 20), st.sampled_from(PIECES)),
    st.tuples(st.just("replace"), st.integers(0, 1 << 20), st.sampled_from(PIECES)),
    st.tuples(st.just("delete"), st.integers(0, 1 << 20), st.integers(1, 30)),
    st.tuples(st.just("dupline"), st.integers(0, 1 << 10), st.integers(0, 1 << 10)),
    st.tuples(st.just("swaplines"), st.integers(0, 1 << 10), st.integers(0, 1 << 10)),
    st.tuples(st.just("cut"), st.integers(0, 1 << 20), st.just(0)),
)


def _mutate(text: str, ops: list[tuple]) -> str:
    for op, a, b in ops:
        n = max(len(text), 1)
        if op == "insert":
            k = a % (n + 1)
            text = text[:k] + b + text[k:]
        elif op == "replace":
            k = a % n
            text = text[:k] + b + text[k + len(b):]
        elif op == "delete":
            k = a % n
            text = text[:k] + text[k + b:]
        elif op == "cut":
            text = text[: a % (n + 1)]
        else:
            lines = text.split("\n")
            i, j = a % len(lines), b % len(lines)
            if op == "dupline":
                lines.insert(j, lines[i])
            else:
                lines[i], lines[j] = lines[j], lines[i]
            text = "\n".join(lines)
    return text


@pytest.fixture(scope="module")
def base(kr360) -> str:
    rng = np.random.default_rng(11)
    q = rng.uniform(kr360.lower, kr360.upper, size=(4, kr360.dof))
    obs = np.repeat(np.arange(4), 3)
    xyz = rng.uniform(-3.0, 3.0, size=(12, 3))
    return format_measurements(kr360, ["p1", "p2", "p3", "p4"], q, obs, ["S1", "S2", "S3"] * 4, xyz,
                               comments=["a fuzzed file"])


def _n_lines(text: str) -> int:
    return len(text.replace("\r\n", "\n").replace("\r", "\n").split("\n"))


def _check_error(exc: DataFileError, name: str, text: str) -> None:
    assert exc.path == name and str(exc).startswith(name)
    assert exc.line is None or 1 <= exc.line <= _n_lines(text), (exc.line, _n_lines(text))
    assert exc.problem and "Traceback" not in exc.problem


def _round_trip(kr360, ds: Dataset) -> None:
    names = [ds.target_names[t] for t in ds.obs_target]
    again = read_measurements("rt.csv", kr360, text=format_measurements(kr360, ds.pose_ids, ds.q, ds.obs_pose,
                                                                        names, ds.xyz))
    assert again.pose_ids == ds.pose_ids and np.array_equal(again.obs_pose, ds.obs_pose)
    assert np.array_equal(again.obs_target, ds.obs_target)
    assert np.allclose(again.q, ds.q, rtol=0, atol=1e-7) and np.allclose(again.xyz, ds.xyz, rtol=0, atol=1e-9)


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(OPS, min_size=1, max_size=6))
def test_mutated_text_is_refused_cleanly_or_round_trips(kr360, base, ops):
    text = _mutate(base, ops)
    try:
        ds = read_measurements("fuzz.csv", kr360, text=text)
    except DataFileError as exc:
        _check_error(exc, "fuzz.csv", text)
    else:
        _round_trip(kr360, ds)
    try:
        read_poses("fuzz.csv", kr360, text=text)
    except DataFileError as exc:
        _check_error(exc, "fuzz.csv", text)


TARGETS = ("# targets\npose,x,y,z,rx,ry,rz,e1\nt1,2500,10,1800,0,90,0,1000\nt2,2600.5,-20,1700,180,0,45.5,1200\n"
           "t3,2400,0,1600,10,20,30,900\n")


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(OPS, min_size=1, max_size=5))
def test_mutated_target_files_are_refused_cleanly_or_read(kr360, ops):
    text = _mutate(TARGETS, ops)
    try:
        tg = read_targets("targets.csv", kr360, text=text)
    except DataFileError as exc:
        _check_error(exc, "targets.csv", text)
    else:
        assert tg.T_tcp.shape == (len(tg.pose_ids), 4, 4) and np.all(np.isfinite(tg.T_tcp))


BYTE_PIECES = [b"\xff", b"\xc3", b"\xe9", b"\x80\x80", b"\xef\xbb\xbf", b"\x00", b"\r\n", b'"', b","]


@settings(max_examples=100, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(OPS, min_size=0, max_size=3),
       raw=st.lists(st.tuples(st.integers(0, 1 << 20), st.sampled_from(BYTE_PIECES)), min_size=1, max_size=3))
def test_mutated_bytes_on_disk(kr360, base, ops, raw):
    data = _mutate(base, ops).encode("utf-8")
    for pos, piece in raw:
        k = pos % (len(data) + 1)
        data = data[:k] + piece + data[k:]
    fd, path = tempfile.mkstemp(suffix=".csv")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        try:
            ds = read_measurements(path, kr360)
        except DataFileError as exc:
            assert exc.path == path
            assert exc.line is None or 1 <= exc.line <= data.count(b"\n") + 1
        else:
            _round_trip(kr360, ds)
    finally:
        os.unlink(path)


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    from fastapi.testclient import TestClient

    from app.server import Settings, create_app

    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("fuzz"), headless=True))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        yield c


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(ops=st.lists(OPS, min_size=1, max_size=4))
def test_mutated_uploads_get_201_or_a_422_naming_the_line(api, base, ops):
    text = _mutate(base, ops)
    r = api.post("/api/datasets", files={"file": ("fuzz.csv", text.encode("utf-8", "surrogatepass"))},
                 data={"robot": "kr360-rail"})
    assert r.status_code in (201, 422), r.text
    if r.status_code == 422:
        detail = r.json()["detail"]
        assert isinstance(detail, str) and detail.startswith("fuzz.csv") and "Traceback" not in detail
