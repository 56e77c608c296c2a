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
from hydroservo import parameters as prm
from hydroservo.plant import H_NOMINAL, Plant, advance, equilibrium_pressures, substeps, work_arrays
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

#: Scenarios that fail the closed-loop requirement, with the measured figures
#: (none at present).  Earlier a sticking piston made the position law hunt
#: in a chaotic stick-slip limit cycle at rest, which amplified any
#: difference; the observer's stuck test (test_control_law.py) removed it.
#: An entry here is an xfail(strict=True) with its reason.
KNOWN_FAILURES = {}

#: Open-loop replays that fail (none at present; earlier, cavitation runs
#: converged at 2nd order until the floor became a smooth rate fade,
#: hydroservo.chamber.pressure_rate).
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


def _drain_against_stop(P, Ts, n_sub, samples=200):
    """Piston at the cap-end stop, u = -1 (chamber 1 open to return): p1 after."""
    plant = Plant(P, Ts, n_sub=n_sub, x0=0.0)
    for _ in range(samples):
        plant.step(-1.0)
    return plant.y[2], plant.y[0]


@pytest.mark.parametrize("dp_lam", [1.0e4, 3.0e3])
def test_substeps_follow_the_laminar_time_constant(dp_lam):
    """dp_lam = 1e4 Pa (inside the documented range): a chamber drained against
    a stop relaxes with lambda = beta/V10 * c * 5/(4 sqrt(dp_lam)) = 3.5e4 1/s,
    unstable for RK4 at the nominal 200 us (lambda*h = 7): it stuck at a spurious
    21 kPa.  substeps() now keeps lambda*h <= 2.5, and the pressure drains to
    the return pressure as with 4x the sub-steps."""
    rig = nominal_rig()
    P = rig.plant_vector()
    P[prm.DP_LAM] = dp_lam
    n_sub = substeps(P, rig.Ts)
    c = max(P[prm.C1], P[prm.C2], P[prm.C3], P[prm.C4])
    lam = P[prm.BETA] / min(P[prm.V10], P[prm.V20]) * c * P[prm.U_MAX] * 1.25 / np.sqrt(dp_lam)
    assert lam * rig.Ts / n_sub <= 2.5
    assert n_sub > 10
    p1, x = _drain_against_stop(P, rig.Ts, n_sub)
    p1_fine, _ = _drain_against_stop(P, rig.Ts, 4 * n_sub)
    assert x == 0.0
    assert abs(p1 - P[prm.PR]) < 1.0 and abs(p1 - p1_fine) < 1.0
    bad, _ = _drain_against_stop(P, rig.Ts, 10)           # the old choice at 1e4 Pa
    assert dp_lam != 1.0e4 or abs(bad - P[prm.PR]) > 1.0e4


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[n]))
    if n in KNOWN_FAILURES else n for n in SCENARIOS])
def test_closed_loop_convergence(name):
    dx, dp = closed_loop_difference(name)
    assert dx < DX_MAX and dp < DP_MAX, f"{name}: |dx| = {dx * 1e6:.3g} um, |dp| = {dp / 1e3:.3g} kPa"


@pytest.mark.parametrize("name", ["steps 5 cm T=0.15 s", "steps 5 cm T=0.11 s", "long path"])
def test_closed_loop_convergence_without_hunting(name):
    """The step and path scenarios also converge without a friction estimate
    (no stuck test, different stick-slip events at rest)."""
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
