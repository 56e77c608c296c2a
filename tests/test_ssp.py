"""SSP export (bench/interop/ssp.py, python -m bench ssp) and the SSP run in libcosim,
Ecos and fmpy (OMSimulator: tests/test_omsimulator.py).

The SSP of a scenario must hold exactly the parameter values bench.experiment.slots
sets, in the subset OMSimulator, fmpy, libcosim and Ecos accept, with each
tool's step annotation; by default it is written for their Jacobi master
(delay_comp = 1).  libcosim (libcosimpy) and Ecos (ecospy) run it in their
Jacobi scheme, which the bench reproduces through fmpy
(bench.interop.cosim.run_jacobi): the traces must agree within 1e-9 relative
(they agree bit for bit) and lie inside the csv-compare tube of the reference
solution of the same (Jacobi) loop; each tool steps at the file's 2 ms and
tracks within 1.5x of the bench's own run.
"""
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from bench.experiment.slots import controller_parameters, plant_parameters, trajectory_parameters
from bench.fmi.freshness import ensure_fmus
from bench.fmi.loop import run_fmus
from bench.interop import cosim, ssp, tools

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "force_sine_20hz"          # 0.5 s, force law
SCENARIO_POS = "step_rise_0.15s"      # run with the P law (LinearController)
COLS = ("x", "v", "p1", "p2", "F", "u", "x_ref", "F_ref", "v_est")
REL = 1e-9


def _has(module):
    try:
        __import__(module)
        return True
    except Exception as exc:  # ecospy raises OSError without libtbb12
        _has.why[module] = f"{type(exc).__name__}: {exc}"
        return False


_has.why = {}
HAVE_LIBCOSIM = _has("libcosimpy.CosimExecution")
HAVE_ECOS = _has("ecospy.EcosSimulation")
needs_libcosim = pytest.mark.skipif(
    not HAVE_LIBCOSIM, reason=f"libcosimpy not installed (pip install '.[tools]'): "
                              f"{_has.why.get('libcosimpy.CosimExecution')}")
needs_ecos = pytest.mark.skipif(
    not HAVE_ECOS, reason=f"ecospy not usable (pip install ecospy; Debian libtbb12, "
                          f".ci/install-tools.sh): {_has.why.get('ecospy.EcosSimulation')}")


@pytest.fixture(scope="module")
def fmu_dir():
    return ensure_fmus(log=lambda *_: None)


@pytest.fixture(scope="module")
def system(tmp_path_factory, fmu_dir):
    path, exp = ssp.write_ssp(SCENARIO, tmp_path_factory.mktemp("ssp") / "fs.ssp")
    return path, exp


def _ns(tag):
    p, t = tag.split(":")
    return f"{{{ssp.NS[p]}}}{t}"


def _ssd(path):
    with zipfile.ZipFile(path) as z:
        return ET.fromstring(z.read("SystemStructure.ssd")), z.namelist()


def test_archive_layout_and_subset(system):
    path, exp = system
    root, names = _ssd(path)
    assert root.tag == _ns("ssd:SystemStructureDescription") and root.get("version") == "1.0"
    systems = root.findall(_ns("ssd:System"))
    assert len(systems) == 1
    sysel = systems[0]
    # flat: only Components, no nested systems, no system connectors
    elements = list(sysel.find(_ns("ssd:Elements")))
    assert [e.tag for e in elements] == [_ns("ssd:Component")] * 3
    assert sysel.find(_ns("ssd:Connectors")) is None
    comps = {e.get("name"): e for e in elements}
    assert set(comps) == {"Trajectory", "NonlinearController", "HydraulicPlant"}
    for name, e in comps.items():
        assert e.get("source") == f"resources/{name}.fmu"
        assert e.get("source") in names
    conns = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
              c.get("endConnector")) for c in sysel.find(_ns("ssd:Connections"))]
    assert all(a in comps and b in comps for a, _, b, _ in conns)
    # every input of every FMU is connected (fmpy rejects unconnected inputs)
    from fmpy import read_model_description
    with zipfile.ZipFile(path) as z:
        for name in comps:
            tmp = Path(path).with_name(f"{name}.fmu")
            tmp.write_bytes(z.read(f"resources/{name}.fmu"))
            md = read_model_description(str(tmp), validate=False)
            inputs = {v.name for v in md.modelVariables if v.causality == "input"}
            assert inputs == {bc for _, _, b, bc in conns if b == name}, name
    assert ("NonlinearController", "u", "HydraulicPlant", "u") in conns
    de = root.find(_ns("ssd:DefaultExperiment"))
    fsa = de.find(".//" + _ns("osp:FixedStepAlgorithm"))
    assert fsa.get("baseStepSize") == "0.002"
    assert float(de.get("stopTime")) == pytest.approx(0.5)
    # OMSimulator's annotation: last in the System, the literal prefixes it matches
    assert list(sysel)[-1].tag == _ns("ssd:Annotations")
    (ann,) = list(sysel)[-1]
    assert ann.tag == _ns("ssc:Annotation") and ann.get("type") == "org.openmodelica"
    master = ann.find(_ns("oms:Annotations") + "/" + _ns("oms:SimulationInformation") + "/"
                      + _ns("oms:FixedStepMaster"))
    assert master.get("description") == "oms-ma" and master.get("stepSize") == "0.002"
    text = zipfile.ZipFile(path).read("SystemStructure.ssd").decode()
    assert "<oms:FixedStepMaster " in text and "<ssd:System " in text and "<ssc:Annotation " in text
    assert ssp.default_experiment(path) == {
        "name": SCENARIO, "system": SCENARIO, "start": 0.0, "stop": 0.5, "step": 0.002,
        "steps": {"osp": 0.002, "oms": 0.002}}


