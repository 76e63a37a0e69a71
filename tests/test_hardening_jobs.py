"""Issue 27 #9: a job process logs one line for an expected error (too few poses, an unreachable volume) and a
traceback only for a bug."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from app.store import Store

REPO = Path(__file__).resolve().parents[1]
CHILD = """import multiprocessing as mp, sys
from app import services, workers
from kinematics.errors import NotEnoughData

def make(kind):
    def factory(store, get_robot):
        def body(ctx, params):
            if kind == "expected":
                raise NotEnoughData("3 poses: a calibration needs at least 12")
            if kind == "value":
                raise ValueError("only 0 of 2000 random poses of x show targets to the tracker")
            raise KeyError("bug")
        return body
    return factory

for k in ("expected", "value", "bug"):
    setattr(services, k + "_job", make(k))
recv, send = mp.Pipe(duplex=False)
workers.child_main(send, mp.Event(), workers.ProcessJob(sys.argv[1] + "_job", sys.argv[2]), {})
print(recv.recv())
"""


@pytest.mark.parametrize("kind,line", [
    ("expected", "job expected_job failed: 3 poses: a calibration needs at least 12"),
    ("value", "job value_job failed: only 0 of 2000 random poses of x show targets to the tracker"),
])
def test_expected_job_error_is_one_log_line(tmp_path, kind, line):
    Store(tmp_path).close()
    p = subprocess.run([sys.executable, "-c", CHILD, kind, str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stderr.splitlines() == [line]
    assert p.stdout.startswith("('failed', ")


def test_a_bug_in_a_job_logs_its_traceback(tmp_path):
    Store(tmp_path).close()
    p = subprocess.run([sys.executable, "-c", CHILD, "bug", str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert p.stderr.splitlines()[0] == "job body bug_job failed" and "Traceback" in p.stderr
    assert "KeyError: 'bug'" in p.stderr
    assert p.stdout.strip() == "('failed', \"internal error: the server could not complete the request (see the "\
                               "server's log)\")"
