"""The FMI 2.0 co-simulation FMUs (build_fmus.py / fmubuild, fmu_src/fmi2/*.py) through fmpy.

The FMUs are built once per session into a temporary folder by a
``build_fmus.py`` subprocess (the script modules must never be imported into
this process: pythonfmu finds an FMU's class by module name, so an imported
source module would shadow the FMU's copy).  This process loads each freshly
built FMU for the first time, so no stale module can run (docs: fmi.md).
"""
import ctypes
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402
from hydroservo import closed_loop  # noqa: E402
from hydroservo import controller as ctl  # noqa: E402
from hydroservo import trajectory as tr  # noqa: E402
from hydroservo.plant import Plant, equilibrium_pressures  # noqa: E402
from hydroservo.rig import nominal_rig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODELS = ["HydraulicPlant", "NonlinearController", "LinearController", "Trajectory"]
if (ROOT / "fmu_src" / "fmi2" / "HydraulicRig.py").exists():
    MODELS.append("HydraulicRig")
TS = 0.002

#: Variables of docs/INTERFACES.md: (inputs, outputs, parameters) per model.  The
#: controller settings are those of the core's table (hydroservo.controller.
#: CONTROLLER_SETTINGS) that the law family uses: a setting added there appears here.
PLANT_PARAMS = ["stroke", "bore", "rod", "V10", "V20", "mass", "ps", "pr", "beta", "c1", "c2",
                "c3", "c4", "u_max", "coulomb_pos", "coulomb_neg", "viscous", "dp_lam",
                "p_floor", "n_sub", "x0", "v0", "p1_0", "p2_0"]
LINEAR_ONLY = {"kP", "kV"}
NONLINEAR_ONLY = {"kF", "kp", "kv", "law", "friction", "v_eps", "dp_min", "sampling"}
SETTINGS = [s.name for s in ctl.CONTROLLER_SETTINGS]
CONTRACT = {
    "HydraulicPlant": (["u"], ["x", "v", "p1", "p2", "F"], PLANT_PARAMS),
    "NonlinearController": (
        ["x", "p1", "p2", "x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot"],
        ["u", "v_est", "a_est", "F", "F_d"],
        ["stroke", "bore", "rod", "V10", "V20", "mass", "ps", "pr", "beta", "c1", "c2", "c3",
         "c4", "u_max", "coulomb_pos", "coulomb_neg"]
        + [n for n in SETTINGS if n not in LINEAR_ONLY]
        + [f"g_v_{i}" for i in range(8)] + [f"g_f_{i}" for i in range(8)]),
    "LinearController": (["x", "x_ref", "v_ref", "u_ref"], ["u", "v_est"],
                         ["u_max"] + [n for n in SETTINGS if n not in NONLINEAR_ONLY]),
    "Trajectory": ([], list(tr.OUTPUTS),
                   ["kind", "x0", "amp", "freq", "f0", "famp", "ffreq", "n_moves"]
                   + [f"move_{k}_{i}" for i in range(16) for k in ("t", "d", "T")]
                   + ["u_off", "u_amp", "u_f0", "u_f1", "u_T", "u_prbs", "u_prbs_dt"]),
}
RIG_EFFECTS = ["spool_fn", "spool_zeta", "spool_rate", "line_f", "line_zeta", "line_frac",
               "breakaway_pos", "breakaway_neg", "v_stribeck", "leak_C", "u_overlap",
               "air_frac", "air_kappa", "p_atm", "supply_droop", "v_smooth", "lugre_sigma0", "lugre_sigma1"]
RIG_SENSORS = ["noise_x", "noise_p", "adc_bits", "position_range", "pressure_range", "delay",
               "seed"]
CONTRACT["HydraulicRig"] = (["u"], ["x", "v", "p1", "p2", "F", "x_true", "p1_true", "p2_true"],
                            PLANT_PARAMS + RIG_EFFECTS + RIG_SENSORS)