def test_names_are_identifiers():
    assert ssp.identifier("position_sine_8.5hz") == "position_sine_8_5hz"
    assert ssp.identifier("step_rise_0.15s") == "step_rise_0_15s"
    assert ssp.identifier("my-pi.v2") == "my_pi_v2" and ssp.identifier("2dof") == "s_2dof"
    assert ssp.identifier("NonlinearController") == "NonlinearController"
    assert ssp.identifier("bütow") == "b_tow"


def test_default_experiment_errors(tmp_path):
    bad = tmp_path / "not.ssp"
    bad.write_text("plain text")
    with pytest.raises(Exception, match=r"not.ssp: not an SSP file with a SystemStructure.ssd"):
        ssp.default_experiment(bad)
    ssd = ('<ssd:SystemStructureDescription xmlns:ssd="{}" version="1.0" name="s">'
           '<ssd:System name="s"/><ssd:DefaultExperiment stopTime="1"/>'
           '</ssd:SystemStructureDescription>').format(ssp.NS["ssd"])
    with zipfile.ZipFile(tmp_path / "nostep.ssp", "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
    with pytest.raises(Exception, match=r"nostep.ssp: SystemStructure.ssd gives no single fixed step"):
        ssp.default_experiment(tmp_path / "nostep.ssp")


def test_parameter_values_are_the_masters(system):
    """Exactly the values bench.experiment.slots sets (same mapping functions), bit for bit."""
    path, exp = system
    root, _ = _ssd(path)
    expected = {"Trajectory": trajectory_parameters(exp),
                "NonlinearController": controller_parameters(exp),
                "HydraulicPlant": plant_parameters(exp)}
    for comp in root.iter(_ns("ssd:Component")):
        psets = comp.findall(".//" + _ns("ssv:ParameterSet"))
        assert len(psets) == 1 and psets[0].get("name") == ssp.PARAMETER_SET
        got = {}
        for p in psets[0].iter(_ns("ssv:Parameter")):
            (val,) = list(p)
            if val.tag == _ns("ssv:Integer"):
                got[p.get("name")] = int(val.get("value"))
            else:
                assert val.tag == _ns("ssv:Real")
                got[p.get("name")] = float(val.get("value"))
        want = expected[comp.get("name")]
        assert set(got) == set(want)
        for k, v in want.items():
            assert got[k] == v and type(got[k]) is (int if isinstance(v, int) else float), k


def test_fmpy_reads_the_ssd_with_schema_validation(system):
    from fmpy.ssp.ssd import read_ssd
    ssd = read_ssd(str(system[0]), validate=True)
    assert [c.name for c in ssd.system.elements] == ["Trajectory", "NonlinearController",
                                                     "HydraulicPlant"]
    assert len(ssd.system.connections) == 10


def test_jacobi_differs_from_gauss_seidel(system, fmu_dir):
    """The scheme matters: the extra sample of delay changes the force loop."""
    _, exp = system
    d = ssp.relative_difference(ssp.run_jacobi(exp), run_fmus(exp), ("u", "F"))
    assert d["u"] > 1e-3 and d["F"] > 1e-3


@needs_libcosim
def test_libcosim_runs_the_ssp_like_fmpy_jacobi_and_in_tube(system, fmu_dir):
    path, exp = system
    lc = ssp.libcosim_record(path, exp)
    jac = ssp.run_jacobi(exp)
    assert lc.columns == jac.columns and len(lc) == exp.n
    assert np.all(np.isfinite(lc.data))
    d = ssp.relative_difference(lc, jac, COLS)
    assert max(d.values()) <= REL, d
    # the parameters reached the FMUs: the reference is the 350 N, 20 Hz sine
    assert np.max(np.abs(lc["F_ref"])) == pytest.approx(350.0, rel=1e-2)
    # inside the tube of the reference solution of the same (Jacobi) loop
    ref = ssp.jacobi_reference(exp)
    bad = [r for r in ssp.tube_check(ssp.trace_of(lc), ref) if not r.passed]
    assert not bad, [(r.variable, r.max_excursion, r.half_width) for r in bad]


@needs_libcosim
def test_libcosim_linear_controller(tmp_path, fmu_dir):
    path, exp = ssp.write_ssp(SCENARIO_POS, tmp_path / "p.ssp", controller="p", duration=0.4)
    assert exp.controller_fmu == "LinearController"
    lc = ssp.libcosim_record(path, exp)
    d = ssp.relative_difference(lc, ssp.run_jacobi(exp), ("x", "v", "p1", "p2", "F", "u"))
    assert max(d.values()) <= REL, d


@needs_ecos
def test_ecos_runs_the_ssp_like_fmpy_jacobi(system, fmu_dir):
    path, exp = system
    ec = ssp.ecos_record(path, exp)
    assert np.all(np.isfinite(ec.data))
    d = ssp.relative_difference(ec, ssp.run_jacobi(exp, clock="ecos"), COLS)
    assert max(d.values()) <= REL, d
    # and with libcosim's clock (t_k = k*h in ns, h_k = t_k+1 - t_k) to rounding
    d2 = ssp.relative_difference(ec, ssp.run_jacobi(exp), COLS)
    assert max(d2.values()) <= 1e-9, d2


def test_cli_writes_the_ssp(tmp_path, fmu_dir):
    out = tmp_path / "sub" / "sys.ssp"
    proc = subprocess.run([sys.executable, "-m", "bench", "ssp", SCENARIO, "--out", str(out),
                           "--duration", "0.1"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SSP:" in proc.stdout and "written for a jacobi master; delay_comp = 1" in proc.stdout
    root, names = _ssd(out)
    assert sorted(names) == ["SystemStructure.ssd", "resources/HydraulicPlant.fmu",
                             "resources/NonlinearController.fmu", "resources/Trajectory.fmu"]
    de = root.find(_ns("ssd:DefaultExperiment"))
    assert float(de.get("stopTime")) == pytest.approx(0.1)


@needs_libcosim
def test_cli_run_compares_libcosim_with_fmpy(tmp_path, fmu_dir):
    out = tmp_path / "sys.ssp"
    proc = subprocess.run([sys.executable, "-m", "bench", "ssp", SCENARIO, "--out", str(out),
                           "--duration", "0.1", "--run", "libcosim"], capture_output=True,
                          text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "libcosim vs the bench's FMUs in the same Jacobi scheme (fmpy): max relative " \
           "difference 0\n" in proc.stdout, proc.stdout
    assert "libcosim (libcosimpy 0.0" in proc.stdout and "step 0.002 s (50 steps)" in proc.stdout


def test_cli_run_unknown_tool_and_plug_ins(tmp_path, fmu_dir):
    proc = subprocess.run([sys.executable, "-m", "bench", "ssp", SCENARIO, "--out",
                           str(tmp_path / "x.ssp"), "--run", "simulink"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and "invalid choice: 'simulink'" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "bench", "ssp", SCENARIO, "--out",
                           str(tmp_path / "x.ssp"), "--run", "libcosim", "--controller-fmu",
                           str(Path(fmu_dir) / "NonlinearController.fmu")],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "with plug-in FMUs use --run fmpy" in proc.stderr
    assert not (tmp_path / "x.ssp").exists()


def test_cli_unknown_scenario(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "bench", "ssp", "no_such", "--out",
                           str(tmp_path / "x.ssp")], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and "unknown scenario" in proc.stderr


# --- fmpy.simulate_ssp with the parameters; the Jacobi target ----------------------------------

def _steady(rec_or_arrays, scenario):
    from bench import metrics
    from bench.experiment.scenarios import get_scenario
    return metrics.tracking_summary(rec_or_arrays["time"], rec_or_arrays["x"],
                                    rec_or_arrays["x_ref"], get_scenario(scenario))


def test_fmpy_simulate_ssp_applies_the_parameters_and_tracks(tmp_path, fmu_dir):
    """fmpy.simulate_ssp ignores the SSD's inline parameter sets (the issue's 67 mm);
    with bench.interop.ssp.fmpy_parameter_set they are applied and the loop of the
    default SSP tracks: from the second period on within 1.5x of the bench's own
    run (after fmpy's start transient: its connectors start at 0)."""
    from fmpy.ssp.simulation import simulate_ssp

    path, exp = ssp.write_ssp("position_sine_4hz", tmp_path / "f.ssp", duration=1.0)
    pset = ssp.fmpy_parameter_set(path)
    names = {p.name for p in pset.parameters}
    assert "NonlinearController.kF" in names and "Trajectory.amp" in names
    assert {p.name: p.value for p in pset.parameters}["NonlinearController.delay_comp"] == "1"
    res = cosim.run_fmpy_ssp(path, exp)
    run = run_fmus("position_sine_4hz", duration=1.0)
    bench = _steady(run, "position_sine_4hz")
    got = _steady(res, "position_sine_4hz")
    assert got["steady_state_error"] <= 1.5 * bench["steady_state_error"], (got, bench)
    # the trajectory's parameters reached it: row k holds the references after the step
    np.testing.assert_allclose(res["x_ref"][:-1], run["x_ref"][1:len(res["x_ref"])], rtol=1e-12)
    # fmpy without the set: the FMUs' start values, far off the reference (the defect)
    raw = simulate_ssp(str(path), stop_time=1.0, step_size=exp.Ts)
    assert np.max(np.abs(raw["HydraulicPlant.x"] - raw["Trajectory.x_ref"])) > 0.02


def test_jacobi_target_writes_the_delay_compensation(tmp_path, fmu_dir):
    def delay_comp(path):
        root, _ = _ssd(path)
        for p in root.iter(_ns("ssv:Parameter")):
            if p.get("name") == "delay_comp":
                return int(p[0].get("value"))
        return None

    gs, _ = ssp.write_ssp("position_sine_4hz", tmp_path / "g.ssp", duration=0.1,
                          target="gauss-seidel")
    jac, exp = ssp.write_ssp("position_sine_4hz", tmp_path / "j.ssp", duration=0.1)
    assert ssp.DEFAULT_TARGET == "jacobi"
    assert delay_comp(gs) == 0 and delay_comp(jac) == 1
    assert controller_parameters(exp)["delay_comp"] == 1
    with pytest.raises(Exception, match="target master"):
        ssp.write_ssp("position_sine_4hz", tmp_path / "x.ssp", target="parallel")


@pytest.mark.slow
@needs_libcosim
@needs_ecos
@pytest.mark.parametrize("scenario", ["position_sine_4hz", "position_sine_8.5hz"])
def test_the_default_ssp_tracks_within_1_5x_of_the_bench_in_libcosim_ecos_and_fmpy(
        tmp_path, fmu_dir, scenario):
    """The default SSP (the Jacobi target) in libcosim, Ecos and fmpy: each steps at
    the file's 2 ms, runs the SSP's parameters (libcosim and Ecos equal the bench's
    FMUs in the same scheme with delay_comp = 1 bit for bit), and tracks within 1.5x
    of the bench's own run: max and steady state (fmpy: after the start transient
    of its zero-started connectors).  The file written for the
    bench's own master does not: more than 1.5x (2.5x at 4 Hz) in libcosim."""
    path, exp = ssp.write_ssp(scenario, tmp_path / "j.ssp")
    own = ssp.experiment_of(scenario)
    got = tools.compare_tools(path, exp, ("libcosim", "ecos", "fmpy"), bench_exp=own)
    for tool, r in got["tools"].items():
        s = r["step"]
        assert s["fixed"] and s["step"] == pytest.approx(0.002, rel=1e-12), (tool, s)
        if tool != "fmpy":
            assert s["steps"] == exp.n - 1
            assert r["jacobi_difference"] == 0.0, tool
            assert r["max_ratio"] <= 1.5, (tool, r["tracking"], got["bench"])
            assert r["steady_ratio"] <= 1.5, (tool, r["tracking"], got["bench"])
    # fmpy: its transient lasts about 0.25 s (beyond the second period at 8.5 Hz)
    fm, bench = cosim.run_fmpy_ssp(path, exp), run_fmus(own)

    def after(run, t0=0.25):
        return np.max(np.abs(np.asarray(run["x"]) - run["x_ref"])[np.asarray(run["time"]) >= t0])
    assert after(fm) <= 1.5 * after(bench), (after(fm), after(bench))
    if scenario == "position_sine_4hz":
        assert got["tools"]["fmpy"]["steady_ratio"] <= 1.5, got["tools"]["fmpy"]
    plain, pexp = ssp.write_ssp(scenario, tmp_path / "p.ssp", target="gauss-seidel")
    worse = tools.compare_tools(plain, pexp, ("libcosim",), bench_exp=own)["tools"]["libcosim"]
    assert worse["steady_ratio"] > 1.5, worse


def test_cli_fmpy_run_reports_tracking(tmp_path, fmu_dir):
    proc = subprocess.run([sys.executable, "-m", "bench", "ssp", "position_sine_4hz", "--out",
                           str(tmp_path / "s.ssp"), "--duration", "0.6", "--run", "fmpy"],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "delay_comp = 1" in proc.stdout
    line = next(x for x in proc.stdout.splitlines() if x.startswith("fmpy (fmpy 0.3"))
    assert "step 0.002 s (299 steps)" in line and "steady state" in line, line
