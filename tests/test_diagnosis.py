"""The sim-to-real diagnosis: bad input, the decision rule, and real diagnoses."""
import json
from pathlib import Path

import numpy as np
import pytest
from hydroservo.rig import nominal_rig

from bench.cli import main
from bench.diagnosis import decision, floor, replay
from bench.diagnosis.windows import make_windows
from bench.traces import read_trace, write_trace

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
    eff, *_ = decision.decide(1.5, 0.6, {"leakage": 0.58}, 0.2, 0.1)
    assert eff == "parameter_error"       # recalibration explains 60 %, parameters moved 22 %
    eff, *_ = decision.decide(1.5, 1.0, {"leakage": 0.95}, 0.2, 0.1)
    assert eff == "unexplained"           # parameters moved, but only a third of the gap went
    eff, *_ = decision.decide(0.12, 0.11, {"leakage": 0.105}, 0.01, 0.1)
    assert eff == "none"                  # nothing left above the floor
    eff, *_ = decision.decide(3.0, 2.9, {"leakage": 2.8}, 0.01, 0.1)
    assert eff == "unexplained"           # a gap nobody explains
    eff, _, amb, *_ = decision.decide(1.5, 1.0, {"valve_dynamics": 0.30, "sensor_delay": 0.33}, 0.01, 0.1)
    assert eff == "valve_dynamics" and [a["effect"] for a in amb] == ["sensor_delay"]
    assert "delay" in amb[0]["reason"]


def test_second_effect_and_unexplained_rules_by_hand():
    # the dominant model leaves 1.0 above the floor (0.1); adding leakage leaves 0.5: +50 %, accepted
    assert decision.second_effect(1.0, {"leakage": 0.5, "stiction": 0.9}, 0.1) == ("leakage", pytest.approx(0.5))
    # 10 % better is below the threshold
    assert decision.second_effect(1.0, {"leakage": 0.9}, 0.1)[0] is None
    # near the floor a relative gain means nothing: 0.04 -> 0.02 is less than 0.3 floors
    assert decision.second_effect(0.04, {"leakage": 0.02}, 0.1)[0] is None
    # a named model that leaves 60 % of the recalibrated gap (and more than 1.5 floors) explains nothing
    assert not decision.explained(1.0, 0.6, 0.1)
    assert decision.explained(1.0, 0.4, 0.1) and decision.explained(0.3, 0.14, 0.1)


def test_confusable_effects_tie_broken_by_the_training_fit():
    gaps = {"sensor_delay": 0.50, "valve_dynamics": 0.58, "leakage": 0.52}
    train = {"sensor_delay": 0.65, "valve_dynamics": 0.63, "leakage": 0.1}
    # 0.50 and 0.58 lie within 20 % of 0.58: the valve fits the training data better and is taken
    assert decision.break_tie("sensor_delay", gaps, train) == "valve_dynamics"
    # leakage is not confusable with a delay, however well it fits the training data
    assert decision.break_tie("sensor_delay", {"sensor_delay": 0.5, "leakage": 0.51}, train) == "sensor_delay"
    # held-out gaps 0.50 and 0.70 (29 % apart): the held-out data decide
    assert decision.break_tie("sensor_delay", {"sensor_delay": 0.5, "valve_dynamics": 0.7}, train) == "sensor_delay"
    # within the tie but the delay fits the training data better: it stays
    assert decision.break_tie("sensor_delay", gaps, {**train, "sensor_delay": 0.6}) == "sensor_delay"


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
    """A trace pair from the independent emulator (shared/data/examples), with its report and export."""
    from hydroservo.rig import load_rig

    from bench.emulator import RigEmulator
    out = tmp_path / "diag"
    rig_file = tmp_path / "diagnosed.toml"
    d = EXAMPLES / "valve_deadband"
    assert main(["diagnose", str(d / "excite.csv"), str(d / "check.csv"), "--out", str(out), "-q",
                 "--export", str(rig_file), "--jobs", "2"]) == 0
    res = json.loads((out / "diagnosis.json").read_text())
    assert res["effect"] == "valve_deadband"
    assert [s["effect"] for s in res["effects"]] == ["valve_deadband"]
    assert res["shrink"]["overall"] > 0.5
    for key in ("confidence", "confidence_meaning", "ambiguous_with", "gap_before", "gap_after", "where",
                "remaining", "ranking", "parameters", "findings", "model"):
        assert key in res
    assert set(res["gap_before"]["signals"]) == {"x", "p1", "p2"}
    assert len(res["gap_before"]["bands"]) == 5 and "near_valve_null" in res["gap_before"]["regimes"]
    classes = [e["effect"] for e in res["ranking"]]
    assert len(classes) == len(set(classes))                     # one entry per candidate class
    assert set(classes) >= {"leakage", "line_dynamics", "sensor_delay", "stiction", "parameter_error"}
    # the chosen model's parameters: recalibration plus the overlap, with intervals that hold the value
    p = res["parameters"]
    assert p["u_o"]["role"] == "effect" and 0.0 < p["u_o"]["value"] < 0.12
    for name in ("mass", "V10", "V20", "beta", "c1"):
        lo, hi = p[name]["ci95"]
        assert lo <= p[name]["value"] <= hi
        assert abs(p[name]["change"]) < 0.05 or p[name]["flags"], (name, p[name])
    html = (out / "report.html").read_text()
    assert "What the confidence means" in html and "overlay.svg" in html and "Figure 1." in html
    assert html.count("<figcaption>") == 5
    assert (out / "overlay.svg").exists() and (out / "spectra.svg").exists()
    assert not list(out.glob(".diagnosis-*")) and not list(tmp_path.glob(".diagnosis-*"))
    # the export is a rig the emulator (record --rig) accepts, with the effect switched on
    rig = load_rig(rig_file)
    assert rig["mass"] == pytest.approx(p["mass"]["value"])
    emu = RigEmulator(rig)
    assert emu.effects["valve_deadband"]["u_o"] == pytest.approx(p["u_o"]["value"])