INTEGERS = {"n_sub", "kind", "n_moves", "adc_bits", "delay", "seed"} | {
    s.name for s in ctl.CONTROLLER_SETTINGS if s.integer}


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    proc = subprocess.run([sys.executable, str(ROOT / "build_fmus.py"), "--out", str(out), *MODELS],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return {m: out / f"{m}.fmu" for m in MODELS}


# fmpy.logging.addLoggerProxy keeps ONE static logger for the process: every
# proxied callback struct sends its messages to the Python logger registered
# last, and once that ctypes callback is garbage-collected the next message of
# any FMU calls freed memory.  So: one logger for the session, dispatching on
# componentEnvironment to the instance's list.
_LOGS = {}


def _dispatch(env, inst, status, category, message):
    _LOGS.setdefault(env or 0, []).append((status, (category or b"").decode(), message.decode()))


_LOGGER = None


def _callbacks(env):
    global _LOGGER
    from fmpy import calloc, free
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    from fmpy.logging import addLoggerProxy
    if _LOGGER is None:
        _LOGGER = (fmi2CallbackLoggerTYPE(_dispatch), fmi2CallbackAllocateMemoryTYPE(calloc),
                   fmi2CallbackFreeMemoryTYPE(free))
    cb = fmi2CallbackFunctions()
    cb.logger, cb.allocateMemory, cb.freeMemory = _LOGGER
    cb.componentEnvironment = env
    addLoggerProxy(ctypes.byref(cb))
    return cb


class Fmu:
    """An fmpy FMU2Slave with its variables by name and the log captured."""

    _count = 0

    def __init__(self, path, name="inst", logging_on=False):
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.dir = extract(str(path))
        Fmu._count += 1
        self.log = _LOGS.setdefault(Fmu._count, [])
        self._cb = _callbacks(Fmu._count)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate(callbacks=self._cb, loggingOn=logging_on)

    def vr(self, names):
        return [self.vars[n].valueReference for n in names]

    def set(self, **values):
        for name, val in values.items():
            v = self.vars[name]
            if v.type == "Integer":
                self.fmu.setInteger([v.valueReference], [int(val)])
            else:
                self.fmu.setReal([v.valueReference], [float(val)])

    def get(self, *names):
        return self.fmu.getReal(self.vr(names))

    def init(self, start=0.0, **params):
        self.fmu.setupExperiment(startTime=start)
        self.fmu.enterInitializationMode()
        self.set(**params)
        self.fmu.exitInitializationMode()
        return self

    def errors(self):
        return [m for s, _, m in self.log if s >= 3]

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture
def open_fmu(fmus):
    opened = []

    def _open(model, name="inst", **kw):
        f = Fmu(fmus[model], name, **kw)
        opened.append(f)
        return f

    yield _open
    for f in opened:
        try:
            f.fmu.freeInstance()
        except Exception:
            pass
        shutil.rmtree(f.dir, ignore_errors=True)


def u_sequence(n, seed=1):
    """A command sequence with saturation, sign changes and rests."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1.2, 1.2, n // 50 + 1), 50)[:n] * (rng.random(n) > 0.05)
    u[n // 3:n // 3 + 200] = 0.0
    return u


# --- model description -------------------------------------------------------------
@pytest.mark.parametrize("model", MODELS)
def test_validates_with_zero_problems(fmus, model):
    assert validate_fmu(str(fmus[model])) == []


@pytest.mark.parametrize("model", MODELS)
def test_model_description(fmus, model):
    md = read_model_description(str(fmus[model]))
    assert md.modelName == model and md.coSimulation.modelIdentifier == model
    cs = md.coSimulation
    assert cs.needsExecutionTool is False
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert cs.canHandleVariableCommunicationStepSize
    de = md.defaultExperiment
    assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (0.0, 10.0, TS)
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        assert v.start is not None, v.name
        if v.type == "Real":
            assert v.unit in units, v.name
        else:
            assert v.type == "Integer" and v.name in INTEGERS, v.name
            assert v.variability in ("fixed", "discrete"), v.name
        if v.causality == "parameter":
            assert v.variability == "fixed", v.name
        if v.causality == "output":
            assert v.initial == "exact", v.name
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [u.variable for u in md.outputs] == outputs
    assert all(u.dependencies == [] for u in md.outputs)  # no direct feedthrough


@pytest.mark.parametrize("model", MODELS)
def test_variables_are_the_contract(fmus, model):
    md = read_model_description(str(fmus[model]))
    by = {c: [v.name for v in md.modelVariables if v.causality == c]
          for c in ("input", "output", "parameter")}
    inputs, outputs, params = CONTRACT[model]
    assert by["input"] == inputs
    assert by["output"] == outputs
    assert sorted(by["parameter"]) == sorted(params)


def test_plant_parameters_from_core_tables(fmus):
    from hydroservo.parameters import PLANT_PARAMETERS
    table = {p.name: p for p in PLANT_PARAMETERS}
    md = read_model_description(str(fmus["HydraulicPlant"]))
    checked = 0
    for v in md.modelVariables:
        if v.name in table:
            assert (v.unit, v.description) == (table[v.name].unit, table[v.name].description)
            checked += 1
    assert checked == 17  # all but bore, rod, n_sub and the initial state


# --- the plant ------------------------------------------------------------------------
def test_plant_start_values_are_the_core_defaults(fmus):
    md = read_model_description(str(fmus["HydraulicPlant"]))
    start = {v.name: float(v.start) for v in md.modelVariables if v.type == "Real"}
    P = nominal_rig().plant_vector()
    pe1, pe2 = equilibrium_pressures(P)
    assert (start["p1_0"], start["p2_0"]) == (pe1, pe2)  # exact: repr in the XML
    assert start["x0"] == start["x"] == nominal_rig()["stroke"] / 2
    for k, v in nominal_rig().values.items():
        if k in start:
            assert start[k] == v


def test_plant_equals_core_bit_for_bit(open_fmu):
    f = open_fmu("HydraulicPlant").init()
    ref = Plant(nominal_rig().plant_vector(), Ts=TS)
    names = ("x", "v", "p1", "p2", "F")
    assert f.get(*names) == list(ref.outputs())
    vr_u, vr_out = f.vr(["u"]), f.vr(names)
    for k, u in enumerate(u_sequence(3000)):
        f.fmu.setReal(vr_u, [u])
        f.fmu.doStep(k * TS, TS)
        ref.step(u)
        got = f.fmu.getReal(vr_out)
        assert got == list(ref.outputs()), f"sample {k}"
    assert ref.mode in (-1, 0, 1)


def test_plant_parameters_are_applied(open_fmu):
    changes = dict(mass=300.0, ps=5.0e6, bore=0.06, coulomb_pos=250.0, viscous=50.0)
    f = open_fmu("HydraulicPlant").init(x0=0.3, v0=0.01, p1_0=1.5e6, p2_0=2.0e6, n_sub=7,
                                        dp_lam=2.0e5, **changes)
    P = nominal_rig().with_values(**changes).plant_vector()
    from hydroservo.parameters import DP_LAM
    P[DP_LAM] = 2.0e5
    ref = Plant(P, Ts=TS, n_sub=7, x0=0.3, v0=0.01, p1_0=1.5e6, p2_0=2.0e6)
    for k, u in enumerate(u_sequence(500, seed=3)):
        f.set(u=u)
        f.fmu.doStep(k * TS, TS)
        ref.step(u)
    assert f.get("x", "v", "p1", "p2", "F") == list(ref.outputs())


def test_plant_variable_step_size(open_fmu):
    f = open_fmu("HydraulicPlant").init()
    ref = Plant(nominal_rig().plant_vector(), Ts=TS)
    t = 0.0
    for h in (0.002, 0.001, 0.001, 0.0005, 0.004):
        f.set(u=0.2)
        f.fmu.doStep(t, h)
        t += h
        ref.Ts = h
        from hydroservo.plant import substeps
        ref.n_sub = substeps(ref.P, h)
        ref.step(0.2)
        assert f.get("x", "v", "p1", "p2") == list(ref.outputs()[:4])


@pytest.mark.parametrize("name, value, fragment", [
    ("beta", 0.0, "beta = 0.0"),
    ("beta", -1.0e9, "beta = -1000000000.0"),
    ("beta", 1.0e3, "beta = 1000.0"),            # positive but outside the documented range
    ("mass", 0.0, "mass = 0.0"),
    ("mass", -5.0, "mass = -5.0"),
    ("x0", 1.5, "x0 = 1.5"),
    ("x0", -0.01, "x0 = -0.01"),
    ("rod", 0.06, "rod = 0.06"),
    ("ps", float("nan"), "ps = nan"),
    ("p1_0", float("inf"), "p1_0 = inf"),
    ("n_sub", -1, "n_sub = -1"),
])
def test_bad_parameter_is_fmi2error_naming_it(open_fmu, name, value, fragment):
    f = open_fmu("HydraulicPlant", "bad")
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    f.set(**{name: value})
    with pytest.raises(FMICallException) as exc:
        f.fmu.exitInitializationMode()
    assert exc.value.status == 3  # fmi2Error, not fatal
    errors = f.errors()
    assert len(errors) == 1 and fragment in errors[0] and "HydraulicPlant 'bad'" in errors[0], f.log
    # the instance stays usable: doStep reports the failed state, again as fmi2Error
    with pytest.raises(FMICallException) as exc:
        f.fmu.doStep(0.0, TS)
    assert exc.value.status == 3


def test_nan_command_is_fmi2error(open_fmu):
    f = open_fmu("HydraulicPlant").init()
    f.set(u=0.1)
    f.fmu.doStep(0.0, TS)
    before = f.get("x", "v", "p1", "p2")
    f.set(u=float("nan"))
    with pytest.raises(FMICallException) as exc:
        f.fmu.doStep(TS, TS)
    assert exc.value.status == 3
    assert any("u = nan" in m and "t = 0.002" in m for m in f.errors()), f.log
    assert f.get("x", "v", "p1", "p2") == before  # state untouched


def test_setting_an_output_is_an_error_logged_with_logging_off(open_fmu):
    quiet = open_fmu("HydraulicPlant", "quiet", logging_on=False).init()
    with pytest.raises(FMICallException) as exc:
        quiet.fmu.setReal(quiet.vr(["x"]), [1.0])  # output: not settable
    assert exc.value.status == 3
    assert len(quiet.errors()) == 1 and "setReal not allowed" in quiet.errors()[0]
    assert quiet.errors()[0].endswith(" x")


def test_setting_a_fixed_parameter_after_initialization_is_an_error(open_fmu):
    f = open_fmu("HydraulicPlant").init()
    with pytest.raises(FMICallException) as exc:
        f.fmu.setReal(f.vr(["mass"]), [100.0])
    assert exc.value.status == 3 and "mass" in f.errors()[-1]
    f.set(u=0.1)  # inputs still are
    f.fmu.doStep(0.0, TS)


# --- controllers and trajectory ------------------------------------------------------------
def controller_inputs(n, seed=2):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * TS
    x = 0.61 + 0.05 * np.sin(2 * np.pi * t) + 1e-5 * rng.standard_normal(n)
    p1 = 2.0e6 + 3e5 * np.sin(3 * t) + 1e3 * rng.standard_normal(n)
    p2 = 2.7e6 - 2e5 * np.sin(3 * t) + 1e3 * rng.standard_normal(n)
    return x, p1, p2


@pytest.mark.parametrize("law, friction", [(0, 1), (0, 0), (0, 2), (1, 1)])
def test_nonlinear_controller_equals_core(open_fmu, law, friction):
    f = open_fmu("NonlinearController").init(law=law, friction=friction, kF=120.0, g_f_3=-600.0)
    Pt = tr.sine(0.61, 0.05, 1.0) if law == 0 else tr.force_sine(0.61, 0.0, 2000.0, 2.0)
    Pc = ctl.controller_vector(nominal_rig(), law=law, friction=friction, kF=120.0,
                               table_f=[*ctl.DEFAULT_TABLE_F[:3], -600.0, *ctl.DEFAULT_TABLE_F[4:]])
    Pc[ctl.C_TS] = TS
    cs = ctl.new_state()
    ref = np.zeros(7)
    names = ["x", "p1", "p2", "x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot"]
    vr_in, vr_out = f.vr(names), f.vr(["u", "v_est", "a_est", "F", "F_d"])
    for k, (x, p1, p2) in enumerate(zip(*controller_inputs(1000))):
        tr.evaluate(k * TS, Pt, ref)
        f.fmu.setReal(vr_in, [x, p1, p2, *ref[:6]])
        f.fmu.doStep(k * TS, TS)
        u = ctl.control(x, p1, p2, ref, Pc, cs)
        got = f.fmu.getReal(vr_out)
        assert got == [u, cs[ctl.S_VHAT], cs[ctl.S_AHAT], cs[ctl.S_F], cs[ctl.S_FD]], k


@pytest.mark.parametrize("kV", [0.0, 0.4])
def test_linear_controller_equals_core(open_fmu, kV):
    f = open_fmu("LinearController").init(kP=15.0, kV=kV, u_max=0.8)
    law = ctl.P_LAW if kV == 0 else ctl.PD_LAW
    Pc = ctl.controller_vector(nominal_rig().with_values(u_max=0.8), law=law, kP=15.0, kV=kV)
    Pc[ctl.C_TS] = TS
    cs = ctl.new_state()
    Pt = tr.with_command(tr.sine(0.61, 0.1, 2.0), u_off=0.01, u_amp=0.05, f0=1.0, f1=5.0, T=1.0)
    ref = np.zeros(7)
    vr_in, vr_out = f.vr(["x", "x_ref", "v_ref", "u_ref"]), f.vr(["u", "v_est"])
    x_seq = controller_inputs(800)[0]
    for k, x in enumerate(x_seq):
        tr.evaluate(k * TS, Pt, ref)
        f.fmu.setReal(vr_in, [x, ref[0], ref[1], ref[6]])
        f.fmu.doStep(k * TS, TS)
        u = ctl.control(x, 0.0, 0.0, ref, Pc, cs)
        assert f.fmu.getReal(vr_out) == [u, cs[ctl.S_VHAT]], k


def test_controller_bad_settings_are_errors(open_fmu):
    for params, fragment in [({"law": 2}, "law = 2"), ({"friction": 5}, "friction = 5"),
                             ({"obs_f": 0.0}, "obs_f = 0.0"), ({"g_v_3": 1.0}, "increase"),
                             ({"beta": -1.0}, "beta = -1.0"), ({"u_max": 1.5}, "u_max = 1.5")]:
        f = open_fmu("NonlinearController", "c")
        f.fmu.setupExperiment(startTime=0.0)
        f.fmu.enterInitializationMode()
        f.set(**params)
        with pytest.raises(FMICallException) as exc:
            f.fmu.exitInitializationMode()
        assert exc.value.status == 3 and fragment in f.errors()[0], (params, f.log)


def test_controller_nan_input_is_error(open_fmu):
    f = open_fmu("NonlinearController").init()
    f.set(x=float("nan"), p1=2e6, p2=2.7e6)
    with pytest.raises(FMICallException) as exc:
        f.fmu.doStep(0.0, TS)
    assert exc.value.status == 3 and "nan" in f.errors()[0]


@pytest.mark.parametrize("params, Pt", [
    ({}, tr.sine(0.61, 0.1, 1.0)),
    ({"kind": 0, "x0": 0.5, "amp": 0.2, "freq": 3.0, "u_off": 0.1, "u_amp": 0.2, "u_f0": 1.0,
      "u_f1": 8.0, "u_T": 2.0},
     tr.with_command(tr.sine(0.5, 0.2, 3.0), 0.1, 0.2, 1.0, 8.0, 2.0)),
    ({"kind": 1, "x0": 0.2, "n_moves": 2, "move_t_0": 0.1, "move_d_0": 0.5, "move_T_0": 0.8,
      "move_t_1": 1.0, "move_d_1": -0.3, "move_T_1": 0.5},
     tr.moves(0.2, [(0.1, 0.5, 0.8), (1.0, -0.3, 0.5)])),
    ({"kind": 2, "x0": 0.3, "f0": 100.0, "famp": 500.0, "ffreq": 2.0},
     tr.force_sine(0.3, 100.0, 500.0, 2.0)),
])
def test_trajectory_outputs_at_the_current_time(open_fmu, params, Pt):
    t0 = 0.25
    f = open_fmu("Trajectory").init(start=t0, **params)
    out = np.zeros(7)
    tr.evaluate(t0, Pt, out)
    assert f.get(*tr.OUTPUTS) == out.tolist()
    t = t0
    for k in range(700):
        f.fmu.doStep(t, TS)
        t = t0 + (k + 1) * TS
        tr.evaluate(t0 + (k + 1) * TS, Pt, out)  # on the sample grid, like the in-process loop
        assert f.get(*tr.OUTPUTS) == out.tolist(), k


def test_trajectory_bad_settings_are_errors(open_fmu):
    for params, fragment in [({"kind": 3}, "kind = 3"), ({"kind": 1, "n_moves": 17}, "n_moves = 17"),
                             ({"kind": 1, "n_moves": 1, "move_T_0": 0.0}, "rise time"),
                             ({"amp": float("nan")}, "amp = nan")]:
        f = open_fmu("Trajectory", "t")
        f.fmu.setupExperiment(startTime=0.0)
        f.fmu.enterInitializationMode()
        f.set(**params)
        with pytest.raises(FMICallException) as exc:
            f.fmu.exitInitializationMode()
        assert exc.value.status == 3 and fragment in f.errors()[0], (params, f.log)


# --- the loop of three FMUs ------------------------------------------------------------------
def run_loop(traj, ctrl, plant, n):
    refs = ["x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot"]
    t_out, p_out = traj.vr(refs), plant.vr(["x", "p1", "p2"])
    c_in = ctrl.vr(["x", "p1", "p2"] + refs)
    c_u, p_u = ctrl.vr(["u"]), plant.vr(["u"])
    rows = []
    for k in range(n):
        t = k * TS
        r = traj.fmu.getReal(t_out)
        y = plant.fmu.getReal(p_out)
        ctrl.fmu.setReal(c_in, y + r)
        ctrl.fmu.doStep(t, TS)
        u = ctrl.fmu.getReal(c_u)
        plant.fmu.setReal(p_u, u)
        plant.fmu.doStep(t, TS)
        traj.fmu.doStep(t, TS)
        rows.append((u[0], *y, *r))
    return np.array(rows)


def test_closed_loop_of_fmus_equals_in_process(open_fmu):
    traj = open_fmu("Trajectory").init(amp=0.2, freq=2.0)
    ctrl = open_fmu("NonlinearController").init()
    plant = open_fmu("HydraulicPlant").init()
    n = 1500
    rows = run_loop(traj, ctrl, plant, n)
    rig = nominal_rig()
    P = rig.plant_vector()
    Pc = ctl.controller_vector(rig)
    ref = Plant(P, Ts=TS)
    rec = closed_loop.simulate(P, Pc, tr.sine(0.61, 0.2, 2.0), ref.y.copy(), ref.mode, n, TS,
                               ref.n_sub)
    col = {c: i for i, c in enumerate(closed_loop.COLUMNS)}
    np.testing.assert_allclose(rows[:, 0], rec[:, col["u"]], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows[:, 1], rec[:, col["x"]], rtol=1e-9, atol=0)
    np.testing.assert_allclose(rows[:, 2:4], rec[:, [col["p1"], col["p2"]]], rtol=1e-9)
    # the FMU evaluates at t + h, the in-process loop at k*Ts: rounding only
    np.testing.assert_allclose(rows[:, 4], rec[:, col["x_ref"]], rtol=1e-14)


# --- FMU state ---------------------------------------------------------------------------------
def drive(f, model, k0, n):
    """n steps from sample k0 with model-appropriate inputs; all Real outputs per step."""
    outs = [v.name for v in f.md.modelVariables if v.causality == "output"]
    res = []
    for k in range(k0, k0 + n):
        t = k * TS
        if model in ("HydraulicPlant", "HydraulicRig"):
            f.set(u=0.3 * math.sin(7 * t))
        elif model == "NonlinearController":
            f.set(x=0.61 + 0.01 * math.sin(5 * t), p1=2.0e6 + 1e5 * math.sin(3 * t), p2=2.7e6,
                  x_ref=0.62)
        elif model == "LinearController":
            f.set(x=0.61 + 0.01 * math.sin(5 * t), x_ref=0.62, v_ref=0.01)
        f.fmu.doStep(t, TS)
        res.append(f.get(*outs))
    return res


@pytest.mark.parametrize("model", MODELS)
def test_fmu_state_get_set_and_serialize(open_fmu, model):
    f = open_fmu(model, "a").init()
    drive(f, model, 0, 150)
    state = f.fmu.getFMUstate()
    first = drive(f, model, 150, 200)
    f.fmu.setFMUstate(state)
    assert drive(f, model, 150, 200) == first
    f.fmu.setFMUstate(state)  # a state can be restored twice
    assert drive(f, model, 150, 200) == first
    blob = f.fmu.serializeFMUstate(state)
    f.fmu.freeFMUstate(state)
    json.loads(bytes(blob))  # JSON: portable, floats exact
    g = open_fmu(model, "b").init()
    g.fmu.setFMUstate(g.fmu.deSerializeFMUstate(blob))
    assert drive(g, model, 150, 200) == first
    assert not f.errors() and not g.errors()


def test_fmu_state_restores_a_failed_plant(open_fmu):
    f = open_fmu("HydraulicPlant").init()
    drive(f, "HydraulicPlant", 0, 20)
    state = f.fmu.getFMUstate()
    expected = drive(f, "HydraulicPlant", 20, 5)
    f.fmu.setFMUstate(state)
    f.set(u=float("nan"))
    with pytest.raises(FMICallException):
        f.fmu.doStep(20 * TS, TS)
    f.fmu.setFMUstate(state)
    assert drive(f, "HydraulicPlant", 20, 5) == expected


def test_bad_serialized_state_is_an_error(open_fmu):
    f = open_fmu("HydraulicPlant").init()
    st = f.fmu.deSerializeFMUstate(b"not json")
    with pytest.raises(FMICallException) as exc:
        f.fmu.setFMUstate(st)
    assert exc.value.status == 3 and "cannot restore" in f.errors()[0]


# --- instances ----------------------------------------------------------------------------------
def test_two_instances_are_independent(open_fmu):
    a = open_fmu("HydraulicPlant", "a").init()
    b = open_fmu("HydraulicPlant", "b").init(x0=0.2, mass=200.0)
    ra = Plant(nominal_rig().plant_vector(), Ts=TS)
    rb = Plant(nominal_rig().with_values(mass=200.0).plant_vector(), Ts=TS, x0=0.2)
    ua, ub = u_sequence(400, 5), u_sequence(400, 6)
    for k in range(400):
        a.set(u=ua[k])
        b.set(u=ub[k])
        a.fmu.doStep(k * TS, TS)
        b.fmu.doStep(k * TS, TS)
        ra.step(ua[k])
        rb.step(ub[k])
    assert a.get("x", "v", "p1", "p2") == list(ra.outputs()[:4])
    assert b.get("x", "v", "p1", "p2") == list(rb.outputs()[:4])
    c1 = open_fmu("NonlinearController", "c1").init()
    c2 = open_fmu("NonlinearController", "c2").init(kF=50.0)
    for k in range(50):
        c1.set(x=0.61 + 1e-3 * k, p1=2e6, p2=2.7e6, x_ref=0.7)
        c1.fmu.doStep(k * TS, TS)
    c2.set(x=0.61, p1=2e6, p2=2.7e6, x_ref=0.7)
    c2.fmu.doStep(0.0, TS)
    assert c2.get("v_est") == [0.0]  # its observer just started, unlike c1's
    assert c1.get("v_est")[0] != 0.0


def test_fmu_is_self_contained(fmus, tmp_path):
    """Without an importable hydroservo the FMU runs its bundled copy."""
    script = textwrap.dedent(f"""
        import sys
        sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]
        try:
            import hydroservo
            raise SystemExit('hydroservo importable: ' + hydroservo.__file__)
        except ImportError:
            pass
        from fmpy import simulate_fmu
        r = simulate_fmu({str(fmus['HydraulicPlant'])!r}, stop_time=0.01, output_interval=0.002,
                         input=None, start_values={{'u': 0.2}})
        import hydroservo
        print(hydroservo.__file__)
        print(r['x'][-1])
    """)
    env = dict(os.environ, HYDROSERVO_NO_JIT="1")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    path, x = proc.stdout.split()[-2:]
    assert "resources" in path and "fmu_src" not in path
    ref = Plant(nominal_rig().plant_vector(), Ts=TS)
    for _ in range(5):
        ref.step(0.2)
    assert float(x) == pytest.approx(ref.outputs()[0], rel=1e-12)


# --- performance --------------------------------------------------------------------------------
def test_raw_ctypes_loop_tracks(open_fmu, capsys):
    """The three-FMU loop through raw ctypes calls (as bench.fmi.loop does) tracks its
    reference; its speed is printed (the benchmark is `python -m bench perf`)."""
    traj = open_fmu("Trajectory").init()
    ctrl = open_fmu("NonlinearController").init()
    plant = open_fmu("HydraulicPlant").init()
    refs = ["x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot"]

    def arr(names, f):
        return (ctypes.c_uint * len(names))(*f.vr(names))

    t_out, p_out = arr(refs, traj), arr(["x", "p1", "p2"], plant)
    c_in, c_u, p_u = arr(["x", "p1", "p2"] + refs, ctrl), arr(["u"], ctrl), arr(["u"], plant)
    buf = (ctypes.c_double * 9)()
    rbuf = (ctypes.c_double * 6).from_buffer(buf, 3 * 8)
    ub = (ctypes.c_double * 1)()
    T, C, P = traj.fmu, ctrl.fmu, plant.fmu
    n = 5000
    best = math.inf
    for rep in range(2):
        t0 = time.perf_counter()
        for k in range(rep * n, rep * n + n):
            t = k * TS
            T.fmi2GetReal(T.component, t_out, 6, rbuf)
            P.fmi2GetReal(P.component, p_out, 3, buf)
            C.fmi2SetReal(C.component, c_in, 9, buf)
            C.fmi2DoStep(C.component, t, TS, 1)
            C.fmi2GetReal(C.component, c_u, 1, ub)
            P.fmi2SetReal(P.component, p_u, 1, ub)
            P.fmi2DoStep(P.component, t, TS, 1)
            T.fmi2DoStep(T.component, t, TS, 1)
        best = min(best, time.perf_counter() - t0)
    with capsys.disabled():
        print(f"\n  3-FMU loop: 10 s simulated in {best:.3f} s = {10 / best:.0f}x real time")
    # Speed is measured by `python -m bench perf`, not asserted here (issue 17): a timed
    # assertion fails on a loaded machine.  What the raw-ctypes loop must do is close the
    # loop: the default sine (0.1 m at 1 Hz, 0.63 m/s peak) exceeds the valve's 0.37 m/s, so
    # the piston lags, but stays within 3 cm of x_ref; a miswired loop runs into a stop.
    assert math.isfinite(buf[0]) and abs(buf[0] - rbuf[0]) < 0.03, (buf[0], rbuf[0])


@pytest.mark.parametrize("model", MODELS)
def test_many_instantiations_keep_the_script_module_alive(fmus, model):
    """pythonfmu 0.7.0 steals a reference to the script module's globals at
    every fmi2Instantiate (hydroservo_fmi2.hold_globals); 25 instances in a row."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(fmus[model]))
    where = extract(str(fmus[model]))
    counts = []
    for i in range(25):
        f = FMU2Slave(guid=md.guid, unzipDirectory=where, modelIdentifier=model,
                      instanceName=f"n{i}")
        f.instantiate()
        counts.append(sys.getrefcount(sys.modules[model].__dict__))
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        f.doStep(0.0, TS)
        f.terminate()
        f.fmu = None
        f.fmi2FreeInstance(f.component)
    shutil.rmtree(where, ignore_errors=True)
    assert counts == sorted(counts), counts


