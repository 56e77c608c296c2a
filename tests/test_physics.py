"""Physics invariants of the plant: eqs. (1)-(5), (17) and their numerics.

Every expected value is computed here from the paper's equations or from a
conservation law, never copied from a previous run.
"""
import math

import numpy as np
import pytest
from conftest import record_plant
from hydroservo.chamber import pressure_rate, volumes
from hydroservo.errors import ParameterError
from hydroservo.parameters import (
    A1,
    A2,
    BETA,
    C1,
    C2,
    C3,
    C4,
    DP_LAM,
    FC_NEG,
    FC_POS,
    FS_NEG,
    FS_POS,
    MASS,
    P_FLOOR,
    PR,
    PS,
    STROKE,
    V10,
    V20,
    VISCOUS,
)
from hydroservo.plant import Plant, advance, fluid_force, replay, rhs, work_arrays
from hydroservo.valve import flows, signed_root
from scipy.optimize import brentq


def pressures_for_force(P, F, p2=2.5e6):
    """(p1, p2) with p1*A1 - p2*A2 = F."""
    return (F + P[A2] * p2) / P[A1], p2


# --- closed valve, locked piston ------------------------------------------------

@pytest.mark.parametrize("x0, F, p2", [(0.61, 0.0, 2.5e6), (0.3, 350.0, 1.0e6),
                                       (0.9, -390.0, 6.0e6), (0.0, -5000.0, 5.0e6),
                                       (1.22, 5000.0, 2.5e6)])
def test_closed_valve_locked_piston_keeps_pressures(P, Ts, x0, F, p2):
    """u = 0 and a stuck piston (force inside the band, or pushing into a
    stop): no flow and no volume change, so eqs. (3)-(4) give p' = 0."""
    p1, p2 = pressures_for_force(P, F, p2)
    plant = Plant(P, Ts, x0=x0, p1_0=p1, p2_0=p2)
    assert plant.mode == 0
    states, modes = record_plant(plant, np.zeros(500))
    assert (modes == 0).all()
    np.testing.assert_array_equal(states, np.broadcast_to(states[0], states.shape))


def test_open_valve_changes_locked_pressures(P, Ts):
    """Counter-check of the test above: a small opening does move the pressures
    of a stuck piston (p1 up, p2 down for u > 0) while it stays stuck."""
    p1, p2 = pressures_for_force(P, 0.0)
    plant = Plant(P, Ts, x0=0.61, p1_0=p1, p2_0=p2)
    states, modes = record_plant(plant, np.full(5, 0.001))
    assert (modes == 0).all() and (states[:, 0] == 0.61).all()
    assert states[-1, 2] > p1 + 1e3 and states[-1, 3] < p2 - 1e3


# --- sticking and breakaway ------------------------------------------------------

@pytest.mark.parametrize("direction", [+1, -1])
def test_stuck_piston_stays_stuck_below_breakaway(P, Ts, direction):
    """A piston at rest under a constant fluid force of 95 % of the Coulomb
    (= breakaway) force stays put; at 105 % it slides in the force's direction."""
    P[FC_NEG] = P[FS_NEG] = 300.0          # asymmetric band: catches swapped sides
    fc = P[FC_POS] if direction > 0 else P[FC_NEG]
    p1, p2 = pressures_for_force(P, 0.95 * direction * fc)
    plant = Plant(P, Ts, x0=0.61, p1_0=p1, p2_0=p2)
    states, modes = record_plant(plant, np.zeros(500))
    assert (modes == 0).all()
    assert (states[:, 0] == 0.61).all() and (states[:, 1] == 0.0).all()

    p1, p2 = pressures_for_force(P, 1.05 * direction * fc)
    plant = Plant(P, Ts, x0=0.61, p1_0=p1, p2_0=p2)
    assert plant.mode == direction
    states, modes = record_plant(plant, np.zeros(5))
    assert direction * (states[-1, 0] - 0.61) > 1e-8
    assert direction * states[1, 1] > 0.0


