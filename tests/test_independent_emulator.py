"""The independent emulator (bench.independent_emulator): nominal agreement with the core,
each effect's physical signature, the acquisition chain, determinism and the trace format."""
import math

import numpy as np
import pytest
from scipy.signal import welch

from bench.experiment.scenarios import get_scenario
from bench.independent_emulator import layout as L
from bench.independent_emulator.cases import GROUPS, case_rig, expand_groups, make_case, plan
from bench.independent_emulator.effects import CLASSES, EFFECTS, OUTSIDE, draw
from bench.independent_emulator.plant import (
    breakaway,
    bulk_modulus,
    friction_level,
    land_opening,
    new_work,
    step,
    update_gms,
)
from bench.independent_emulator.rig import IndependentRig, Transducers

X, V, P1, P2 = 2, 6, 3, 4      # record columns: measured x, true v, measured p1, p2
XT, P1T = 5, 7                 # true x, true p1


def _run(rig, effects=None, scenario="check", **kw):
    return IndependentRig(rig, effects or {}, exact_sensors=kw.pop("exact", True), **kw).run(get_scenario(scenario))


def _plant(rig, effects=None, **values):
    """Plant vector and rest state (at mid-stroke) of a rig with effects and overridden slots."""
    emu = IndependentRig(rig, effects or {}, exact_sensors=True)
    P = emu.plant.copy()
    for k, v in values.items():
        P[L.p_index(k)] = v
    y = emu.initial_state(get_scenario("check"))
    return P, y


def _advance(P, y, n, h=5e-5, u_old=0.0, u_new=0.0, t_sw=0.0, mode=0, t0=0.0):
    """n fine steps of the plant alone (command held); returns (times, states, mode)."""
    H = np.zeros((512, 8))
    work = new_work()
    gstick = np.ones(L.N_GMS, dtype=np.bool_)
    out = np.empty((n + 1, y.size))
    out[0] = y
    for j in range(n):
        v_prev = y[L.V]
        mode = step(t0 + j * h, y, h, mode, gstick, u_old, u_new, t_sw, P, H, j, work)
        if int(P[L.FR_MODEL]) == 1:
            update_gms(y, gstick, v_prev, y[L.X], P)
        out[j + 1] = y
    return t0 + h * np.arange(n + 1), out, mode


# --- nominal plant: agreement with the core ------------------------------------------------

@pytest.mark.parametrize("scenario, x_max, p_rms, p_max", [("excite", 25e-6, 3e3, 60e3),
                                                           ("check", 10e-6, 2e3, 5e3)])
def test_no_effect_agrees_with_the_core_nominal_plant(rig, scenario, x_max, p_rms, p_max):
    """Every effect off and exact sensors: the same closed loop as hydroservo's within a few um
    and kPa (measured: excite x 9.6 um max, p rms 1.3 kPa, max 25 kPa at the cavitation floor;
    check x 2.6 um, p 1.5 kPa max)."""
    from bench.experiment.experiment import run_in_process
    rec, _ = _run(rig, scenario=scenario)
    core = run_in_process(scenario)
    assert np.max(np.abs(rec[:, 1] - core["u"])) < 1e-3
    assert np.max(np.abs(rec[:, X] - core["x"])) < x_max
    for i, c in ((P1, "p1"), (P2, "p2")):
        d = rec[:, i] - core[c]
        assert np.sqrt(np.mean(d ** 2)) < p_rms
        assert np.max(np.abs(d)) < p_max


# --- effects: physical signatures ------------------------------------------------------------

def test_entrained_air_lowers_the_bulk_modulus_at_low_pressure_by_law(rig):
    P, _ = _plant(rig)
    beta = P[L.BETA]
    p0 = P[L.P_ATM]
    values = {}
    for law, extra in (("merritt", {"p_ref": 2e6}), ("polytropic", {}), ("dissolving", {"p_c": 4e6})):
        Q = P.copy()
        from bench.independent_emulator.effects import apply_effects
        apply_effects({"entrained_air": {"law": law, "air": 0.01, "n": 1.0, **extra}}, Q, np.zeros(L.N_S),
                      rig.values)
        lo, hi = bulk_modulus(0.5e6, Q), bulk_modulus(3e6, Q)
        assert lo < hi < beta
        values[law] = (lo, hi, Q)
    # Merritt by hand: 1/beta_e = 1/beta + x/(n p_abs), x the share at p_ref
    x = 0.01 * p0 / (2e6 + p0)
    assert values["merritt"][0] == pytest.approx(1.0 / (1.0 / beta + x / (0.5e6 + p0)), rel=1e-12)
    # the laws differ by about 2x at 0.5 MPa for the same air content
    assert values["merritt"][0] / values["polytropic"][0] > 1.5
    # dissolved above p_c: the oil's modulus again
    assert bulk_modulus(5e6, values["dissolving"][2]) == beta


