"""Tube comparison (bench.verify.tube): the math on synthetic signals, its teeth on
the closed loop, and the scenario check in process and through the FMUs."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydroservo import closed_loop
from hydroservo.rig import nominal_rig

from bench.verify import check, reference, tube

ROOT = Path(__file__).resolve().parent.parent
#: The FMUs of build_fmus.py (BENCH_FMU_DIR overrides, e.g. for a private build).
FMU_DIR = Path(os.environ.get("BENCH_FMU_DIR", ROOT / "build" / "fmus"))
FAST = ("force_sine_20hz", "position_sine_8.5hz", "step_rise_0.15s_p")


# ----------------------------------------------------------------------------- synthetic
def _sine(t, f=20.0):
    return np.sin(2 * np.pi * f * t)


def test_identical_trace_passes_with_full_margin():
    t = np.arange(0, 0.5 + 1e-12, 0.002)
    y = _sine(t)
    res = tube.compare("u", t, y, t, y)
    assert res.passed and res.share_outside == 0.0
    # the worst margin of an identical trace is the whole half-width
    assert res.max_excursion == pytest.approx(-res.half_width)
    assert res.half_width == pytest.approx(0.002 * np.ptp(y) + tube.FLOORS["u"])
    assert res.dt == pytest.approx(0.002 * 0.5)


def test_shift_by_one_sample_fails():
    # 0.5 s at 2 ms: the time half-width is 1 ms, less than one sample
    t = np.arange(0, 0.5 + 1e-12, 0.002)
    y = _sine(t)
    shifted = np.interp(t - 0.002, t, y)
    res = tube.compare("u", t, y, t, shifted)
    assert not res.passed
    assert res.max_excursion > 0 and res.share_outside > 0.3


def test_time_tolerance_forgives_shifts_inside_dt_only():
    t = np.arange(0, 10 + 1e-12, 0.002)   # dt = 20 ms
    y = np.sin(2 * np.pi * 1.0 * t)
    ok = tube.compare("u", t, y, t, np.interp(t - 0.015, t, y))
    bad = tube.compare("u", t, y, t, np.interp(t - 0.030, t, y))
    assert ok.passed
    assert not bad.passed


def test_value_tolerance_and_floor():
    t = np.linspace(0, 1, 501)
    y = np.full_like(t, 0.61)  # a stuck piston: zero span, the floor is the tube
    res = tube.compare("x", t, y, t, y + 0.9e-6)
    assert res.passed and res.half_width == pytest.approx(1e-6)
    res = tube.compare("x", t, y, t, y + 1.1e-6)
    assert not res.passed and res.max_excursion == pytest.approx(0.1e-6, rel=1e-6)
    assert res.share_outside == 1.0


def test_envelope_matches_brute_force():
    rng = np.random.default_rng(1)
    t_ref = np.cumsum(rng.uniform(0.001, 0.01, 300))
    y_ref = np.cumsum(rng.normal(size=300))
    t_eval = rng.uniform(t_ref[0] - 0.05, t_ref[-1] + 0.05, 400)
    dt = 0.013
    lo, hi = tube.envelope(t_ref, y_ref, t_eval, dt)
    for i in range(0, 400, 7):
        a = np.clip(t_eval[i] - dt, t_ref[0], t_ref[-1])
        b = np.clip(t_eval[i] + dt, t_ref[0], t_ref[-1])
        s = np.concatenate([[a, b], t_ref[(t_ref > a) & (t_ref < b)]])
        vals = np.interp(s, t_ref, y_ref)
        assert lo[i] == pytest.approx(vals.min(), abs=1e-12)
        assert hi[i] == pytest.approx(vals.max(), abs=1e-12)


def test_excursion_between_reference_points_is_caught():
    # a candidate on a finer grid with a spike between two reference samples:
    # interpolating the candidate onto the reference grid would not see it
    t_ref = np.arange(0, 1 + 1e-12, 0.01)
    y_ref = np.zeros_like(t_ref)
    t_c = np.arange(0, 1 + 1e-12, 0.001)
    y_c = np.zeros_like(t_c)
    y_c[505] = 1.0                     # t = 0.505, between 0.50 and 0.51
    assert np.all(np.interp(t_ref, t_c, y_c) == 0.0)
    res = tube.compare("u", t_ref, y_ref, t_c, y_c)
    assert not res.passed and res.t_worst == pytest.approx(0.505)
    assert res.share_outside == pytest.approx(1 / len(t_c))


def test_sparse_reference_has_no_gaps():
    # rectangles narrower than the sample spacing: the tube follows the
    # interpolant, so a candidate on the interpolant passes
    t_ref = np.linspace(0, 1, 11)       # 0.1 s spacing, dt = 2 ms
    y_ref = t_ref ** 2
    t_c = np.linspace(0, 1, 1001)
    res = tube.compare("u", t_ref, y_ref, t_c, np.interp(t_c, t_ref, y_ref))
    assert res.passed


def test_nan_and_coverage_fail():
    t = np.linspace(0, 1, 101)
    y = np.sin(t)
    yn = y.copy()
    yn[50] = np.nan
    assert not tube.compare("u", t, y, t, yn).passed
    short = tube.compare("u", t, y, t[:60], y[:60])
    assert not short.passed and not short.coverage_ok
    part = tube.compare("u", t, y, t[:60], y[:60], t_max=0.55)
    assert part.passed


def test_compare_traces_reports_missing_variable():
    t = np.linspace(0, 1, 11)
    res = tube.compare_traces({"time": t, "x": t, "p1": t}, {"time": t, "x": t}, ["x", "p1"])
    assert [r.passed for r in res] == [True, False]


# ----------------------------------------------------------------------------- teeth
def _rk4_trace(case, rig, plant_only=True):
    """Run a case on RK4 with the plant on ``rig`` (controller on the nominal
    rig when plant_only: a wrong plant parameter)."""
    s = case.setup(rig)
    if plant_only:
        s["Pc"] = case.setup()["Pc"]
    rec = reference.run_rk4(s)
    return check.trace_from_record(rec, closed_loop.COLUMNS)


def _checks(name, trace):
    ref = reference.load_reference(name)
    return {r.tube.variable: r.tube for r in tube.check_trace(ref, trace)}


@pytest.mark.parametrize("name,change,failing", [
    ("force_sine_20hz", dict(c1=1.01), {"p1", "p2"}),
    ("step_rise_0.15s_p", dict(c1=1.01), {"p1", "p2"}),
    # with the sampled force law (issue 14) a 1 % beta error shows in p2 and u
    # (relative excursions 0.66 and 3.6), no longer in p1 and F
    ("position_sine_8.5hz", dict(beta=1.01), {"p2", "u"}),
    ("position_sine_8.5hz", dict(c1=1.01), {"p2"}),
])
def test_one_percent_parameter_change_fails(name, change, failing):
    rig = nominal_rig()
    nominal = _checks(name, _rk4_trace(reference.get_case(name), rig))
    assert all(r.passed for r in nominal.values()), nominal
    changed = rig.with_values(**{k: rig[k] * f for k, f in change.items()})
    res = _checks(name, _rk4_trace(reference.get_case(name), changed))
    failed = {v for v, r in res.items() if not r.passed}
    assert failing <= failed, {v: round(r.relative_excursion, 2) for v, r in res.items()}


# ----------------------------------------------------------------------------- scenarios
def test_in_process_passes_fast_subset():
    results = check.check_scenarios(FAST, check.in_process_runner)
    assert {r.reference for r in results} == set(FAST)
    bad = [(r.reference, r.tube.variable, r.tube.relative_excursion) for r in results if not r.passed]
    assert not bad
    # RK4 at the automatic sub-step is far inside the tube on predictable runs
    for r in results:
        assert r.tube.relative_excursion < -0.9, (r.reference, r.tube.variable)


def test_in_process_passes_step_case_with_horizon_logic():
    """The smooth step, where the position law used to hunt in stick-slip at
    rest: one strict segment when the reference is predictable to its end,
    strict up to the horizon and loose after it otherwise."""
    name = "step_rise_0.15s"
    ref = reference.load_reference(name)
    results = check.check_scenarios([name], check.in_process_runner)
    segments = {r.segment for r in results}
    assert len(segments) == (1 if ref.meta["predictable_until"] is None else 2)
    assert all(r.passed for r in results), [(r.segment, r.tube.variable) for r in results if not r.passed]


def test_check_command_exit_status(capsys):
    from bench.cli import main
    assert main(["check", "--in-process", "--only", "force_sine_20hz"]) == 0
    out = capsys.readouterr().out
    assert "force_sine_20hz" in out and "FAIL" not in out


def _fmus_present():
    return FMU_DIR.is_dir() and any(FMU_DIR.glob("*.fmu"))


@pytest.mark.skipif(not _fmus_present(), reason=f"no FMUs in {FMU_DIR} (run build_fmus.py)")
def test_fmu_run_passes_fast_subset():
    # a fresh process: pythonfmu FMUs share one interpreter per process
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "bench", "check", "--fmu-dir", str(FMU_DIR),
           "--only", "force_sine_20hz", "step_rise_0.15s_p", "step_rise_0.15s"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "FAIL" not in proc.stdout


def test_check_command_fails_on_a_wrong_reference(tmp_path, capsys):
    """A reference whose p1 is off by 5 kPa: the check reports it and exits 1."""
    import shutil

    from bench.cli import main
    name = "force_sine_20hz"
    for suffix in ("_ref.csv", "_ref.opt", "_ref.json"):
        shutil.copy(reference.REFERENCE_DIR / f"{name}{suffix}", tmp_path / f"{name}{suffix}")
    data = reference.read_csv(tmp_path / f"{name}_ref.csv")
    data["p1"] = data["p1"] + 5e3
    cols = list(data)
    np.savetxt(tmp_path / f"{name}_ref.csv", np.column_stack([data[c] for c in cols]),
               fmt="%.10g", delimiter=",", header=",".join(f'"{c}"' for c in cols), comments="")
    assert main(["check", "--in-process", "--dir", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    fails = [line for line in out.splitlines() if "FAIL" in line]
    assert len(fails) == 1 and " p1 " in fails[0]


def test_failed_run_is_a_failed_row():
    from hydroservo.errors import BenchError

    def broken(case):
        raise BenchError("FMU refused a parameter")
    res = check.check_scenarios(["force_sine_20hz"], broken)
    assert len(res) == 1 and not res[0].passed and "refused" in res[0].tube.note