def test_stiction_band_uses_breakaway_force(P, Ts):
    """With stiction (breakaway > Coulomb) the band is the breakaway force."""
    p1, p2 = pressures_for_force(P, 500.0)
    P[FS_POS] = 600.0
    plant = Plant(P, Ts, x0=0.61, p1_0=p1, p2_0=p2)
    states, modes = record_plant(plant, np.zeros(100))
    assert (modes == 0).all() and (states[:, 0] == 0.61).all()
    P[FS_POS] = 450.0
    plant = Plant(P, Ts, x0=0.61, p1_0=p1, p2_0=p2)
    states, _ = record_plant(plant, np.zeros(10))
    assert states[-1, 0] > 0.61


def _locked_solution(P, u, x, p1_0, p2_0):
    """Closed-form pressures of a locked piston under a constant opening
    (eqs. (1)-(4) with x' = 0, outside the laminar region):
    sqrt(ps - p1) and sqrt(p2 - pr) fall linearly for u > 0 (mirror for u < 0)."""
    V1, V2 = P[V10] + P[A1] * x, P[V20] + P[A2] * (P[STROKE] - x)
    b = P[BETA]
    if u >= 0:
        k1, k2 = b * P[C1] * u / (2 * V1), b * P[C3] * u / (2 * V2)
        r1, r2 = math.sqrt(P[PS] - p1_0), math.sqrt(p2_0 - P[PR])
        return lambda t: (P[PS] - (r1 - k1 * t) ** 2, P[PR] + (r2 - k2 * t) ** 2)
    k1, k2 = b * P[C2] * -u / (2 * V1), b * P[C4] * -u / (2 * V2)
    r1, r2 = math.sqrt(p1_0 - P[PR]), math.sqrt(P[PS] - p2_0)
    return lambda t: (P[PR] + (r1 - k1 * t) ** 2, P[PS] - (r2 - k2 * t) ** 2)


@pytest.mark.parametrize("n_sub", [None, 1])
@pytest.mark.parametrize("u", [0.002, -0.002])
def test_breakaway_instant_and_locked_pressures(P, Ts, p_eq, u, n_sub):
    """A small constant opening ramps the fluid force of a stuck piston.  The
    pressures follow the closed-form locked solution, the piston stays put
    until F reaches the band edge at t*, then slides; the velocity one sample
    later matches (dF/dt)*(t - t*)^2/(2m), i.e. the breakaway was located
    inside the step rather than at a sub-step boundary (a late breakaway by
    d gives (dF/dt)*((t - t*)^2 - d^2)/(2m): visible with one 2 ms sub-step)."""
    P[C1], P[C2], P[C3], P[C4] = 3.0e-7, 3.2e-7, 3.6e-7, 3.8e-7   # branches distinguishable
    P[FC_NEG] = P[FS_NEG] = 300.0
    x0 = 0.61
    sol = _locked_solution(P, u, x0, *p_eq)
    edge = P[FC_POS] if u > 0 else -P[FC_NEG]
    force = lambda t: P[A1] * sol(t)[0] - P[A2] * sol(t)[1]
    t_star = brentq(lambda t: force(t) - edge, 0.0, 1.0, xtol=1e-15)
    plant = Plant(P, Ts, n_sub=n_sub, x0=x0, p1_0=p_eq[0], p2_0=p_eq[1])
    n = int(t_star / Ts) + 3
    states, modes = record_plant(plant, np.full(n, u))
    t = np.arange(n + 1) * Ts
    before = t < t_star
    assert before.sum() > 20                                  # a real ramp, not an instant release
    assert (modes[before] == 0).all() and (states[before, 0] == x0).all()
    exact = np.array([sol(tk) for tk in t[before]])
    np.testing.assert_allclose(states[before, 2:4], exact, rtol=1e-9)
    k = np.argmax(~before)                                     # first sample after t*
    assert modes[k] == np.sign(u)
    dF = (force(t_star + 1e-6) - force(t_star - 1e-6)) / 2e-6
    v_expected = dF * (t[k] - t_star) ** 2 / (2 * P[MASS])
    assert states[k, 1] == pytest.approx(v_expected, rel=0.02)


