"""The controller: eq. (10) with z of eq. (7), eq. (16) and its derivative,
the friction estimates, saturation, and the force-error decay of eq. (12).

Expected values are written out from the paper's formulas with explicit
numbers (nominal rig: bore 5.08 cm, rod 2.54 cm, stroke 1.22 m,
V10 = V20 = 1.2e-4 m^3, beta 1 GPa, ps 6.895 MPa, pr 0, m 454 kg).
"""
import math

import numpy as np
import pytest
from hydroservo import closed_loop, controller, trajectory
from hydroservo.controller import (
    CONTINUOUS,
    FORCE,
    G_COULOMB,
    G_NONE,
    G_TABLE,
    P_LAW,
    PD_LAW,
    POSITION,
    S_AHAT,
    S_FD,
    S_FD_DOT,
    S_STARTED,
    S_U,
    S_VHAT,
    S_XHAT,
    S_Z,
    control,
    controller_vector,
    force_law,
    friction_estimate,
    new_state,
)
from hydroservo.plant import Plant, equilibrium_pressures

A1 = math.pi * 0.0508 ** 2 / 4
A2 = math.pi * (0.0508 ** 2 - 0.0254 ** 2) / 4
S, V10, V20, BETA, PS, PR, M = 1.22, 1.2e-4, 1.2e-4, 1.0e9, 6.895e6, 0.0, 454.0
C1, C2, C3, C4 = 3.0e-7, 3.2e-7, 3.6e-7, 3.8e-7       # distinct, so a swapped branch shows
TS = 0.002


@pytest.fixture
def Pc(rig):
    return controller_vector(rig, c1=C1, c2=C2, c3=C3, c4=C4, kF=150.0)


def eq10(x, v, F, Fd, Fd_dot, p1, p2, kF, branch):
    V1, V2 = V10 + A1 * x, V20 + A2 * (S - x)
    num = Fd_dot - kF * (F - Fd) + v * BETA * (A2 ** 2 / V2 + A1 ** 2 / V1)
    if branch > 0:
        z = BETA * (A2 * C3 / V2 * math.sqrt(p2 - PR) + A1 * C1 / V1 * math.sqrt(PS - p1))
    else:
        z = BETA * (A2 * C4 / V2 * math.sqrt(PS - p2) + A1 * C2 / V1 * math.sqrt(p1 - PR))
    return num, z


@pytest.mark.parametrize("v, F, branch", [(0.05, 1000.0, +1), (-0.05, 2000.0, -1)])
def test_eq10_by_hand(Pc, v, F, branch):
    """u = (F_d' - kF (F - F_d) + v beta (A2^2/V2 + A1^2/V1)) / z; the branch
    of z (c1, c3 for a numerator >= 0, c2, c4 below) follows the numerator."""
    x, Fd, Fd_dot, p1, p2 = 0.4, 1500.0, 2000.0, 1.5e6, 4.5e6
    num, z = eq10(x, v, F, Fd, Fd_dot, p1, p2, 150.0, branch)
    assert np.sign(num) == branch
    _, z_other = eq10(x, v, F, Fd, Fd_dot, p1, p2, 150.0, -branch)
    assert abs(z_other / z - 1) > 0.05                 # the branches really differ here
    cs = new_state()
    u = force_law(x, v, F, Fd, Fd_dot, p1, p2, Pc, cs)
    assert 0.05 < abs(num / z) < 1.0                    # not saturated
    assert u == pytest.approx(num / z, rel=1e-12)
    assert cs[S_Z] == pytest.approx(z, rel=1e-12) and cs[S_U] == u
    assert cs[S_FD] == Fd and cs[S_FD_DOT] == Fd_dot


def test_eq10_root_floor(Pc):
    """At p1 = ps the root of eq. (7) is floored at dp_min, keeping z > 0."""
    x, p1, p2 = 0.4, PS, 3.5e6
    V1, V2 = V10 + A1 * x, V20 + A2 * (S - x)
    z = BETA * (A2 * C3 / V2 * math.sqrt(p2) + A1 * C1 / V1 * math.sqrt(1.0e4))
    cs = new_state()
    u = force_law(x, 0.0, 0.0, 100.0, 0.0, p1, p2, Pc, cs)
    assert cs[S_Z] == pytest.approx(z, rel=1e-12)
    assert u == pytest.approx(150.0 * 100.0 / z, rel=1e-12)