# --- the rig emulator -----------------------------------------------------------------------------
needs_rig = pytest.mark.skipif("HydraulicRig" not in MODELS, reason="no fmu_src/fmi2/HydraulicRig.py")


@needs_rig
def test_rig_effect_parameters_from_core_table(fmus):
    from hydroservo.parameters import EFFECTS_OFF, PLANT_PARAMETERS
    table = {p.name: p for p in PLANT_PARAMETERS}
    md = read_model_description(str(fmus["HydraulicRig"]))
    var = {v.name: v for v in md.modelVariables}
    assert not [n for n in var if n.startswith(("line_L", "line_R"))]  # derived, not parameters
    for name in RIG_EFFECTS:
        assert (var[name].unit, var[name].description) == (table[name].unit, table[name].description)
        expected = EFFECTS_OFF.get(name, nominal_rig()["coulomb_pos"])
        assert float(var[name].start) == expected, name


@needs_rig
def test_rig_with_effects_and_sensors_off_equals_plant_bit_for_bit(open_fmu):
    rig = open_fmu("HydraulicRig").init()
    plant = open_fmu("HydraulicPlant").init()
    names = ["x", "v", "p1", "p2", "F"]
    assert rig.get(*names) == plant.get(*names)
    assert rig.get("x_true", "p1_true", "p2_true") == plant.get("x", "p1", "p2")
    for k, u in enumerate(u_sequence(2000, seed=9)):
        rig.set(u=u)
        plant.set(u=u)
        rig.fmu.doStep(k * TS, TS)
        plant.fmu.doStep(k * TS, TS)
        assert rig.get(*names) == plant.get(*names), k
    assert rig.get("x_true", "p1_true", "p2_true") == plant.get("x", "p1", "p2")