def test_stribeck_curve_and_breakaway(rig):
    P, _ = _plant(rig, fs_pos=800.0, vs_pos=0.01, delta_pos=0.7)
    fc = P[L.FC_POS]
    assert friction_level(0.0, 1, 0.6, P) == pytest.approx(800.0)
    assert friction_level(0.01, 1, 0.6, P) == pytest.approx(fc + (800.0 - fc) / math.e)
    assert friction_level(1.0, 1, 0.6, P) == pytest.approx(fc, abs=1e-3)
    assert breakaway(1, 0.6, P) == 800.0 and breakaway(-1, 0.6, P) == P[L.FC_NEG]


def _with_force(P, y, F):
    """Chamber pressures that give fluid force F, volumes so large that motion keeps them."""
    P[L.V10] = P[L.V20] = 10.0
    y[L.P1] = 3e6
    y[L.P2] = (3e6 * P[L.A1] - F) / P[L.A2]
    return P, y


def test_hybrid_stiction_holds_below_breakaway_and_slips_above(rig):
    P, y = _with_force(*_plant(rig, fs_pos=900.0, vs_pos=0.005, delta_pos=1.0), 800.0)
    _, ys, mode = _advance(P, y.copy(), 400)
    assert mode == 0 and ys[-1, L.X] == y[L.X] and ys[-1, L.V] == 0.0
    P, y = _with_force(P, y, 950.0)
    _, ys, mode = _advance(P, y.copy(), 400)
    assert mode == 1 and ys[-1, L.V] > 0.0


def test_gms_presliding_displaces_by_force_over_stiffness(rig):
    K = 1e7
    P, y = _with_force(*_plant(rig, fr_model=1.0, fs_pos=800.0, fs_neg=800.0, vs_pos=0.005, vs_neg=0.005,
                               delta_pos=1.0, delta_neg=1.0, gms_k=K, gms_tau=1e-3, gms_zeta=0.3), 80.0)
    _, ys, _ = _advance(P, y.copy(), 8000)         # 0.4 s; overshoot stays below the first element's slip
    assert ys[-1, L.X] - y[L.X] == pytest.approx(80.0 / K, rel=0.02)
    assert abs(ys[-1, L.V]) < 1e-5
    P, y = _with_force(P, y, 1200.0)
    _, ys, _ = _advance(P, y.copy(), 2000)
    assert ys[-1, L.V] > 1e-3                     # past breakaway: sliding


def test_leakage_equalises_the_chambers_with_its_time_constant(rig):
    C = 2e-12
    P, y = _plant(rig, leak_cl=C, fc_pos=1e7, fc_neg=1e7, fs_pos=1e7, fs_neg=1e7)
    xs = y[L.X]
    V1 = P[L.V10] + P[L.A1] * xs
    V2 = P[L.V20] + P[L.A2] * (P[L.STROKE] - xs)
    tau = 1.0 / (P[L.BETA] * C * (1 / V1 + 1 / V2))
    n = int(round(tau / 5e-5))
    _, ys, mode = _advance(P, y.copy(), n)
    d0 = y[L.P1] - y[L.P2]
    assert mode == 0
    assert (ys[-1, L.P1] - ys[-1, L.P2]) / d0 == pytest.approx(math.exp(-1.0), rel=2e-3)


