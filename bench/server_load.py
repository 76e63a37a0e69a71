"""Server load benchmark: N pollers of /api/health + M upload → calibrate loops against `cockpit serve` on loopback.

Starts its own headless server (a temporary data directory, a token, 127.0.0.1 only), makes one measurement file
on the simulated cell through the API, then for ``--seconds``:

- each of ``--pollers`` clients GETs /api/health every ``--interval`` seconds and records the latency;
- each of ``--loops`` clients uploads the file (POST /api/datasets), starts a calibration (POST /api/calibrations),
  polls it until it ends, and starts again.

With ``--hostile-robot`` one client keeps a hostile ``POST /api/robots`` in flight all along (the URDF of issue 27
#1: one chain of 400 revolute joints, 79 KB, that took 26 s and 5.5 GB before; it must be a 422 naming the limit);
with ``--large-study`` one large study runs (``POST /api/studies``: its grid at the limit of 4096 test poses, many
runs on one dask worker) and is cancelled at the end, the seconds until it says "cancelled" printed.

Prints health p50 / p99 / max [ms], the number of requests, errors (non-2xx answers or failed connections) and what
the loops did. Aim (issue 11): health p99 ≤ 50 ms with 20 pollers + 5 loops on the 2-core development machine;
issue 27: the same with one hostile robot and one large study in flight.

    python bench/server_load.py                      # 20 pollers + 5 loops for 60 s
    python bench/server_load.py --hostile-robot --large-study
    python bench/server_load.py --seconds 5 --pollers 2 --loops 1   # smoke run
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/benchjson.py, also under runpy
import benchjson  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TOKEN = uuid.uuid4().hex


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """One keep-alive connection to the server on loopback, with the token."""

    def __init__(self, port: int):
        self.port = port
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)

    def call(self, method: str, path: str, body: bytes | None = None, ctype: str | None = None
             ) -> tuple[int, bytes]:
        headers = {"X-Cockpit-Token": TOKEN}
        if ctype:
            headers["Content-Type"] = ctype
        try:
            self.conn.request(method, path, body=body, headers=headers)
            r = self.conn.getresponse()
            return r.status, r.read()
        except (OSError, http.client.HTTPException):
            self.conn.close()
            self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=60)
            return 0, b""

    def json(self, method: str, path: str, doc: dict | None = None) -> tuple[int, dict]:
        status, raw = self.call(method, path, None if doc is None else json.dumps(doc).encode(),
                                None if doc is None else "application/json")
        try:
            return status, json.loads(raw or b"{}")
        except ValueError:
            return status, {}


def multipart(fields: dict[str, str], files: dict[str, tuple[str, bytes]]) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    parts = []
    for k, v in fields.items():
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}\r\n'.encode())
    for k, (name, data) in files.items():
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"; filename="{name}"\r\n'
                     f"Content-Type: text/csv\r\n\r\n".encode() + data + b"\r\n")
    return b"".join(parts) + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def wait_job(c: Client, path: str, timeout: float) -> dict:
    t_end = time.time() + timeout
    while time.time() < t_end:
        status, j = c.json("GET", path)
        if status == 200 and j.get("status") in ("done", "failed", "cancelled"):
            return j
        time.sleep(0.25)
    return {"status": "timeout"}


def start_server(data: Path) -> tuple[subprocess.Popen, int]:
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(REPO), "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--headless", "--port", str(port),
                             "--data-dir", str(data), "--token", TOKEN], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL,
                            stderr=open(os.environ["BENCH_SERVER_LOG"], "w") if "BENCH_SERVER_LOG" in os.environ
                            else subprocess.DEVNULL)
    c = Client(port)
    for _ in range(240):
        if c.call("GET", "/api/health")[0] == 200:
            return proc, port
        if proc.poll() is not None:
            break
        time.sleep(0.25)
    proc.kill()
    raise RuntimeError("the server did not start")


def measurement_file(port: int, poses: int) -> bytes:
    c = Client(port)
    _, ps = c.json("POST", "/api/posesets", {"count": poses, "seed": 5})
    _, job = c.json("POST", "/api/measurements", {"poseset": ps["id"]})
    j = wait_job(c, f"/api/measurements/{job['id']}", 300)
    if j.get("status") != "done":
        raise RuntimeError(f"the measurement did not finish: {j}")
    status, raw = c.call("GET", f"/api/datasets/{j['result']['dataset']}/csv")
    return raw


def hostile_urdf(joints: int = 400) -> tuple[bytes, bytes]:
    """Issue 27 #1's robot: a cell file and one chain of ``joints`` revolute joints (its tool a few links down)."""
    cell = (b'name = "hostile"\nurdf = "chain.urdf"\nbase_link = "l0"\ntool_link = "l6"\n'
            b'[[targets]]\nname = "P"\nposition_mm = [100, 0, 0]\n')
    parts = ['<robot name="chain">', '<link name="l0"/>']
    parts += [f'<link name="l{i}"/><joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
              '<origin xyz="0 0 0.01"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>'
              "</joint>" for i in range(1, joints + 1)]
    return cell, "\n".join([*parts, "</robot>"]).encode()


