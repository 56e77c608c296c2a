"""Batch simulation (bench.sweep.batch) against the scalar loop and the FMUs; metrics."""
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hydroservo import closed_loop
from hydroservo import controller as ctl
from hydroservo.errors import ParameterError
from hydroservo.parameters import PLANT_INDEX

from bench import metrics
from bench.experiment.scenarios import get_scenario
from bench.sweep import batch

C = 3.4e-7
CASES = [
    {},
    {"model.c": 1.2 * C},
    {"model.mass": 0.8 * 454.0, "model.beta": 1.2e9},
    {"model.coulomb": 480.0},
    {"plant.beta": 0.8e9, "plant.mass": 500.0},
    {"plant.c1": 0.9 * C, "plant.coulomb_pos": 450.0},
    {"gain.kF": 120.0},
]


def rel_diff(a, b):
    """Largest |a - b| relative to each column's largest magnitude."""
    scale = np.maximum(np.max(np.abs(b), axis=0), 1e-300)
    return float(np.max(np.abs(a - b) / scale))


@pytest.mark.parametrize("name", ["position_sine_4hz", "step_rise_0.15s", "force_sine_6hz"])
def test_batch_equals_scalar(rig, name):
    sc = get_scenario(name)
    b = batch.make_batch(sc, CASES, rig, duration=0.6)
    assert all(e is None for e in b.errors)
    rec = b.run()
    assert rec.shape == (len(CASES), b.n_samples, closed_loop.N_COLUMNS)
    for k in range(len(CASES)):
        ref = closed_loop.simulate(b.P[k], b.Pc[k], b.Pt, b.y0[k], 0, b.n_samples, rig.Ts,
                                   int(b.n_sub[k]))
        assert rel_diff(rec[k], ref) <= 1e-9, (name, CASES[k])
    # the cases really differ from one another
    assert rel_diff(rec[1], rec[0]) > 1e-6


def test_nominal_case_is_the_emulators_loop(rig):
    """Case {} is the plain nominal experiment (same vectors as the emulator's run)."""
    sc = get_scenario("position_sine_4hz")
    b = batch.make_batch(sc, [{}], rig, duration=0.3)
    P = rig.plant_vector()
    assert np.array_equal(b.P[0], P)
    assert np.array_equal(b.Pc[0], sc.controller_vector(rig))
    assert np.array_equal(b.y0[0], sc.initial_state(P))


def test_plant_and_model_perturbations_go_to_their_own_vectors(rig):
    sc = get_scenario("position_sine_2hz")
    b = batch.make_batch(sc, [{"plant.c": 2e-7}, {"model.c": 2e-7}, {"model.coulomb": 300.0},
                           {"plant.coulomb_neg": 350.0}], rig, duration=0.1)
    P0, Pc0 = rig.plant_vector(), sc.controller_vector(rig)
    for n in ("c1", "c2", "c3", "c4"):
        assert b.P[0, PLANT_INDEX[n]] == 2e-7 and b.Pc[1, batch.MODEL_SLOTS[n]] == 2e-7
    assert np.array_equal(b.Pc[0], Pc0) and np.array_equal(b.P[1], P0)
    assert b.Pc[2, ctl.C_FC_POS] == b.Pc[2, ctl.C_FC_NEG] == 300.0
    # without stiction the breakaway level follows the Coulomb level
    assert b.P[3, PLANT_INDEX["coulomb_neg"]] == b.P[3, PLANT_INDEX["breakaway_neg"]] == 350.0
    assert b.P[3, PLANT_INDEX["breakaway_pos"]] == P0[PLANT_INDEX["breakaway_pos"]]


def test_bad_case_is_reported_and_the_others_run(rig):
    sc = get_scenario("position_sine_4hz")
    rec, errors = batch.simulate_cases(sc, [{}, {"plant.beta": 1e3}, {"model.mass": -5.0}, {}], rig,
                                    duration=0.2)
    assert errors[0] is None and errors[3] is None
    assert "beta" in errors[1] and "outside" in errors[1]
    assert "mass" in errors[2]
    assert np.all(np.isnan(rec[1])) and np.all(np.isnan(rec[2]))
    assert np.all(np.isfinite(rec[0])) and np.array_equal(rec[0], rec[3])


def test_targets():
    assert batch.expand("model.c") == ["model.c1", "model.c2", "model.c3", "model.c4"]
    assert batch.expand("plant.coulomb") == ["plant.coulomb_pos", "plant.coulomb_neg"]
    assert batch.nominal_value("model.mass") == 454.0
    assert batch.nominal_value("plant.beta") == 1.0e9
    for bad in ("mass", "model.stroke", "plant.nonsense", "gain.c1"):
        with pytest.raises(ParameterError):
            batch.expand(bad)


# --- against the FMU co-simulation -----------------------------------------------------

