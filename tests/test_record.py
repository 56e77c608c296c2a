"""``python -m bench record``: a trace in the exchange format, a blind sidecar,
and the withheld effect settings beside it."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydroservo.plant import substeps
from hydroservo.rig import nominal_rig

from bench.cli import main
from bench.emulator import EFFECTS, apply_effects
from bench.traces import read_trace

ROOT = Path(__file__).resolve().parents[1]
QX = 1.22 / 65536
QP = 20.7e6 / 65536


def bench(*args, timeout=120):
    """python -m bench ARGS in a fresh process: (returncode, stdout, stderr)."""
    r = subprocess.run([sys.executable, "-m", "bench", *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stdout, r.stderr


def record(tmp_path, *extra, name="TRACE.csv", scenario="check"):
    out = tmp_path / name
    status = main(["record", scenario, "--out", str(out), *extra])
    return status, out


@pytest.fixture(scope="module")
def leakage_trace(tmp_path_factory):
    """`python -m bench record check --effects leakage --seed 1 --out .../TRACE.csv`, twice."""
    outs = []
    for i in range(2):
        d = tmp_path_factory.mktemp(f"rec{i}")
        status, out = record(d, "--effects", "leakage", "--seed", "1")
        assert status == 0
        outs.append(out)
    return outs


def test_record_writes_a_trace_in_the_exchange_format(leakage_trace, capsys):
    out = leakage_trace[0]
    tr = read_trace(out)
    assert tr.rate == pytest.approx(500.0)
    assert len(tr) == 4001                                     # the check scenario: 8 s at 500 Hz
    assert tr.time[0] == 0.0 and tr.time[-1] == pytest.approx(8.0)
    assert {"x_ref", "F_ref"} <= set(tr.extra)
    # what the sensors gave: 16-bit steps over the sensor ranges
    assert np.abs(tr.x / QX - np.round(tr.x / QX)).max() < 0.01
    for p in (tr.p1, tr.p2):
        assert np.abs(p / QP - np.round(p / QP)).max() < 0.01
    assert np.abs(tr.x - tr.extra["x_ref"]).max() < 0.03         # the loop tracked its steps
    assert 0.5 < tr.x.min() and tr.x.max() < 0.7
    # no true states in the trace
    assert not {"x_true", "p1_true", "p2_true", "v"} & set(tr.extra)


def test_record_sidecar_is_blind_and_effects_are_withheld_beside_it(leakage_trace):
    out = leakage_trace[0]
    sidecar_file = out.with_suffix(".json")
    effects_file = out.parent / "TRACE.effects.json"
    assert sidecar_file.is_file() and effects_file.is_file()
    sidecar = json.loads(sidecar_file.read_text())
    assert read_trace(out).sidecar == sidecar
    assert sidecar["experiment"] == "check" and sidecar["rate"] == 500.0
    assert sidecar["controller"] == "p"
    # a blind test withholds the effects: neither the sidecar nor the CSV may tell
    words = ["leak", "effect", "seed", "jitter", "1e-12", "n_sub", *EFFECTS]
    for text in (sidecar_file.read_text().lower(), out.read_text().lower()):
        for word in words:
            assert word.lower() not in text, word
    settings = json.loads(effects_file.read_text())
    assert settings["effects"] == {"leakage": {"C": 1e-12}}
    assert settings["seed"] == 1 and settings["jitter"] == 0.0
    assert settings["sensors"]["adc_bits"] == 16 and settings["sensors"]["delay"] == 0
    P, _ = apply_effects(nominal_rig().plant_vector(), settings["effects"])
    assert settings["n_sub"] == substeps(P, 1 / 500.0)


def test_record_same_seed_identical_files(leakage_trace, tmp_path):
    a, b = leakage_trace
    for suffix in (".csv", ".json", ".effects.json"):
        fa = a.parent / ("TRACE" + suffix)
        fb = b.parent / ("TRACE" + suffix)
        assert fa.read_bytes() == fb.read_bytes(), suffix
    # another seed: other sensor noise, the same withheld effect
    status, c = record(tmp_path, "--effects", "leakage", "--seed", "2")
    assert status == 0
    assert c.read_bytes() != a.read_bytes()
    side_a, side_c = (json.loads(f.with_suffix(".json").read_text()) for f in (a, c))
    assert side_a.pop("trace_sha256") != side_c.pop("trace_sha256")   # each names its own CSV
    assert side_a == side_c
    ta, tc = read_trace(a), read_trace(c)
    assert 0 < np.abs(ta.x - tc.x).max() < 2e-4


def test_record_effects_change_the_trace(tmp_path, leakage_trace):
    status, none = record(tmp_path, "--seed", "1", "--ideal-sensors", name="none.csv")
    assert status == 0
    status, leak = record(tmp_path, "--seed", "1", "--ideal-sensors", "--effects",
                          "leakage=C=5e-12", name="leak.csv")
    assert status == 0
    a, b = read_trace(none), read_trace(leak)
    assert np.array_equal(a.time, b.time) and not np.array_equal(a.u, b.u)
    # ideal sensors: positions are not on the converter grid
    assert np.abs(a.x / QX - np.round(a.x / QX)).max() > 0.05
    s = json.loads((tmp_path / "leak.effects.json").read_text())
    assert s["effects"] == {"leakage": {"C": 5e-12}} and s["sensors"]["adc_bits"] == 0


@pytest.mark.parametrize("effects, fragment", [
    ("bogus", "bogus"),
    ("leakage=C=1", "C"),
    ("valve_dynamics=fnn=80", "fnn"),
])
def test_record_bad_effect_exit_2_one_line(tmp_path, capsys, effects, fragment):
    status, out = record(tmp_path, "--effects", effects)
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert fragment in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())           # nothing written


def test_record_needs_a_scenario_and_lists_effects_without_one(tmp_path, capsys):
    assert main(["record", "--out", str(tmp_path)]) == 2
    assert "SCENARIO is required" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
    code, listing, err = bench("record", "--list-effects")      # as the README says
    assert code == 0, err
    for eff in EFFECTS.values():
        assert eff.name in listing
        for par in eff.parameters:
            assert f"{par.name} = {par.default:g}" in listing


def test_record_set_is_consistent_and_out_is_a_directory(tmp_path):
    """--out DIR: SCENARIO.csv, .json and .effects.json, tied by the CSV's SHA-256."""
    from bench.recording import file_sha256
    code, out, err = bench("record", "check", "--effects", "leakage", "--out", tmp_path / "d")
    assert code == 0, err
    d = tmp_path / "d"
    assert sorted(f.name for f in d.iterdir()) == ["check.csv", "check.effects.json", "check.json"]
    digest = file_sha256(d / "check.csv")
    assert json.loads((d / "check.json").read_text())["trace_sha256"] == digest
    assert json.loads((d / "check.effects.json").read_text())["trace_sha256"] == digest
    assert str(d / "check.csv") in out and err == ""


@pytest.mark.parametrize("args, fragment", [
    (["--seed", "-1"], "--seed -1 must be between 0 and"),
    (["--jitter", "nan"], "--jitter nan must be a number in [0, 0.5)"),
    (["--jitter", "-0.1"], "--jitter -0.1 must be"),
])
def test_record_bad_numbers_exit_2_before_running(tmp_path, args, fragment):
    code, out, err = bench("record", "check", *args, "--out", tmp_path / "o")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and fragment in lines[0], err
    assert not (tmp_path / "o").exists()


def test_record_out_errors_are_one_line_before_running(tmp_path):
    f = tmp_path / "file"
    f.write_text("not a directory")
    code, out, err = bench("record", "check", "--out", f)
    assert code == 2 and err.strip() == f"error: --out {f}: is a file, not a directory", err
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        code, out, err = bench("record", "check", "--out", ro)
    finally:
        ro.chmod(0o755)
    import os
    if os.geteuid() == 0:                      # root writes anyway: then it must succeed
        assert code == 0, err
    else:
        assert code == 2 and str(ro) in err and len(err.strip().splitlines()) == 1, err
