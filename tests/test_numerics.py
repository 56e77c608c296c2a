"""Integrator convergence: halving the RK4 sub-step of the default setting
(plant.substeps / H_NOMINAL) must change x by < 0.1 um and p by < 0.1 kPa.

Measured on the paper's scenario kinds in closed loop (closed_loop.simulate),
comparing the TRUE state columns of runs at n_sub and 2*n_sub.  A closed
loop can amplify a tiny integration difference, so the same commands are
also replayed open loop (the integrator alone), and the order of the
event-locating RK4 is checked.

``python tests/test_numerics.py`` prints the table of measured figures.
"""
import numpy as np
import pytest

from hydroservo import closed_loop, controller, trajectory
from hydroservo.plant import H_NOMINAL, advance, equilibrium_pressures, substeps, work_arrays
from hydroservo.rig import nominal_rig

DX_MAX = 0.1e-6      # m
DP_MAX = 0.1e3       # Pa

MID = 0.61           # mid-stroke, m

#: name -> (controller settings, trajectory, x0, duration s)
SCENARIOS = {
    **{f"sine {f} Hz": (dict(), trajectory.sine(MID, 0.0051, f), MID, 3.0)
       for f in (2, 4, 6, 8.5, 11.5)},
    **{f"steps 5 cm T={T} s": (dict(), trajectory.moves(MID, [(0.1, 0.05, T), (1.0, -0.05, T)]), MID, 2.0)
       for T in (0.15, 0.11)},
    # 1 m out and back, peak speed 2.1875*1.0/8 = 0.27 m/s
    "long path": (dict(), trajectory.moves(0.1, [(0.2, 1.0, 8.0), (8.5, -1.0, 8.0)]), 0.1, 17.0),
    **{f"force sine {f} Hz": (dict(law=controller.FORCE), trajectory.force_sine(MID, 0.0, 1500.0, f), MID, 3.0)
       for f in (2, 6, 20, 30)},
    "P law steps": (dict(law=controller.P_LAW),
                    trajectory.moves(MID, [(0.1, 0.05, 0.15), (1.0, -0.05, 0.15)]), MID, 2.0),
    "P law sine 2 Hz": (dict(law=controller.P_LAW), trajectory.sine(MID, 0.0051, 2.0), MID, 3.0),
    "open-loop chirp": (dict(law=controller.P_LAW, kP=0.0),
                        trajectory.with_command(trajectory.hold(MID), u_amp=0.1, f0=0.5, f1=20.0, T=4.0),
                        MID, 4.0),
}

#: Scenarios that fail the closed-loop requirement, with the measured figures.
#: The integrator is not the cause (the open-loop replay below converges to
#: ~1e-6 um / 1e-6 kPa): with the default Coulomb estimate (v_eps = 2 mm/s)
#: the position law hunts around rest (stick-slip limit cycle), and that loop
#: is chaotic: a 1e-12 m change of x0 at the *same* sub-step grows to ~190 kPa
#: within a second.  The observer's model acceleration (F - g_hat(v_hat))/m
#: ignores sticking, so a stuck piston gets a velocity estimate of ~1.5 mm/s
#: that drives the hunting (see test_control_law.py).
HUNTING = ("sticking piston: chaotic stick-slip hunting of the position law at rest "
           "amplifies differences through the feedback (measured at n_sub=20 vs 40: ")
KNOWN_FAILURES = {}

#: Open-loop replays that fail: the cavitation floor is not a located event
#: (the clamp switches dp/dt inside an RK4 step), so runs that cavitate
#: converge at about 2nd order only, and open loop nothing corrects the x
#: drift this leaves (in closed loop the same scenario passes: 0.036 um).
KNOWN_REPLAY_FAILURES = {}

_COLS = [closed_loop.COLUMNS.index(c) for c in ("x_true", "p1_true", "p2_true")]
_U = closed_loop.COLUMNS.index("u")


def _setup(name, **override):
    rig = nominal_rig()
    P = rig.plant_vector()
    settings, Pt, x0, duration = SCENARIOS[name]
    Pc = controller.controller_vector(rig, **{**settings, **override})
    y0 = np.array([x0, 0.0, *equilibrium_pressures(P)])
    return P, Pc, Pt, y0, int(round(duration / rig.Ts)), rig.Ts


def closed_loop_difference(name, factor=2, **override):
    """(max |dx|, max |dp|) between closed-loop runs at n_sub and factor*n_sub."""
    P, Pc, Pt, y0, n, Ts = _setup(name, **override)
    n_sub = substeps(P, Ts)
    a = closed_loop.simulate(P, Pc, Pt, y0, 0, n, Ts, n_sub)[:, _COLS]
    b = closed_loop.simulate(P, Pc, Pt, y0, 0, n, Ts, factor * n_sub)[:, _COLS]
    d = np.abs(a - b)
    return d[:, 0].max(), d[:, 1:].max()


def replay(P, y0, u, Ts, n_sub):
    """The plant alone driven by the commands u: states (len(u), 4)."""
    y = y0.copy()
    w, ynew = work_arrays(4)
    mode = 0
    out = np.empty((len(u), 4))
    for k, uk in enumerate(u):
        out[k] = y
        mode = advance(y, mode, uk, P, Ts, n_sub, w, ynew)
    return out


