"""The bench's default SSP in OMSimulator (bench/interop/omsimulator.py): its command
line on a bare host and its Python package, both from tools/install-test-tools.sh.

Bare host: ``env -i PATH=/usr/bin:/bin``, so the FMUs' status shims start
Debian's numpy-free /usr/bin/python3 (as in tests/test_fmu_hosts.py); the
Python API runs under that same interpreter (its lxml from python3-lxml),
with only PYTHONPATH pointing at OMSimulator's package.  In both, OMSimulator
must build the system from the SSD's org.openmodelica annotation, step at
the file's 2 ms with its parameters applied (the run equals the bench's FMUs
in the same Jacobi scheme, delay_comp = 1 included, to the 12 digits
OMSimulator prints), and track position_sine_4hz within 1.5x of the bench's
own run.
"""
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from hydroservo.errors import BenchError
from interop import tool

from bench.fmi.freshness import ensure_fmus
from bench.fmi.loop import run_fmus
from bench.interop import cosim, omsimulator, ssp, tools

pytestmark = [pytest.mark.interop, pytest.mark.fmu]

SCENARIO = "position_sine_4hz"
BARE = {"PATH": "/usr/bin:/bin"}
DEBIAN_PYTHON = Path("/usr/bin/python3")
COLS = ("x", "v", "p1", "p2", "F", "u", "x_ref", "v_est")
#: OMSimulator prints 12 significant digits.
PRINTED = 1e-10


@pytest.fixture(scope="module")
def home():
    tool("omsimulator-python")
    return tool("omsimulator").parent.parent


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    ensure_fmus(log=lambda *_: None)
    path, exp = ssp.write_ssp(SCENARIO, tmp_path_factory.mktemp("oms") / "system.ssp")
    return path, exp


@pytest.fixture(scope="module")
def bench_and_jacobi(system):
    """The bench's own tracking (Gauss-Seidel, no compensation) and the SSP's loop in
    the Jacobi scheme through fmpy (the bench's FMUs, the SSP's parameters)."""
    _, exp = system
    own = ssp.experiment_of(SCENARIO)
    return tools.tracking(run_fmus(own), own), cosim.run_jacobi(exp)


def _check(rec, exp, bench, jac):
    s = tools.step_used(rec["time"])
    assert s["fixed"] and s["step"] == pytest.approx(0.002, rel=1e-12) and s["steps"] == exp.n - 1, s
    d = cosim.relative_difference(rec, jac, COLS)
    assert max(d.values()) <= PRINTED, d
    got = tools.tracking(rec, exp)
    assert got["max_error"] <= 1.5 * bench["max_error"], (got, bench)
    assert got["steady_state_error"] <= 1.5 * bench["steady_state_error"], (got, bench)
    return got


def _bare_python():
    if not DEBIAN_PYTHON.exists():
        pytest.fail("the bare-host runs need Debian's /usr/bin/python3 (apt-get install python3 "
                    "libpython3.11 python3-lxml)")
    numpy = subprocess.run([str(DEBIAN_PYTHON), "-c", "import numpy"], env=BARE,
                           capture_output=True)
    assert numpy.returncode != 0, "/usr/bin/python3 has numpy: not the bare host this test means"


def test_command_line_on_a_bare_host_runs_the_default_ssp(system, bench_and_jacobi, home):
    _bare_python()
    path, exp = system
    bench, jac = bench_and_jacobi
    rec = omsimulator.omsimulator_record(path, exp, api="cli", env=BARE, home=home)
    got = _check(rec, exp, bench, jac)
    assert rec.meta["tool_version"].startswith("OMSimulator v3.0.0")
    # the loop is the compensated one: without delay_comp the Jacobi loop tracks 2.5x worse
    assert got["steady_state_error"] < 1.45 * bench["steady_state_error"]


def test_python_api_under_debian_python_runs_the_default_ssp(system, bench_and_jacobi, home):
    _bare_python()
    path, exp = system
    bench, jac = bench_and_jacobi
    rec = omsimulator.omsimulator_record(path, exp, api="python", env=BARE,
                                         python=DEBIAN_PYTHON, home=home)
    _check(rec, exp, bench, jac)
    assert rec.meta["tool_step"] == 0.002     # oms_getFixedStepSize of the imported system


@pytest.mark.filterwarnings("ignore:friction table segment")   # the observer limit at 4 ms
def test_the_step_comes_from_the_annotation(tmp_path, home):
    """A system of a rig sampled at 250 Hz runs at 4 ms: OMSimulator takes the
    step from oms:FixedStepMaster (not its 1 ms default, not the command line)."""
    from hydroservo.rig import NOMINAL_RIG_FILE
    rig = tmp_path / "rig.toml"
    text = NOMINAL_RIG_FILE.read_text()
    assert "rate = 500.0 " in text
    rig.write_text(text.replace("rate = 500.0 ", "rate = 250.0 "))
    path, exp = ssp.write_ssp(SCENARIO, tmp_path / "s4.ssp", rig=rig, duration=0.2)
    assert ssp.default_experiment(path)["steps"] == {"osp": 0.004, "oms": 0.004}
    rec = omsimulator.omsimulator_record(path, exp, api="cli", home=home)
    s = tools.step_used(rec["time"])
    assert s["fixed"] and s["step"] == pytest.approx(0.004, rel=1e-12) and s["steps"] == exp.n - 1


