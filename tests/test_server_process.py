"""The real server process: killed mid-run (SIGKILL) and started again, it has lost nothing."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(data: Path, port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--headless", "--port", str(port),
                             "--data-dir", str(data)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    t_end = time.time() + 300  # a first start on a fresh clone compiles the numba kernels: tens of s under load
    while time.time() < t_end and proc.poll() is None:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=5)
            return proc
        except OSError:
            time.sleep(0.25)
    proc.kill()
    raise RuntimeError(f"server did not start (exit code {proc.wait()})")


def _call(port: int, path: str, body: dict | None = None) -> dict:
    req = urllib.request.Request(f"http://127.0.0.1:{port}/api{path}", method="POST" if body is not None else "GET",
                                 data=None if body is None else json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


def _measured_and_a_long_job(port: int) -> tuple[dict, dict, dict]:
    """A 40-pose set measured on the simulated cell, then a pose-set job of minutes, running: (set, measurement,
    long job)."""
    ps = _call(port, "/posesets", {"count": 40, "seed": 2})
    job = _call(port, "/measurements", {"poseset": ps["id"]})
    m = _until(port, f"/measurements/{job['id']}", ("done", "failed", "cancelled"))
    long = _call(port, "/poseset-jobs", {"count": 600, "method": "optimal"})  # minutes of work
    _until(port, f"/poseset-jobs/{long['id']}", ("running",))
    return ps, m, long


def _until(port: int, path: str, statuses: tuple[str, ...], timeout: float = 300) -> dict:
    """The job at ``path`` once its status is one of ``statuses`` (a loaded machine may take long: no tight limit)."""
    t_end = time.time() + timeout
    while (j := _call(port, path))["status"] not in statuses:
        assert time.time() < t_end, f"{path} still {j['status']} after {timeout:.0f} s"
        time.sleep(0.05)
    return j


@pytest.mark.slow
def test_kill_mid_run_and_restart(tmp_path):
    port = _free_port()
    proc = _start(tmp_path, port)
    try:
        ps, m, long = _measured_and_a_long_job(port)
        ds = m["result"]["dataset"]
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # no shutdown handler runs
        proc.wait(timeout=10)
    port2 = _free_port()
    proc = _start(tmp_path, port2)
    try:
        assert _call(port2, f"/posesets/{ps['id']}")["summary"]["count"] == 40
        assert _call(port2, f"/datasets/{ds}")["n_poses"] == m["result"]["poses"]
        j = _call(port2, f"/poseset-jobs/{long['id']}")
        assert j["status"] == "failed" and "interrupted" in j["error"] and "result" not in j
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.slow
def test_sigterm_stops_the_server_within_seconds_and_marks_running_jobs(tmp_path):
    """Issue 11 #7: SIGTERM with a long job running: the process ends in a few seconds and the job is
    stored failed by the stopping server itself (read from the database before any restart)."""
    import sqlite3

    port = _free_port()
    proc = _start(tmp_path, port)
    try:
        ps, m, long = _measured_and_a_long_job(port)
        assert m["status"] == "done"
        t0 = time.time()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=15)
        assert time.time() - t0 < 8
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    db = sqlite3.connect(tmp_path / "cockpit.sqlite")
    status, error = db.execute("SELECT status, error FROM jobs WHERE id=?", (long["id"],)).fetchone()
    db.close()
    assert status == "failed" and error == "interrupted: the server stopped before the job finished", (status, error)


@pytest.mark.slow
def test_bench_server_load_smoke():
    """bench/server_load.py runs (a short, small run) and prints its figures."""
    out = subprocess.run([sys.executable, "bench/server_load.py", "--seconds", "2", "--pollers", "2", "--loops", "1",
                          "--poses", "30", "--model", "rigid"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[1].startswith("health: ") and " p99 " in lines[1] and "errors 0" in lines[1], out.stdout
    assert lines[-1] == "errors: 0", out.stdout
