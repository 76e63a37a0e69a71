"""Benchmarks and the README's commands are part of the product: smoke-run them."""

import re
import runpy
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_bench_model_runs(capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["bench/model.py", "--poses", "12", "--repeat", "1"])
    runpy.run_path(str(REPO / "bench" / "model.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert re.search(r"^seed\s+90\s+[\d.]+\s+[\d.]+\s+\d+×$", out, re.M), out
    assert re.search(r"^full\s+\d+\s+", out, re.M)


def test_ci_runs_the_readme_test_command():
    readme = (REPO / "README.md").read_text()
    blocks = re.findall(r"```(?:sh|bash)?\n(.*?)```", readme, re.S)
    assert len(blocks) >= 2
    test_cmd = blocks[1].strip()
    assert "pytest" in test_cmd
    assert test_cmd in (REPO / ".ci" / "run").read_text()
