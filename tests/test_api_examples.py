"""The example scripts of examples/ run and say what they claim (issue 15)."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.fmu


def _run(*args):
    proc = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


def test_sweep_gain_plots_error_against_gain(tmp_path):
    out = tmp_path / "sweep.png"
    text = _run("examples/sweep_gain.py", "--values", "100", "250", "--duration", "0.6",
                "--out", out)
    rows = re.findall(r"^\s+([\d.e+]+)\s+([\d.]+)\s+([\d.]+)$", text, re.M)
    assert [float(r[0]) for r in rows] == [100.0, 250.0]
    # a stiffer force loop tracks the 4 Hz sine better in steady state
    assert float(rows[1][2]) < float(rows[0][2])
    assert out.stat().st_size > 10_000


def test_plug_in_controller_example_runs_the_template(tmp_path):
    text = _run("examples/plug_in_controller.py", "--duration", "1")
    assert "template PI, Ti = 0.2 s" in text and "bench nonlinear law" in text
    errs = {m[0].strip(): float(m[1]) for m in re.findall(r"^\s+(.+?)\s+max\s+([\d.]+) mm", text, re.M)}
    assert errs["bench nonlinear law"] < errs["template PI, Ti = 0.2 s"] < 20.0


def test_custom_scenario_example_runs_the_users_file(tmp_path):
    out = tmp_path / "c.png"
    text = _run("examples/custom_scenario.py", "--out", out)
    assert text.count("bit-identical to in process") == 2
    assert "slow_wave" in text and "two_moves" in text and out.is_file()


def test_user_scenario_file_runs_in_the_cli(tmp_path):
    text = _run("-m", "bench", "run", "two_moves", "--scenario-file", "examples/my_scenarios.toml",
                "--in-process", "--no-plot", "--out", tmp_path)
    assert "two_moves: position tracking error" in text and "steady state" in text