LARGE_STUDY = {"volume": [0, 1500, 300, 4000, 3200, 2300], "counts": [12, 20, 40], "methods": ["random", "optimal"],
               "model": "rigid", "truth": "rigid", "runs": 500, "grid": [16, 16, 16], "workers": 1}


def run(port: int, csv: bytes, args: argparse.Namespace) -> dict:
    t_end = time.time() + args.seconds
    lat: list[float] = []
    stats: dict[str, Any] = {"health_errors": 0, "uploads": 0, "upload_errors": 0, "calibrations_done": 0,
                             "calibrations_failed": 0, "calibration_errors": 0}
    upload_ms: list[float] = []
    lock = threading.Lock()

    def poller() -> None:
        c = Client(port)
        while time.time() < t_end:
            t0 = time.perf_counter()
            status, _ = c.call("GET", "/api/health")
            dt = (time.perf_counter() - t0) * 1000
            with lock:
                lat.append(dt)
                stats["health_errors"] += status != 200
            time.sleep(max(0.0, args.interval - dt / 1000))

    def loop() -> None:
        c = Client(port)
        body, ctype = multipart({"robot": "kr360-rail"}, {"file": ("load.csv", csv)})
        while time.time() < t_end:
            t0 = time.perf_counter()
            status, raw = c.call("POST", "/api/datasets", body, ctype)
            with lock:
                upload_ms.append((time.perf_counter() - t0) * 1000)
                stats["uploads"] += status == 201
                stats["upload_errors"] += status != 201
            if status != 201:
                continue
            did = json.loads(raw)["id"]
            status, job = c.json("POST", "/api/calibrations", {"dataset": did, "model": args.model})
            if status != 202:
                with lock:
                    stats["calibration_errors"] += 1
                continue
            j = wait_job(c, f"/api/calibrations/{job['id']}", max(1.0, t_end - time.time() + 120))
            with lock:
                stats["calibrations_done" if j["status"] == "done" else "calibrations_failed"] += 1

    def hostile() -> None:
        c = Client(port)
        cell, urdf = hostile_urdf()
        body, ctype = multipart({}, {"cell": ("hostile.toml", cell), "urdf": ("chain.urdf", urdf)})
        while time.time() < t_end:
            status, raw = c.call("POST", "/api/robots", body, ctype)
            with lock:
                stats["hostile_posts"] += 1
                stats["hostile_not_422"] += status != 422
                stats["hostile_detail"] = json.loads(raw or b"{}").get("detail", "") if status == 422 else raw[:200]

    study: dict = {}
    if args.large_study:
        status, job = Client(port).json("POST", "/api/studies", LARGE_STUDY)
        study.update(status=status, id=job.get("id"), detail=job.get("detail"))
        stats["study_errors"] = int(status != 202)
    stats.update(hostile_posts=0, hostile_not_422=0, hostile_detail="")
    threads = [threading.Thread(target=poller) for _ in range(args.pollers)]
    threads += [threading.Thread(target=loop) for _ in range(args.loops)]
    threads += [threading.Thread(target=hostile)] if args.hostile_robot else []
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if study.get("id"):
        c = Client(port)
        _, j = c.json("GET", f"/api/studies/{study['id']}")
        study["progress"], study["message"] = j.get("progress"), j.get("message")
        t0 = time.perf_counter()
        c.json("DELETE", f"/api/studies/{study['id']}")
        study["end"] = wait_job(c, f"/api/studies/{study['id']}", 120)["status"]
        study["cancel_s"] = time.perf_counter() - t0
        stats["study_errors"] = int(study["end"] != "cancelled")
    return {"latency_ms": np.array(lat), "upload_ms": np.array(upload_ms), "study": study, **stats}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pollers", type=int, default=20)
    p.add_argument("--loops", type=int, default=5)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--interval", type=float, default=0.1, help="seconds between one poller's requests")
    p.add_argument("--poses", type=int, default=200, help="poses of the uploaded measurement file")
    p.add_argument("--model", default="seed", help="model of the calibrations")
    p.add_argument("--hostile-robot", action="store_true", help="keep issue 27's 400-joint POST /api/robots in flight")
    p.add_argument("--large-study", action="store_true", help="one large study running all along, cancelled at the end")
    benchjson.add_flag(p)
    args = p.parse_args()
    with benchjson.recording(args.json, "server_load", None) as rec:
        return _run(args, rec)


