"""Sweeps (bench.sweep): Dask vs in-process, failures, interruption and resume."""
import math
from pathlib import Path

import pytest

import bench.sweep as sw
from bench.cli import main
from bench.sweep import run as sweep_run

SPEC = """
[sweep]
name = "tiny"
design = "oat"
scenarios = ["position_sine_4hz", "step_rise_0.15s"]
metrics = ["peak_error", "rms_error", "settling_time"]
duration = 0.6
levels = [-0.2, 0.2]
chunk = 2

[[parameter]]
target = "model.c"
label = "valve coefficients"

[[parameter]]
target = "model.mass"

[[parameter]]
target = "plant.beta"
relative = false
levels = [1.0e3]          # outside the documented range: every such case fails
"""
N_POINTS = 1 + 2 + 2 + 1
N_CASES = 2 * N_POINTS


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "tiny.toml"
    path.write_text(SPEC, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def in_process(spec_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("inproc")
    res = sw.run_sweep(spec_file, out, in_process=True, progress=False)
    return res, sw.read_results(out / "results.csv")


def by_id(rows):
    return {r["case_id"]: r for r in rows}


def test_in_process_table(in_process):
    res, rows = in_process
    assert res.n_cases == N_CASES and res.n_run == N_CASES and not res.interrupted
    assert len(rows) == N_CASES and len(by_id(rows)) == N_CASES
    failed = [r for r in rows if r["status"] == "failed"]
    assert {r["label"] for r in failed} == {"plant.beta =1000"}
    assert all("beta" in r["error"] and "outside" in r["error"] for r in failed)
    ok = [r for r in rows if r["status"] == "ok"]
    assert all(math.isfinite(float(r["rms_error"])) for r in ok)
    # settling time only for the step scenario
    assert all((r["settling_time"] == "") == r["scenario"].startswith("position") for r in ok)
    assert res.report.is_file() and "## Comparison with the paper" in res.report.read_text()
    assert all(f.is_file() for f in res.figures)


def test_local_cluster_gives_the_same_table(spec_file, in_process, tmp_path):
    _, rows = in_process
    res = sw.run_sweep(spec_file, tmp_path, workers=2, progress=False, report=False)
    assert res.n_run == N_CASES
    got, want = by_id(sw.read_results(tmp_path / "results.csv")), by_id(rows)
    assert got.keys() == want.keys()
    diff = {cid: (got[cid], want[cid]) for cid in want if got[cid] != want[cid]}
    assert not diff, f"{len(diff)} rows differ, e.g. {next(iter(diff.items()))}"


def fail_case(monkeypatch, victim):
    """Make the simulation of any chunk holding case ``victim`` raise."""
    real = sweep_run._simulate

    def simulate(task, cases):
        if any(c.case_id == victim for c in cases):
            raise RuntimeError(f"injected failure in case {victim}")
        return real(task, cases)

    monkeypatch.setattr(sweep_run, "_simulate", simulate)


def interrupt_after(monkeypatch, n_chunks):
    """Ctrl-C after ``n_chunks`` chunks have been written."""
    real = sweep_run._execute

    def execute(*a, **kw):
        for k, rows in enumerate(real(*a, **kw)):
            if k == n_chunks:
                raise KeyboardInterrupt
            yield rows

    monkeypatch.setattr(sweep_run, "_execute", execute)


def test_injected_failure_is_isolated(spec_file, in_process, tmp_path, monkeypatch):
    _, rows = in_process
    victim = "position_sine_4hz:0001"   # shares its chunk with case 0000
    fail_case(monkeypatch, victim)
    res = sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False, report=False)
    assert res.n_run == N_CASES and res.n_failed == 2 + 1   # 2 out-of-range beta + the victim
    got = by_id(sw.read_results(tmp_path / "results.csv"))
    assert len(got) == N_CASES
    assert got[victim]["status"] == "failed" and "injected failure" in got[victim]["error"]
    for cid, r in by_id(rows).items():
        if cid != victim:
            assert got[cid] == r


def test_nan_metrics_are_a_failed_case(spec_file, tmp_path, monkeypatch):
    real = sweep_run.mt.evaluate
    calls = []

    def flaky(rec, scenario, names, **kw):
        calls.append(1)
        vals = real(rec, scenario, names, **kw)
        return {k: math.nan for k in vals} if len(calls) == 3 else vals

    monkeypatch.setattr(sweep_run.mt, "evaluate", flaky)
    spec = sw.load_spec(spec_file)
    spec.scenarios = {"position_sine_4hz": spec.scenarios["position_sine_4hz"]}
    res = sw.run_sweep(spec, tmp_path, in_process=True, progress=False, report=False)
    rows = sw.read_results(tmp_path / "results.csv")
    bad = [r for r in rows if r["status"] == "failed" and "NaN" in r["error"]]
    assert len(bad) == 1 and res.n_run == N_POINTS


def test_interrupted_sweep_resumes_without_repeating(spec_file, in_process, tmp_path, monkeypatch):
    _, rows = in_process
    with monkeypatch.context() as m:
        interrupt_after(m, 1)
        first = sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False)
    assert first.interrupted and first.n_run == 2 and first.report is None
    kept = sw.read_results(tmp_path / "results.csv")
    assert len(kept) == 2
    with pytest.raises(sw.SweepError, match="--resume"):
        sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False)
    second = sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False, resume=True,
                          report=False)
    assert second.n_before == 2 and second.n_run == N_CASES - 2
    final = sw.read_results(tmp_path / "results.csv")
    assert final[:2] == kept                       # finished rows untouched, not repeated
    assert by_id(final) == by_id(rows) and len(final) == N_CASES
    # nothing left to do: a resume runs nothing
    third = sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False, resume=True,
                         report=False)
    assert third.n_run == 0


