"""bench.linearization: the plant linearized about rest, checked against hand-computed
values and against the simulated onset of the P loop's oscillation."""
import math

import numpy as np
import pytest
from hydroservo.plant import equilibrium_pressures
from hydroservo.rig import nominal_rig

from bench.apps.paper.studies import tune_scenario
from bench.emulator import EFFECTS, RigEmulator, Sensors, apply_effects
from bench.linearization import along_stroke, linearize, loop_poles, ultimate_gain
from bench.metrics import COL

TS = 0.002
#: Largest relative difference allowed between the linear growth rate (largest seen
#: pole, ln|lambda|/Ts) and the envelope growth of the simulated oscillation.
GROWTH_RTOL = 0.05


@pytest.fixture(scope="module")
def rig():
    return nominal_rig()


def test_hand_computed_stiffness_gains_and_null_flow_coefficient(rig):
    """k_h = beta (A1^2/V1 + A2^2/V2), z/k_h and Kc = 0 at null, at mid-stroke by hand."""
    P = rig.plant_vector()
    x = 0.61
    lin = linearize(P, x)
    A1, A2, beta, m = rig.A1, rig.A2, rig["beta"], rig["mass"]
    V1 = rig["V10"] + A1 * x
    V2 = rig["V20"] + A2 * (rig["stroke"] - x)
    k_h = beta * (A1 ** 2 / V1 + A2 ** 2 / V2)
    assert lin.k_h == pytest.approx(k_h, rel=1e-6)
    assert lin.f_h == pytest.approx(math.sqrt(k_h / m) / (2 * math.pi), rel=1e-6)
    assert 16.5 < lin.f_h < 17.5                       # modeling notes: about 17 Hz
    p1, p2 = equilibrium_pressures(P)
    assert (lin.p1, lin.p2) == (p1, p2)
    c = rig["c1"]
    # eq. (7), branch u >= 0, and the velocity gain z/k_h
    z = beta * (A2 * c / V2 * math.sqrt(p2) + A1 * c / V1 * math.sqrt(rig["ps"] - p1))
    assert lin.z["extend"] == pytest.approx(z, rel=1e-5)
    assert lin.Kv["extend"] == pytest.approx(z / k_h, rel=1e-5)
    # at the extending balance ps - p1 = (A1/A2)^2 p2 the extending Kv is the no-load speed
    assert lin.Kv["extend"] == pytest.approx(c * math.sqrt(rig["ps"] - p1) / A1, rel=1e-5)
    assert lin.Kq["extend"][0] == pytest.approx(c * math.sqrt(rig["ps"] - p1), rel=1e-5)
    assert lin.Kc == (0.0, 0.0)                        # critically centred valve
    assert lin.damping == pytest.approx(0.0, abs=1e-6)
    # the undamped mode: open-loop eigenvalues +-j omega_h and two at 0
    ev = np.linalg.eigvals(lin.A)
    assert max(abs(ev.imag)) == pytest.approx(lin.omega_h, rel=1e-4)
    assert max(abs(ev.real)) < 1e-6 * lin.omega_h


def test_no_stable_gain_and_growth_near_kP_Kv_over_2(rig):
    """Without damping the sampled loop is unstable at every kP > 0, with and without a
    one-sample delay; at small kP the growth is kP Kv / 2 (the continuous-time limit)."""
    P = rig.plant_vector()
    for x in (0.05, 0.61, 1.17):
        lin = linearize(P, x)
        for d in (0, 1):
            assert ultimate_gain(lin, TS, d) == 0.0
            for kP in (1.0, 25.0, 250.0):
                assert loop_poles(lin, kP, TS, d).growth_rate > 0.0, (x, d, kP)
        lp = lin.poles(2.0, TS)
        assert lp.growth_rate == pytest.approx(2.0 * lin.Kv["mean"] / 2, rel=0.03)
        assert lp.frequency == pytest.approx(lin.f_h, rel=0.02)
        # the constant-force pressure mode sits at lambda = 1 and is left out
        assert np.sum(~lp.seen) == 1
        assert abs(lp.poles[~lp.seen][0] - 1.0) < 1e-9


