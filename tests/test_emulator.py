"""The rig emulator (bench.emulator): off = nominal, and each effect's signature.

Every effect is checked in a targeted experiment that would show it on a
real rig (a valve pulse for the line mode, a sine for the spool lag, a held
piston for leakage, overlap, stiction and air, ...) and the measured figure
is compared with the configured size.  The figures are *measured* from the
simulated signals (spectral peaks, fitted phases, fitted time constants),
not read back from the parameter vector.
"""
import math

import numpy as np
import pytest
from hydroservo import closed_loop
from hydroservo import parameters as prm
from hydroservo.chamber import bulk_modulus, volumes
from hydroservo.closed_loop import COLUMNS, quantise
from hydroservo.errors import ParameterError
from hydroservo.friction import slip_force
from hydroservo.line import ladder_modes
from hydroservo.plant import P1, P2, XS, Plant, equilibrium_pressures, substeps
from hydroservo.valve import flows, overlap
from scipy.signal import cont2discrete, csd, welch

from bench.emulator import EFFECTS, RigEmulator, Sensors, apply_effects, check_effect, parse_effects
from bench.experiment.scenarios import get_scenario

MID = 0.61   # mid-stroke, m
col = COLUMNS.index


def effect(name, **changes):
    """{name: parameters} with the defaults and some changes."""
    return {name: {**EFFECTS[name].defaults(), **changes}}


def rig_with(rig, effects):
    """Plant vector of the nominal rig with the effects on."""
    P, _ = apply_effects(rig.plant_vector(), effects)
    return P


def hold_piston(P):
    """Friction so large that no pressure of the experiment moves the piston."""
    for i in (prm.FC_POS, prm.FC_NEG, prm.FS_POS, prm.FS_NEG):
        P[i] = 1e5
    return P


def peak(freq, mag, f_lo):
    """Frequency of the largest value of ``mag`` above f_lo (parabolic on log)."""
    i = int(np.argmax(np.where(freq > f_lo, mag, 0.0)))
    a, b, c = np.log(mag[i - 1:i + 2])
    return freq[i] + 0.5 * (a - c) / (a - 2 * b + c) * (freq[1] - freq[0])


def nominal_run(rig, scenario, n):
    """The nominal in-process closed-loop run (no emulator involved)."""
    P = rig.plant_vector()
    Pc = scenario.controller_vector(rig)
    return closed_loop.simulate(P, Pc, scenario.trajectory_vector(), scenario.initial_state(P),
                                0, n, rig.Ts, substeps(P, rig.Ts))


# --- every effect off: the nominal plant, bit for bit -------------------------------------------

@pytest.mark.parametrize("name", ["check", "position_sine_4hz", "step_rise_0.15s", "force_sine_6hz"])
def test_effects_off_closed_loop_equals_nominal_bit_for_bit(rig, name):
    sc = get_scenario(name)
    duration = 1.5
    emu = RigEmulator(rig, {}, Sensors.ideal())
    assert np.array_equal(emu.P, rig.plant_vector())
    assert emu.n_sub == substeps(rig.plant_vector(), rig.Ts)
    rec = emu.run(sc, duration=duration)
    ref = nominal_run(rig, sc, int(round(duration / rig.Ts)) + 1)
    assert rec.shape == ref.shape
    assert np.array_equal(rec, ref)          # bit for bit, every column
    # and the sensors' view is the plant's state exactly
    assert np.array_equal(rec[:, col("x")], rec[:, col("x_true")])
    assert np.array_equal(rec[:, col("p1")], rec[:, col("p1_true")])
    # something happened: a real comparison (the force test holds the piston, F varies)
    assert np.ptp(rec[:, col("x_true")]) > 1e-4 or np.ptp(rec[:, col("F")]) > 500.0


def test_effects_off_plant_steps_equal_nominal(rig):
    P0 = rig.plant_vector()
    P, delay = apply_effects(P0, {})
    assert delay == 0 and np.array_equal(P, P0)
    a, b = Plant(P), Plant(P0)
    assert a.n_sub == b.n_sub and a.y.shape == b.y.shape == (4,)
    u = 0.2 * np.random.default_rng(3).standard_normal(1500)
    for k, uk in enumerate(u):
        assert np.array_equal(a.step(float(uk)), b.step(float(uk))), k
        assert a.mode == b.mode
    assert abs(a.y[0] - MID) > 1e-3


# --- line dynamics --------------------------------------------------------------------------------

