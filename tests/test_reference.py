"""The reference solver (bench.verify.reference) and the stored references."""
import json

import numpy as np
import pytest
from hydroservo import plant
from hydroservo.friction import mode_at_rest
from hydroservo.parameters import A1, A2, STROKE
from hydroservo.rig import nominal_rig
from hydroservo.trajectory import sample

from bench.verify import reference

CASES = reference.cases()
MAX_BYTES = 1_000_000


# ----------------------------------------------------------------------------- solver
@pytest.fixture(scope="module")
def P():
    return nominal_rig().plant_vector()


def _core_period(y, mode, u, P, Ts=0.002, n_sub=None):
    y = np.array(y, dtype=float)
    w, ynew = plant.work_arrays(len(y))
    n_sub = plant.substeps(P, Ts) if n_sub is None else n_sub
    mode = plant.advance(y, mode, u, P, Ts, n_sub, w, ynew)
    return y, int(mode)


def _at_rest(P, x=0.61):
    p1, p2 = plant.equilibrium_pressures(P)
    y = np.array([x, 0.0, p1, p2])
    return y, int(mode_at_rest(P[A1] * p1 - P[A2] * p2, x, P))


def test_breakaway_and_motion_match_the_core(P):
    # from rest a positive command raises F through the band: the piston breaks
    # away inside the first periods and accelerates; both solvers agree closely
    y, mode = _at_rest(P)
    assert mode == 0
    yr, mr = y.copy(), mode
    yc, mc = y.copy(), mode
    stats = reference._Stats()
    for k in range(40):
        yr, mr = reference.integrate_period(yr, mr, 0.05, P, k * 0.002, (k + 1) * 0.002, stats=stats)
        yc, mc = _core_period(yc, mc, 0.05, P)
    assert stats.events["breakaway"] >= 1
    assert mr == mc == 1 and yr[1] > 0
    assert abs(yr[0] - yc[0]) < 1e-9
    assert np.max(np.abs(yr[2:] - yc[2:])) < 1.0


def test_velocity_reversal_sticks_or_reverses(P):
    # moving at +5 cm/s with the valve closed: friction stops it, then it
    # stays stuck (F inside the band) - the reference locates the stop
    y, _ = _at_rest(P)
    y[1] = 0.05
    yr, mr = y.copy(), 1
    yc, mc = y.copy(), 1
    stats = reference._Stats()
    for k in range(50):
        yr, mr = reference.integrate_period(yr, mr, 0.0, P, k * 0.002, (k + 1) * 0.002, stats=stats)
        yc, mc = _core_period(yc, mc, 0.0, P)
    assert stats.events["stop_slip"] >= 1
    assert mr == mc
    assert abs(yr[0] - yc[0]) < 1e-9 and np.max(np.abs(yr[2:] - yc[2:])) < 1.0


def test_end_stop_clamps(P):
    # full extension command close to the rod-end stop: the piston hits the
    # stop (x = stroke, v = 0) and stays there (band open towards the stop)
    s = P[STROKE]
    y, _ = _at_rest(P, x=s - 0.002)
    y[1] = 0.1
    yr, mr = y.copy(), 1
    stats = reference._Stats()
    for k in range(30):
        yr, mr = reference.integrate_period(yr, mr, 1.0, P, k * 0.002, (k + 1) * 0.002, stats=stats)
    assert stats.events["end_stop"] == 1
    assert yr[0] == s and yr[1] == 0.0 and mr == 0
    yc, mc = y.copy(), 1
    for _ in range(30):
        yc, mc = _core_period(yc, mc, 1.0, P)
    assert yc[0] == s and mc == 0
    assert np.max(np.abs(yr[2:] - yc[2:])) < 10.0


def test_command_is_saturated(P):
    y, mode = _at_rest(P)
    a = reference.integrate_period(y, mode, 3.0, P, 0.0, 0.002)
    b = reference.integrate_period(y, mode, P[plant.U_MAX], P, 0.0, 0.002)
    np.testing.assert_array_equal(a[0], b[0])


def test_reference_agrees_with_rk4_on_a_predictable_case():
    case = CASES["force_sine_20hz"]
    s = case.setup()
    s["n"] = 120
    rec = reference.solve_reference(s["P"], s["Pc"], s["Pt"], s["y0"], s["mode0"], s["n"], s["Ts"])
    d = reference.compare_records(rec, reference.run_rk4(s))
    assert d["x"] < 1e-9 and d["p1"] < 1.0 and d["p2"] < 1.0 and d["F"] < 0.01
    assert rec.shape == (120, len(reference.COLUMNS))