def test_a_scenario_name_that_is_no_identifier(tmp_path, home):
    """OMSimulator refuses a model name with a dot ("position_sine_8.5hz" is not a
    valid ident): the SSD's names are identifiers, the scenario's name is in the
    System's description, and the run matches the Jacobi loop."""
    path, exp = ssp.write_ssp("position_sine_8.5hz", tmp_path / "s85.ssp", duration=0.3)
    de = ssp.default_experiment(path)
    assert de["name"] == de["system"] == "position_sine_8_5hz"
    rec = omsimulator.omsimulator_record(path, exp, api="cli", home=home)
    d = cosim.relative_difference(rec, cosim.run_jacobi(exp), COLS)
    assert max(d.values()) <= PRINTED, d


def test_events_emitted_twice_are_read_once(system, tmp_path, home):
    """With event emission on (OMSimulator's default) every time is written twice:
    before and after the outputs are passed to the connected inputs.  read_result
    keeps one row per time; the FMUs' outputs in it are those of --emitEvents=false
    (which writes the row before the transfer: there the inputs lag a step)."""
    from collections import Counter
    path, exp = system
    exe = tool("omsimulator")
    for name, extra in (("twice.csv", []), ("once.csv", ["--emitEvents=false"])):
        proc = subprocess.run([str(exe), str(path), "--stopTime=0.1", f"--resultFile={name}",
                               *extra], cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    raw = Counter(line.split(",")[0] for line in (tmp_path / "twice.csv").read_text().splitlines()[1:])
    assert raw["0"] == 1 and len(raw) == 51     # t = 0 once, every later time twice (the last 3x)
    assert all(c >= 2 for t, c in raw.items() if t != "0"), raw
    twice, once = (omsimulator.read_result(tmp_path / n) for n in ("twice.csv", "once.csv"))
    assert len(twice["time"]) == len(once["time"]) == 51
    root = ET.fromstring(zipfile.ZipFile(path).read("SystemStructure.ssd"))
    kinds = {f"{c.get('name')}.{k.get('name')}": k.get("kind")
             for c in root.iter(f"{{{ssp.NS['ssd']}}}Component")
             for k in c.iter(f"{{{ssp.NS['ssd']}}}Connector")}
    for column in once:
        if column == "time":
            continue
        kind = kinds[".".join(column.rsplit(".", 2)[-2:])]
        if kind == "output":
            np.testing.assert_array_equal(twice[column], once[column], err_msg=column)
    # the controller's input x: the plant's x of the same time after the transfer, the
    # one before it (what the controller stepped on) without
    x_in = f"{exp.scenario.name}.{exp.scenario.name}.{exp.controller_fmu}.x"
    x_out = f"{exp.scenario.name}.{exp.scenario.name}.HydraulicPlant.x"
    np.testing.assert_array_equal(twice[x_in], twice[x_out])
    np.testing.assert_array_equal(once[x_in][1:], once[x_out][:-1])


def test_an_ssd_without_the_openmodelica_annotation_is_a_one_line_error(system, tmp_path, home):
    """What OMSimulator does with an SSD that lacks the annotation (the bench's
    files before it was written): the import fails and the CLI aborts; the
    bench reports its first error line."""
    path, exp = system
    bare = tmp_path / "no_annotation.ssp"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bare, "w") as dst:
        for item in src.namelist():
            data = src.read(item)
            if item == "SystemStructure.ssd":
                text = data.decode()
                start = text.index("<ssd:Annotations>\n      <ssc:Annotation type=\"org.openmodelica\"")
                end = text.index("</ssd:Annotations>", start) + len("</ssd:Annotations>")
                data = (text[:start] + text[end:]).encode()
            dst.writestr(item, data)
    with pytest.raises(BenchError, match=r"^OMSimulator no_annotation.ssp failed \(killed by "
                                         r"SIGABRT\): error: \[NewSystem\] internal error$"):
        omsimulator.omsimulator_record(bare, exp, api="cli", home=home)


def test_missing_omsimulator_names_where_it_looked(tmp_path, monkeypatch):
    monkeypatch.setenv("HYDROSERVO_OMSIMULATOR", str(tmp_path / "nowhere"))
    monkeypatch.setenv("HYDROSERVO_INTEROP", str(tmp_path / "cache"))
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(BenchError) as err:
        omsimulator.install_dir()
    msg = str(err.value)
    assert str(tmp_path / "nowhere") in msg and str(tmp_path / "cache" / "omsimulator") in msg
    assert "tools/install-test-tools.sh" in msg


def test_cli_run_prints_the_comparison_in_both_ways_in(tmp_path, home):
    """``bench ssp --run omsimulator --run omsimulator-python``: the step each took,
    the tracking in each and its ratio to the bench's, and the same-scheme check."""
    import os
    import sys
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, HYDROSERVO_OMSIMULATOR=str(home))
    proc = subprocess.run([sys.executable, "-m", "bench", "ssp", SCENARIO, "--out",
                           str(tmp_path / "s.ssp"), "--duration", "0.6", "--run", "omsimulator",
                           "--run", "omsimulator-python"], cwd=root, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "written for a jacobi master; delay_comp = 1" in out
    assert "bench, its own Gauss-Seidel master (fmpy): x error max" in out
    for api in ("omsimulator", "omsimulator-python"):
        line = next(x for x in out.splitlines() if x.startswith(f"{api} (OMSimulator v3.0.0"))
        assert "step 0.002 s (300 steps)" in line and "x the bench's)" in line, line
        ratio = float(line.split("steady state ")[1].split("(")[1].split("x)")[0])
        assert 1.0 < ratio <= 1.5, line
        diff = next(x for x in out.splitlines() if x.startswith(f"  {api} vs the bench's FMUs"))
        assert float(diff.rsplit(" ", 1)[1]) <= PRINTED, diff
    assert "the library reports 0.002 s" in out