@pytest.mark.parametrize("f_line", [195.0, 170.0])
def test_line_mode_peak_in_open_loop_rig_data(rig, f_line):
    """Open loop, piston free at mid-stroke, white (PRBS) valve command at the rig's
    500 Hz: the peak of |p1/u| (transfer estimate, Nyquist 250 Hz) is the line mode."""
    P = rig_with(rig, effect("line_dynamics", f=f_line))
    plant = Plant(P, Ts=rig.Ts, x0=MID)
    u = 0.05 * np.random.default_rng(0).choice([-1.0, 1.0], 4000)
    p1 = np.empty(len(u))
    for k, uk in enumerate(u):
        plant.step(uk)
        p1[k] = plant.outputs()[2]          # transducer at the cylinder port
    assert abs(plant.y[0] - MID) < 0.03     # stayed near mid-stroke, and moved
    assert plant.outputs()[2:4] == (plant.y[P1], plant.y[P2])   # the ports, not the valve end
    assert plant.mode != 0 or abs(plant.y[0] - MID) > 1e-4
    fr, Suu = welch(u, fs=1 / rig.Ts, nperseg=512)
    _, Sup = csd(u, p1, fs=1 / rig.Ts, nperseg=512)
    f_meas = peak(fr, np.abs(Sup / Suu), 50.0)
    assert abs(f_meas / f_line - 1) < 0.05, (f_meas, f_line)
    assert abs(f_meas / f_line - 1) < 0.01, (f_meas, f_line)   # measured: within 0.1 %


def _ringing_peak(P, x0, Ts=0.0005, n=2000):
    """Piston held at x0, a short valve pulse, then the valve closed: the
    spectral peak of the port pressure p1 (sampled at Ts, Nyquist 1 kHz)."""
    plant = Plant(hold_piston(P.copy()), Ts=Ts, x0=x0)
    p1 = np.empty(n)
    for k in range(n):
        plant.step(0.05 if k < 2 else 0.0)
        p1[k] = plant.outputs()[2]
    assert plant.mode == 0 and plant.y[0] == x0
    s = (p1 - p1.mean()) * np.hanning(n)
    nfft = 16 * n
    return peak(np.fft.rfftfreq(nfft, Ts), np.abs(np.fft.rfft(s, nfft)), 20.0)


@pytest.mark.parametrize("f_line", [195.0, 170.0])
def test_line_mode_at_configured_frequency_and_moving_with_position(rig, f_line):
    P = rig_with(rig, effect("line_dynamics", f=f_line))
    found = {}
    for x0 in (0.1, MID, 1.1):
        found[x0] = _ringing_peak(P, x0)
        # the ladder's own first mode at that position (undamped; zeta 0.02 shifts 0.02 %)
        V1 = P[prm.V10] * (1 - P[prm.LINE_FRAC]) + P[prm.A1] * x0
        f_th = ladder_modes(P[prm.V10] * P[prm.LINE_FRAC], V1, P[prm.BETA], P[prm.LINE_L1])[0]
        assert abs(found[x0] / f_th - 1) < 0.005, (x0, found[x0], f_th)
    assert abs(found[MID] / f_line - 1) < 0.005, found
    # the mode rises towards the cap end (smaller chamber 1), falls towards the rod end
    assert found[0.1] > 1.08 * found[MID] and found[1.1] < 0.995 * found[MID], found


def test_no_line_mode_without_the_effect(rig):
    """Control experiment: the nominal plant has no pressure ringing to find."""
    plant = Plant(hold_piston(rig.plant_vector()), Ts=0.0005, x0=MID)
    p1 = []
    for k in range(400):
        plant.step(0.05 if k < 2 else 0.0)
        p1.append(plant.y[P1])
    assert np.ptp(p1[5:]) == 0.0   # held piston, closed valve: constant pressure


# --- valve (spool) dynamics ----------------------------------------------------------------------

def _spool_response(rig, fn, zeta, f, Ts, amp=0.02, T=0.5, settle=0.2):
    """Fitted phase lag (deg) and gain of the spool position y[4] behind the
    commanded samples u_k = amp sin(2 pi f t_k), open loop, piston free."""
    P = rig_with(rig, effect("valve_dynamics", fn=fn, zeta=zeta))
    plant = Plant(P, Ts=Ts, x0=MID)
    t = np.arange(int(round(T / Ts))) * Ts
    u = amp * np.sin(2 * np.pi * f * t)
    xs = np.empty_like(u)
    for k, uk in enumerate(u):
        xs[k] = plant.y[XS]          # spool at t_k, when u_k is commanded
        plant.step(uk)
    m = t >= settle
    M = np.column_stack([np.sin(2 * np.pi * f * t[m]), np.cos(2 * np.pi * f * t[m])])
    cu = np.linalg.lstsq(M, u[m], rcond=None)[0]
    cx = np.linalg.lstsq(M, xs[m], rcond=None)[0]
    lag = math.degrees(math.atan2(cu[1], cu[0]) - math.atan2(cx[1], cx[0]))
    return lag, math.hypot(*cx) / math.hypot(*cu), plant


