"""The fmpy master: the FMU loop equals the in-process loop; FMU errors become BenchErrors."""
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hydroservo import controller as ctl
from hydroservo import trajectory as traj
from hydroservo.closed_loop import simulate
from hydroservo.errors import BenchError, ParameterError

from bench.experiment import slots
from bench.experiment.experiment import compare, experiment, initial_mode, run_in_process
from bench.experiment.scenarios import get_scenario
from bench.experiment.slots import controller_parameters, plant_parameters, trajectory_parameters
from bench.fmi.freshness import DEFAULT_FMU_DIR, FMU_NAMES, _import_builder, ensure_fmus, stale_fmus
from bench.fmi.loop import MASTER_SCHEME, FmuLoop, run_fmus
from bench.fmi.unit import FmuUnit, _fmu_message, fmu_path, load_fmu

ROOT = Path(__file__).resolve().parent.parent
RTOL = 1e-9


def find_or_build_fmus(tmp_factory):
    """build/fmus when it is up to date, else a fresh build (in a subprocess) in a temp dir."""
    env = os.environ.get("BENCH_FMU_DIR")
    if env:
        return Path(env)
    builder = _import_builder()
    if builder is None:
        pytest.skip("build_fmus.py not present")
    if not stale_fmus(DEFAULT_FMU_DIR, builder=builder):
        return DEFAULT_FMU_DIR
    out = tmp_factory.mktemp("fmus")
    r = subprocess.run([sys.executable, str(ROOT / "build_fmus.py"), "--out", str(out), "-q",
                        *FMU_NAMES], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"build_fmus.py failed:\n{r.stdout}\n{r.stderr}"
    return out


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    return find_or_build_fmus(tmp_path_factory)


CASES = [  # scenario, controller, friction, duration (short: keep the tests fast)
    ("position_sine_4hz", None, None, 0.6),
    ("force_sine_6hz", None, None, 0.4),
    ("open_loop_sweep", None, None, 0.6),
    ("step_rise_0.15s", "pd", None, 0.5),
    ("path", None, "table", 0.8),
]


def max_rel_diff(a, b):
    return max(compare(a, b).values())


@pytest.mark.parametrize("name,controller,friction,duration", CASES,
                         ids=[f"{c[0]}-{c[1] or 'own'}" for c in CASES])
def test_fmu_run_equals_in_process(fmu_dir, name, controller, friction, duration):
    exp = experiment(get_scenario(name), None, controller, friction, duration)
    fmu = run_fmus(exp, fmu_dir=fmu_dir)
    ref = run_in_process(exp)
    assert fmu.columns[:len(ref.columns)] == ref.columns
    assert len(fmu) == len(ref) == exp.n == int(round(duration * 500)) + 1
    np.testing.assert_array_equal(fmu["time"], np.arange(exp.n) * exp.Ts)
    # the experiment really runs: the loop moves the valve and the references change
    assert np.ptp(fmu["u"]) > 1e-3
    assert np.ptp(fmu["F_ref"] if exp.controller == "force" else
                  fmu["u_ref"] if name == "open_loop_sweep" else fmu["x_ref"]) > 0
    diff = compare(fmu, ref)
    worst = max(diff, key=diff.get)
    assert diff[worst] <= RTOL, f"{worst}: relative difference {diff[worst]:.3g}"
    assert fmu.meta["master"] == MASTER_SCHEME


def test_record_row_holds_samples_and_the_command_computed_from_them(fmu_dir):
    """Row k: plant state and references at t_k, and u_k = control(those samples)."""
    exp = experiment(get_scenario("position_sine_4hz"), None, None, None, 0.2)
    rec = run_fmus(exp, fmu_dir=fmu_dir)
    cs = ctl.new_state()
    ref = np.zeros(traj.N_OUT)
    for k in range(len(rec)):
        traj.evaluate(k * exp.Ts, exp.Pt, ref)
        np.testing.assert_allclose(rec["x_ref"][k], ref[0], rtol=1e-15)
        u = ctl.control(rec["x"][k], rec["p1"][k], rec["p2"][k], ref, exp.Pc, cs)
        assert u == pytest.approx(rec["u"][k], rel=1e-9, abs=1e-12)
    assert rec["x"][0] == exp.y0[0] and rec["p1"][0] == exp.y0[2]


def test_linear_controller_columns_and_timed_loop(fmu_dir):
    exp = experiment(get_scenario("open_loop_sweep"), None, None, None, 0.3)
    loop = FmuLoop(exp, fmu_dir)
    try:
        fast = loop.run()
    finally:
        loop.close()
    assert "F_d" not in fast.columns and "v_est" in fast.columns
    timed = run_fmus(exp, fmu_dir=fmu_dir, timing=True)
    np.testing.assert_array_equal(fast.data, timed.data)
    ft = timed.meta["fmu_time"]
    assert set(ft) == {"Trajectory", "HydraulicPlant", "LinearController"}
    assert all(len(v) == exp.n - 1 and np.all(v > 0) for v in ft.values())


def test_master_sets_every_parameter_of_the_fmus(fmu_dir):
    """No FMU parameter is silently left at its start value."""
    for name, ctrl in (("position_sine_4hz", "nonlinear"), ("open_loop_sweep", "p")):
        exp = experiment(get_scenario(name), None, ctrl)
        given = {"Trajectory": trajectory_parameters(exp),
                 "HydraulicPlant": plant_parameters(exp),
                 exp.controller_fmu: controller_parameters(exp)}
        for fmu_name, values in given.items():
            _, md = load_fmu(fmu_path(fmu_name, fmu_dir))
            declared = {v.name for v in md.modelVariables if v.causality == "parameter"}
            # names an FMU may lack while their value is the default (a setting of the
            # other law family, a feature an older FMU does not have)
            optional = dict(slots.OPTIONAL_TRAJECTORY, **slots.OPTIONAL_SETTINGS)
            assert declared <= set(values), f"{fmu_name}: not set {sorted(declared - set(values))}"
            extra = {k for k in set(values) - declared if not (k in optional and values[k] == optional[k])}
            assert not extra, f"{fmu_name}: unknown {extra}"


def test_in_process_runner_is_closed_loop_simulate():
    exp = experiment(get_scenario("step_rise_0.11s"), None, None, None, 0.4)
    rec = run_in_process(exp)
    raw = simulate(exp.P, exp.Pc, exp.Pt, exp.y0, initial_mode(exp), exp.n, exp.Ts, exp.n_sub)
    from hydroservo.closed_loop import COLUMNS
    for c in rec.columns:
        np.testing.assert_array_equal(rec[c], raw[:, COLUMNS.index(c)])


def test_bad_parameter_reaches_the_user_as_the_fmus_message(fmu_dir):
    exp = experiment(get_scenario("position_sine_4hz"), None, None, None, 0.1)
    Pc = exp.Pc.copy()
    Pc[ctl.OBS_F] = -3.0
    with pytest.raises(ParameterError) as exc:
        run_fmus(replace(exp, Pc=Pc), fmu_dir=fmu_dir)
    msg = str(exc.value)
    assert "NonlinearController" in msg and "obs_f = -3.0" in msg and "\n" not in msg
    Pt = exp.Pt.copy()
    Pt[traj.KIND] = 7
    with pytest.raises(ParameterError, match="kind = 7"):
        run_fmus(replace(exp, Pt=Pt), fmu_dir=fmu_dir)
    y0 = exp.y0.copy()
    y0[0] = 5.0
    with pytest.raises(ParameterError, match=r"HydraulicPlant.*x0 = 5\.0"):
        run_fmus(replace(exp, y0=y0), fmu_dir=fmu_dir)
    # instances were freed: the next run works
    assert len(run_fmus(exp, fmu_dir=fmu_dir)) == exp.n


def test_missing_fmu_dir_is_a_bench_error(tmp_path):
    exp = experiment(get_scenario("position_sine_4hz"), None, None, None, 0.1)
    with pytest.raises(BenchError, match="build_fmus.py"):
        run_fmus(exp, fmu_dir=tmp_path)
    with pytest.raises(BenchError, match="no Trajectory.fmu"):
        ensure_fmus(tmp_path)


def test_pythonfmu_fatal_message_is_unwrapped():
    raw = ("Fatal py exception encountered: [doStep] PyObject_CallMethod\n"
           "ParameterError('valve command u = nan is not a finite number')")
    assert _fmu_message(raw) == ("ParameterError", "valve command u = nan is not a finite number")
    kind, msg = _fmu_message("HydraulicPlant 'p': x0 = 5.0 m is outside\n the stroke")
    assert kind is None and msg == "HydraulicPlant 'p': x0 = 5.0 m is outside the stroke"


def test_unit_failure_keeps_warnings_and_raises_on_errors():
    unit = FmuUnit.__new__(FmuUnit)
    unit.name, unit.status = "HydraulicPlant", 0
    unit.log = [(1, "logStatusWarning", "slow"), (3, "logStatusError", "first cause"),
                (3, "logStatusError", "consequence")]
    unit.fail(1, "fmi2DoStep", 0.1)  # a warning: no exception
    assert unit.warnings() == ["slow"]
    with pytest.raises(BenchError, match=r"error in fmi2DoStep at t = 0\.1 s\): first cause"):
        unit.fail(3, "fmi2DoStep", 0.1)


def test_duration_must_be_positive():
    with pytest.raises(BenchError, match="duration"):
        experiment(get_scenario("path"), None, None, None, -1.0)