# --- mass balance -----------------------------------------------------------------

def test_chamber_mass_balance(P):
    """Integrated valve flow into each chamber = integral of (V/beta) dp + A*dx
    (eqs. (3)-(4) integrated) over a run with reversals and sticking and no
    cavitation.  The plant is stepped at h = 20 us (one RK4 step each) with
    the command held 2 ms, and both sides are integrated with the trapezoidal
    rule along the same states, so the quadrature error is ~1e-9 of the flow."""
    h, hold, n = 2e-5, 100, 25000
    plant = Plant(P, Ts=h, n_sub=1, x0=0.61)
    tk = np.arange(n // hold) * hold * h
    u = np.repeat(0.25 * np.sin(2 * np.pi * 2.5 * tk) + 0.04 * np.sin(2 * np.pi * 17 * tk), hold)
    states, modes = record_plant(plant, u)
    x, p1, p2 = states[:, 0], states[:, 2], states[:, 3]
    assert p1.min() > 0.0 and p2.min() > 0.0                    # no cavitation
    assert {-1, 0, 1} <= set(modes.tolist())                    # both directions and sticking
    q = np.array([flows(u[k], p1[j], p2[j], P) for k in range(n) for j in (k, k + 1)])
    q1 = q[:, 0].reshape(n, 2)
    q2 = q[:, 1].reshape(n, 2)
    flow1 = 0.5 * h * q1.sum()
    flow2 = 0.5 * h * q2.sum()
    V = np.array([volumes(xi, P) for xi in x])
    store1 = np.sum(0.5 * (V[1:, 0] + V[:-1, 0]) * np.diff(p1)) / P[BETA] + P[A1] * (x[-1] - x[0])
    store2 = np.sum(0.5 * (V[1:, 1] + V[:-1, 1]) * np.diff(p2)) / P[BETA] - P[A2] * (x[-1] - x[0])
    scale1 = 0.5 * h * np.abs(q1).sum()
    scale2 = 0.5 * h * np.abs(q2).sum()
    assert abs(x[-1] - x[0]) > 1e-3
    assert abs(flow1 - store1) < 1e-7 * scale1
    assert abs(flow2 - store2) < 1e-7 * scale2


def test_rhs_matches_equations(P):
    """rhs at one sliding state against eqs. (1)-(4), (17) written out."""
    P[VISCOUS] = 800.0
    x, v, p1, p2, u = 0.4, 0.12, 3.1e6, 2.2e6, 0.3
    dy = np.empty(4)
    rhs(np.array([x, v, p1, p2]), 1, u, P, dy)
    V1, V2 = P[V10] + P[A1] * x, P[V20] + P[A2] * (P[STROKE] - x)
    q1 = P[C1] * u * math.sqrt(P[PS] - p1)
    q2 = -P[C3] * u * math.sqrt(p2 - P[PR])
    assert dy[0] == pytest.approx(v, rel=1e-14)
    assert dy[1] == pytest.approx((P[A1] * p1 - P[A2] * p2 - P[FC_POS] - 800.0 * v) / P[MASS], rel=1e-12)
    assert dy[2] == pytest.approx(P[BETA] / V1 * (q1 - P[A1] * v), rel=1e-12)
    assert dy[3] == pytest.approx(P[BETA] / V2 * (q2 + P[A2] * v), rel=1e-12)
    rhs(np.array([x, -v, p1, p2]), -1, u, P, dy)
    assert dy[1] == pytest.approx((P[A1] * p1 - P[A2] * p2 + P[FC_NEG] + 800.0 * v) / P[MASS], rel=1e-12)


# --- orifice law -----------------------------------------------------------------

@pytest.mark.parametrize("dp_lam", [1.0e4, 1.0e5, 2.0e5])
def test_signed_root_laminar_region_is_c1(dp_lam):
    """Value and slope of the laminar cubic match the signed root at +-dp_lam."""
    for edge in (dp_lam, -dp_lam):
        root = math.copysign(math.sqrt(abs(edge)), edge)
        eps = 1e-7 * dp_lam
        inside = edge - math.copysign(eps, edge)
        outside = edge + math.copysign(eps, edge)
        assert signed_root(edge, dp_lam) == pytest.approx(root, rel=1e-14)
        assert signed_root(inside, dp_lam) == pytest.approx(root, rel=1e-6)
        slope_root = 0.5 / math.sqrt(dp_lam)
        d = 1e-4 * dp_lam          # one-sided slopes, each side of the edge
        s_in = abs(signed_root(edge, dp_lam) - signed_root(edge - math.copysign(d, edge), dp_lam)) / d
        s_out = abs(signed_root(edge + math.copysign(d, edge), dp_lam) - signed_root(edge, dp_lam)) / d
        assert s_in == pytest.approx(slope_root, rel=1e-3)
        assert s_out == pytest.approx(slope_root, rel=1e-3)
        assert abs(signed_root(outside, dp_lam)) == pytest.approx(math.sqrt(abs(outside)), rel=1e-14)
    # odd, zero at zero, bounded slope 5/(4 sqrt(dp_lam)) at the centre
    assert signed_root(0.0, dp_lam) == 0.0
    for dp in np.linspace(0.01, 3, 17) * dp_lam:
        assert signed_root(-dp, dp_lam) == -signed_root(dp, dp_lam)
    d = 1e-6 * dp_lam
    assert signed_root(d, dp_lam) / d == pytest.approx(1.25 / math.sqrt(dp_lam), rel=1e-9)
    grid = np.linspace(-3, 3, 6001) * dp_lam
    assert np.all(np.diff([signed_root(g, dp_lam) for g in grid]) > 0)


def test_flows_match_eqs_1_2(P):
    """Normal operation (|dp| > dp_lam): q = c u sqrt(dp), the paper's branches."""
    P[C1], P[C2], P[C3], P[C4] = 3.0e-7, 3.2e-7, 3.6e-7, 3.8e-7
    p1, p2 = 2.0e6, 3.0e6
    q1, q2 = flows(0.4, p1, p2, P)
    assert q1 == pytest.approx(3.0e-7 * 0.4 * math.sqrt(6.895e6 - 2.0e6), rel=1e-14)
    assert q2 == pytest.approx(-3.6e-7 * 0.4 * math.sqrt(3.0e6 - 0.0), rel=1e-14)
    q1, q2 = flows(-0.4, p1, p2, P)
    assert q1 == pytest.approx(3.2e-7 * -0.4 * math.sqrt(2.0e6 - 0.0), rel=1e-14)
    assert q2 == pytest.approx(-3.8e-7 * -0.4 * math.sqrt(6.895e6 - 3.0e6), rel=1e-14)
    assert flows(0.0, p1, p2, P) == (0.0, 0.0)


def test_reverse_flow(P):
    """Signed root: flow reverses when a chamber passes the supply or the return."""
    u = 0.5
    q1, q2 = flows(u, P[PS] + 2.0e6, -5.0e4, P)
    assert q1 == pytest.approx(-P[C1] * u * math.sqrt(2.0e6), rel=1e-14)     # back into the supply
    dl = P[DP_LAM]
    lam = -5.0e4 / math.sqrt(dl) * (1.25 - 0.25 * (5.0e4 / dl) ** 2)
    assert q2 == pytest.approx(-P[C3] * u * lam, rel=1e-14) and q2 > 0        # sucked from the return
    q1, q2 = flows(-u, -5.0e4, P[PS] + 2.0e6, P)
    assert q1 > 0 and q2 == pytest.approx(-P[C4] * u * math.sqrt(2.0e6), rel=1e-14)


def test_decelerating_mass_drives_p1_above_supply(P, Ts, p_eq):
    """A piston retracting fast against an extending command compresses side 1
    above the supply; the valve then returns oil to the supply (q1 < 0) and the
    state stays finite."""
    plant = Plant(P, Ts, x0=0.8, v0=-0.35, p1_0=p_eq[0], p2_0=p_eq[1])
    states, _ = record_plant(plant, np.full(100, 0.6))
    assert np.isfinite(states).all()
    high = states[:, 2] > P[PS] + 1e5
    assert high.any()
    for p1, p2 in states[high, 2:4]:
        assert flows(0.6, p1, p2, P)[0] < 0.0


# --- end stops and cavitation -------------------------------------------------------

@pytest.mark.parametrize("end", ["rod", "cap"])
def test_end_stops(P, Ts, p_eq, end):
    """Full command towards a stop: x never leaves [0, stroke]; at the stop v is
    exactly 0, x exactly the stop and the piston stays there (band open towards
    the stop); the opposite command takes it away again."""
    s = P[STROKE]
    x0, u, stop = (s - 0.01, 1.0, s) if end == "rod" else (0.01, -1.0, 0.0)
    plant = Plant(P, Ts, x0=x0, p1_0=p_eq[0], p2_0=p_eq[1])
    states, modes = record_plant(plant, np.concatenate([np.full(150, u), np.full(50, -u)]))
    x, v = states[:, 0], states[:, 1]
    assert x.min() >= 0.0 and x.max() <= s
    at = np.nonzero(x == stop)[0]
    assert len(at) > 50
    assert (v[at] == 0.0).all() and (modes[at] == 0).all()
    assert at[0] < 100 and at[-1] < 160      # reached while pushing, left once the force reverses
    assert abs(x[-1] - stop) > 1e-3 and np.sign(v[-1]) == -np.sign(u)


@pytest.mark.parametrize("p_floor", [-1.0e5, -2.0e4])
def test_cavitation_floor(P, Ts, p_eq, p_floor):
    """An extending piston with the valve fully reversed drains and expands
    side 1: p1 falls to the floor and is held there, never below."""
    P[P_FLOOR] = p_floor
    plant = Plant(P, Ts, x0=0.61, v0=0.3, p1_0=p_eq[0], p2_0=p_eq[1])
    states, _ = record_plant(plant, np.full(100, -1.0))
    assert np.isfinite(states).all()
    assert states[:, 2:4].min() >= p_floor
    # held at the floor (approached smoothly, within FLOOR_WIDTH/100)
    assert (states[:, 2] < p_floor + 200.0).sum() >= 3
    assert pressure_rate(p_floor, 1e-3, -1e-4, 0.0, P) == 0.0
    assert pressure_rate(p_floor, 1e-3, 1e-4, 0.0, P) > 0.0


def test_plant_rejects_bad_inputs(P, Ts):
    with pytest.raises(ParameterError, match="x0"):
        Plant(P, Ts, x0=P[STROKE] + 0.01)
    plant = Plant(P, Ts)
    with pytest.raises(ParameterError, match="valve command"):
        plant.step(float("nan"))
    bad = P.copy()
    bad[BETA] = -1.0
    with pytest.raises(ParameterError, match="beta"):
        Plant(bad, Ts)


def test_fluid_force_is_eq_5(P):
    y = np.array([0.5, 0.0, 3.0e6, 2.0e6])
    assert fluid_force(y, P) == pytest.approx(3.0e6 * P[A1] - 2.0e6 * P[A2], rel=1e-15)


def test_replay_matches_stepping(P, Ts, p_eq):
    """plant.replay (batched, parallel) gives bit-for-bit the states of
    stepping each window with advance, per window parameters and modes."""
    K, T = 3, 50
    Ps = np.tile(P, (K, 1))
    Ps[1, MASS] *= 1.5
    Ps[2, BETA] *= 0.7
    y0 = np.array([[0.3, 0.0, *p_eq], [0.6, 0.1, 3e6, 2e6], [1.0, -0.2, 1e6, 4e6]])
    mode0 = np.array([0, 1, -1])
    u = np.random.default_rng(1).uniform(-1.2, 1.2, (K, T))
    out = replay(Ps, y0, mode0, u, Ts, 20)
    for k in range(K):
        y, mode = y0[k].copy(), mode0[k]
        w, ynew = work_arrays(4)
        for t in range(T):
            mode = advance(y, mode, u[k, t], Ps[k], Ts, 20, w, ynew)
            np.testing.assert_array_equal(out[k, t], y)
