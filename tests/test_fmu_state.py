"""FMU state of the FMI 2.0 FMUs (canGetAndSetFMUstate, canSerializeFMUstate).

For HydraulicPlant, HydraulicRig (effects and sensors on: stiction, spool
and line dynamics, noise, quantisation, delay), the NonlinearController and
the Trajectory: get the state, run, set the state, rerun: identical outputs;
serialize the state, deserialize it into a fresh instance (initialised with
*other* parameter values), run: identical outputs.  "Identical" is bit for
bit: the state is the whole internal state (fmu_support.SlaveBase).
"""
import math

import numpy as np
import pytest

from bench.fmi.freshness import ensure_fmus
from bench.fmi.unit import FmuUnit, fmu_path

TS = 0.002
MODELS = ("HydraulicPlant", "HydraulicRig", "NonlinearController", "LinearController", "Trajectory")


@pytest.fixture(scope="module")
def fmu_dir():
    return ensure_fmus(names=MODELS, log=lambda *_: None)


_count = [0]


def _unit(fmu_dir, model, params=None):
    _count[0] += 1
    u = FmuUnit(model, fmu_path(model, fmu_dir), instance_name=f"{model}_state_{_count[0]}")
    u.setup(10.0)
    if params:
        u.set_parameters(params)
    u.initialize()
    return u


def _outputs(u):
    return [v.name for v in u.md.modelVariables if v.causality == "output"]


def _run(u, k0, k1, inputs):
    """Step from sample k0 to k1 with inputs(k) -> {name: value}; outputs per step."""
    outs = _outputs(u)
    out_vr = [u.var(n).valueReference for n in outs]
    rows = []
    for k in range(k0, k1):
        ins = inputs(k)
        if ins:
            u.fmu.setReal([u.var(n).valueReference for n in ins], list(ins.values()))
        u.fmu.doStep(k * TS, TS)
        rows.append(u.fmu.getReal(out_vr))
    return np.array(rows)


def _plant_command(k):
    # a command that moves the piston both ways, stops and breaks away again
    # (stick-slip), with a few saturated samples
    t = k * TS
    return {"u": 0.02 * math.sin(2 * math.pi * 3 * t) + (0.5 if 60 <= k < 64 else 0.0)}


def _check_state_round_trips(fmu_dir, model, inputs, params=None, fresh_params=None,
                             k_save=40, k_end=160):
    a = _unit(fmu_dir, model, params)
    try:
        _run(a, 0, k_save, inputs)
        state = a.fmu.getFMUstate()
        first = _run(a, k_save, k_end, inputs)
        a.fmu.setFMUstate(state)
        again = _run(a, k_save, k_end, inputs)
        np.testing.assert_array_equal(again, first, err_msg=f"{model}: set state and rerun")
        # the state is still usable after the rerun (a copy, not a view)
        a.fmu.setFMUstate(state)
        np.testing.assert_array_equal(_run(a, k_save, k_end, inputs), first)
        blob = a.fmu.serializeFMUstate(state)
        assert isinstance(blob, (bytes, bytearray)) and len(blob) > 0
        a.fmu.freeFMUstate(state)
    finally:
        a.close()
    b = _unit(fmu_dir, model, fresh_params)
    try:
        _run(b, 0, 7, inputs)  # somewhere else entirely
        st = b.fmu.deSerializeFMUstate(blob)
        b.fmu.setFMUstate(st)
        b.fmu.freeFMUstate(st)
        fresh = _run(b, k_save, k_end, inputs)
        np.testing.assert_array_equal(fresh, first, err_msg=f"{model}: deserialized into a fresh instance")
    finally:
        b.close()
    return first


def test_plant_state(fmu_dir):
    out = _check_state_round_trips(fmu_dir, "HydraulicPlant", _plant_command,
                                   params={"x0": 0.6}, fresh_params={"x0": 0.2, "mass": 30.0})
    v = out[:, 1]
    assert np.any(v > 1e-4) and np.any(v < -1e-4)  # the run did move both ways