def _run(args: argparse.Namespace, rec: benchjson.Recorder) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        proc, port = start_server(Path(tmp))
        try:
            csv = measurement_file(port, args.poses)
            load = os.getloadavg()[0]
            r = run(port, csv, args)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    lat = r["latency_ms"]
    p50, p99 = (np.percentile(lat, [50, 99]) if len(lat) else (float("nan"), float("nan")))
    print(f"server load: {args.pollers} pollers (every {args.interval:g} s) + {args.loops} upload→calibrate loops "
          f"({args.poses}-pose file, {len(csv) / 1024:.0f} KiB, model {args.model}) for {args.seconds:g} s on "
          f"127.0.0.1; load average before {load:.1f} on {os.cpu_count()} cores")
    print(f"health: {len(lat)} requests, p50 {p50:.1f} ms, p99 {p99:.1f} ms, max {lat.max() if len(lat) else 0:.1f} ms, "
          f"errors {r['health_errors']}   (aim: p99 ≤ 50 ms)")
    up = r["upload_ms"]
    print(f"uploads: {r['uploads']} ok, {r['upload_errors']} errors, p50 {np.median(up) if len(up) else 0:.0f} ms; "
          f"calibrations: {r['calibrations_done']} done, {r['calibrations_failed']} failed, "
          f"{r['calibration_errors']} refused")
    if args.hostile_robot:
        print(f"hostile POST /api/robots (400-joint chain): {r['hostile_posts']} answered, {r['hostile_not_422']} not "
              f"422; {r['hostile_detail']!r}")
    st = r["study"]
    if args.large_study:
        print(f"large study (grid 16x16x16, {LARGE_STUDY['runs']} runs x 6 designs, 1 worker): POST {st['status']}, "
              f"at the end {st.get('message')!r}; cancelled -> {st.get('end')!r} after {st.get('cancel_s', 0):.1f} s")
    errors = r["health_errors"] + r["upload_errors"] + r["calibration_errors"] + r["calibrations_failed"]
    errors += r["hostile_not_422"] + r.get("study_errors", 0)
    print(f"errors: {errors}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
