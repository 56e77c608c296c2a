"""Plug-in FMUs, scenario files and --set (issue 15): the user's own models and experiments.

- the template PI controller (examples/pi_controller/PIController.py) runs
  against the bench's plant and gives, sample for sample, what the same law
  gives as a stepper of the bench's own Gauss-Seidel driver;
- a third-party FMU (plain ``pythonfmu build`` of a script with its own
  variable names) connects with ``--map`` and its parameter with ``--set``;
- the contract's errors name the variable and what is wrong (missing, wrong
  causality, wrong unit, not in the contract), exit status 2;
- ``--scenario-file`` (errors naming file, line and key) and ``--set``
  (named as in the FMUs, the same numbers in process and through the FMUs).
"""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.experiment.experiment import experiment, run_in_process
from bench.experiment.slots import controller_parameters, plant_parameters, trajectory_parameters
from bench.fmi.freshness import ensure_fmus
from bench.fmi.loop import run_fmus
from bench.schemes import core, drivers

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
pytestmark = pytest.mark.fmu


def _builder():
    spec = importlib.util.spec_from_file_location("build_fmu", EXAMPLES / "build_fmu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def fmu_dir():
    return ensure_fmus(log=lambda *_: None)


@pytest.fixture(scope="module")
def pi_fmu(tmp_path_factory):
    return _builder().build(EXAMPLES / "pi_controller" / "PIController.py",
                            tmp_path_factory.mktemp("pi"))


@pytest.fixture(scope="module")
def third_party_fmu(tmp_path_factory):
    """Built by plain pythonfmu from the user's script, no bench machinery."""
    out = tmp_path_factory.mktemp("third")
    proc = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f",
                           str(EXAMPLES / "third_party" / "ThirdPartyP.py"), "-d", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out / "ThirdPartyP.fmu"


def _bench(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "bench", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


class _PI:
    """The template's law as a stepper of bench.schemes (same arithmetic)."""

    def __init__(self, bus, kP=25.0, Ti=0.2, u_max=1.0):
        self.bus, self.kP, self.Ti, self.u_max, self.integral = bus, kP, Ti, u_max, 0.0

    def step(self, k, t, h):
        row = self.bus.work[k]
        e = float(row[self.bus.col["x_ref"]]) - float(row[self.bus.col["x"]])
        u = self.kP * (e + self.integral / self.Ti)
        row[self.bus.col["u"]] = min(max(u, -self.u_max), self.u_max)
        if row[self.bus.col["u"]] == u:
            self.integral += h * e


def test_template_pi_controller_runs_against_the_plant(pi_fmu, fmu_dir):
    rec = run_fmus("position_sine_2hz", duration=1.0, fmu_dir=fmu_dir,
                   fmus={"controller": pi_fmu})
    assert rec.meta["plug_in_fmus"] == {"controller": str(pi_fmu)}
    assert set(rec.meta["columns_not_provided"]) == {"v_est", "F_d", "a_est"}
    exp = experiment("position_sine_2hz", duration=1.0)
    cols = ("time", "u", "x", "v", "p1", "p2", "F") + tuple(
        "x_ref v_ref a_ref j_ref F_ref F_ref_dot u_ref".split())
    bus = drivers.Bus(cols, exp.n)
    tr = core.CoreTrajectory(bus, exp.Pt)
    plant = core.Rk4Plant(bus, exp.P, exp.Ts, exp.n_sub, exp.y0)
    drivers.gauss_seidel(bus, tr, _PI(bus, u_max=exp.rig["u_max"]), plant,
                         *drivers.uniform_clock(exp.n, exp.Ts))
    for c in ("u", "x", "p1", "p2", "x_ref"):
        np.testing.assert_array_equal(rec[c], bus.data([c])[:, 0], err_msg=c)
    e = rec["x"] - rec["x_ref"]
    assert np.max(np.abs(e[rec["time"] >= 0.5])) < 0.01  # it tracks (PI, 2 Hz, 10 mm)


def test_template_is_built_by_the_bench_machinery(pi_fmu, tmp_path):
    """The template FMU goes through fmubuild (issue 15): the status shim in front of
    pythonfmu's library, documentation/index.html, a model description that fmpy
    validates; and a plain C host runs it with no LD_PRELOAD or PYTHONPATH."""
    import zipfile

    from fmpy.validation import validate_fmu
    with zipfile.ZipFile(pi_fmu) as z:
        names = set(z.namelist())
        doc = z.read("documentation/index.html").decode()
    assert {"binaries/linux64/PIController.so", "binaries/linux64/pythonfmu-export.so",
            "resources/BUILD_DIGEST.txt"} <= names
    assert "PIController" in doc and "user's pythonfmu script" in doc and "Life cycle" not in doc
    assert validate_fmu(str(pi_fmu)) == []
    from interop import tool
    fmusim = tool("fmusim")
    out = tmp_path / "pi.csv"
    proc = subprocess.run(["env", "-i", "PATH=/usr/bin:/bin", str(fmusim), "--interface-type", "cs",
                           "--stop-time", "0.01", "--output-interval", "0.002", "--start-value", "x_ref",
                           "0.6", "--start-value", "x", "0.5", "--output-file", str(out), str(pi_fmu)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = out.read_text().splitlines()
    assert rows[0] == '"time","u"' and float(rows[2].split(",")[1]) == 1.0   # 25 * 0.1 m, saturated


def test_third_party_fmu_with_map_and_set_through_the_cli(third_party_fmu, fmu_dir, tmp_path):
    proc = _bench("run", "position_sine_2hz", "--duration", "1", "--no-plot", "--out", tmp_path,
                  "--controller-fmu", third_party_fmu, "--map", "x=pos", "--map", "x_ref=target",
                  "--map", "u=valve", "--set", "gain=30")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "steady state" in proc.stdout and "plug-in controller ThirdPartyP.fmu" in proc.stdout
    meta = json.loads((tmp_path / "position_sine_2hz.json").read_text())
    assert meta["plug_in_parameters"] == {"controller": {"gain": 30.0}}
    tracking = meta.get("tracking") or meta.get("sidecar", {}).get("tracking")
    assert tracking["steady_state_from"] == pytest.approx(0.5)
    assert 0 < tracking["steady_state_error"] <= tracking["max_error"]
    from bench.traces import read_trace
    tr = read_trace(tmp_path / "position_sine_2hz.csv")
    x, xr, u = (np.asarray(tr.column(c)) for c in ("x", "x_ref", "u"))
    # the trace holds 7 digits: u follows the law with gain 30 (the default 20 is 33 % off)
    np.testing.assert_allclose(u, np.clip(30.0 * (xr - x), -1, 1), rtol=0, atol=1e-4)


@pytest.mark.parametrize("args,message", [
    (["--controller-fmu", "{third}"], "has no variable 'u'; map another variable with --map u=THEIRS"),
    (["--controller-fmu", "{third}", "--map", "u=valve"],
     "input 'pos' of the controller FMU is not in the variable contract"),
    (["--controller-fmu", "{fmus}/HydraulicPlant.fmu"],
     "variable 'u' of the controller FMU HydraulicPlant is input, expected output"),
    (["--plant-fmu", "{fmus}/HydraulicPlant.fmu", "--map", "plant.v=p1"],
     "variable 'p1' (mapped from 'v') of the plant FMU HydraulicPlant has unit 'Pa', the "
     "contract wants 'm/s'"),
    (["--map", "x=pos"], "--map needs --controller-fmu or --plant-fmu"),
    (["--map", "speed=pos", "--controller-fmu", "{third}"], "'speed' is not a contract variable"),
    (["--set", "kq=1"], "--set kq: no parameter 'kq'"),
    (["--set", "x0=0.4"], "'x0' is a parameter of Trajectory and HydraulicPlant"),
    (["--set", "kF=fast"], "--set kF=fast: 'fast' is not a number"),
    (["--set", "HydraulicPlant.kF=1"], "HydraulicPlant has no parameter 'kF'"),
])
def test_contract_and_set_errors_name_the_problem(args, message, third_party_fmu, fmu_dir,
                                                  tmp_path):
    args = [a.format(third=third_party_fmu, fmus=fmu_dir) for a in args]
    proc = _bench("run", "position_sine_2hz", "--duration", "0.1", "--no-plot", "--out",
                  tmp_path, *args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr  # one line, no traceback


def test_set_names_parameters_as_the_fmus_and_runs_the_same_numbers(fmu_dir):
    ov = {"kF": 200.0, "kp": 1.0e6, "amp": 0.02, "HydraulicPlant.beta": 6.0e8}
    exp = experiment("position_sine_6hz", duration=0.4, overrides=ov)
    base = experiment("position_sine_6hz", duration=0.4)
    from hydroservo import controller as ctl
    assert exp.Pc[ctl.KF] == 200.0 and exp.Pc[ctl.KP] == 1.0e6
    params = controller_parameters(exp)
    assert params["kF"] == 200.0 and params["kp"] == 1.0e6
    assert trajectory_parameters(exp)["amp"] == 0.02
    assert plant_parameters(exp)["beta"] == 6.0e8
    assert controller_parameters(exp)["beta"] == controller_parameters(base)["beta"]
    a = run_fmus(exp, fmu_dir=fmu_dir)
    b = run_in_process(exp)
    for c in b.columns:
        np.testing.assert_array_equal(a[c], b[c], err_msg=c)
    assert not np.array_equal(b["u"], run_in_process(base)["u"])
    # a bare plant name changes the rig: the plant and the controller's model copy
    both = experiment("position_sine_6hz", duration=0.4, overrides={"beta": 6.0e8})
    assert plant_parameters(both)["beta"] == controller_parameters(both)["beta"] == 6.0e8


def test_api_takes_scenario_names():
    """run_in_process("position_sine_6hz") used to raise AttributeError."""
    rec = run_in_process("position_sine_6hz", duration=0.1)
    assert len(rec) == 51 and rec.meta["scenario"] == "position_sine_6hz"


USER_SCENARIOS = """\
# my own scenarios
[scenario.my_sine]
description = "5 mm at 3 Hz"
trajectory = "sine"
x0 = 0.5
amp = 0.005
freq = 3.0
controller = "nonlinear"
duration = 1.0
"""


def test_scenario_file_runs_and_its_errors_name_file_line_and_key(tmp_path):
    good = tmp_path / "mine.toml"
    good.write_text(USER_SCENARIOS)
    proc = _bench("run", "my_sine", "--scenario-file", good, "--in-process", "--no-plot",
                  "--out", tmp_path / "o")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "my_sine: position tracking error" in proc.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text(USER_SCENARIOS.replace("amp = 0.005", "ampl = 0.005"))
    proc = _bench("run", "my_sine", "--scenario-file", bad, "--in-process", "--no-plot")
    assert proc.returncode == 2
    assert f"{bad}:6: scenario my_sine: unknown key 'ampl'" in proc.stderr, proc.stderr
    bad.write_text(USER_SCENARIOS.replace("duration = 1.0", 'duration = "long"'))
    proc = _bench("run", "my_sine", "--scenario-file", bad, "--in-process", "--no-plot")
    assert proc.returncode == 2
    assert f"{bad}:9: scenario my_sine: key 'duration' = 'long' must be a number" in proc.stderr
    proc = _bench("run", "other", "--scenario-file", good, "--in-process", "--no-plot")
    assert proc.returncode == 2 and "no scenario 'other'" in proc.stderr and "my_sine" in proc.stderr


def test_check_perf_and_ssp_take_plug_in_fmus(pi_fmu, fmu_dir, tmp_path):
    """The bench's own plant through --plant-fmu passes the reference check (it follows
    the contract); the template PI runs in perf and is packed into an SSP that
    fmpy.simulate_ssp runs with the parameters applied."""
    proc = _bench("check", "--only", "force_sine_20hz", "--plant-fmu", fmu_dir / "HydraulicPlant.fmu")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "plug-in plant" in proc.stdout and "0 of 1 reference(s) failed" in proc.stdout
    proc = _bench("perf", "--repeats", "1", "--duration", "0.5", "--controller-fmu", pi_fmu)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "FMI loop (3 FMUs through fmpy)" in proc.stdout
    from bench.interop import cosim, ssp
    path, exp = ssp.write_ssp("position_sine_2hz", tmp_path / "pi.ssp", duration=1.0,
                              fmus={"controller": pi_fmu}, extra={"controller": {"Ti": 0.1}})
    import zipfile
    assert "resources/PIController.fmu" in zipfile.ZipFile(path).namelist()
    names = {p.name: p.value for p in ssp.fmpy_parameter_set(path).parameters}
    assert names["PIController.Ti"] == "0.1" and "PIController.kF" not in names
    res = cosim.run_fmpy_ssp(path, exp, {"controller": pi_fmu})
    assert np.max(np.abs(res["x"] - res["x_ref"])[res["time"] >= 0.5]) < 0.01
