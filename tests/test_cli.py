"""The commands list / run / perf, and the CLI's handling of user mistakes."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydroservo.rig import nominal_rig

from bench.cli import main
from bench.experiment.scenarios import load_scenarios
from bench.fmi.freshness import DEFAULT_FMU_DIR, FMU_NAMES, _import_builder, stale_fmus
from bench.fmi.loop import MASTER_SCHEME
from bench.traces import REQUIRED, read_trace

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    env = os.environ.get("BENCH_FMU_DIR")
    if env:
        return Path(env)
    builder = _import_builder()
    if builder is None:
        pytest.skip("build_fmus.py not present")
    if not stale_fmus(DEFAULT_FMU_DIR, builder=builder):
        return DEFAULT_FMU_DIR
    out = tmp_path_factory.mktemp("fmus")
    r = subprocess.run([sys.executable, str(ROOT / "build_fmus.py"), "--out", str(out), "-q",
                        *FMU_NAMES], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"build_fmus.py failed:\n{r.stdout}\n{r.stderr}"
    return out


def bench(*args, timeout=300):
    """python -m bench ARGS in a fresh process: (returncode, stdout, stderr)."""
    r = subprocess.run([sys.executable, "-m", "bench", *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stdout, r.stderr


def test_list_names_every_scenario(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out.splitlines()
    scenarios = load_scenarios()
    assert len(out) == len(scenarios)
    for line, (name, sc) in zip(out, scenarios.items()):
        assert line.startswith(name + " ") and line.rstrip().endswith(sc.description)


def test_run_writes_trace_sidecar_and_figure(fmu_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "position_sine_4hz", "--duration", "0.4", "--out", str(out),
                 "--fmu-dir", str(fmu_dir)]) == 0
    printed = capsys.readouterr().out
    csv, side, png = (out / f"position_sine_4hz.{e}" for e in ("csv", "json", "png"))
    for p in (csv, side, png):
        assert p.is_file() and p.stat().st_size > 0, p
        assert str(p) in printed
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "position tracking error max" in printed and "rms" in printed
    tr = read_trace(csv)
    assert len(tr) == 201 and tr.rate == pytest.approx(500.0)
    for c in ("x_ref", "v", "F", "F_d", "v_est", "u_ref"):
        assert c in tr.extra
    meta = json.loads(side.read_text())
    assert meta["experiment"] == "position_sine_4hz" and meta["controller"] == "nonlinear"
    assert meta["rig"] == nominal_rig().source
    assert meta["master"] == MASTER_SCHEME
    assert meta["rate"] == 500.0
    # the written trace is the FMU run (to the format's precision) and equals the in-process run
    assert main(["run", "position_sine_4hz", "--duration", "0.4", "--out", str(tmp_path / "ip"),
                 "--in-process", "--no-plot"]) == 0
    ip = read_trace(tmp_path / "ip" / "position_sine_4hz.csv")
    for c in REQUIRED:
        np.testing.assert_allclose(getattr(tr, c), getattr(ip, c), rtol=0, atol=0.06)
    assert not (tmp_path / "ip" / "position_sine_4hz.png").exists()


def test_run_force_scenario_with_rig_file(fmu_dir, tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text(nominal_rig().with_values(mass=500.0).to_toml())
    assert main(["run", "force_sine_20hz", "--duration", "0.2", "--out", str(tmp_path),
                 "--rig", str(rig), "--fmu-dir", str(fmu_dir)]) == 0
    printed = capsys.readouterr().out
    assert "force tracking error max" in printed and " N" in printed
    meta = json.loads((tmp_path / "force_sine_20hz.json").read_text())
    assert meta["rig"] == str(rig) and meta["controller"] == "force"
    assert "F_ref" in read_trace(tmp_path / "force_sine_20hz.csv").extra


@pytest.mark.parametrize("rig_text,fragment", [
    ("mass = -5.0", "mass = -5.0 must be > 0"),
    ("mass = 0.5", "mass = 0.5 kg is outside"),
    ("mass = 'heavy'", "mass = 'heavy' is not a finite number"),
])
def test_bad_rig_is_one_line_and_exit_2(tmp_path, rig_text, fragment):
    text = nominal_rig().to_toml().replace("mass = 454.0", rig_text)
    assert rig_text in text
    rig = tmp_path / "bad.toml"
    rig.write_text(text)
    code, out, err = bench("run", "position_sine_4hz", "--duration", "0.1", "--rig", rig,
                           "--out", tmp_path / "o")
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    # Python warnings raised on the way are one line each ("warning: ..."); the error is one line
    assert all(ln.startswith("warning: ") for ln in lines[:-1]), err
    assert lines[-1].startswith("error: ") and fragment in lines[-1], err
    assert not (tmp_path / "o").exists()


def test_unknown_scenario_and_wrong_controller_exit_2(capsys):
    assert main(["run", "no_such_scenario", "--in-process"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'no_such_scenario'" in err and "position_sine_4hz" in err
    assert main(["run", "force_sine_6hz", "--controller", "pd", "--in-process"]) == 2
    assert "force-tracking test" in capsys.readouterr().err


def test_missing_fmus_exit_2_with_hint(tmp_path, capsys):
    assert main(["run", "position_sine_4hz", "--duration", "0.1", "--fmu-dir", str(tmp_path),
                 "--out", str(tmp_path / "o")]) == 2
    assert "Trajectory.fmu" in capsys.readouterr().err


def test_perf_reports_all_figures(fmu_dir, tmp_path):
    code, out, err = bench("perf", "--duration", "0.5", "--repeats", "1", "--fmu-dir", fmu_dir,
                           "--json", tmp_path / "perf.json")
    assert code == 0, err
    for fragment in ("x real time", "HydraulicPlant", "NonlinearController", "Trajectory",
                     "us per step", "Python step loop", "closed_loop.simulate",
                     "FMI overhead vs. the Python step loop", "FMI vs. the compiled"):
        assert fragment in out, fragment
    res = json.loads((tmp_path / "perf.json").read_text())
    assert res["fmi"] > 0 and res["rt_factor"] == pytest.approx(res["sim_time"] / res["fmi"])
    assert res["fmi_max_rel_diff"] <= 1e-9


def test_fmu_error_is_one_line_and_exit_2(fmu_dir, tmp_path, monkeypatch, capsys):
    """A value the FMU rejects reaches the user as the FMU's own message."""
    from bench.experiment import slots
    original = slots.controller_parameters

    def bad_gain(exp):
        values = original(exp)
        values["kF"] = float("inf")
        return values

    monkeypatch.setattr(slots, "controller_parameters", bad_gain)
    assert main(["run", "position_sine_4hz", "--duration", "0.1", "--fmu-dir", str(fmu_dir),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "NonlinearController" in err[0] and "kF = inf" in err[0], err
    assert not (tmp_path / "o").exists()


# --- issue 15: CLI conventions ---------------------------------------------------------

def test_version():
    from bench import __version__
    code, out, err = bench("--version")
    assert code == 0 and out.strip() == f"hydroservo-bench {__version__}"


def test_every_command_has_quiet_and_verbose():
    from bench.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert len(sub.choices) >= 14
    for name, p in sub.choices.items():
        opts = p._option_string_actions
        assert {"-q", "--quiet", "-v", "--verbose"} <= set(opts), name
        assert opts["-q"].dest == "quiet" and opts["-v"].dest == "verbose", name
    code, out, err = bench("list", "-q")
    assert code == 0 and out.count("\n") == len(load_scenarios()) and err == ""


def test_help_points_at_the_format_doc_in_the_repository():
    code, out, err = bench("--help")
    assert code == 0 and "docs/FORMAT.md" in out
    text = (ROOT / "docs" / "FORMAT.md").read_text(encoding="utf-8")
    for col in REQUIRED:
        assert f"`{col}`" in text
    assert "units" in text and "fmpy" in text and ".csv.gz" in text


def test_entry_point_is_installed():
    from importlib.metadata import entry_points
    eps = {e.name: e.value for e in entry_points(group="console_scripts")}
    assert eps.get("hydroservo-bench") == "bench.cli:main"


def test_list_verbose_shows_figure_controller_friction_and_gains():
    code, out, err = bench("list", "-v")
    assert code == 0, err
    lines = out.splitlines()
    scenarios = load_scenarios()
    assert len(lines) == 2 * len(scenarios)
    by_name = {lines[2 * i].split()[0]: lines[2 * i + 1] for i in range(len(scenarios))}
    d = by_name["force_sine_6hz"]
    assert "figure Fig. 8" in d and "controller force" in d and "friction estimate coulomb" in d
    assert "kF = 150" in d
    d = by_name["position_sine_2hz"]
    assert "figure Fig" in d and "controller nonlinear" in d
    for g in ("kF = ", "kp = ", "kv = "):
        assert g in d
    for name, sc in scenarios.items():       # every scenario that names a figure shows it
        assert ("figure Fig" in by_name[name]) == ("Fig" in sc.description), name
    d = by_name["check"]
    assert "controller p" in d and "kP = " in d and "figure -" in d


def test_results_on_stdout_progress_on_stderr(tmp_path):
    """A sweep with the progress line forced on: stdout holds only the results."""
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nscenarios = ["position_sine_4hz"]\nduration = 0.1\nchunk = 1\n'
                    'levels = [-0.1, 0.1]\n[[parameter]]\ntarget = "model.mass"\n')
    env = dict(os.environ, BENCH_PROGRESS_DELAY="0")
    r = subprocess.run([sys.executable, "-m", "bench", "sweep", str(spec), "--in-process",
                        "--out", str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0].startswith("complete: 3/3 cases")
    assert "sweep" in r.stderr and "case" in r.stderr and "<" in r.stderr   # elapsed<ETA
    assert "sweep:" not in r.stdout
    r = subprocess.run([sys.executable, "-m", "bench", "sweep", str(spec), "--in-process", "-q",
                        "--out", str(tmp_path / "q")], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, env=env)
    assert r.returncode == 0 and r.stderr == "", r.stderr


def test_out_is_a_directory_with_a_documented_default():
    from bench.cli import build_parser
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ("record", "identify", "sweep", "plot", "run", "diagnose", "hil"):
        text = " ".join(sub.choices[name].format_help().split())
        assert ("--out DIR" in text or "--out OUT" in text) and re.search(r"default:? out/", text), name


def test_errors_show_plain_numbers_not_numpy_reprs(tmp_path):
    """A trace starting at t = 0.5 s: the message says 0.5, never np.float64(0.5)."""
    rows = [f"{0.5 + k * 0.002:.6f},0.01,0.61,3100000.0,4100000.0" for k in range(20)]
    p = tmp_path / "late.csv"
    p.write_text("time,u,x,p1,p2\n" + "\n".join(rows) + "\n")
    code, out, err = bench("identify", p, "--out", tmp_path / "o")
    assert code == 2 and "np." not in err and "at 0.5 s" in err, err
    from hydroservo.errors import BenchError

    from bench.cli import format_error
    msg = format_error(BenchError(f"x = {np.float64(1.0)!r}, n = {np.int64(3)!r}, "
                                  f"v = {[np.float32(2.5)]}"))
    assert msg == "error: x = 1.0, n = 3, v = [2.5]"


def test_plot_writes_png_and_svg(tmp_path):
    code, out, err = bench("record", "check", "--out", tmp_path)
    assert code == 0, err
    trace = tmp_path / "check.csv"
    code, out, err = bench("plot", trace, "--vars", "x,x_ref,p1", "--out", tmp_path / "f.svg")
    assert code == 0, err
    svg = (tmp_path / "f.svg").read_text()
    assert out.strip() == str(tmp_path / "f.svg") and svg.lstrip().startswith("<?xml") and "<svg" in svg
    code, out, err = bench("plot", trace, "--out", tmp_path / "figs")
    assert code == 0, err
    assert (tmp_path / "figs" / "check.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, out, err = bench("plot", trace, "--vars", "x,nope", "--out", tmp_path / "g.png")
    assert code == 2 and "no column 'nope'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "g.png").exists()
    # a gzip trace plots too
    import gzip
    (tmp_path / "z.csv.gz").write_bytes(gzip.compress(trace.read_bytes()))
    code, out, err = bench("plot", tmp_path / "z.csv.gz", "--out", tmp_path / "figs")
    assert code == 0 and (tmp_path / "figs" / "z.png").is_file(), err


def test_broken_pipe_is_quiet():
    r = subprocess.run(f"{sys.executable} -m bench list -v | head -1", shell=True, cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert "Traceback" not in r.stderr and r.stdout.count("\n") == 1


@pytest.mark.parametrize("kind", ["latin-1", "binary", "huge stroke"])
def test_bad_rig_files_are_one_line_errors(tmp_path, kind):
    """Issue 17: a rig TOML in latin-1 or binary, or stroke = 1e308: one line, exit 2."""
    text = nominal_rig().to_toml()
    rig = tmp_path / "rig.toml"
    if kind == "latin-1":
        rig.write_bytes(("# r\xe9glage du banc\n" + text).encode("latin-1"))
        fragment = "not UTF-8 text"
    elif kind == "binary":
        rig.write_bytes(bytes(range(256)) * 8)
        fragment = "not UTF-8 text"
    else:
        rig.write_text(text.replace("stroke = 1.22", "stroke = 1e308"))
        fragment = "stroke = 1e+308"
    code, out, err = bench("record", "check", "--rig", rig, "--out", tmp_path / "o")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), err
    assert fragment in lines[0] and (kind == "huge stroke" or str(rig) in lines[0]), err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_warnings_are_one_line_each_and_quiet_with_q(tmp_path):
    import contextlib
    import io
    import warnings

    from bench.cli import _show_warning
    from bench.progress import set_verbosity
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        _show_warning(UserWarning(f"table at {np.float64(2.5)!r}\n flattened"), UserWarning, "f.py", 3)
        set_verbosity(-1)
        _show_warning(UserWarning("hidden"), UserWarning, "f.py", 3)
        set_verbosity(0)
    assert buf.getvalue() == "warning: table at 2.5 flattened\n"
    assert warnings.showwarning is not _show_warning      # only while a command runs


def test_paper_effects_help_names_an_option_that_exists():
    """`paper --effects` refers to `record --effects`, which exists (issue 15)."""
    paper = subprocess.run([sys.executable, "-m", "bench", "paper", "--help"], cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
    assert paper.returncode == 0
    text = " ".join(paper.stdout.split())
    assert "as for 'record --effects'" in text
    record = subprocess.run([sys.executable, "-m", "bench", "record", "--help"], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert "--effects" in record.stdout