EFFECTS_ON = dict(spool_fn=120.0, spool_zeta=0.6, line_f=195.0, line_zeta=0.03, line_frac=0.8,
                  breakaway_pos=800.0, breakaway_neg=600.0, v_stribeck=0.01, leak_C=1e-12,
                  u_overlap=0.02, air_frac=0.01, supply_droop=0.05)


@needs_rig
@pytest.mark.parametrize("friction", [{}, {"lugre_sigma0": 4e6, "lugre_sigma1": 5e4}],
                         ids=["karnopp", "lugre"])
def test_rig_effects_equal_core_plant(open_fmu, friction):
    """Every effect on (and LuGre pre-sliding friction, one more state): the FMU is the core plant."""
    from hydroservo.parameters import plant_vector
    from hydroservo.plant import state_size, substeps
    effects = {**EFFECTS_ON, **friction}
    f = open_fmu("HydraulicRig", "-".join(friction) or "karnopp").init(**effects)
    pv = nominal_rig().plant_values()
    pv.update(effects)
    P = plant_vector(pv)
    ref = Plant(P, Ts=TS)
    assert ref.n_sub == substeps(ref.P, TS) > 20  # automatic: finer for the fast effects
    assert len(ref.y) == state_size(ref.P) == 22 + bool(friction)
    for k, u in enumerate(u_sequence(400, seed=4)):
        f.set(u=u)
        f.fmu.doStep(k * TS, TS)
        ref.step(u)
        x, v, p1, p2, F = ref.outputs()
        assert f.get("x", "v", "p1", "p2", "F", "x_true", "p1_true", "p2_true") == [
            x, v, p1, p2, F, x, p1, p2], k


