"""The FMI 2.0 FMUs in other importers: libcosim (libcosimpy), Ecos (ecospy and
its C++ command-line host) and fmu-manipulation-toolbox's ``fmutool -check``.

Each test is skipped, with the reason, only where its importer cannot be
installed or loaded here (pip install '.[tools]'; Ecos needs Debian
libtbb12: .ci/install-tools.sh).

pythonfmu FMUs run Python in the host process: in libcosimpy and ecospy (Python
hosts) the FMUs use the host's interpreter and packages.  The Ecos command-line
simulator is a C++ host: there the FMUs load only with libpython preloaded
(LD_PRELOAD), as docs/TOOLS.md says; that case is tested too.
"""
import csv
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

from bench.fmi.freshness import ensure_fmus
from bench.fmi.unit import FmuUnit, fmu_path
from bench.interop import cosim, ssp

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("HydraulicPlant", "HydraulicRig", "NonlinearController", "LinearController", "Trajectory")
SCENARIO = "force_sine_20hz"


def _why_not(module):
    try:
        __import__(module)
        return None
    except Exception as exc:  # ecospy raises OSError when libtbb.so.12 is missing
        return f"{type(exc).__name__}: {exc}"


NO_LIBCOSIM = _why_not("libcosimpy.CosimExecution")
NO_ECOS = _why_not("ecospy.EcosSimulation")
needs_libcosim = pytest.mark.skipif(NO_LIBCOSIM is not None,
                                    reason=f"libcosimpy cannot be loaded: {NO_LIBCOSIM}")
needs_ecos = pytest.mark.skipif(NO_ECOS is not None,
                                reason=f"ecospy cannot be loaded (needs Debian libtbb12, "
                                       f".ci/install-tools.sh): {NO_ECOS}")

RIG_ON = {"breakaway_pos": 450.0, "breakaway_neg": 420.0, "v_stribeck": 0.01, "spool_fn": 120.0,
          "line_f": 150.0, "noise_x": 2e-6, "noise_p": 2e3, "adc_bits": 14, "delay": 2,
          "seed": 3}
RIG_U = 0.03


@pytest.fixture(scope="module")
def fmu_dir():
    return ensure_fmus(names=MODELS, log=lambda *_: None)


@pytest.fixture(scope="module")
def exp():
    return ssp.experiment_of(SCENARIO)


def _fmpy_alone(fmu_dir, model, params, inputs, n, clock):
    """One FMU alone through fmpy: outputs after initialisation and after each
    step (times and step sizes as the importer passes them)."""
    u = FmuUnit(model, fmu_path(model, fmu_dir), instance_name=f"{model}_alone_{clock}")
    try:
        u.setup(None)
        u.set_parameters(params)
        u.initialize()
        outs = [v.name for v in u.md.modelVariables if v.causality == "output"]
        vr = [u.var(o).valueReference for o in outs]
        times, steps = cosim.CLOCKS[clock](n, 0.002)
        rows = [u.fmu.getReal(vr)]
        for t, h in zip(times, steps):
            if inputs:
                u.fmu.setReal([u.var(k).valueReference for k in inputs], list(inputs.values()))
            u.fmu.doStep(t, h)
            rows.append(u.fmu.getReal(vr))
        return outs, np.array(rows)
    finally:
        u.close()


