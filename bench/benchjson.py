"""``--json OUT`` for every bench script: its figures with the date, the commit, the machine and its load.

    ap = argparse.ArgumentParser(...)
    benchjson.add_flag(ap)
    args = ap.parse_args(argv)
    with benchjson.recording(args.json, "model", argv) as rec:
        ...                                   # prints as before; what it prints is recorded line for line
        rec.figure("seed: batched evaluation", t * 1e3, "ms", aim="≤ 20 ms")  # or benchjson.figure(...) in a helper

OUT (e.g. ``docs/bench/model.json``) gets ``format``, ``bench``, ``command``, ``date`` (UTC), ``commit``
(``git rev-parse --short HEAD``) and ``dirty`` (local changes), ``machine`` (``cores``, ``cpu``, ``python``,
``platform``), ``load`` (``os.getloadavg()`` at ``start`` and ``end``: 1, 5, 15 min), ``wall_time_s``,
``figures`` (``[{name, value, unit, aim}]``) and ``output`` (the lines printed). The documentation's benchmarks
page is rendered from these files (docs/hooks.py); nothing on it is typed.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

FORMAT = "accurate-robot-cockpit/bench/1"
REPO = Path(__file__).resolve().parents[1]


def add_flag(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--json", metavar="OUT", type=Path,
                    help="also write the figures, with date, commit, machine and load, to OUT (docs/bench/NAME.json)")


class _Tee(io.TextIOBase):
    """Writes go to the stream it replaces and are kept."""

    def __init__(self, stream):
        self.stream, self.kept = stream, io.StringIO()

    def write(self, s: str) -> int:
        self.kept.write(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()


class Recorder:
    def __init__(self) -> None:
        self.figures: list[dict] = []

    def figure(self, name: str, value: float | int | str, unit: str = "", aim: str | None = None) -> None:
        """One figure of the run (``value`` in ``unit``; ``aim`` the bench's target, as text)."""
        self.figures.append({"name": name, "value": value, "unit": unit, "aim": aim})


_ACTIVE: list[Recorder] = []


def figure(name: str, value: float | int | str, unit: str = "", aim: str | None = None) -> None:
    """One figure of the run being recorded (a bench's helpers call this; nothing happens outside a recording)."""
    if _ACTIVE:
        _ACTIVE[-1].figure(name, value, unit, aim)


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    return {"cores": os.cpu_count() or 1, "cpu": _cpu(), "python": platform.python_version(),
            "platform": platform.platform()}


def _load() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


@contextlib.contextmanager
def recording(out: Path | None, bench: str, argv: list[str] | None = None) -> Iterator[Recorder]:
    """Record the run (its printed lines, its figures) and, with ``out``, write it there at the end."""
    rec = Recorder()
    _ACTIVE.append(rec)
    try:
        if out is None:
            yield rec
            return
        yield from _recorded(rec, out, bench, argv)
    finally:
        _ACTIVE.remove(rec)


def _recorded(rec: Recorder, out: Path, bench: str, argv: list[str] | None) -> Iterator[Recorder]:
    args = sys.argv[1:] if argv is None else argv
    start = {"date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"), "load": _load()}
    t0 = time.perf_counter()
    tee = _Tee(sys.stdout)
    sys.stdout = tee
    try:
        yield rec
    finally:
        sys.stdout = tee.stream
    doc = {"format": FORMAT, "bench": bench, "command": " ".join(["python", f"bench/{bench}.py", *map(str, args)]),
           "date": start["date"], "commit": _git("rev-parse", "--short", "HEAD") or "unknown",
           "dirty": bool(_git("status", "--porcelain", "--untracked-files=no")), "machine": machine(),
           "load": {"start": start["load"], "end": _load()}, "wall_time_s": round(time.perf_counter() - t0, 3),
           "figures": rec.figures, "output": tee.kept.getvalue().rstrip("\n").split("\n")}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    print(f"{out}: the run's figures, date, commit, machine and load", file=sys.stderr)