def test_absurd_finite_sample_is_rejected_with_row_and_column(tmp_path, capsys):
    """Issue 17: p1 = 1e300 on one row is outside every transducer's range."""
    f = tmp_path / "t.csv"
    n = 2000
    t = np.arange(n) * 0.002
    p1 = 2.0e6 + 1e5 * np.sin(5 * t)
    p1[733] = 1e300
    _trace(f, n=n, p1=p1)
    out = tmp_path / "out"
    assert main(["diagnose", str(f), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "row 734" in err[0] and "'p1'" in err[0] and "1e+300" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("case", ["file", "parent_is_file"])
def test_bad_out_fails_before_any_computation(tmp_path, capsys, monkeypatch, case):
    """Issue 17: --out is checked first; one line naming the path, exit 2, the diagnosis never runs."""
    import bench.diagnosis.diagnose as D
    called = []
    monkeypatch.setattr(D, "diagnose", lambda *a, **k: called.append(1))
    f = _trace(tmp_path / "t.csv")
    target = tmp_path / "x"
    target.write_text("a file")
    out = target if case == "file" else target / "sub"
    assert main(["diagnose", str(f), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "Traceback" not in err[0], err
    assert not called
    assert target.read_text() == "a file"


def test_temp_dir_on_the_target_filesystem_and_stale_ones_removed(tmp_path):
    """Issue 17: the temporary folder lies inside an existing --out (a mount point: no EXDEV), and
    .diagnosis-PID-* folders of dead runs are removed at the next start (live ones kept)."""
    import os
    import subprocess
    import sys

    from bench.diagnosis.report import prepare_output
    out = tmp_path / "mnt"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = out / f".diagnosis-{dead}-abc"
    stale.mkdir()
    (stale / "diagnosis.json").write_text("{}")
    alive = out / f".diagnosis-{os.getppid()}-xyz"
    alive.mkdir()
    tmp = prepare_output(out)
    assert tmp.parent == out and tmp.stat().st_dev == out.stat().st_dev
    assert not stale.exists() and alive.exists()
    fresh = prepare_output(tmp_path / "new")          # not there yet: beside it, on the parent's filesystem
    assert fresh.parent == tmp_path and not (tmp_path / "new").exists()


def test_savgol_matches_scipy():
    from scipy.signal import savgol_filter

    from bench.diagnosis.smooth import savgol
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 300)).cumsum(axis=1)
    for w, o, d in ((11, 2, 0), (11, 2, 1), (9, 3, 0), (15, 2, 1)):
        a = savgol_filter(x, w, o, deriv=d, delta=0.002, axis=1)
        assert np.allclose(savgol(x, w, o, deriv=d, delta=0.002, axis=1), a, rtol=1e-10, atol=1e-9 * np.abs(a).max())


def test_isotonic_calibration_and_reliability_by_hand():
    from bench.diagnosis.calibration import fit_isotonic, reliability
    xs, ps = fit_isotonic([0.1, 0.2, 0.3, 0.4], [1, 0, 1, 1], shrink=0.0)
    assert ps == sorted(ps)                              # monotone
    assert np.interp(0.15, xs, ps) == pytest.approx(0.5)  # the violating pair pooled to 1/2
    rows, ece = reliability([0.6, 0.6, 0.9, 0.9], [1, 0, 1, 1])
    # bins: 0.5-0.7 (mean conf 0.6, right 0.5), 0.9-0.95 (0.9, 1.0): ECE = 0.5*0.1 + 0.5*0.1
    assert ece == pytest.approx(0.1) and [r["n"] for r in rows] == [2, 2]


def test_parameters_outside_their_plausible_range_are_flagged():
    from bench.diagnosis import candidates as C
    from bench.diagnosis.diagnose import _parameter_table
    from bench.diagnosis.fitting import Fit
    P0 = nominal_rig().plant_vector()
    recal = C.recalibration(P0)
    vals = np.array([f.start for f in recal])
    vals[C.RECAL_NAMES.index("mass")] *= 0.8            # -20 %: drawings allow a few percent
    fit = Fit(C.Model(), recal, np.array([f.to_z(min(max(v, f.lo), f.hi)) for f, v in zip(recal, vals)]), 1.0)
    table, findings = _parameter_table(fit, recal, P0)
    assert table["mass"]["flags"] and "mass" in findings[0]
    assert table["beta"]["flags"] == [] and table["beta"]["change"] == pytest.approx(0.0)


def test_emulated_leakage_is_named(tmp_path):
    """An emulated rig with leakage (matched form), diagnosed from its trace files alone."""
    from bench.apps.blindtest import make_case
    from bench.diagnosis.diagnose import diagnose
    paths, _, _ = make_case("leak", "leakage", 7, tmp_path / "case")
    res = diagnose([read_trace(p) for p in paths], nominal_rig())
    assert res["effect"] == "leakage"
    truth = json.loads((tmp_path / "case" / "withheld.json").read_text())
    C_true = truth["settings"]["effects"]["leakage"]["C"]
    C_fit = next(e for e in res["ranking"] if e["effect"] == "leakage")["parameters"]["C"]
    assert C_fit == pytest.approx(C_true, rel=0.25)
    # the chosen model's value, with a 95 % interval that holds the truth
    p = res["parameters"]["C"]
    assert p["value"] == pytest.approx(C_true, rel=0.25)