def test_eq10_saturates_at_u_max(rig):
    Pc = controller_vector(rig.with_values(u_max=0.5))
    cs = new_state()
    assert force_law(0.6, 0.0, 0.0, 1.0e5, 0.0, 2.0e6, 2.7e6, Pc, cs) == 0.5
    assert force_law(0.6, 0.0, 0.0, -1.0e5, 0.0, 2.0e6, 2.7e6, Pc, cs) == -0.5
    assert force_law(0.6, 0.0, 0.0, 1.0, 0.0, 2.0e6, 2.7e6, Pc, cs) < 0.5


def test_eq16_by_hand(rig):
    """One sample of the position law with the friction table: observer update,
    g_hat and its slope, F_d of eq. (16) and dF_d/dt, all written out."""
    kp, kv, obs_f = 1.15e6, 4.6e4, 40.0
    Pc = controller_vector(rig, law=POSITION, friction=G_TABLE, kp=kp, kv=kv, obs_f=obs_f,
                           sampling=CONTINUOUS)
    # observer state before the sample: x_hat, v_hat, a_hat
    xh, vh, ah = 0.60, 0.02, 1.5
    cs = new_state()
    cs[S_STARTED], cs[S_XHAT], cs[S_VHAT], cs[S_AHAT] = 1.0, xh, vh, ah
    x, p1, p2 = 0.600045, 2.4e6, 2.9e6
    ref = np.array([0.6003, 0.025, 0.8, 12.0, 0.0, 0.0, 0.0])   # x_ref, v_ref, a_ref, j_ref
    # alpha-beta observer, both poles at r = exp(-2 pi f Ts)
    r = math.exp(-2 * math.pi * obs_f * TS)
    alpha, beta_o = 1 - r * r, (1 - r) ** 2
    x_pred = xh + TS * vh + 0.5 * TS ** 2 * ah
    v_pred = vh + TS * ah
    v = v_pred + beta_o / TS * (x - x_pred)
    assert 0.012 < v < 0.038                    # inside the sloped table segment
    slope = (400.0 - 577.0) / (0.038 - 0.012)  # DEFAULT_TABLE: (0.012, 577 N) -> (0.038, 400 N)
    g = 577.0 + slope * (v - 0.012)
    F = A1 * p1 - A2 * p2
    a = (F - g) / M
    Fd = M * 0.8 - kv * (v - 0.025) - kp * (x - 0.6003) + g
    Fd_dot = M * 12.0 - kv * (a - 0.8) - kp * (v - 0.025) + slope * a
    u = control(x, p1, p2, ref, Pc, cs)
    assert cs[S_XHAT] == pytest.approx(x_pred + alpha * (x - x_pred), rel=1e-14)
    assert cs[S_VHAT] == pytest.approx(v, rel=1e-12)
    assert cs[S_AHAT] == pytest.approx(a, rel=1e-12)
    assert cs[S_FD] == pytest.approx(Fd, rel=1e-12)
    assert cs[S_FD_DOT] == pytest.approx(Fd_dot, rel=1e-12)
    assert u == force_law(x, v, F, cs[S_FD], cs[S_FD_DOT], p1, p2, Pc, new_state())