def test_resume_after_a_cut_line(spec_file, in_process, tmp_path, monkeypatch):
    """A results.csv cut in the middle of a row (killed while writing)."""
    _, rows = in_process
    with monkeypatch.context() as m:
        interrupt_after(m, 2)
        sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False)
    path = tmp_path / "results.csv"
    text = path.read_text()
    path.write_text(text[:-25])                    # the last row loses its end
    res = sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False, resume=True,
                       report=False)
    assert res.n_before == 3 and res.n_run == N_CASES - 3
    final = sw.read_results(path)
    assert len(final) == N_CASES and by_id(final) == by_id(rows)


def test_command_line(spec_file, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["sweep", str(spec_file), "--out", str(out), "--in-process", "--no-progress",
                 "--chunk", "6"]) == 0
    assert "complete" in capsys.readouterr().out
    assert (out / "report.md").is_file() and (out / "tornado_rms_error.png").is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC.replace("position_sine_4hz", "no_such_scenario"))
    assert main(["sweep", str(bad), "--out", str(tmp_path / "x"), "--in-process"]) == 2
    assert "no_such_scenario" in capsys.readouterr().err


@pytest.mark.parametrize("change, message", [
    ('target = "model.mass"', "unknown model parameter"),
    ('design = "oat"', "design"),
    ('metrics = ["peak_error", "rms_error", "settling_time"]', "unknown metric"),
])
def test_spec_errors(tmp_path, change, message):
    broken = {'target = "model.mass"': 'target = "model.weight"',
              'design = "oat"': 'design = "random"',
              'metrics = ["peak_error", "rms_error", "settling_time"]': 'metrics = ["speed"]'}[change]
    path = tmp_path / "s.toml"
    path.write_text(SPEC.replace(change, broken))
    with pytest.raises(sw.SweepError, match=message):
        sw.load_spec(path)


def test_designs(tmp_path):
    grid = """
[sweep]
design = "grid"
scenarios = ["position_sine_4hz"]
baseline = false
[[parameter]]
target = "model.c"
range = [-0.2, 0.2]
n = 3
[[parameter]]
target = "plant.mass"
relative = false
values = [400.0, 500.0]
"""
    p = tmp_path / "g.toml"
    p.write_text(grid)
    spec = sw.load_spec(p)
    cases = spec.cases()
    assert len(cases) == 6
    assert {c.changes["plant.mass"] for c in cases} == {400.0, 500.0}
    assert {round(c.changes["model.c1"] / 3.4e-7, 9) for c in cases} == {0.8, 1.0, 1.2}
    mc = grid.replace('design = "grid"', 'design = "monte_carlo"\nsamples = 7\nseed = 3') \
        .replace("n = 3", 'distribution = "uniform"').replace("values = [400.0, 500.0]",
                                                              'distribution = "normal"\nmean = 454.0\nsd = 20.0')
    p.write_text(mc)
    a, b = sw.load_spec(p).cases(), sw.load_spec(p).cases()
    assert len(a) == 7 and [c.changes for c in a] == [c.changes for c in b]
    assert all(-0.2 <= c.values["model.c"] <= 0.2 for c in a)


def test_shipped_paper_spec():
    spec = sw.load_spec(Path(sw.__file__).parent / "specs" / "paper_sensitivity.toml")
    assert spec.design == "oat" and len(spec.cases()) == 17 * 4
    assert {p.target for p in spec.parameters} == {"model.c", "model.beta", "model.mass", "model.coulomb"}


def test_resume_refuses_another_specs_results(spec_file, tmp_path, monkeypatch):
    with monkeypatch.context() as m:
        interrupt_after(m, 1)
        sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False)
    other = tmp_path / "other.toml"
    other.write_text(SPEC.replace("levels = [-0.2, 0.2]", "levels = [-0.1, 0.1]"))
    with pytest.raises(sw.SweepError, match="another spec"):
        sw.run_sweep(other, tmp_path, in_process=True, progress=False, resume=True)