def test_batch_within_the_tube_of_the_fmus(rig):
    """The batch's nominal and a changed-rig case lie in the reference tube of
    the FMU co-simulation (bench.fmi.loop + bench.verify.tube)."""
    try:
        from bench.fmi.freshness import DEFAULT_FMU_DIR, stale_fmus
        from bench.fmi.loop import run_fmus
        from bench.verify import tube
    except ImportError as exc:
        pytest.skip(f"bench.fmi.loop / bench.verify.tube not available yet ({exc})")
    fmu_dir = Path(os.environ.get("BENCH_FMU_DIR", DEFAULT_FMU_DIR))
    if stale_fmus(fmu_dir):
        pytest.skip(f"FMUs missing or stale in {fmu_dir}: run python build_fmus.py "
                    f"(or set BENCH_FMU_DIR)")
    sc = get_scenario("position_sine_4hz")
    heavy = rig.with_values(mass=500.0)
    b = batch.make_batch(sc, [{}, {"plant.mass": 500.0, "model.mass": 500.0}], rig, duration=0.5)
    rec = b.run()
    for k, r in enumerate((rig, heavy)):
        fmu = run_fmus(sc, r, duration=0.5, fmu_dir=fmu_dir)
        ref = {c: fmu[c] for c in ("time", "x", "v", "p1", "p2", "u")}
        cand = {c: rec[k][:, batch.COL[c]] for c in ("time", "x", "v", "p1", "p2", "u")}
        for res in tube.compare_traces(ref, cand, ["x", "v", "p1", "p2", "u"]):
            assert res.passed, (k, res)


# --- metrics ----------------------------------------------------------------------------

def test_peak_and_rms():
    t = np.linspace(0.0, 1.0, 1001)
    e = np.sin(2 * np.pi * 5 * t)
    assert metrics.peak_error(e) == pytest.approx(1.0, abs=1e-6)
    assert metrics.rms_error(e) == pytest.approx(1 / math.sqrt(2), rel=1e-3)
    e2 = np.where(t < 0.5, 10.0, 1.0)
    assert metrics.peak_error(e2, t, 0.5) == 1.0 and metrics.rms_error(e2, t, 0.5) == 1.0


def test_settling_time():
    t = np.arange(0.0, 2.0, 0.002)
    step = 0.02
    e = np.where(t >= 1.0, step * np.exp(-(t - 1.0) / 0.1), step)
    # |e| = 2 % of the step at t - 1 = 0.1 ln 50 = 0.391 s
    st = metrics.settling_time(t, e, 1.0, step, frac=0.02)
    assert st == pytest.approx(0.1 * math.log(50.0), abs=0.003)
    assert metrics.settling_time(t, 0 * e, 1.0, step) == 0.0
    assert metrics.settling_time(t, np.ones_like(t), 1.0, step) == math.inf
    # an absolute band wider than 2 % of the step
    assert metrics.settling_time(t, e, 1.0, step, abs_band=step * 0.1) < st


def test_amplitude_and_phase():
    t = np.arange(0.0, 3.0 + 1e-9, 0.002)
    f = 4.0
    ref = 0.61 + 0.005 * np.sin(2 * np.pi * f * t)
    y = 0.61 + 0.004 * np.sin(2 * np.pi * f * t - math.radians(30.0)) + 1e-4 * np.sin(2 * np.pi * 3 * f * t)
    ratio, lag = metrics.amplitude_phase(t, y, ref, f, settle=0.5)
    assert ratio == pytest.approx(0.8, rel=1e-6)
    assert lag == pytest.approx(30.0, abs=1e-4)
    off, amp, ph = metrics.fit_fundamental(t, ref, f)
    assert (off, amp, ph) == pytest.approx((0.61, 0.005, 0.0), abs=1e-9)
    assert math.isnan(metrics.fit_fundamental(t[:10], ref[:10], f)[1])


def test_evaluate_on_records(rig):
    names = list(metrics.METRICS)
    for name in ("position_sine_4hz", "step_rise_0.15s", "force_sine_6hz"):
        sc = get_scenario(name)
        rec, _ = batch.simulate_cases(sc, [{}], rig)
        vals = metrics.evaluate(rec[0], sc, names, settle=0.5)
        assert all(v is None or math.isfinite(v) for v in vals.values()), vals
        assert (vals["settling_time"] is None) == (name != "step_rise_0.15s")
        assert (vals["amplitude_ratio"] is None) == (name == "step_rise_0.15s")
    sc = get_scenario("position_sine_4hz")
    rec, _ = batch.simulate_cases(sc, [{}], rig)
    v = metrics.evaluate(rec[0], sc, ["peak_error", "amplitude_ratio", "phase_lag"], settle=0.5)
    assert v["peak_error"] < 1e-3          # 0.51 cm sine tracked within 1 mm
    assert 0.9 < v["amplitude_ratio"] < 1.1 and abs(v["phase_lag"]) < 10.0