def _spool_theory(fn, zeta, f, Ts):
    """Lag (deg) and gain of wn^2/(s^2 + 2 zeta wn s + wn^2), continuous and
    exactly discretised with the zero-order hold of the command."""
    wn, w = 2 * np.pi * fn, 2 * np.pi * f
    G = wn ** 2 / ((1j * w) ** 2 + 2 * zeta * wn * 1j * w + wn ** 2)
    A = np.array([[0.0, 1.0], [-wn ** 2, -2 * zeta * wn]])
    Ad, Bd, Cd, _, _ = cont2discrete((A, np.array([[0.0], [wn ** 2]]), np.array([[1.0, 0.0]]),
                                      np.zeros((1, 1))), Ts, "zoh")
    Gd = (Cd @ np.linalg.solve(np.exp(1j * w * Ts) * np.eye(2) - Ad, Bd))[0, 0]
    return -math.degrees(np.angle(G)), abs(G), -math.degrees(np.angle(Gd)), abs(Gd)


@pytest.mark.parametrize("fn, zeta", [(100.0, 0.7), (80.0, 0.6), (150.0, 0.9)])
def test_spool_phase_lag_at_30hz(rig, fn, zeta):
    f, Ts = 30.0, 0.0005
    lag, gain, plant = _spool_response(rig, fn, zeta, f, Ts)
    lag_ct, gain_ct, lag_zoh, gain_zoh = _spool_theory(fn, zeta, f, Ts)
    # the held command lags its samples by half a period: omega*Ts/2 = 2.7 deg at 30 Hz
    half_sample = math.degrees(2 * np.pi * f * Ts / 2)
    assert abs(lag - (lag_ct + half_sample)) < 0.5, (lag, lag_ct, half_sample)
    assert abs(lag - lag_zoh) < 0.01, (lag, lag_zoh)
    assert abs(gain / gain_ct - 1) < 0.005 and abs(gain / gain_zoh - 1) < 1e-3
    assert abs(plant.y[0] - MID) > 1e-5      # piston free, moving


def test_spool_phase_lag_at_the_rig_rate(rig):
    """Same at the emulator's 500 Hz (the ZOH half sample is 10.8 deg there)."""
    lag, gain, _ = _spool_response(rig, 100.0, 0.7, 30.0, 0.002)
    _, _, lag_zoh, gain_zoh = _spool_theory(100.0, 0.7, 30.0, 0.002)
    assert abs(lag - lag_zoh) < 0.01 and abs(gain / gain_zoh - 1) < 1e-3


def test_spool_rate_limit(rig):
    P = rig_with(rig, effect("valve_dynamics", rate=50.0))
    plant = Plant(P, Ts=0.0005, x0=MID)
    xs = [plant.y[XS]]
    for _ in range(100):
        plant.step(0.5)
        xs.append(plant.y[XS])
    rate = np.diff(xs) / plant.Ts
    assert abs(xs[-1] - 0.5) < 1e-3
    assert rate.max() <= 50.0 * 1.01, rate.max()


# --- leakage --------------------------------------------------------------------------------------

def _pressure_set(rig, F, p2):
    return (F + rig.A2 * p2) / rig.A1, p2


@pytest.mark.parametrize("C, x0, where", [
    (1e-12, MID, "mid"), (3e-12, MID, "mid"), (1e-12, 1.22, "rod-end stop"), (5e-12, 1.22, "rod-end stop")])
def test_leakage_equalises_pressures_with_the_chamber_time_constant(rig, C, x0, where):
    """Valve closed, piston stuck (by its own Coulomb friction at mid-stroke,
    F kept inside +-400 N; or pressed against the rod-end stop): p1 - p2 decays
    as exp(-t/tau), tau = 1/(beta C (1/V1 + 1/V2))."""
    P = rig_with(rig, effect("leakage", C=C))
    if where == "mid":
        p1, p2 = _pressure_set(rig, -350.0, 0.63e6)   # p1 < p2, F ends near +225 N
    else:
        p1, p2 = 2.0e6, 0.5e6                        # F > 0 pushes into the stop
    plant = Plant(P, x0=x0, p1_0=p1, p2_0=p2)
    V1, V2 = volumes(x0, P)
    tau = 1.0 / (P[prm.BETA] * C * (1 / V1 + 1 / V2))
    n = int(round(3 * tau / plant.Ts))
    d = [p1 - p2]
    for _ in range(n):
        plant.step(0.0)
        assert plant.mode == 0 and plant.y[0] == x0
        d.append(plant.y[P1] - plant.y[P2])
    t = np.arange(n + 1) * plant.Ts
    slope, _ = np.polyfit(t, np.log(np.array(d) / d[0]), 1)
    tau_meas = -1.0 / slope
    assert abs(tau_meas / tau - 1) < 0.01, (tau_meas, tau)
    assert abs(d[-1] / d[0]) < 0.06      # three time constants: equalised to 5 %
    # volume-weighted mean pressure conserved (the leak only moves oil across; the
    # cavitation transition's factor 1 - exp(-(p - p_floor)/width) on the falling side,
    # about 1e-4 at 0.44 MPa, is all that is lost)
    assert abs((V1 * plant.y[P1] + V2 * plant.y[P2]) / (V1 * p1 + V2 * p2) - 1) < 1e-4