RIG_ON = {
    # effects: stiction (stick flag), spool dynamics, line dynamics (line states)
    "breakaway_pos": 450.0, "breakaway_neg": 420.0, "v_stribeck": 0.01,
    "spool_fn": 120.0, "line_f": 150.0, "leak_C": 1e-13,
    # sensors: noise (RNG), quantisation, delay buffer
    "noise_x": 2e-6, "noise_p": 2e3, "adc_bits": 14, "delay": 3, "seed": 7,
}


def test_rig_state_with_effects_and_sensors(fmu_dir):
    out = _check_state_round_trips(fmu_dir, "HydraulicRig", _plant_command, params=RIG_ON,
                                   fresh_params={"seed": 99, "delay": 1, "noise_x": 1e-6})
    assert np.all(np.isfinite(out))


def test_rig_rng_and_delay_continue_after_restore(fmu_dir):
    """Without restoring the RNG or the delay line the measured outputs would
    differ right after the restore point: check the first samples explicitly."""
    a = _unit(fmu_dir, "HydraulicRig", RIG_ON)
    try:
        names = _outputs(a)
        _run(a, 0, 30, _plant_command)
        st = a.fmu.getFMUstate()
        ref = _run(a, 30, 34, _plant_command)
        a.fmu.setFMUstate(st)
        got = _run(a, 30, 34, _plant_command)
        np.testing.assert_array_equal(got, ref)
        # the noise is real: two consecutive measured x differ from the true x
        ix, itrue = names.index("x"), names.index("x_true")
        assert np.any(ref[:, ix] != ref[:, itrue])
    finally:
        a.close()


def _controller_inputs(k):
    t = k * TS
    return {"x": 0.61 + 0.001 * math.sin(2 * math.pi * 5 * t), "p1": 2.0e6 + 1e5 * math.sin(7 * t),
            "p2": 2.7e6 - 5e4 * math.cos(11 * t), "x_ref": 0.61, "v_ref": 0.0, "a_ref": 0.0,
            "j_ref": 0.0, "F_ref": 300.0 * math.sin(2 * math.pi * 6 * t),
            "F_ref_dot": 300.0 * 2 * math.pi * 6 * math.cos(2 * math.pi * 6 * t)}


def test_nonlinear_controller_state(fmu_dir):
    out = _check_state_round_trips(fmu_dir, "NonlinearController", _controller_inputs,
                                   params={"law": 1}, fresh_params={"law": 0, "kF": 5.0})
    assert np.ptp(out[:, 0]) > 0  # u varies


def test_linear_controller_state(fmu_dir):
    def ins(k):
        return {"x": 0.6 + 0.01 * math.sin(k * 0.05), "x_ref": 0.61, "v_ref": 0.0, "u_ref": 0.0}
    _check_state_round_trips(fmu_dir, "LinearController", ins, params={"kV": 0.6},
                             fresh_params={"kV": 0.0, "obs_f": 20.0})


def test_trajectory_state(fmu_dir):
    _check_state_round_trips(fmu_dir, "Trajectory", lambda k: {},
                             params={"kind": 2, "famp": 350.0, "ffreq": 20.0},
                             fresh_params={"kind": 0})


def test_plant_state_into_an_instance_not_yet_initialised(fmu_dir):
    """A state set right after fmi2Instantiate (no initialisation) restores the
    parameters and the physics state."""
    a = _unit(fmu_dir, "HydraulicPlant", {"x0": 0.5, "viscous": 2000.0})
    try:
        _run(a, 0, 25, _plant_command)
        blob = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
        ref = _run(a, 25, 90, _plant_command)
    finally:
        a.close()
    _count[0] += 1
    b = FmuUnit("HydraulicPlant", fmu_path("HydraulicPlant", fmu_dir),
                  instance_name=f"HydraulicPlant_state_{_count[0]}")
    try:
        b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(blob))
        np.testing.assert_array_equal(_run(b, 25, 90, _plant_command), ref)
    finally:
        b.close()


def test_plant_run_sticks_and_slips(fmu_dir):
    """The command of these tests does exercise the stick flag (v == 0 exactly
    while stuck, between sliding phases)."""
    a = _unit(fmu_dir, "HydraulicPlant", {"x0": 0.6})
    try:
        v = _run(a, 0, 300, _plant_command)[:, 1]
    finally:
        a.close()
    stuck = v == 0.0
    assert stuck[40:].any() and (~stuck[40:]).any()