# ----------------------------------------------------------------------------- stored
def test_every_case_is_stored():
    assert set(reference.stored_references()) == set(CASES)
    for base in ("step_rise_0.15s", "path"):
        assert base + "_p" in CASES and CASES[base + "_p"].controller == "p"


@pytest.mark.parametrize("name", sorted(CASES))
def test_stored_reference_consistent(name):
    ref = reference.load_reference(name)
    case = CASES[name]
    Ts = ref.opt["StepSize"]
    assert Ts == pytest.approx(nominal_rig().Ts)
    assert ref.opt["StartTime"] == 0.0
    assert ref.opt["StopTime"] == pytest.approx(case.scenario.duration)
    assert ref.opt["RelTol"] == pytest.approx(reference.RTOL)
    t = ref.time
    assert len(t) == case.scenario.n_samples(Ts)
    np.testing.assert_allclose(np.diff(t), Ts, rtol=0, atol=1e-9)
    assert ref.variables == list(reference.STORED)
    for v in reference.STORED:
        assert np.all(np.isfinite(ref.data[v])), v
    # the stored F is p1*A1 - p2*A2 of the stored pressures
    P = nominal_rig().plant_vector()
    F = P[A1] * ref.data["p1"] - P[A2] * ref.data["p2"]
    assert np.max(np.abs(F - ref.data["F"])) < 1e-3 * max(1.0, np.max(np.abs(F)))
    # sizes, metadata
    for suffix in ("_ref.csv", "_ref.opt", "_ref.json"):
        p = reference.REFERENCE_DIR / f"{name}{suffix}"
        assert p.exists() and p.stat().st_size <= MAX_BYTES
    meta = ref.meta
    assert meta["controller"] == case.controller and meta["scenario"] == case.scenario.name
    assert "Gauss-Seidel" in meta["master"] and "[t_k, t_k+1)" in meta["master"]
    assert meta["solver"]["rtol"] <= 1e-9 and "Radau" in meta["solver"]["integrator"]
    assert "predictable_until" in meta
    h = meta["predictable_until"]
    assert h is None or 0.0 < h < ref.opt["StopTime"]
    inp = reference.REFERENCE_DIR / f"{name}_in.csv"
    assert inp.exists() == case.has_input
    if case.has_input:
        data = reference.read_csv(inp)
        np.testing.assert_allclose(data["time"], t, atol=1e-9)
        u_ref = sample(case.scenario.trajectory_vector(), t)[:, 6]
        np.testing.assert_allclose(data["u_ref"], u_ref, rtol=1e-9, atol=1e-12)


def test_stored_reference_matches_the_solver():
    """The stored file is what the current code computes (first 0.2 s)."""
    name = "position_sine_8.5hz"
    ref = reference.load_reference(name)
    s = CASES[name].setup()
    n = 101
    rec = reference.solve_reference(s["P"], s["Pc"], s["Pt"], s["y0"], s["mode0"], n, s["Ts"])
    for v in reference.STORED:
        col = reference.COLUMNS.index(reference.RECORD_COLUMN[v])
        np.testing.assert_allclose(rec[:, col], ref.data[v][:n], rtol=1e-8,
                                   atol={"x": 1e-11, "v": 1e-9, "p1": 1e-2, "p2": 1e-2,
                                         "F": 1e-4, "u": 1e-9}[v], err_msg=v)


def test_json_is_small_and_valid():
    for name in CASES:
        meta = json.loads((reference.REFERENCE_DIR / f"{name}_ref.json").read_text())
        assert meta["name"] == name
        assert meta["rig"].startswith("hydroservo/nominal.toml")


def test_stored_references_are_not_stale():
    """Every stored reference was made for the current scenario, controller
    and rig (else: python -m bench reference --regenerate --only NAME)."""
    stale = [n for n in CASES if reference.is_stale(reference.load_reference(n), CASES[n])]
    assert not stale


def test_fingerprint_sees_a_changed_scenario():
    from dataclasses import replace
    case = CASES["force_sine_20hz"]
    other = reference.Case(case.name, replace(case.scenario, duration=0.6), case.controller)
    assert other.fingerprint() != case.fingerprint()


def test_reference_command_lists(capsys):
    from bench.cli import main
    assert main(["reference"]) == 0
    out = capsys.readouterr().out
    for name in ("force_sine_20hz", "path_p", "step_rise_0.15s"):
        assert name in out
    assert "STALE" not in out and "missing" not in out