def test_no_leakage_keeps_pressures(rig):
    p1, p2 = _pressure_set(rig, -350.0, 0.63e6)
    plant = Plant(rig.plant_vector(), x0=MID, p1_0=p1, p2_0=p2)
    for _ in range(200):
        plant.step(0.0)
    assert (plant.y[P1], plant.y[P2]) == (p1, p2)


# --- valve overlap (dead band) ---------------------------------------------------------------------

@pytest.mark.parametrize("u_o", [0.02, 0.05, 0.005])
def test_overlap_no_flow_below_flow_above(rig, u_o):
    P = rig_with(rig, effect("valve_deadband", u_o=u_o))
    pe1, pe2 = equilibrium_pressures(P)
    for sign in (1.0, -1.0):
        plant = Plant(P, x0=MID)
        for _ in range(50):
            plant.step(sign * 0.9 * u_o)
        assert (plant.y[P1], plant.y[P2]) == (pe1, pe2)     # no flow at all
        assert plant.y[0] == MID
        # control: the nominal valve passes flow at the same command
        nominal = Plant(rig.plant_vector(), x0=MID)
        nominal.step(sign * 0.9 * u_o)
        assert sign * (nominal.y[P1] - pe1) > 0
        # above the overlap: the flow of the opening (|u| - u_o)/(1 - u_o)
        u = sign * 1.5 * u_o
        h = 1e-5
        plant = Plant(P, Ts=h, n_sub=1, x0=MID)
        plant.step(u)
        e = 0.5 * u_o / (1 - u_o)
        if sign > 0:
            q1 = P[prm.C1] * e * math.sqrt(P[prm.PS] - pe1)
            q2 = -P[prm.C3] * e * math.sqrt(pe2 - P[prm.PR])
        else:
            q1 = -P[prm.C2] * e * math.sqrt(pe1 - P[prm.PR])
            q2 = P[prm.C4] * e * math.sqrt(P[prm.PS] - pe2)
        assert flows(overlap(u, u_o), pe1, pe2, P) == pytest.approx((q1, q2), rel=1e-12)
        V1, V2 = volumes(MID, P)
        rate1 = (plant.y[P1] - pe1) / h
        rate2 = (plant.y[P2] - pe2) / h
        assert abs(rate1 / (P[prm.BETA] / V1 * q1) - 1) < 0.01, (rate1, q1)
        assert abs(rate2 / (P[prm.BETA] / V2 * q2) - 1) < 0.01, (rate2, q2)


# --- stiction ---------------------------------------------------------------------------------------

def _slides(P, rig, F, n=20):
    """Direction the piston moves at rest at mid-stroke under fluid force F (valve closed)."""
    p1, p2 = _pressure_set(rig, F, 2.0e6)
    plant = Plant(P, x0=MID, p1_0=p1, p2_0=p2)
    for _ in range(n):
        plant.step(0.0)
    return int(np.sign(plant.y[0] - MID))


@pytest.mark.parametrize("ratio_pos, ratio_neg", [(2.2, 1.5), (1.6, 2.4)])
def test_stiction_breakaway_at_ratio_times_coulomb(rig, ratio_pos, ratio_neg):
    P = rig_with(rig, effect("stiction", ratio_pos=ratio_pos, ratio_neg=ratio_neg))
    Fs_pos = ratio_pos * rig["coulomb_pos"]
    Fs_neg = ratio_neg * rig["coulomb_neg"]
    assert _slides(P, rig, 0.98 * Fs_pos) == 0 and _slides(P, rig, 1.02 * Fs_pos) == 1
    assert _slides(P, rig, -0.98 * Fs_neg) == 0 and _slides(P, rig, -1.02 * Fs_neg) == -1
    # asymmetric: the force between the two breakaway levels moves it one way only
    F_mid = 0.5 * (Fs_pos + Fs_neg)
    if Fs_pos > Fs_neg:
        assert _slides(P, rig, F_mid) == 0 and _slides(P, rig, -F_mid) == -1
    else:
        assert _slides(P, rig, F_mid) == 1 and _slides(P, rig, -F_mid) == 0
    # the nominal rig breaks away at the Coulomb level already
    assert _slides(rig.plant_vector(), rig, 1.1 * rig["coulomb_pos"]) == 1
    # Stribeck: sliding friction decays from breakaway to Coulomb with speed
    v_s = P[prm.V_STRIBECK]
    assert slip_force(1e-9, 1, P) == pytest.approx(Fs_pos, rel=1e-6)
    assert slip_force(-1e-9, -1, P) == pytest.approx(-Fs_neg, rel=1e-6)
    assert slip_force(5 * v_s, 1, P) == pytest.approx(rig["coulomb_pos"], rel=1e-6)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_stiction_breakaway_force_in_a_slow_ramp(rig, sign):
    """A small valve opening ramps the force up from 0; the piston starts moving
    when the (true) fluid force reaches the breakaway level of its direction."""
    P = rig_with(rig, effect("stiction"))
    Fs = P[prm.FS_POS] if sign > 0 else P[prm.FS_NEG]
    plant = Plant(P, x0=MID)
    for _ in range(4000):
        F_stuck = plant.outputs()[4]      # at rest at the start of this period
        plant.step(sign * 0.001)          # about 4 N more per period
        if plant.y[0] != MID:
            break
    else:
        pytest.fail("the piston never broke away")
    assert plant.mode == sign and sign * plant.y[1] > 0
    assert 0.99 * Fs <= sign * F_stuck <= Fs, (F_stuck, Fs)