@needs_rig
def test_rig_sensors(open_fmu):
    from hydroservo.closed_loop import quantise
    from hydroservo.plant import fluid_force
    bits, delay = 12, 3
    f = open_fmu("HydraulicRig").init(adc_bits=bits, delay=delay, noise_x=1e-4, noise_p=5e3,
                                      seed=7)
    g = open_fmu("HydraulicRig", "same seed").init(adc_bits=bits, delay=delay, noise_x=1e-4,
                                                   noise_p=5e3, seed=7)
    h = open_fmu("HydraulicRig", "other seed").init(adc_bits=bits, delay=delay, noise_x=1e-4,
                                                    noise_p=5e3, seed=8)
    qx, qp = nominal_rig()["position_range"] / 2 ** bits, nominal_rig()["pressure_range"] / 2 ** bits
    rows, true = [], []
    for k, u in enumerate(u_sequence(600, seed=2)):
        rows.append(f.get("x", "v", "p1", "p2", "F"))
        true.append(f.get("x_true", "p1_true", "p2_true"))
        assert g.get("x", "p1", "p2") == rows[-1][:1] + rows[-1][2:4]
        for fmu in (f, g, h):
            fmu.set(u=0.5 * u)
            fmu.fmu.doStep(k * TS, TS)
    rows, true = np.array(rows), np.array(true)
    # quantised to the converter steps
    for col, q in ((0, qx), (2, qp), (3, qp)):
        assert np.all([quantise(v, q) == v for v in rows[:, col]])
    # delayed by whole samples: measurement k is sample k - 3 (the first held)
    err_x = rows[delay:, 0] - true[:-delay, 0]
    err_p = rows[delay:, 2:4] - true[:-delay, 1:3]
    assert np.abs(err_x).max() < 6 * 1e-4 + qx and 0.5e-4 < err_x.std() < 2e-4
    assert np.abs(err_p).max() < 6 * 5e3 + qp and 2.5e3 < err_p.std() < 1e4
    assert np.all(rows[:delay, 0] == rows[0, 0])
    # F from the measured pressures
    P = nominal_rig().plant_vector()
    assert all(r[4] == fluid_force(np.array(r[:4]), P) for r in rows)
    assert h.get("x", "p1", "p2") != f.get("x", "p1", "p2")  # another seed, another noise