def test_supply_recovers_with_its_time_constant(rig):
    eff = draw("supply_droop", np.random.default_rng(1))
    eff["supply_droop"].update(model="feed_line", turbulent_share=0.0, tau=0.012)
    P, y = _plant(rig, eff)
    ps = P[L.PS]
    y[L.PSN] = 0.8 * ps
    t, ys, _ = _advance(P, y.copy(), int(round(0.012 / 5e-5)))
    assert (ps - ys[-1, L.PSN]) / (0.2 * ps) == pytest.approx(math.exp(-1.0), rel=2e-3)
    # drawing flow sags the supply: valve wide open into an empty side 1
    y2 = y.copy()
    y2[L.PSN] = ps
    y2[L.P1] = 0.0
    _, ys, _ = _advance(P, y2, 20, u_old=1.0, u_new=1.0)
    assert ys[-1, L.PSN] < ps - 1e4
    # the compensated pump recovers too
    eff["supply_droop"].update(model="pump")
    P, y = _plant(rig, eff)
    y[L.PSN] = 0.8 * ps
    _, ys, _ = _advance(P, y.copy(), int(round(6 * 0.012 / 5e-5)))
    assert abs(ps - ys[-1, L.PSN]) < 0.05 * 0.2 * ps


def test_spool_rate_limit_overshoot_and_dead_time(rig):
    P, y = _plant(rig, spool_order=1.0, spool_tau=1e-3, spool_rate=50.0)
    _, ys, _ = _advance(P, y.copy(), 40, u_new=0.5)          # 2 ms at 50 1/s
    assert ys[-1, L.US] == pytest.approx(0.1, rel=1e-6)
    zeta = 0.5
    P, y = _plant(rig, spool_order=2.0, spool_wn=2 * math.pi * 100.0, spool_zeta=zeta)
    _, ys, _ = _advance(P, y.copy(), 400, u_new=0.5)
    overshoot = math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    assert ys[:, L.US].max() == pytest.approx(0.5 * (1 + overshoot), rel=5e-3)
    from bench.independent_emulator.plant import valve_opening
    P, y = _plant(rig, spool_dead=5e-4)
    assert valve_opening(4.9e-4, y, 0.1, 0.3, 5e-4, P) == 0.1
    assert valve_opening(5.0e-4, y, 0.1, 0.3, 5e-4, P) == 0.3


def test_overlap_shapes(rig):
    P, _ = _plant(rig, ovl_u=0.04)
    for kind in (1, 2, 3):
        P[L.OVL_KIND] = kind
        assert land_opening(-0.1, P) == 0.0
        assert land_opening(0.5, P) == pytest.approx(0.46, abs=1e-4)   # offset by the overlap far out
    P[L.OVL_KIND] = 1
    assert land_opening(0.039, P) == 0.0
    P[L.OVL_KIND] = 2
    assert land_opening(0.04, P) == pytest.approx(0.01)                # u^2/(4 u_o): gain rising over the band
    P[L.OVL_KIND] = 0
    assert land_opening(0.3, P) == 0.3                                 # eqs. (1)-(2)


def test_line_resonance_in_the_manifold_pressure(rig):
    f1 = 220.0
    eff = {"line_dynamics": {"f1_hz": f1, "wave_speed": 1100.0, "zeta": 0.02, "frac": 0.8,
                             "length_ratio": 1.0, "tap": "manifold"}}
    a, truth = _run(rig, eff, "excite")
    b, _ = _run(rig, None, "excite")
    assert truth[:, :2].min() >= -1e5            # the line ends cavitate at the floor, no lower
    fr, pa = welch(a[:, P1], fs=500, nperseg=512)
    _, pb = welch(b[:, P1], fs=500, nperseg=512)
    m = fr > 60
    peak = fr[m][np.argmax(pa[m] / pb[m])]
    assert 0.75 * f1 < peak < f1 and np.max(pa[m] / pb[m]) > 100


@pytest.mark.parametrize("shape, d", [("transport", 1.3), ("transport", 2.5), ("anti_alias", 3.4)])
def test_fractional_delay_shifts_by_its_fraction(rig, shape, d):
    eff = {"sensor_delay": {"shape": shape, "samples": d, "filter_samples": 0.9}}
    a, _ = _run(rig, eff)
    t, xm, xt = a[:, 0], a[:, X], a[:, XT]
    grid = np.arange(0.0, 6.0, 0.01)
    err = [np.mean((xm[20:] - np.interp(t[20:] - g * 2e-3, t, xt)) ** 2) for g in grid]
    assert grid[int(np.argmin(err))] == pytest.approx(d, abs=0.02 if shape == "transport" else 0.1)