# --- entrained air ------------------------------------------------------------------------------------

def _measured_bulk_modulus(P, p1, u=0.002, h=2e-5):
    """Piston pressed on the rod-end stop, side 2 at 0, a small opening into
    side 1: beta_e = V1 * (dp1/dt) / q1 over one short step."""
    stroke = P[prm.STROKE]
    plant = Plant(P, Ts=h, n_sub=1, x0=stroke, p1_0=p1, p2_0=0.0)
    plant.step(u)
    assert plant.mode == 0 and plant.y[0] == stroke
    dp = plant.y[P1] - p1
    q = flows(u, p1 + 0.5 * dp, 0.0, P)[0]
    V1, _ = volumes(stroke, P)
    return V1 * dp / h / q, p1 + 0.5 * dp


@pytest.mark.parametrize("alpha, kappa", [(0.01, 1.4), (0.03, 1.0), (0.005, 1.2)])
def test_entrained_air_softens_the_oil_at_low_pressure(rig, alpha, kappa):
    P = rig_with(rig, effect("entrained_air", alpha=alpha, kappa=kappa))
    measured = {}
    for p in (0.1e6, 1.0e6, 5.0e6):
        beta_e, p_mid = _measured_bulk_modulus(P, p)
        assert abs(beta_e / bulk_modulus(p_mid, P) - 1) < 0.005, (p, beta_e, bulk_modulus(p_mid, P))
        measured[p] = beta_e
    assert measured[0.1e6] < measured[1.0e6] < measured[5.0e6] < P[prm.BETA]
    assert measured[0.1e6] < 0.5 * P[prm.BETA]
    # the formula itself: x_a = alpha (p_atm/p_abs)^(1/kappa), 1/beta_e = (1-x_a)/beta + x_a/(kappa p_abs)
    pabs = 0.1e6 + P[prm.P_ATM]
    xa = alpha * (P[prm.P_ATM] / pabs) ** (1 / kappa)
    assert bulk_modulus(0.1e6, P) == pytest.approx(1 / ((1 - xa) / P[prm.BETA] + xa / (kappa * pabs)),
                                                   rel=1e-12)
    # without air the same experiment gives the oil's beta at every pressure
    P0 = rig.plant_vector()
    for p in (0.1e6, 5.0e6):
        assert abs(_measured_bulk_modulus(P0, p)[0] / P0[prm.BETA] - 1) < 1e-3


# --- supply droop --------------------------------------------------------------------------------------

@pytest.mark.parametrize("droop", [0.05, 0.10, 0.01])
def test_supply_droop_at_full_opening(rig, droop):
    P = rig_with(rig, effect("supply_droop", droop=droop))
    P0 = rig.plant_vector()
    ps = P[prm.PS]
    q_rated = P[prm.C1] * P[prm.U_MAX] * math.sqrt(ps)
    # full opening into an unloaded chamber: the flow solves q = c sqrt(ps (1 - droop q/q_rated))
    r = 0.5 * (-droop + math.sqrt(droop ** 2 + 4.0))
    for u, side in ((1.0, 0), (-1.0, 1)):          # supply -> side 1, supply -> side 2
        q = abs(flows(u, 0.0, 0.0, P)[side])
        q0 = abs(flows(u, 0.0, 0.0, P0)[side])
        assert q0 == pytest.approx(q_rated, rel=1e-12)
        assert q / q0 == pytest.approx(r, rel=1e-9)
        # the supply seen by the orifice dropped by the configured fraction of the flow
        ps_eff = (q / P[prm.C1]) ** 2
        assert (ps - ps_eff) / ps == pytest.approx(droop * q / q_rated, rel=1e-9)
        assert 0.45 * droop < 1 - q / q0 < 0.5 * droop
    # small openings hardly droop (the gain loss is in fast moves)
    assert flows(0.05, 0.0, 0.0, P)[0] / flows(0.05, 0.0, 0.0, P0)[0] > 1 - 0.03 * droop
    # the same in the plant: pressure rise into side 1 at full opening, piston on the stop
    rises = []
    for PP in (P, P0):
        plant = Plant(PP, Ts=1e-5, n_sub=1, x0=P[prm.STROKE], p1_0=0.0, p2_0=0.0)
        plant.step(1.0)
        rises.append(plant.y[P1])
    assert rises[0] / rises[1] == pytest.approx(r, rel=2e-3)