@needs_rig
def test_rig_state_roundtrip_with_effects_noise_and_delay(open_fmu):
    params = dict(EFFECTS_ON, adc_bits=16, delay=2, noise_x=1e-5, noise_p=3e3, seed=3)
    f = open_fmu("HydraulicRig", "a").init(**params)
    drive(f, "HydraulicRig", 0, 50)
    state = f.fmu.getFMUstate()
    first = drive(f, "HydraulicRig", 50, 60)
    f.fmu.setFMUstate(state)
    assert drive(f, "HydraulicRig", 50, 60) == first
    blob = f.fmu.serializeFMUstate(state)
    g = open_fmu("HydraulicRig", "b").init()   # default parameters: restored from the state
    g.fmu.setFMUstate(g.fmu.deSerializeFMUstate(blob))
    assert drive(g, "HydraulicRig", 50, 60) == first


@needs_rig
@pytest.mark.parametrize("name, value, fragment", [
    ("spool_zeta", 0.01, "spool_zeta = 0.01"),
    ("line_f", -5.0, "line_f = -5.0"),
    ("leak_C", 1.0, "leak_C = 1.0"),
    ("noise_x", -1e-3, "noise_x = -0.001"),
    ("pressure_range", 0.0, "pressure_range = 0.0"),
    ("adc_bits", -2, "adc_bits = -2"),
    ("delay", -1, "delay = -1"),
])
def test_rig_bad_parameter_is_error(open_fmu, name, value, fragment):
    f = open_fmu("HydraulicRig", "bad")
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    f.set(**{name: value})
    with pytest.raises(FMICallException) as exc:
        f.fmu.exitInitializationMode()
    assert exc.value.status == 3 and fragment in f.errors()[0], f.log


