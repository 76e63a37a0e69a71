"""Benchmarks and the README's commands are part of the product: smoke-run them."""

import re
import runpy
import sys
from pathlib import Path

import pytest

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


@pytest.mark.slow
def test_bench_calibration_quick(capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["bench/calibration.py", "--quick", "--only", "accuracy,speed,refit,ik"])
    runpy.run_path(str(REPO / "bench" / "calibration.py"), run_name="__main__")
    out = capsys.readouterr().out
    ratio = float(re.search(r"ratio \(vs measured\): ([\d.]+)", out).group(1))
    assert 0.8 < ratio < 1.3  # the seed model describes this truth: it calibrates to the noise-only limit
    assert re.search(r"speed ratio: [\d.]+×", out)
    # a refit of a converged model with one candidate added is a (nearly) Gauss–Newton solve
    refit = re.search(r"iterations per refit: mean ([\d.]+), median \d+, max (\d+)", out)
    assert refit and float(refit.group(1)) <= 6 and int(refit.group(2)) <= 8, out
    assert re.search(r"100\.00 % within tolerance", out)


@pytest.mark.slow
def test_bench_real_data_quick(capsys, monkeypatch):
    from conftest import data_file
    data_file("ur10-ipa/series_C.csv")
    monkeypatch.setattr(sys, "argv", ["bench/real_data.py", "--quick"])
    runpy.run_path(str(REPO / "bench" / "real_data.py"), run_name="__main__")
    out = capsys.readouterr().out
    rigid = float(re.search(r"^rigid\s+\d+\s+[\d.]+\s+([\d.]+)", out, re.M).group(1))
    nominal = float(re.search(r"^nominal .*?([\d.]+)\s+0\.99$", out, re.M).group(1))
    # the README's independent reference: 0.99 mm nominal, 0.49 mm rigid on the held-out poses
    assert abs(nominal - 0.99) < 0.03 and abs(rigid - 0.49) < 0.03


def _cockpit_lines(markdown: str) -> list[list[str]]:
    """The `cockpit …` command lines of a page's sh blocks, as argument lists."""
    import shlex

    blocks = re.findall(r"```sh\n(.*?)```", markdown, re.S)
    return [shlex.split(line.split("#")[0])[1:] for b in blocks for line in b.splitlines()
            if line.startswith("cockpit ")]


def _targets(markdown: str) -> str:
    """The CLI tutorial's target file (its text block that starts with the target header)."""
    return next(b for b in re.findall(r"```text\n(.*?)```", markdown, re.S) if b.startswith("pose,x,y,z,rx,ry,rz"))


@pytest.mark.slow
@pytest.mark.parametrize("page", ["README.md", "docs/tutorial/cli.md"])
def test_the_documented_commands_run(page, tmp_path, monkeypatch, capsys):
    """The README's CLI quick path and the CLI tutorial, command by command as written (the README's 200 poses cut
    to 60 to stay quick); the program they compensate is the tutorial's target file."""
    from app.cli import main

    text = (REPO / page).read_text()
    lines = _cockpit_lines(text)
    assert [a[0] for a in lines][:4] == ["poses", "simulate", "calibrate", "diagnose"] and ["compensate"] in [
        a[:1] for a in lines]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "targets.csv").write_text(_targets((REPO / "docs" / "tutorial" / "cli.md").read_text()))
    for args in lines:
        if args[0] == "serve":
            continue
        args = ["60" if a == "200" and args[0] == "poses" else a for a in args]
        assert main(args) == 0, f"cockpit {' '.join(args)}: {capsys.readouterr().err[-2000:]}"
    for f in ("poses.csv", "meas.csv", "params.json", "report.json", "diagnosis.json", "joints.csv", "calibrated.urdf"):
        assert (tmp_path / f).stat().st_size > 0, f
    joints = (tmp_path / "joints.csv").read_text()
    assert joints.count("\nhole") == 3 and ",true,true," in joints