# --- sensors ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("samples", [1, 2, 3])
def test_sensor_delay_in_whole_samples(rig, samples):
    emu = RigEmulator(rig, effect("sensor_delay", samples=float(samples)), Sensors.ideal())
    assert emu.sensors.delay == samples and np.array_equal(emu.P, rig.plant_vector())
    rec = emu.run(get_scenario("check"), duration=1.5)
    for meas, true in (("x", "x_true"), ("p1", "p1_true"), ("p2", "p2_true")):
        m, t = rec[:, col(meas)], rec[:, col(true)]
        assert np.array_equal(m[samples:], t[:-samples]), meas
        assert np.all(m[:samples] == t[0])
        # found, not assumed: the lag that best aligns the increments
        dm, dt = np.diff(m), np.diff(t)
        errs = [np.abs(dm[lag:] - dt[:len(dt) - lag]).sum() for lag in range(6)]
        assert int(np.argmin(errs)) == samples


def test_sensor_quantisation_steps(rig):
    emu = RigEmulator(rig, {}, Sensors.for_rig(rig), seed=4)
    qx, qp = 1.22 / 65536, 20.7e6 / 65536
    assert np.allclose(emu.sensors.vector()[:2], [qx, qp], rtol=1e-15)
    rec = emu.run(get_scenario("check"), duration=3.0)
    for name, q in (("x", qx), ("p1", qp), ("p2", qp)):
        m = rec[:, col(name)]
        assert np.abs(m / q - np.round(m / q)).max() < 1e-6, name      # on the converter grid
        d = np.diff(m)
        assert np.abs(d / q - np.round(d / q)).max() < 1e-6, name      # steps: whole multiples
        step = np.abs(d[d != 0]).min()
        assert step == pytest.approx(q, rel=1e-9), (name, step, q)     # and the finest is one
        assert len(np.unique(m)) > 50


@pytest.mark.parametrize("noise_x, noise_p", [(5e-6, 3e3), (2e-5, 1e4)])
def test_sensor_noise(rig, noise_x, noise_p):
    rec = RigEmulator(rig, {}, Sensors(noise_x=noise_x, noise_p=noise_p, adc_bits=0), seed=11) \
        .run(get_scenario("check"), duration=6.0)
    ex = rec[:, col("x")] - rec[:, col("x_true")]
    ep = np.concatenate([rec[:, col("p1")] - rec[:, col("p1_true")],
                         rec[:, col("p2")] - rec[:, col("p2_true")]])
    assert abs(ex.std() / noise_x - 1) < 0.05 and abs(ex.mean()) < 0.1 * noise_x
    assert abs(ep.std() / noise_p - 1) < 0.05 and abs(ep.mean()) < 0.1 * noise_p
    # noise, quantisation and delay together: exactly quantise(true + noise) of the sample d back
    sens = Sensors.for_rig(rig, noise_x=noise_x, noise_p=noise_p)
    emu = RigEmulator(rig, effect("sensor_delay", samples=2.0), sens, seed=5)
    n = 1001
    rec = emu.run(get_scenario("check"), duration=(n - 1) * rig.Ts)
    noise = sens.noise(n, np.random.default_rng(5))
    qx, qp = sens.vector()[:2]
    for c, name, q in ((0, "x", qx), (1, "p1", qp), (2, "p2", qp)):
        expect = np.array([quantise(v, q) for v in rec[:, col(name + "_true")] + noise[:, c]])
        assert np.array_equal(rec[2:, col(name)], expect[:-2]), name
        err = rec[2:, col(name)] - rec[:-2, col(name + "_true")]
        sigma = noise_x if c == 0 else noise_p
        assert abs(err.std() / math.sqrt(sigma ** 2 + q ** 2 / 12) - 1) < 0.1, (name, err.std())


def test_sensor_seed(rig):
    sc = get_scenario("check")
    a = RigEmulator(rig, {}, seed=1).run(sc, duration=0.5)
    b = RigEmulator(rig, {}, seed=1).run(sc, duration=0.5)
    c = RigEmulator(rig, {}, seed=2).run(sc, duration=0.5)
    assert np.array_equal(a, b) and not np.array_equal(a[:, col("x")], c[:, col("x")])


# --- parameter error -------------------------------------------------------------------------------

def test_parameter_error_scales_the_plant_vector(rig):
    P0 = rig.plant_vector()
    e = effect("parameter_error", c_scale=0.7, c_skew=1.15, beta_scale=1.3, mass_scale=0.85,
               coulomb_scale=1.4)
    P, _ = apply_effects(P0, e)
    expect = {prm.C1: 0.7, prm.C3: 0.7, prm.C2: 0.7 * 1.15, prm.C4: 0.7 * 1.15, prm.BETA: 1.3,
              prm.MASS: 0.85, prm.FC_POS: 1.4, prm.FC_NEG: 1.4, prm.FS_POS: 1.4, prm.FS_NEG: 1.4}
    for i, factor in expect.items():
        assert P[i] == pytest.approx(factor * P0[i], rel=1e-15), prm.PLANT_PARAMETERS[i].name
    untouched = [i for i in range(prm.N_PLANT) if i not in expect]
    assert np.array_equal(P[untouched], P0[untouched])
    # defaults: 0.85 on the valve, 0.8 on beta
    P, _ = apply_effects(P0, effect("parameter_error"))
    assert P[prm.C1] == pytest.approx(0.85 * P0[prm.C1]) and P[prm.BETA] == pytest.approx(0.8e9)