def test_reset_gives_a_fresh_instance(open_fmu):
    f = open_fmu("HydraulicPlant").init(x0=0.3)
    drive(f, "HydraulicPlant", 0, 30)
    f.fmu.reset()
    f.init()
    assert f.get("x", "v") == [nominal_rig()["stroke"] / 2, 0.0]
    ref = Plant(nominal_rig().plant_vector(), Ts=TS)
    for k in range(20):
        f.set(u=0.1)
        f.fmu.doStep(k * TS, TS)
        ref.step(0.1)
    assert f.get("x", "v", "p1", "p2", "F") == list(ref.outputs())


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_simulate_fmu(fmus, model):
    """The stock importer path: fmpy.simulate_fmu with the DefaultExperiment step."""
    from fmpy import simulate_fmu
    start = {"HydraulicPlant": {"u": 0.1}, "HydraulicRig": {"u": 0.1, "adc_bits": 16},
             "NonlinearController": {"x": 0.6, "p1": 2e6, "p2": 2.7e6, "x_ref": 0.61},
             "LinearController": {"x": 0.6, "x_ref": 0.61}, "Trajectory": {"kind": 1, "n_moves": 1,
                                                                           "move_d_0": 0.2}}[model]
    res = simulate_fmu(str(fmus[model]), stop_time=0.2, step_size=TS, output_interval=TS,
                       start_values=start)
    assert len(res) == 101
    for name in res.dtype.names:
        assert np.all(np.isfinite(res[name])), name