def test_first_sample_starts_observer(rig):
    """The observer starts at the measured position with v_hat = 0."""
    Pc = controller_vector(rig, law=POSITION, friction=G_COULOMB)
    cs = new_state()
    ref = np.array([0.61, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    control(0.6, 2.0e6, 2.7e6, ref, Pc, cs)
    assert cs[S_XHAT] == 0.6 and cs[S_VHAT] == 0.0
    assert cs[S_FD] == pytest.approx(-1.15e6 * (0.6 - 0.61), rel=1e-12)


def test_observer_tracks_a_ramp(rig):
    """The alpha-beta observer has no steady-state error on a constant velocity."""
    Pc = controller_vector(rig, law=P_LAW, kP=0.0)
    cs = new_state()
    ref = np.zeros(7)
    for k in range(300):
        control(0.3 + 0.05 * k * TS, 0.0, 0.0, ref, Pc, cs)
    assert cs[S_VHAT] == pytest.approx(0.05, rel=1e-9)


@pytest.mark.parametrize("law", [P_LAW, PD_LAW])
def test_linear_laws(rig, law):
    """u = -kP (x - x_ref) - kV (v - v_ref) + u_ref, saturated (VIII.B)."""
    Pc = controller_vector(rig, law=law, kP=20.0, kV=3.0)
    cs = new_state()
    ref = np.array([0.62, 0.1, 0.0, 0.0, 0.0, 0.0, 0.05])
    u = control(0.61, 2e6, 2.7e6, ref, Pc, cs)          # first sample: v_hat = 0
    expected = -20.0 * (0.61 - 0.62) + 0.05 - (3.0 * (0.0 - 0.1) if law == PD_LAW else 0.0)
    assert u == pytest.approx(expected, rel=1e-12)
    ref[0] = 1.0
    assert control(0.61, 2e6, 2.7e6, ref, Pc, new_state()) == 1.0


def test_friction_estimates(rig):
    """none: 0; Coulomb: fc*sat(v/v_eps) with the asymmetric levels; table:
    piecewise linear through the breakpoints, constant beyond the ends."""
    Pc = controller_vector(rig, friction=G_NONE)
    assert friction_estimate(0.05, Pc) == (0.0, 0.0)
    Pc = controller_vector(rig, friction=G_COULOMB, coulomb_pos=400.0, coulomb_neg=300.0, v_eps=0.002)
    for v, g, dg in [(0.01, 400.0, 0.0), (0.002, 400.0, 0.0), (0.001, 200.0, 2.0e5),
                     (0.0, 0.0, 2.0e5), (-0.001, -150.0, 1.5e5), (-0.002, -300.0, 0.0),
                     (-0.5, -300.0, 0.0)]:
        got = friction_estimate(v, Pc)
        assert got[0] == pytest.approx(g, abs=1e-12) and got[1] == pytest.approx(dg, rel=1e-12)
    tv = [-0.2, -0.05, -0.01, -0.004, 0.004, 0.02, 0.06, 0.3]   # Ts*S/m <= 0.8
    tf = [-350.0, -380.0, -450.0, -600.0, 800.0, 560.0, 420.0, 390.0]
    Pc = controller_vector(rig, friction=G_TABLE, table_v=tv, table_f=tf)
    grid = np.concatenate([np.linspace(-0.5, 0.5, 2001), tv])
    vals = np.array([friction_estimate(v, Pc)[0] for v in grid])
    np.testing.assert_allclose(vals, np.interp(grid, tv, tf), rtol=1e-12, atol=1e-9)
    for i in range(7):                                  # slope inside each segment
        v = 0.5 * (tv[i] + tv[i + 1])
        assert friction_estimate(v, Pc)[1] == pytest.approx((tf[i + 1] - tf[i]) / (tv[i + 1] - tv[i]), rel=1e-12)
        d = 1e-7
        fd = (friction_estimate(v + d, Pc)[0] - friction_estimate(v - d, Pc)[0]) / (2 * d)
        assert friction_estimate(v, Pc)[1] == pytest.approx(fd, rel=1e-5)
    assert friction_estimate(-1.0, Pc) == (-350.0, 0.0)
    assert friction_estimate(1.0, Pc) == (390.0, 0.0)
    with pytest.raises(ValueError):
        controller_vector(rig, table_v=tv[::-1], table_f=tf)


# --- F - F_d decays at rate kF (eq. (12)) -----------------------------------------

def _decay_rate(t, err, k0=1, k1=40):
    return -np.polyfit(t[k0:k1], np.log(np.abs(err[k0:k1])), 1)[0]


@pytest.mark.parametrize("F_ref", [300.0, -300.0])
def test_force_error_decays_at_kF(rig, F_ref):
    """Nominal plant, exact controller model, piston stuck by friction (|F_d| <
    Coulomb force): eq. (10) fed the true state makes F - F_d decay as
    exp(-kF t).  Sampled at 500 Hz with u held, the decay per sample is
    1 - kF*Ts, i.e. a rate -ln(1 - kF Ts)/Ts = 52.7 1/s for kF = 50 1/s."""
    kF = 50.0
    Pc = controller_vector(rig, law=FORCE, kF=kF)
    plant = Plant(rig.plant_vector(), rig.Ts, x0=0.61)
    cs = new_state()
    n = 60
    err = np.empty(n)
    for k in range(n):
        x, v, p1, p2, F = plant.outputs()
        err[k] = F - F_ref
        plant.step(force_law(x, v, F, F_ref, 0.0, p1, p2, Pc, cs))
    assert plant.mode == 0 and plant.y[0] == 0.61
    rate = _decay_rate(np.arange(n) * rig.Ts, err)
    assert rate == pytest.approx(kF, rel=0.1)
    assert rate == pytest.approx(-math.log(1 - kF * rig.Ts) / rig.Ts, rel=0.01)
    assert abs(err[-1]) < 0.01 * abs(err[0])


def test_force_error_decays_at_kF_with_observer(rig):
    """The same experiment through the whole controller (closed_loop.simulate,
    velocity from the controller's observer)."""
    kF = 50.0
    P = rig.plant_vector()
    Pc = controller_vector(rig, law=FORCE, kF=kF)
    Pt = trajectory.force_sine(0.61, 300.0, 0.0, 1.0)
    y0 = np.array([0.61, 0.0, *equilibrium_pressures(P)])
    rec = closed_loop.simulate(P, Pc, Pt, y0, 0, 60, rig.Ts, 20)
    col = closed_loop.COLUMNS
    err = rec[:, col.index("F")] - rec[:, col.index("F_d")]
    rate = _decay_rate(rec[:, 0], err, 1, 50)
    assert rate == pytest.approx(kF, rel=0.1)


# --- the sampled form of eq. (10) (issue 14) -------------------------------------

def test_sampled_position_law_by_hand(rig):
    """sampling = 1: dF_d/dt of eq. (16) without the friction term, at
    mid-interval by 1.5*now - 0.5*previous, plus g_hat's change over the
    sample (g_hat(v + a Ts) - g_hat(v))/Ts instead of dg_hat/dv * a."""
    kp, kv = 1.15e6, 4.6e4
    Pc = controller_vector(rig, law=POSITION, friction=G_COULOMB, kp=kp, kv=kv)
    assert Pc[controller.SAMPLING] == controller.SAMPLED           # the default
    cs = new_state()
    cs[S_STARTED], cs[S_XHAT], cs[S_VHAT], cs[S_AHAT] = 2.0, 0.60, 0.0005, 0.2
    prev = 3.0e4
    cs[controller.S_FD_DOT_PREV] = prev
    x, p1, p2 = 0.600001, 2.4e6, 2.9e6
    ref = np.array([0.6, 0.0, 0.3, -2.0, 0.0, 0.0, 0.0])
    u = control(x, p1, p2, ref, Pc, cs)
    assert abs(u) < 1.0                          # not saturated
    v, a = cs[S_VHAT], cs[S_AHAT]
    assert abs(v) < 0.002                       # inside the Coulomb estimate's linear zone
    g = 400.0 * v / 0.002
    assert cs[S_FD] == pytest.approx(M * 0.3 - kv * v - kp * (x - 0.6) + g, rel=1e-12)
    smooth = M * -2.0 - kv * (a - 0.3) - kp * v
    v1 = v + TS * a
    g1 = 400.0 * min(max(v1 / 0.002, -1.0), 1.0)
    expected = 1.5 * smooth - 0.5 * prev + (g1 - g) / TS
    assert cs[S_FD_DOT] == pytest.approx(expected, rel=1e-12)
    assert cs[controller.S_FD_DOT_PREV] == pytest.approx(smooth, rel=1e-12)
    # the derivative form would ask for dg/dv * a = 2e5 N s/m * a on top
    assert abs(cs[S_FD_DOT] - (smooth + 2.0e5 * a)) > 1.0


def test_sampled_force_law_secant_is_exact_for_a_cubic(rig):
    """The force law's sampled slope is the secant to the next sample of the
    cubic through F_d, dF_d/dt at the last two samples: exact for a cubic."""
    Pc = controller_vector(rig, law=FORCE)
    cs = new_state()
    ref = np.zeros(7)

    def Fd(t):
        return 100.0 + 3.0e4 * t - 2.0e6 * t ** 2 + 5.0e8 * t ** 3

    def dFd(t):
        return 3.0e4 - 4.0e6 * t + 1.5e9 * t ** 2

    for k in range(3):
        t = k * TS
        ref[4], ref[5] = Fd(t), dFd(t)
        control(0.61, 2.0e6, 2.7e6, ref, Pc, cs)
        if k == 0:
            assert cs[S_FD_DOT] == dFd(0.0)      # first sample: nothing to extrapolate from
    assert cs[S_FD_DOT] == pytest.approx((Fd(3 * TS) - Fd(2 * TS)) / TS, rel=1e-9)
    Pc0 = controller_vector(rig, law=FORCE, sampling=CONTINUOUS)
    cs0 = new_state()
    control(0.61, 2.0e6, 2.7e6, ref, Pc0, cs0)
    assert cs0[S_FD_DOT] == dFd(2 * TS)


def _run(rig, name, **settings):
    from hydroservo.plant import substeps

    from bench.experiment.scenarios import get_scenario
    sc = get_scenario(name)
    P = rig.plant_vector()
    Pc = sc.controller_vector(rig, **settings)
    rec = closed_loop.simulate(P, Pc, sc.trajectory_vector(), sc.initial_state(P), 0,
                               sc.n_samples(rig.Ts), rig.Ts, substeps(P, rig.Ts))
    return rec, sc


def _col(rec, name):
    return rec[:, closed_loop.COLUMNS.index(name)]


@pytest.mark.parametrize("freq", [20.0, 30.0])
def test_force_tracking_at_30hz_without_sampling_error(rig, freq):
    """Nominal model, 350 N force sine: the default (sampled) law tracks within
    2 % in amplitude at 500 Hz and gives the same as at 5 kHz (no Ts dependence
    above the valve limit); the continuous law, forward Euler in time,
    overshoots by 7-11 % at 500 Hz (the old default: 1.068 at 20 Hz, 1.108 at
    30 Hz) and only approaches with 1/Ts."""
    from bench import metrics

    def ratio(rate, **settings):
        rec, _ = _run(rig.with_values(rate=rate), f"force_sine_{freq:g}hz", **settings)
        return metrics.amplitude_phase(rec[:, 0], _col(rec, "F"), _col(rec, "F_ref"), freq, 0.1)[0]

    default = {rate: ratio(rate) for rate in (500.0, 5000.0)}
    assert abs(default[500.0] - 1.0) < 0.02, default
    assert abs(default[500.0] - default[5000.0]) < 0.01, default
    continuous = {rate: ratio(rate, sampling=CONTINUOUS) for rate in (500.0, 5000.0)}
    assert continuous[500.0] > 1.05 and abs(continuous[5000.0] - 1.0) < 0.02, continuous


def _spikes_and_force_error(rig, **settings):
    rec, _ = _run(rig, "position_sine_8.5hz", friction="coulomb", **settings)
    u = _col(rec, "u")
    spikes = int(np.sum((np.abs(u[1:-1]) >= 0.99) & (np.abs(u[:-2]) < 0.5) & (np.abs(u[2:]) < 0.5)))
    steady = rec[:, 0] >= 1.0 / 8.5
    return spikes, np.max(np.abs(_col(rec, "F") - _col(rec, "F_d"))[steady])


def test_no_single_sample_command_spikes_at_reversals(rig):
    """8.5 Hz sine with the Coulomb estimate (narrow linear zone, slope
    2e5 N s/m): the derivative form dg_hat/dv * a drives u to +-1 for single
    samples at reversals (continuous law, the old default: 5 in 2 s, |F - F_d|
    up to 1.4 kN); the default law's secant does not, and F stays closer to F_d."""
    spikes, dF = _spikes_and_force_error(rig)
    assert spikes == 0
    spikes0, dF0 = _spikes_and_force_error(rig, sampling=CONTINUOUS)
    assert spikes0 >= 3
    assert dF < 0.6 * dF0


# --- friction tables: observer-stability limit (issue 14) ----------------------------

def test_default_table_respects_the_observer_limit(rig):
    numbers = controller.table_slope_numbers(controller.DEFAULT_TABLE_V, controller.DEFAULT_TABLE_F,
                                             rig["mass"], rig.Ts)
    assert max(numbers) <= controller.TABLE_SLOPE_LIMIT
    Pc = controller_vector(rig, friction=G_TABLE)
    np.testing.assert_array_equal(Pc[controller.G_F:controller.G_F + 8], controller.DEFAULT_TABLE_F)


@pytest.mark.parametrize("sampling", [None, 0])
def test_default_table_does_not_hunt_at_rest(rig, sampling):
    """step_rise_0.15s with the default table on the nominal plant: in the hold
    after the first move the piston comes to rest inside the 2 % band (the old
    table, Ts*S/m = 1.6, kept it moving in 266-356 of 425 samples with |e| up
    to 0.72 mm)."""
    extra = {} if sampling is None else {"sampling": sampling}   # None: the defaults
    rec, _ = _run(rig, "step_rise_0.15s", friction="table", **extra)
    t = rec[:, 0]
    hold = (t >= 0.35) & (t < 1.2 - 1e-9)
    moving = int(np.sum(_col(rec, "v")[hold] != 0.0))
    e = (_col(rec, "x_true") - _col(rec, "x_ref"))[hold]
    assert moving < 0.1 * hold.sum()
    assert np.max(np.abs(e)) < 0.3e-3
    assert abs(e[-1]) < 0.02 * 0.02


def test_steep_user_table_is_flattened_with_a_warning(rig):
    """A user table steeper than Ts*S/m = 1 is flattened to the limit, with a
    warning naming the segment's breakpoints."""
    tv = [-0.10, -0.038, -0.01, -0.002, 0.002, 0.01, 0.038, 0.10]
    tf = [-400.0, -400.0, -474.0, -592.0, 861.0, 577.0, 400.0, 400.0]
    with pytest.warns(UserWarning, match=r"segment 3-4 \(v = -0.002 \.\. 0.002 m/s.*Ts\*S/m = 1.60 > 1"):
        Pc = controller_vector(rig, friction=G_TABLE, table_v=tv, table_f=tf)
    got = list(Pc[controller.G_F:controller.G_F + 8])
    numbers = controller.table_slope_numbers(tv, got, rig["mass"], rig.Ts)
    assert max(numbers) == pytest.approx(1.0, rel=1e-9)
    assert got[:3] == tf[:3] and got[5:] == tf[5:]              # only that segment moved
    assert 0.5 * (got[3] + got[4]) == pytest.approx(0.5 * (tf[3] + tf[4]))


def test_bad_sampling_choice_is_refused(rig):
    from hydroservo.errors import ParameterError
    with pytest.raises(ParameterError, match="sampling = 2"):
        controller_vector(rig, sampling=2)


# --- defaults in one place (issue 14) ----------------------------------------------

def test_settings_table_gives_the_defaults(rig):
    """Every setting has one default, in CONTROLLER_SETTINGS; the P/PD baseline of
    the scenarios and the P gain of the LinearController come from it."""
    from bench.experiment.scenarios import LINEAR_DEFAULTS
    names = [s.name for s in controller.CONTROLLER_SETTINGS]
    assert len(names) == len(set(names))
    assert controller.DEFAULTS == {s.name: s.default for s in controller.CONTROLLER_SETTINGS}
    for s in controller.CONTROLLER_SETTINGS:
        assert s.lo <= s.default <= s.hi and s.description
    assert LINEAR_DEFAULTS["p"]["kP"] == LINEAR_DEFAULTS["pd"]["kP"] == controller.DEFAULTS["kP"] == 25.0
    Pc = controller_vector(rig, law=P_LAW)
    assert Pc[controller.KP_LIN] == 25.0
    assert {"sampling", "delay_comp"} <= set(names)


@pytest.mark.fmu
def test_linear_controller_fmu_default_kP_is_the_core_default():
    """The LinearController FMU's kP start value is the core's default (was 20 vs 25)."""
    fmpy = pytest.importorskip("fmpy")
    from bench.fmi.unit import fmu_path
    md = fmpy.read_model_description(str(fmu_path("LinearController")))
    start = {v.name: v.start for v in md.modelVariables}
    assert float(start["kP"]) == controller.DEFAULTS["kP"]


# --- every scenario's defaults are its figure's (issue 14) --------------------------

#: The paper's figures: controller and friction estimate each shows.
FIGURES = {7: ("force", None), 8: ("force", None), 9: ("force", None), 10: ("force", None),
           11: ("nonlinear", "none"), 12: ("nonlinear", "coulomb"), 13: ("nonlinear", "table"),
           14: ("p", None), 15: ("pd", None), 16: ("nonlinear", "table"),
           17: ("nonlinear", "table"), 18: ("nonlinear", "table"), 19: ("nonlinear", "table"),
           20: ("p", None), 21: ("p", None), 22: ("nonlinear", "table"),
           23: ("nonlinear", "table"), 25: ("p", None), 26: ("nonlinear", "table")}


def _main_figure(description):
    import re
    m = re.search(r"\(Figs?\. (\d+)", description)
    return int(m.group(1)) if m else None


def test_every_scenario_runs_its_figure_by_default():
    """The figure a scenario's description names first is what its defaults run
    (controller and friction estimate; the gains are the core's defaults)."""
    from bench.experiment.scenarios import CONTROLLERS, FRICTION, load_scenarios
    seen = 0
    for name, sc in load_scenarios().items():
        fig = _main_figure(sc.description)
        if fig is None:
            continue
        seen += 1
        want_ctrl, want_fr = FIGURES[fig]
        assert sc.controller == want_ctrl, (name, fig)
        settings = sc.controller_settings()
        assert settings["law"] == CONTROLLERS[want_ctrl], (name, fig)
        if want_fr is not None:
            assert settings["friction"] == FRICTION[want_fr], (name, fig)
        assert not sc.spec.get("gains"), (name, "figure scenarios use the core's gains")
    assert seen == 12


# --- loop-delay compensation for Jacobi masters (issue 12/14) ------------------------

def _jacobi_loop(rig, name, **settings):
    """Trajectory, controller and plant stepped Jacobi-fashion: the plant applies
    over [t_k, t_k+1) the command computed at t_k-1 (one sample of loop delay)."""
    from bench.experiment.scenarios import get_scenario
    sc = get_scenario(name)
    P = rig.plant_vector()
    Pc = sc.controller_vector(rig, **settings)
    Pt = sc.trajectory_vector()
    plant = Plant(P, rig.Ts, x0=sc.x0)
    cs = new_state()
    ref = np.zeros(7)
    u_applied = 0.0
    n = sc.n_samples(rig.Ts)
    err = np.empty(n)
    for k in range(n):
        trajectory.evaluate(k * rig.Ts, Pt, ref)
        x, _, p1, p2, _ = plant.outputs()
        err[k] = x - ref[0]
        u_new = control(x, p1, p2, ref, Pc, cs)
        plant.step(u_applied)
        u_applied = u_new
    return err


@pytest.mark.parametrize("controller_name", ["nonlinear", "p"])
def test_delay_compensation_recovers_jacobi_tracking(rig, controller_name):
    """position_sine_4hz under a one-sample loop delay: with delay_comp = 1 the
    steady-state error comes within 1.5x of the undelayed loop's (Gauss-Seidel),
    while without it the error grows by more than that."""
    rec, _ = _run(rig, "position_sine_4hz", controller=controller_name)
    steady = rec[:, 0] >= 0.25
    e_gs = np.max(np.abs(_col(rec, "x_true") - _col(rec, "x_ref"))[steady])
    e0 = np.max(np.abs(_jacobi_loop(rig, "position_sine_4hz", controller=controller_name))[steady])
    e1 = np.max(np.abs(_jacobi_loop(rig, "position_sine_4hz", controller=controller_name,
                                    delay_comp=1))[steady])
    assert e1 < 1.5 * e_gs
    assert e1 < e0
