"""Parameter identification (section V.A, Fig. 6) on emulated data with known parameters."""
import numpy as np
import pytest
from hydroservo import controller as ctl
from hydroservo.errors import BenchError
from hydroservo.friction import slip_force
from hydroservo.rig import load_rig

from bench.benchmarks.identification_bench import (
    constant_command_scenario,
    emulator,
    friction_records,
    sweep_record,
    true_values,
)
from bench.experiment.scenarios import Scenario
from bench.identification import IdentificationError, chamber_rows, identify_friction, identify_valve_and_beta, signals
from bench.recording import record_columns

KEYS = ("beta", "c1", "c2", "c3", "c4")


def rel_errors(res, P):
    truth = true_values(P)
    return {k: res.values()[k] / truth[k] - 1.0 for k in KEYS}


@pytest.fixture(scope="module")
def ideal_emu(rig):
    return emulator(rig, noisy=False)


@pytest.fixture(scope="module")
def noisy_emu(rig):
    return emulator(rig, noisy=True, seed=3)


def test_integral_rows_hold_exactly_on_model_data(rig, ideal_emu):
    """Each interval's integral equation holds with the true parameters up to the
    trapezoid of the root (well under 1 % of the flow term)."""
    rec = sweep_record(ideal_emu, duration=2.0)
    P = ideal_emu.P
    t = true_values(P)
    for side, cs in ((1, ("c1", "c2")), (2, ("c3", "c4"))):
        M, b, valid, _ = chamber_rows(signals(rec, rig), rig, side)
        theta = np.array([1.0 / t["beta"], t[cs[0]], t[cs[1]]])
        r = (M @ theta - b)[valid]
        assert np.sqrt(np.mean(r ** 2)) < 0.01 * np.sqrt(np.mean((M[valid, 1:] @ theta[1:]) ** 2))


def test_recovers_parameters_noise_free(rig, ideal_emu):
    res = identify_valve_and_beta(sweep_record(ideal_emu, duration=4.0), rig)
    err = rel_errors(res, ideal_emu.P)
    assert max(abs(e) for e in err.values()) < 1e-3, err
    beta = ideal_emu.P[8]
    assert res.beta_side1 == pytest.approx(beta, rel=1e-3)
    assert res.beta_side2 == pytest.approx(beta, rel=1e-3)
    # the emulator's errors are really there: identified differs from the nominal start
    assert res.c1 / rig["c1"] == pytest.approx(0.85, rel=2e-3)
    assert res.c2 / rig["c2"] == pytest.approx(0.85 * 1.1, rel=2e-3)
    assert res.beta / rig["beta"] == pytest.approx(0.8, rel=2e-3)


def test_recovers_parameters_with_noise_and_quantisation(rig, noisy_emu):
    res = identify_valve_and_beta(sweep_record(noisy_emu, duration=4.0), rig)
    err = rel_errors(res, noisy_emu.P)
    assert max(abs(e) for e in err.values()) < 0.02, err
    assert all(v < 0.01 for k, v in res.rel_stderr.items()), res.rel_stderr


def test_several_traces_are_stacked(rig, noisy_emu):
    recs = [sweep_record(noisy_emu, duration=2.0) for _ in range(2)]
    res = identify_valve_and_beta(recs, rig)
    assert max(abs(e) for e in rel_errors(res, noisy_emu.P).values()) < 0.02
    assert len(res.traces) == 2


def _sweep(rig, u_off, u_amp, duration=3.0, x0=0.61, rig_for_emu=None, kP=0.0):
    emu = emulator(rig_for_emu or rig, noisy=False)
    sc = Scenario("test_sweep", "test", "moves", "p", duration, x0,
                  {"moves": [], "u_off": u_off, "u_amp": u_amp, "u_f0": 1.0, "u_f1": 15.0,
                   "u_T": duration, "gains": {"kP": kP}})
    return emu.run(sc)


def test_u_never_negative_names_c2(rig):
    rec = _sweep(rig, u_off=0.2, u_amp=0.1, duration=2.0, x0=0.2)
    with pytest.raises(IdentificationError, match=r"c2 .*never negative"):
        identify_valve_and_beta(rec, rig)


def test_u_never_positive_names_c1(rig):
    rec = _sweep(rig, u_off=-0.2, u_amp=0.1, duration=2.0, x0=1.0)
    with pytest.raises(IdentificationError, match=r"c1 .*never positive"):
        identify_valve_and_beta(rec, rig)


def test_no_motion_names_beta(rig):
    # friction far above the stall force: the piston never moves, only c*beta is observable
    stuck = rig.with_values(coulomb_pos=3e4, coulomb_neg=3e4)
    rec = _sweep(rig, u_off=0.0, u_amp=0.1, duration=2.0, rig_for_emu=stuck)
    assert np.ptp(rec[:, 2]) == 0.0
    with pytest.raises(IdentificationError, match=r"beta .*does not move"):
        identify_valve_and_beta(rec, rig)


def test_too_few_valid_samples(rig, ideal_emu):
    rec = sweep_record(ideal_emu, duration=0.1)
    with pytest.raises(IdentificationError, match=r"only \d+ valid sample"):
        identify_valve_and_beta(rec, rig)


def test_identification_error_is_a_bench_error():
    assert issubclass(IdentificationError, BenchError)


