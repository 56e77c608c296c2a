"""The sim-to-real diagnosis: bad input, the decision rule, and real diagnoses."""
import json
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.diagnosis import decision, floor, replay
from bench.diagnosis.windows import make_windows
from bench.traces import read_trace, write_trace
from hydroservo.rig import nominal_rig

EXAMPLES = Path(__file__).resolve().parents[2] / "shared" / "data" / "examples"


def _trace(path, n=2000, **changes):
    t = np.arange(n) * 0.002
    cols = {"time": t, "u": 0.05 * np.sin(2 * np.pi * 3 * t), "x": 0.61 + 0.001 * np.sin(t),
            "p1": 2.0e6 + 1e5 * np.sin(5 * t), "p2": 2.7e6 + 1e5 * np.cos(5 * t)}
    cols.update(changes)
    write_trace(path, cols)
    return path


def _csv_with(path, edit):
    p = _trace(path)
    lines = p.read_text().splitlines()
    lines = edit(lines)
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.mark.parametrize("case, needle", [
    ("missing_column", "p2"),
    ("non_uniform", "time"),
    ("nan", "x"),
    ("bar", "bar"),
    ("too_short", "2 s"),
    ("no_excitation", "'u'"),
])
def test_bad_input_is_a_one_line_error_and_writes_nothing(tmp_path, capsys, case, needle):
    f = tmp_path / "t.csv"
    if case == "missing_column":
        _csv_with(f, lambda L: [",".join(r.split(",")[:4]) for r in L])
    elif case == "non_uniform":
        def edit(L):
            parts = L[10].split(",")
            parts[0] = f"{float(parts[0]) + 0.0007:.6f}"
            L[10] = ",".join(parts)
            return L
        _csv_with(f, edit)
    elif case == "nan":
        def edit(L):
            parts = L[20].split(",")
            parts[2] = "nan"
            L[20] = ",".join(parts)
            return L
        _csv_with(f, edit)
    elif case == "bar":
        _trace(f, p1=np.full(2000, 20.0), p2=np.full(2000, 27.0))
    elif case == "too_short":
        _trace(f, n=500)
    else:
        _trace(f, u=np.zeros(2000))
    out = tmp_path / "out"
    status = main(["diagnose", str(f), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and err[0].startswith("error:") and str(f) in err[0] and needle in err[0], err
    assert not out.exists()


def test_existing_output_is_kept_on_failure(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "diagnosis.json").write_text('{"effect": "leakage"}')
    f = _trace(tmp_path / "t.csv", u=np.zeros(2000))
    assert main(["diagnose", str(f), "--out", str(out), "--quiet"]) == 2
    assert json.loads((out / "diagnosis.json").read_text()) == {"effect": "leakage"}


def test_projection_removes_start_state_directions():
    rng = np.random.default_rng(1)
    S = rng.normal(size=(4, 50, 3, 2))
    coef = rng.normal(size=(1, 4, 2))
    r = np.einsum("knsm,xkm->xkns", S, coef)
    assert np.abs(replay.project(r, S)).max() < 1e-7 * np.abs(r).max()
    noise = rng.normal(size=r.shape)
    p = replay.project(noise, S)
    # what is left is orthogonal to every direction
    assert np.abs(np.einsum("xkns,knsm->xkm", p, S)).max() < 1e-6


def test_quantisation_step_is_found():
    q = 1.22 / 65536
    x = np.round((0.6 + 0.01 * np.sin(np.linspace(0, 20, 5000))) / q) * q
    assert floor.quantisation_step(x) == pytest.approx(q, rel=1e-6)
    assert floor.quantisation_step(np.sin(np.linspace(0, 20, 5000))) == 0.0


def test_decision_rule_by_hand():
    gaps = {"leakage": 0.1, "valve_dynamics": 0.9}
    eff, conf, amb, _, gains, _ = decision.decide(1.5, 1.0, gaps, 0.01, 0.1)
    assert eff == "leakage" and gains["leakage"] == pytest.approx(0.9) and amb == []
    eff, *_ = decision.decide(1.5, 1.0, {"leakage": 0.95}, 0.2, 0.1)
    assert eff == "parameter_error"       # recalibration explains it, parameters moved 22 %
    eff, *_ = decision.decide(0.12, 0.11, {"leakage": 0.105}, 0.01, 0.1)
    assert eff == "none"                  # nothing left above the floor
    eff, *_ = decision.decide(3.0, 2.9, {"leakage": 2.8}, 0.01, 0.1)
    assert eff == "unexplained"           # a gap nobody explains
    eff, _, amb, *_ = decision.decide(1.5, 1.0, {"valve_dynamics": 0.30, "sensor_delay": 0.33}, 0.01, 0.1)
    assert eff == "valve_dynamics" and [a["effect"] for a in amb] == ["sensor_delay"]
    assert "delay" in amb[0]["reason"]


def test_windows_match_the_trace(tmp_path):
    f = _trace(tmp_path / "t.csv", n=3000)
    tr = read_trace(f)
    w = make_windows([tr])
    k = 3
    s = w.starts[k]
    assert np.array_equal(w.meas[k, :, 0], tr.x[s + 1:s + 1 + w.W])
    assert np.array_equal(w.commands(0)[k], tr.u[s:s + w.W])
    assert np.array_equal(w.commands(2)[k], tr.u[s - 2:s - 2 + w.W])


@pytest.mark.skipif(not (EXAMPLES / "valve_deadband").exists(), reason="shared/data/examples not present")
def test_independent_example_is_named(tmp_path, capsys):
    """A trace pair from the independent emulator (shared/data/examples)."""
    out = tmp_path / "diag"
    d = EXAMPLES / "valve_deadband"
    assert main(["diagnose", str(d / "excite.csv"), str(d / "check.csv"), "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "diagnosis.json").read_text())
    assert res["effect"] == "valve_deadband"
    assert res["shrink"]["overall"] > 0.5
    for key in ("confidence", "ambiguous_with", "gap_before", "gap_after", "where", "ranking", "parameters"):
        assert key in res
    assert set(res["gap_before"]["signals"]) == {"x", "p1", "p2"}
    assert len(res["gap_before"]["bands"]) == 5 and "near_valve_null" in res["gap_before"]["regimes"]
    assert {e["effect"] for e in res["ranking"]} >= {"leakage", "line_dynamics", "sensor_delay"}
    assert (out / "report.html").exists() and (out / "spectra.png").exists()


def test_emulated_leakage_is_named(tmp_path):
    """An emulated rig with leakage (matched form), diagnosed from its trace files alone."""
    from bench.apps.blindtest import make_case
    from bench.diagnosis.diagnose import diagnose
    paths = make_case("leak", "leakage", 7, tmp_path / "case")
    res = diagnose([read_trace(p) for p in paths], nominal_rig())
    assert res["effect"] == "leakage"
    truth = json.loads((tmp_path / "case" / "withheld.json").read_text())
    C_true = truth["settings"]["effects"]["leakage"]["C"]
    C_fit = next(e for e in res["ranking"] if e["effect"] == "leakage")["parameters"]["C"]
    assert C_fit == pytest.approx(C_true, rel=0.25)