def open_loop_errors(name, factors=(1, 2)):
    """Replay the commands of the default closed-loop run open loop at
    n_sub*factor for each factor; (max |dx|, max |dp|) of each run against the last."""
    P, Pc, Pt, y0, n, Ts = _setup(name)
    n_sub = substeps(P, Ts)
    u = closed_loop.simulate(P, Pc, Pt, y0, 0, n, Ts, n_sub)[:, _U]
    runs = [replay(P, y0, u, Ts, f * n_sub) for f in factors]
    ref = runs[-1]
    return [(np.abs(r[:, 0] - ref[:, 0]).max(), np.abs(r[:, 2:] - ref[:, 2:]).max()) for r in runs[:-1]]


def test_default_substep_is_h_nominal():
    rig = nominal_rig()
    n_sub = substeps(rig.plant_vector(), rig.Ts)
    assert n_sub == int(np.ceil(rig.Ts / H_NOMINAL - 1e-9))
    assert rig.Ts / n_sub <= H_NOMINAL


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[n]))
    if n in KNOWN_FAILURES else n for n in SCENARIOS])
def test_closed_loop_convergence(name):
    dx, dp = closed_loop_difference(name)
    assert dx < DX_MAX and dp < DP_MAX, f"{name}: |dx| = {dx * 1e6:.3g} um, |dp| = {dp / 1e3:.3g} kPa"


@pytest.mark.parametrize("name", ["steps 5 cm T=0.15 s", "steps 5 cm T=0.11 s", "long path"])
def test_closed_loop_convergence_without_hunting(name):
    """The failing scenarios converge in closed loop once the hunting is gone
    (no friction estimate, so no stick-slip limit cycle at rest)."""
    dx, dp = closed_loop_difference(name, friction=controller.G_NONE)
    assert dx < DX_MAX and dp < DP_MAX, f"{name}: |dx| = {dx * 1e6:.3g} um, |dp| = {dp / 1e3:.3g} kPa"


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_REPLAY_FAILURES[n]))
    if n in KNOWN_REPLAY_FAILURES else n for n in SCENARIOS])
def test_open_loop_replay_convergence(name):
    """The integrator alone, on the commands of each scenario (with its
    stick-slip events, end-of-move sticking, cavitation at 11.5 Hz)."""
    [(dx, dp)] = open_loop_errors(name)
    assert dx < DX_MAX and dp < DP_MAX, f"{name}: |dx| = {dx * 1e6:.3g} um, |dp| = {dp / 1e3:.3g} kPa"


@pytest.mark.parametrize("name", ["steps 5 cm T=0.15 s", "sine 4 Hz"])
def test_event_locating_rk4_keeps_fourth_order(name):
    """Against a 16x finer reference, halving the sub-step must cut the
    pressure error by about 2^4; an unlocated stick-slip event would give 2^1.
    (Sub-steps 1/2 and 1/4 of the default, so roundoff stays far below.)"""
    (_, e1), (_, e2), (_, e4) = open_loop_errors(name, factors=(1, 2, 4, 16))
    assert e1 / e2 > 10.0 and e2 / e4 > 10.0, (e1, e2, e4)


def convergence_table():
    """Rows (scenario, closed-loop |dx| um, |dp| kPa, open-loop |dx| um, |dp| kPa)."""
    rows = []
    for name in SCENARIOS:
        dx, dp = closed_loop_difference(name)
        [(ox, op)] = open_loop_errors(name)
        rows.append((name, dx * 1e6, dp / 1e3, ox * 1e6, op / 1e3))
    return rows


if __name__ == "__main__":
    print(f"{'scenario':22s} {'closed |dx| um':>15s} {'|dp| kPa':>10s} {'replay |dx| um':>15s} {'|dp| kPa':>10s}")
    for name, dx, dp, ox, op in convergence_table():
        flag = "" if dx < DX_MAX * 1e6 and dp < DP_MAX / 1e3 else "  FAILS"
        print(f"{name:22s} {dx:15.3g} {dp:10.3g} {ox:15.3g} {op:10.3g}{flag}")


def _bench_scenarios():
    from bench.experiment.scenarios import load_scenarios
    return sorted(load_scenarios())


@pytest.mark.parametrize("name", _bench_scenarios())
def test_named_scenario_convergence(name, rig):
    """Every named scenario of bench/experiment/scenarios.toml (the ones the bench and its
    references run): halving the default sub-step changes x < 0.1 um, p < 0.1 kPa."""
    from bench.experiment.scenarios import get_scenario
    sc = get_scenario(name)
    P = rig.plant_vector()
    n_sub = substeps(P, rig.Ts)
    recs = [closed_loop.simulate(P, sc.controller_vector(rig), sc.trajectory_vector(),
                                 sc.initial_state(P), 0, sc.n_samples(rig.Ts), rig.Ts, n)
            for n in (n_sub, 2 * n_sub)]
    dx = np.abs(recs[0][:, _COLS[0]] - recs[1][:, _COLS[0]]).max()
    dp = np.abs(recs[0][:, _COLS[1:]] - recs[1][:, _COLS[1:]]).max()
    assert dx < DX_MAX and dp < DP_MAX, f"{name}: |dx| = {dx * 1e6:.3g} um, |dp| = {dp / 1e3:.3g} kPa"