def test_correlation_ratio():
    import numpy as np
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, 400)
    z = rng.uniform(-1, 1, 400)
    y = x ** 2                       # V-shaped: no linear correlation, all explained by x
    assert sw.correlation_ratio(x, y) > 0.9
    assert sw.correlation_ratio(z, y) < 0.05
    assert sw.correlation_ratio(np.repeat([0.0, 1.0], 5), np.repeat([1.0, 3.0], 5)) == 1.0


def test_public_api_has_no_test_hooks_and_is_documented():
    import inspect
    params = inspect.signature(sw.run_sweep).parameters
    assert "inject" not in params and "stop_after" not in params
    for mod in (sw, sw.spec, sw.run, sw.analysis, sw.report):
        for name in mod.__all__:
            obj = getattr(mod, name)
            if inspect.isfunction(obj):
                doc = inspect.getdoc(obj) or ""
                assert "Parameters\n----------" in doc, f"{mod.__name__}.{name}"


GRID = """
[sweep]
design = "grid"
scenarios = ["position_sine_4hz"]
duration = 0.2
[[parameter]]
target = "model.c"
range = [-0.2, 0.2]
n = 3
"""

MC = """
[sweep]
design = "monte_carlo"
samples = 4
scenarios = ["position_sine_4hz"]
duration = 0.2
[[parameter]]
target = "model.c"
range = [-0.2, 0.2]
"""


@pytest.mark.parametrize("base, old, new, fragment", [
    (GRID, "range = [-0.2, 0.2]", 'range = ["lo", "hi"]', "range = 'lo' must be a number"),
    (GRID, "n = 3", "n = -3", "n = -3 must be a positive integer"),
    (GRID, "range = [-0.2, 0.2]\nn = 3", 'values = ["x"]', "values = 'x' must be a number"),
    (GRID.split("[[parameter]]")[0], "\n[sweep]", "\nparameter = 5\n[sweep]",
     "parameter = 5: expected [[parameter]] tables"),
    (GRID, "n = 3", "n = 1e8", "n = 1e+08 is more than the limit of 100000"),
    (GRID, "n = 3", "n = 400\n[[parameter]]\ntarget = \"model.mass\"\nrange = [-0.1, 0.1]\nn = 400",
     "160001 cases, more than the limit of 100000"),
    (MC, "samples = 4", "samples = 1e12", "samples = 1e+12 is more than the limit of 100000"),
    (MC, "duration = 0.2", "duration = 1e9", "duration = 1e+09 is more than the limit of 600"),
    (MC, 'target = "model.c"', "target = 5", "target = 5 must be a string"),
    (MC, "samples = 4", "samples = 4\nseed = -1", "seed = -1 must be >= 0"),
    (MC, 'scenarios = ["position_sine_4hz"]', "scenarios = [{a = 1}]", "scenarios must be a non-empty list"),
])
def test_bad_specs_are_one_line_errors_before_any_allocation(tmp_path, base, old, new, fragment):
    assert old in base
    path = tmp_path / "bad.toml"
    path.write_text(base.replace(old, new))
    with pytest.raises(sw.SweepError) as exc:
        sw.load_spec(path)
    msg = str(exc.value)
    assert fragment in msg and str(path) in msg and "\n" not in msg, msg


def test_bad_spec_through_the_cli_exit_2_no_traceback(tmp_path):
    import subprocess
    import sys
    ROOT = Path(__file__).resolve().parents[1]
    cases = {"latin1.toml": GRID.replace("[sweep]", "[sweep]\nname = \"caf\xe9\"").encode("latin-1"),
             "binary.toml": bytes(range(256)),
             "huge.toml": GRID.replace("n = 3", "n = 1e8").encode()}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        r = subprocess.run([sys.executable, "-m", "bench", "sweep", str(tmp_path / name), "--in-process",
                            "--out", str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
        err = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(err) == 1 and err[0].startswith("error: "), (name, r.stderr)
        assert str(tmp_path / name) in err[0]
        assert "UTF-8" in err[0] or "limit" in err[0], err[0]
    assert not (tmp_path / "o").exists()


def test_report_when_every_case_failed(spec_file, tmp_path, monkeypatch):
    """A sweep whose cases all fail still ends with a report, not a traceback."""
    def boom(task, cases):
        raise RuntimeError("every case fails")

    monkeypatch.setattr(sweep_run, "_simulate", boom)
    res = sw.run_sweep(spec_file, tmp_path, in_process=True, progress=False)
    assert res.n_failed == N_CASES
    text = res.report.read_text()
    assert f"{N_CASES} failed" in text and "every case fails" in text


def test_out_is_a_file_is_refused_before_running(spec_file, tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(sweep_run, "_simulate", lambda *a: calls.append(a))
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(sw.SweepError, match=f"{f}: is a file, not a directory"):
        sw.run_sweep(spec_file, f, in_process=True, progress=False)
    assert not calls