def test_viscous_damping_gives_the_ultimate_gain_b_over_m_Kv(rig):
    P, _ = apply_effects(rig.plant_vector(), {"viscous_friction": {"b": 4000.0}})
    ku = {}
    for x in (0.05, 0.61, 1.17):
        lin = linearize(P, x)
        assert lin.damping == pytest.approx(4000.0, rel=1e-6)
        ku[x] = ultimate_gain(lin, TS)
        assert ku[x] == pytest.approx(4000.0 / (rig["mass"] * lin.Kv["mean"]), rel=0.05)
        assert loop_poles(lin, 0.9 * ku[x], TS).stable
        assert not loop_poles(lin, 1.1 * ku[x], TS).stable
    assert min(ku, key=ku.get) == 1.17                 # the largest Kv: the rod end


def _envelope_growth(rec, lo=1e-6, hi=1e-3):
    """Slope of ln(peak |v|) over the peaks between lo and hi m/s, 1/s."""
    t, a = rec[:, COL["time"]], np.abs(rec[:, COL["v"]])
    i = np.flatnonzero((a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:])) + 1
    i = i[(a[i] > lo) & (a[i] < hi)]
    assert len(i) >= 8, "too few peaks in the window"
    return np.polyfit(t[i], np.log(a[i]), 1)[0]


def _nudge(x0, kP, duration=4.0):
    """A P run at kP from rest at x0, disturbed by a 1 nm move at 0.05 s."""
    from dataclasses import replace
    return replace(tune_scenario(x0, 1e-9, kP), duration=duration)


@pytest.mark.parametrize("delay", [0, 1])
def test_growth_rate_matches_the_simulated_onset(rig, delay):
    """Coulomb friction 0: the simulated oscillation grows at the rate of the largest
    seen pole of the sampled loop, ln|lambda|/Ts, within GROWTH_RTOL (the nominal model;
    a one-sample delay as a sensor delay of the closed loop and in the poles)."""
    frictionless = rig.with_values(coulomb_pos=0.0, coulomb_neg=0.0)
    emu = RigEmulator(frictionless, {}, Sensors(noise_x=0.0, noise_p=0.0, adc_bits=0, delay=delay))
    for kP in (25.0, 80.0):
        for x0 in (0.05, 0.61, 1.17):
            sim = _envelope_growth(emu.run(_nudge(x0, kP)))
            lin = linearize(emu.P, x0).poles(kP, TS, delay).growth_rate
            assert sim == pytest.approx(lin, rel=GROWTH_RTOL), (kP, x0, delay, sim, lin)


def test_growth_rate_with_spool_dynamics_matches_simulation(rig):
    """The spool states are in the linear model too (50 Hz spool, Coulomb 0)."""
    frictionless = rig.with_values(coulomb_pos=0.0, coulomb_neg=0.0)
    effects = {"valve_dynamics": dict(EFFECTS["valve_dynamics"].defaults(), fn=50.0)}
    emu = RigEmulator(frictionless, effects, Sensors.ideal())
    lin = linearize(emu.P, 0.61)
    assert lin.A.shape == (6, 6)
    lp = lin.poles(80.0, TS)
    assert lp.growth_rate < linearize(frictionless.plant_vector(), 0.61).poles(80.0, TS).growth_rate
    sim = _envelope_growth(emu.run(_nudge(0.61, 80.0)))
    assert sim == pytest.approx(lp.growth_rate, rel=GROWTH_RTOL)


def test_along_stroke_rows(rig):
    rows = along_stroke(rig.plant_vector(), (0.05, 0.61, 1.17), 100.0, TS)
    f = [r["f_h"] for r in rows]
    assert f[1] < f[2] < f[0]                          # 17 Hz mid, 27 Hz rod end, 33 Hz cap end
    assert 32.5 < f[0] < 34.0 and 26.5 < f[2] < 28.0
    for r in rows:
        assert set(r["growth"]) == {0, 1} and all(g > 0 for g, _ in r["growth"].values())


def test_bad_input_is_refused(rig):
    P = rig.plant_vector()
    with pytest.raises(ValueError, match="not inside the stroke"):
        linearize(P, 1.3)
    with pytest.raises(ValueError, match="cavitation floor"):
        linearize(P, 0.6, p1=-2e5)
    lin = linearize(P, 0.6)
    with pytest.raises(ValueError, match="delay"):
        loop_poles(lin, 10.0, TS, delay=-1)
    with pytest.raises(ValueError, match="branch 'up'"):
        loop_poles(lin, 10.0, TS, branch="up")


def test_module_documents_its_api():
    from test_api import test_module_declares_all_and_documents_its_api as check
    check("bench.linearization")