def test_effect_order_does_not_matter(rig):
    """Stiction (breakaway = ratio * Coulomb) and parameter_error (scaling Coulomb)
    give the same plant in either order; likewise every effect together."""
    a = {**effect("stiction"), **effect("parameter_error", coulomb_scale=1.3)}
    b = {**effect("parameter_error", coulomb_scale=1.3), **effect("stiction")}
    Pa, Pb = rig_with(rig, a), rig_with(rig, b)
    assert np.allclose(Pa, Pb, rtol=1e-15, atol=0)
    assert Pa[prm.FS_POS] == pytest.approx(2.2 * 1.3 * 400.0)
    every = {n: e.defaults() for n, e in EFFECTS.items()}
    assert np.allclose(rig_with(rig, every), rig_with(rig, dict(reversed(every.items()))),
                       rtol=1e-15, atol=0)


# --- every effect on: the integrator stays accurate -------------------------------------------------

@pytest.mark.parametrize("name, duration", [("check", 3.0), ("excite", 2.0), ("step_rise_0.15s", 1.0)])
def test_every_effect_on_integrator_accurate_and_stable(rig, name, duration):
    # the plant effects (the transducer offset of the outside effects is in the sensors, not the plant)
    every = {n: e.defaults() for n, e in EFFECTS.items() if n != "pressure_offset"}
    emu = RigEmulator(rig, every, Sensors.ideal())
    assert emu.sensors.delay == 2
    assert emu.n_sub == substeps(emu.P, rig.Ts) > 2 * substeps(rig.plant_vector(), rig.Ts)
    sc = get_scenario(name)
    n = int(round(duration / rig.Ts)) + 1
    args = (emu.P, sc.controller_vector(rig), sc.trajectory_vector(),
            emu.initial_state(sc.initial_state(emu.P)), 0, n, rig.Ts)
    a = closed_loop.simulate(*args, emu.n_sub, emu.sensors.vector())
    b = closed_loop.simulate(*args, 2 * emu.n_sub, emu.sensors.vector())
    assert np.array_equal(a, emu.run(sc, duration=duration))
    assert np.isfinite(a).all()
    x = a[:, col("x_true")]
    assert 0.0 < x.min() and x.max() < rig["stroke"]
    assert np.ptp(x) > 1e-3                                       # it really moved
    dx = np.abs(x - b[:, col("x_true")]).max()
    dp = max(np.abs(a[:, col(c)] - b[:, col(c)]).max() for c in ("p1_true", "p2_true"))
    assert dx < 1e-7 and dp < 100.0, (dx, dp)      # < 0.1 um, < 0.1 kPa


def test_every_effect_on_with_real_sensors_and_jitter(rig):
    every = {n: e.defaults() for n, e in EFFECTS.items()}
    emu = RigEmulator(rig, every, seed=3, jitter=0.02)
    rec = emu.run(get_scenario("check"))
    assert rec.shape == (4001, len(COLUMNS)) and np.isfinite(rec).all()
    x = rec[:, col("x_true")]
    assert 0.0 < x.min() and x.max() < rig["stroke"]
    # the held-out run's P loop still tracks its 2 cm steps on this rig
    assert np.abs(x - rec[:, col("x_ref")]).max() < 0.02
    d = emu.describe()
    assert d["effects"] == every and d["seed"] == 3 and d["n_sub"] == emu.n_sub


# --- parse_effects ---------------------------------------------------------------------------------

def test_parse_effects_example():
    e = parse_effects("valve_dynamics=fn=80,zeta=0.6,leakage")
    assert e == {"valve_dynamics": {"fn": 80.0, "zeta": 0.6, "rate": 0.0},
                 "leakage": {"C": 1e-12}}
    assert list(e) == ["valve_dynamics", "leakage"]
    assert parse_effects("") == parse_effects("none") == parse_effects(None) == {}
    assert parse_effects(" line_dynamics=f=170 , stiction ") == {
        **effect("line_dynamics", f=170.0), **effect("stiction")}
    every = parse_effects(",".join(EFFECTS))
    assert every == {n: e.defaults() for n, e in EFFECTS.items()}