def test_mains_hum_at_50_hz_in_the_pressure_reading(rig):
    tr = Transducers.realistic_set(np.random.default_rng(3))
    a, _ = IndependentRig(rig, {}, tr, seed=3).run(get_scenario("check"))
    r = a[:, P1] - a[:, P1T]
    r = r - np.mean(r)
    F = np.abs(np.fft.rfft(r)) * 2 / len(r)
    f = np.fft.rfftfreq(len(r), 2e-3)
    above = f > 20
    assert f[above][np.argmax(F[above])] == pytest.approx(tr.hum[0][0], abs=0.3)
    assert F[np.argmin(abs(f - tr.hum[0][0]))] == pytest.approx(tr.hum[0][1], rel=0.15)


def test_readings_clip_at_the_transducer_range(rig):
    tr = Transducers(p_range=(-1.2e5, 3.0e6))
    a, _ = IndependentRig(rig, {}, tr, seed=1).run(get_scenario("check"))
    q = rig["pressure_range"] / 2 ** 16
    assert a[:, P2].max() <= 3.0e6 + q / 2
    assert np.sum(a[:, P2] > 3.0e6 - q) > 10 and a[:, 8].max() > 4e6     # the true p2 goes far above


def test_backlash_is_a_dead_zone_at_reversals(rig):
    b = 1e-3
    a, _ = _run(rig, {"backlash": {"play": b}})
    d = a[:, X] - a[:, XT]
    assert np.all(np.abs(d) <= b / 2 + 1e-9)
    assert np.median(d[a[:, V] > 5e-3]) == pytest.approx(-b / 2, abs=2e-6)
    assert np.median(d[a[:, V] < -5e-3]) == pytest.approx(b / 2, abs=2e-6)


def test_every_full_strength_effect_opens_a_gap_well_above_the_noise():
    from bench.independent_emulator.cases import gap_to_twin
    for e in EFFECTS:
        assert gap_to_twin(e, 7)["max"] > 5.0, e


def test_weaker_draws_are_weaker():
    for e in EFFECTS:
        full = draw(e, np.random.default_rng(5), 1.0)[e]
        half = draw(e, np.random.default_rng(5), 0.5)[e]
        assert full != half, e


# --- cases, traces, determinism ----------------------------------------------------------

def test_plan_groups_sets_and_labels():
    jobs = plan(per_effect=1, n_none=2, n_two=2, n_outside=7, per_weak=1, seed=4)
    groups = {j[1] for j in jobs}
    assert groups == set(GROUPS)
    assert {j[2][0] for j in jobs if j[1] == "outside"} == set(OUTSIDE)
    assert {j[2][0] for j in jobs if j[1] == "single"} == set(CLASSES)
    assert all(len(set(j[2])) == 2 for j in jobs if j[1] in ("two", "dominant"))
    assert len({j[0] for j in jobs}) == len(jobs)
    sub = plan(per_effect=1, n_none=2, n_two=2, n_outside=7, per_weak=1, seed=4, groups=("two",))
    assert sub == [j for j in jobs if j[1] == "two"]
    assert expand_groups(("set1", "none")) == ("single", "none")
    with pytest.raises(ValueError, match="unknown group 'bogus'"):
        expand_groups(("bogus",))


def test_cases_are_deterministic_by_seed_and_pass_the_trace_reader(tmp_path):
    from bench.traces import read_trace
    p1, truth, _ = make_case("transducers_none-000", [], 11, tmp_path / "a")
    p2, _, _ = make_case("transducers_none-000", [], 11, tmp_path / "b")
    p3, _, _ = make_case("transducers_none-000", [], 12, tmp_path / "c")
    for a, b, c in zip(p1, p2, p3):
        assert open(a).read() == open(b).read() != open(c).read()
    assert truth["settings"]["transducers"]["realistic"]
    tr = read_trace(p1[0])
    assert len(tr) == 7001 and tr.rate == pytest.approx(500.0) and {"x_ref", "F_ref"} <= set(tr.extra)
    # realistic transducers read a little below the cavitation floor
    assert min(tr.p1.min(), tr.p2.min()) < -1.02e5
    assert "effects" not in open(p1[0].replace(".csv", ".json")).read()


def test_case_rig_tolerances_within_three_percent():
    emu, names = case_rig("stiction", 9)
    assert names == ["stiction"] and "stiction" in emu.effects
    assert 0.01 <= emu.tolerance <= 0.03
    assert all(abs(d) <= emu.tolerance for d in emu.deviations.values())


def test_cli_rejects_an_unknown_group(capsys):
    from bench.cli import main
    assert main(["blindtest", "--emulator", "independent", "--groups", "bogus"]) == 2
    assert "bogus" in capsys.readouterr().err