@pytest.fixture(scope="module")
def friction_runs(rig):
    emu = emulator(rig, noisy=True, seed=5)
    return emu, friction_records(emu, levels=(0.005, 0.08, 0.15, 0.3), t_max=3.0)


def test_friction_table_matches_slip_friction(rig, friction_runs):
    emu, recs = friction_runs
    table = identify_friction([r for _, r in recs], rig)
    assert len(table.v) == ctl.N_TABLE and np.all(np.diff(table.v) > 0)
    for v, g in zip(table.v, table.g):
        true = slip_force(float(v), 1 if v > 0 else -1, emu.P)
        assert g == pytest.approx(true, rel=0.05), (v, g, true)
    assert table.coulomb_pos == pytest.approx(400.0, rel=0.02)
    assert table.coulomb_neg == pytest.approx(400.0, rel=0.02)
    # the table is what the controller takes
    Pc = ctl.controller_vector(rig, friction=ctl.G_TABLE, **table.controller_settings())
    for v in (table.v[2], table.v[5]):
        assert ctl.friction_estimate(float(v), Pc)[0] == pytest.approx(float(table(v)[0]))


def test_friction_needs_both_directions(rig, friction_runs):
    _, recs = friction_runs
    positive = [r for u, r in recs if u > 0]
    with pytest.raises(IdentificationError, match=r"-x \(u < 0\)"):
        identify_friction(positive, rig)


def test_friction_rejects_a_sweep_and_a_stuck_piston(rig, ideal_emu):
    with pytest.raises(IdentificationError, match="not a constant-command run"):
        identify_friction([sweep_record(ideal_emu, duration=1.0)], rig)
    # u = +0.01 at the rod-end stop pushes into the stop: no motion
    sc = constant_command_scenario(rig, 0.01, 1.0)
    sc = Scenario(sc.name, sc.description, sc.trajectory, sc.controller, 1.0, rig["stroke"], sc.spec)
    with pytest.raises(IdentificationError, match="does not move"):
        identify_friction([ideal_emu.run(sc)], rig)


def test_identify_command_writes_a_loadable_rig(rig, tmp_path, noisy_emu, friction_runs, capsys):
    from bench.cli import main
    from bench.traces import write_trace
    paths = [write_trace(tmp_path / "sweep.csv", record_columns(sweep_record(noisy_emu, duration=4.0)))]
    _, recs = friction_runs
    for u, rec in recs:
        paths.append(write_trace(tmp_path / f"const_{u:+g}.csv", record_columns(rec)))
    out = tmp_path / "ident" / "RIG.toml"
    assert main(["identify", *map(str, paths), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "beta" in printed and "%" in printed and "c4" in printed
    new = load_rig(out)
    truth = true_values(noisy_emu.P)
    for k in KEYS:
        assert new[k] == pytest.approx(truth[k], rel=0.02)
    assert new["coulomb_pos"] == pytest.approx(400.0, rel=0.02)
    for k in ("stroke", "bore", "mass", "ps", "rate"):
        assert new[k] == rig[k]
    ftab = np.loadtxt(tmp_path / "ident" / "RIG.friction.csv", delimiter=",", comments="#",
                      skiprows=2)
    assert ftab.shape == (ctl.N_TABLE, 2)
    assert sorted(p.name for p in (tmp_path / "ident").iterdir()) == ["RIG.friction.csv", "RIG.toml"]


def test_identify_command_bad_excitation_is_one_line_error(rig, tmp_path, capsys):
    from bench.cli import main
    from bench.traces import write_trace
    p = write_trace(tmp_path / "pos.csv", record_columns(_sweep(rig, 0.2, 0.1, 2.0, x0=0.2)))
    assert main(["identify", str(p), "--out", str(tmp_path / "r.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: c2") and "never negative" in err
    assert not (tmp_path / "r.toml").exists()


def test_identify_out_checked_before_the_traces_are_read(tmp_path):
    """Issue 17: `identify --out` a directory is one line naming it, exit 2, before any work."""
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    d = tmp_path / "rig.toml"
    d.mkdir()
    r = subprocess.run([sys.executable, "-m", "bench", "identify", str(tmp_path / "missing.csv"),
                        "--out", str(d)], cwd=root, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip() == f"error: --out {d}: is a directory, not a file", r.stderr
    f = tmp_path / "afile"
    f.write_text("x")
    r = subprocess.run([sys.executable, "-m", "bench", "identify", str(tmp_path / "missing.csv"),
                        "--out", str(f / "rig.toml")], cwd=root, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and str(f) in r.stderr and "is a file, not a directory" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_identify_out_directory_default_names(rig, tmp_path, capsys):
    from bench.cli import main
    from bench.traces import write_trace
    p = write_trace(tmp_path / "sweep.csv", record_columns(_sweep(rig, 0.0, 0.2, 2.0)))
    out = tmp_path / "ident"
    assert main(["identify", str(p), "--out", str(out)]) == 0
    assert sorted(f.name for f in out.iterdir()) == ["identified.toml"]
    assert load_rig(out / "identified.toml")["stroke"] == rig["stroke"]


def test_identify_refused_input_creates_no_output_folder(tmp_path, capsys):
    from bench.cli import main
    bad = tmp_path / "bad.csv"
    bad.write_text("time,u,x\n0,0,0\n")
    out = tmp_path / "new" / "deeper"
    assert main(["identify", str(bad), "--out", str(out)]) == 2
    assert "missing required column" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()