@pytest.mark.slow
def test_a_parameter_added_to_a_core_table_appears_in_the_fmus(tmp_path):
    """Issue 13: the FMU scripts take their parameters from the core's tables.  A copy of
    fmu_src with one more controller setting (hydroservo.controller.CONTROLLER_SETTINGS)
    and one more plant effect slot (hydroservo.parameters.PLANT_PARAMETERS) builds FMUs
    that declare both, with the tables' units, descriptions and defaults."""
    src = tmp_path / "fmu_src"
    shutil.copytree(ROOT / "fmu_src", src, ignore=shutil.ignore_patterns("__pycache__"))
    c = src / "hydroservo" / "controller.py"
    text = c.read_text()
    text = text.replace("CONTROLLER_SETTINGS = (\n", "CONTROLLER_SETTINGS = (\n    Setting(\"test_gain\", "
                        "\"1/s\", 2.5, \"a setting added for the test\", 0.0, 10.0, False),\n", 1)
    c.write_text(text)
    p = src / "hydroservo" / "parameters.py"
    text = p.read_text()
    n = int(text.split("\nN_PLANT = ")[1].split("\n")[0])
    text = text.replace(f"\nN_PLANT = {n}\n", f"\nN_PLANT = {n + 1}\n")
    text = text.replace("\n)\nassert len(PLANT_PARAMETERS) == N_PLANT",
                        "\n    Parameter(\"test_effect\", \"N\", \"an effect slot added for the test\", 0.0, 1.0),"
                        "\n)\nassert len(PLANT_PARAMETERS) == N_PLANT")
    text = text.replace("EFFECTS_OFF = {\n", "EFFECTS_OFF = {\n    \"test_effect\": 0.25,\n", 1)
    p.write_text(text)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(src), HYDROSERVO_JIT="off")
    proc = subprocess.run([sys.executable, "-m", "fmubuild", "--out", str(out), "-q",
                           "NonlinearController", "LinearController", "HydraulicRig"],
                          capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for model, name, unit, start in (("NonlinearController", "test_gain", "1/s", 2.5),
                                     ("LinearController", "test_gain", "1/s", 2.5),
                                     ("HydraulicRig", "test_effect", "N", 0.25)):
        md = read_model_description(str(out / f"{model}.fmu"))
        v = {x.name: x for x in md.modelVariables}
        assert name in v, (model, sorted(v))
        assert (v[name].causality, v[name].unit, float(v[name].start)) == ("parameter", unit, start)
        assert "added for the test" in v[name].description