@pytest.mark.parametrize("text, fragments", [
    ("bogus", ["bogus", "unknown effect", "valve_dynamics"]),
    ("leakage,bogus", ["bogus", "unknown effect"]),
    ("fn=80", ["fn", "unknown effect"]),
    ("valve_dynamics=fnn=80", ["valve_dynamics", "fnn", "fn, zeta, rate"]),
    ("leakage=C=1", ["leakage", "C", "outside", "3e-11"]),
    ("valve_dynamics=fn=80,zeta=0.1", ["valve_dynamics", "zeta", "0.1", "[0.2, 2]"]),
    ("valve_dynamics=fn=5", ["valve_dynamics", "fn", "5", "[15, 600]"]),
    ("line_dynamics=f=nan", ["line_dynamics", "f", "nan"]),
    ("line_dynamics=f=inf", ["line_dynamics", "f", "inf"]),
    ("sensor_delay=samples=7", ["sensor_delay", "samples", "7", "[0, 6]"]),
    ("sensor_delay=samples=2.5", ["sensor_delay", "samples", "2.5", "whole number"]),
    ("supply_droop=droop=abc", ["supply_droop", "droop", "abc", "not a number"]),
    ("leakage,leakage", ["leakage", "twice"]),
])
def test_parse_effects_errors(text, fragments):
    with pytest.raises(ParameterError) as err:
        parse_effects(text)
    msg = str(err.value)
    for fragment in fragments:
        assert fragment in msg, (fragment, msg)


def test_documented_ranges_are_enforced_at_both_ends():
    """Inside the soft range: silent; between soft and hard: accepted with a warning; beyond: an error."""
    import warnings
    for eff in EFFECTS.values():
        assert eff.parameters
        for spec in eff.parameters:
            assert spec.hard_lo <= spec.lo <= spec.default <= spec.hi <= spec.hard_hi, (eff.name, spec.name)
            for ok in (spec.lo, spec.hi):
                with warnings.catch_warnings():
                    warnings.simplefilter("error")
                    assert check_effect(eff.name, {spec.name: ok}) == []
                    parse_effects(f"{eff.name}={spec.name}={ok!r}")
            span = spec.hard_hi - spec.hard_lo
            for soft_out, hard in ((spec.lo - 0.5 * (spec.lo - spec.hard_lo), spec.hard_lo),
                                   (spec.hi + 0.5 * (spec.hard_hi - spec.hi), spec.hard_hi)):
                if hard == (spec.lo if hard == spec.hard_lo else spec.hi) or (
                        eff.name == "sensor_delay" and soft_out != round(soft_out)):
                    continue
                with pytest.warns(UserWarning, match="usual range"):
                    parse_effects(f"{eff.name}={spec.name}={soft_out!r}")
            for bad in (spec.hard_lo - 0.01 * span - 1e-300, spec.hard_hi + 0.01 * span):
                with pytest.raises(ParameterError, match=spec.name):
                    parse_effects(f"{eff.name}={spec.name}={bad!r}")
    with pytest.raises(ParameterError, match="bogus"):
        apply_effects(np.zeros(prm.N_PLANT), {"bogus": {}})


def test_widened_ranges_of_issue_16():
    """Spool bandwidth down to 30 Hz, overlap to 6 %, delay to 4 samples, air to 3.5 %: no warning."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parse_effects("valve_dynamics=fn=30,valve_deadband=u_o=0.06,sensor_delay=samples=4,"
                      "entrained_air=alpha=0.035")
    # a fitted fn = 38 Hz (refused before by a range starting at 50 Hz) is accepted silently
    assert parse_effects("valve_dynamics=fn=38")["valve_dynamics"]["fn"] == 38.0


def test_diagnosis_candidates_search_what_record_accepts():
    """Every candidate's search bounds lie inside the emulator's hard limits of the same parameter."""
    from bench.diagnosis.candidates import EFFECT_CANDIDATES
    for cand in EFFECT_CANDIDATES:
        cls = cand.effect_class
        for f in cand.free:
            if f.name == "v_smooth":
                continue            # a shape parameter of the smooth-friction variant, not of the emulator
            spec = EFFECTS[cls].spec(f.name)
            assert spec.hard_lo <= f.lo < f.hi <= spec.hard_hi, (cand.name, f.name)
    assert set(EFFECT_CANDIDATES[-1].delays) <= set(range(0, int(EFFECTS["sensor_delay"].spec("samples").hard_hi) + 1))


@pytest.mark.parametrize("name", ["viscous_friction", "return_pressure", "pressure_offset"])
def test_outside_effects_change_the_rig_and_are_not_candidates(rig, name):
    """The effects outside the diagnosis' classes: real on the emulated rig, absent from the candidates."""
    from bench.diagnosis.candidates import ALL_EFFECTS
    from bench.emulator import OUTSIDE_EFFECTS
    assert name in OUTSIDE_EFFECTS and name not in ALL_EFFECTS
    sc = get_scenario("check")
    base = RigEmulator(rig, {}, Sensors.ideal()).run(sc, duration=1.0)
    on = RigEmulator(rig, effect(name), Sensors.ideal()).run(sc, duration=1.0)
    if name == "pressure_offset":
        # the p2 transducer reads high by the offset from the first sample on
        assert on[0, col("p2")] - base[0, col("p2")] == pytest.approx(2e5, rel=1e-9)
    else:
        P = RigEmulator(rig, effect(name), Sensors.ideal()).P
        assert (P[prm.VISCOUS] == 4000.0) if name == "viscous_friction" else (P[prm.PR] == 5e5)
        assert np.abs(on[:, col("p1")] - base[:, col("p1")]).max() > 1e4