# ----------------------------------------------------------------------------- libcosim
@needs_libcosim
def test_libcosim_closed_loop_from_the_fmus(fmu_dir, exp):
    """The three FMUs added one by one with libcosimpy's API (no SSP), parameters
    as initial values, connections by value reference: the same trace as the
    bench's fmpy run in libcosim's Jacobi scheme, bit for bit."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(ssp.STEP_NS)
    idx, vrs = {}, {}
    for comp, model, params in ssp.components(exp):
        path = str(fmu_path(model, fmu_dir))
        idx[comp] = ex.add_local_slave(CosimLocalSlave(path, comp))
        vrs[comp] = {v.name.decode(): (v.reference, v.type) for v in ex.slave_variables(idx[comp])}
        for name, val in params.items():
            ref, typ = vrs[comp][name]
            if typ == CosimVariableType.REAL.value:
                assert ex.real_initial_value(idx[comp], ref, float(val))
            else:
                assert ex.integer_initial_value(idx[comp], ref, int(val))
    for a, ac, b, bc in ssp.connections(exp):
        ex.connect_real_variables(idx[a], vrs[a][ac][0], idx[b], vrs[b][bc][0])
    obs = CosimObserver.create_time_series(buffer_size=exp.n + 10)
    ex.add_observer(obs)
    watch = {"HydraulicPlant": ("x", "v", "p1", "p2", "F"), exp.controller_fmu: ("u", "v_est"),
             "Trajectory": ("F_ref",)}
    for comp, names in watch.items():
        for nm in names:
            obs.start_time_series(idx[comp], vrs[comp][nm][0], CosimVariableType.REAL)
    assert ex.step(exp.n)
    jac = ssp.run_jacobi(exp, fmu_dir=fmu_dir)
    for comp, names in watch.items():
        for nm in names:
            vals, _, _ = cosim._real_samples(obs, idx[comp], vrs[comp][nm][0], exp.n + 1)
            got = vals[1:] if comp == exp.controller_fmu else vals[:exp.n]
            np.testing.assert_array_equal(got, jac[nm], err_msg=f"{comp}.{nm}")


@needs_libcosim
def test_libcosim_runs_the_rig_with_effects_like_fmpy(fmu_dir):
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    n = 120
    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(ssp.STEP_NS)
    i = ex.add_local_slave(CosimLocalSlave(str(fmu_path("HydraulicRig", fmu_dir)), "rig"))
    vrs = {v.name.decode(): (v.reference, v.type) for v in ex.slave_variables(i)}
    for name, val in {**RIG_ON, "u": RIG_U}.items():
        ref, typ = vrs[name]
        if typ == CosimVariableType.REAL.value:
            assert ex.real_initial_value(i, ref, float(val))
        else:
            assert ex.integer_initial_value(i, ref, int(val))
    obs = CosimObserver.create_time_series(buffer_size=n + 10)
    ex.add_observer(obs)
    outs, ref_rows = _fmpy_alone(fmu_dir, "HydraulicRig", RIG_ON, {"u": RIG_U}, n, "libcosim")
    for nm in outs:
        obs.start_time_series(i, vrs[nm][0], CosimVariableType.REAL)
    assert ex.step(n)
    for j, nm in enumerate(outs):
        vals, _, _ = cosim._real_samples(obs, i, vrs[nm][0], n + 1)
        np.testing.assert_array_equal(vals, ref_rows[:, j], err_msg=nm)
    assert np.ptp(ref_rows[:, outs.index("v")]) > 0


# ----------------------------------------------------------------------------- Ecos
@needs_ecos
def test_ecos_closed_loop_from_the_fmus(fmu_dir, exp):
    """The three FMUs added with ecospy's simulation structure (no SSP): the
    bench's fmpy Jacobi run with Ecos's clock, bit for bit."""
    from ecospy.EcosSimulation import EcosSimulation
    from ecospy.EcosSimulationStructure import EcosSimulationStructure

    ss = EcosSimulationStructure()
    params = {}
    for comp, model, p in ssp.components(exp):
        ss.add_model(comp, str(fmu_path(model, fmu_dir)))
        params.update({f"{comp}::{k}": (v if isinstance(v, int) else float(v)) for k, v in p.items()})
    ss.add_parameter_set("bench", params)
    for a, ac, b, bc in ssp.connections(exp):
        ss.make_real_connection(f"{a}::{ac}", f"{b}::{bc}")
    sim = EcosSimulation(structure=ss, step_size=exp.Ts)
    jac = ssp.run_jacobi(exp, fmu_dir=fmu_dir, clock="ecos")
    try:
        assert sim.init(0.0, "bench")
        x, u = [], []
        for k in range(exp.n):
            x.append(sim.get_real("HydraulicPlant::x"))
            sim.step(1)
            u.append(sim.get_real(f"{exp.controller_fmu}::u"))
        sim.terminate()
    finally:
        sim.free()
    np.testing.assert_array_equal(x, jac["x"])
    np.testing.assert_array_equal(u, jac["u"])


@needs_ecos
def test_ecos_runs_the_rig_with_effects_like_fmpy(fmu_dir):
    from ecospy.EcosSimulation import EcosSimulation
    from ecospy.EcosSimulationStructure import EcosSimulationStructure

    n = 120
    ss = EcosSimulationStructure()
    ss.add_model("rig", str(fmu_path("HydraulicRig", fmu_dir)))
    ss.add_parameter_set("p", {f"rig::{k}": v for k, v in {**RIG_ON, "u": RIG_U}.items()})
    sim = EcosSimulation(structure=ss, step_size=0.002)
    outs, ref_rows = _fmpy_alone(fmu_dir, "HydraulicRig", RIG_ON, {"u": RIG_U}, n, "ecos")
    try:
        assert sim.init(0.0, "p")
        rows = []
        for k in range(n + 1):
            rows.append([sim.get_real(f"rig::{nm}") for nm in outs])
            if k < n:
                sim.step(1)
        sim.terminate()
    finally:
        sim.free()
    np.testing.assert_array_equal(np.array(rows), ref_rows)


def _ecos_cli(tmp_path):
    if NO_ECOS is not None:
        pytest.skip(f"ecospy cannot be loaded: {NO_ECOS}")
    import ecospy
    src = Path(ecospy.__file__).parent / "binaries" / "ecos"
    if not src.is_file():
        pytest.skip(f"no Ecos command-line binary in {src.parent}")
    exe = tmp_path / "ecos"
    shutil.copy(src, exe)  # the wheel installs it without the execute bit
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    return exe


def _libpython():
    name = sysconfig.get_config_var("LDLIBRARY") or ""
    path = Path(sysconfig.get_config_var("LIBDIR") or "") / name
    if not name.endswith(".so") and ".so." not in name or not path.is_file():
        pytest.skip(f"this Python has no shared libpython ({path}): a C host cannot run "
                    f"pythonfmu FMUs with it")
    return path


def test_ecos_cli_c_host_runs_the_ssp_with_and_without_libpython_preloaded(tmp_path, fmu_dir):
    """The Ecos simulator binary (C++) runs the SSP: with LD_PRELOAD of libpython
    it produces the fmpy Jacobi trace (to the CSV's printed precision); without
    LD_PRELOAD and PYTHONPATH the FMUs' status shims load libpython themselves
    (issue 12; the old FMUs failed with 'undefined symbol: _Py_NoneStruct') and
    give the same trace."""
    exe = _ecos_cli(tmp_path)
    lib = _libpython()
    path, exp = ssp.write_ssp(SCENARIO, tmp_path / "fs.ssp", duration=0.1)
    env = dict(os.environ, LD_PRELOAD=str(lib))
    # the embedded interpreter must find numpy, numba and this project's packages
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    cmd = [str(exe), "simulate", "--path", path.name, "--stepSize", "0.002", "--stopTime", "0.1",
           "--parameterSet", ssp.PARAMETER_SET, "--noParallel", "-l", "warn"]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rows = list(csv.reader(open(tmp_path / "fs.csv")))
    hdr = [h.strip() for h in rows[0]]
    data = np.array([[float(v) for v in r] for r in rows[1:]])
    jac = ssp.run_jacobi(exp, fmu_dir=fmu_dir, clock="ecos")
    m = len(data)
    assert m >= exp.n - 1
    for nm in ("x", "p1", "p2", "F"):
        got = data[:, hdr.index(f"HydraulicPlant::{nm}[REAL]")]
        want = jac[nm][:m]
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-5 * np.max(np.abs(want)), err_msg=nm)
    got_u = data[1:, hdr.index(f"{exp.controller_fmu}::u[REAL]")]
    np.testing.assert_allclose(got_u, jac["u"][:m - 1], rtol=2e-5, atol=1e-6, err_msg="u")
    # without libpython preloaded, and without PYTHONPATH: the same numbers
    first = (tmp_path / "fs.csv").read_text()
    env.pop("LD_PRELOAD")
    env.pop("PYTHONPATH")
    (tmp_path / "fs.csv").unlink()
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "undefined symbol" not in proc.stdout + proc.stderr
    assert (tmp_path / "fs.csv").read_text() == first


# ----------------------------------------------------------------------------- fmutool
@pytest.mark.parametrize("model", MODELS)
def test_fmutool_check(model, fmu_dir):
    exe = shutil.which("fmutool")
    if exe is None:
        pytest.skip("fmutool not installed (pip install fmu-manipulation-toolbox)")
    proc = subprocess.run([exe, "-input", str(fmu_path(model, fmu_dir)), "-check"],
                          capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "compliant with FMI-2.0" in out, out
    assert "No semantic error" in out, out
    assert "ERROR" not in out.upper().replace("NO SEMANTIC ERROR", ""), out
