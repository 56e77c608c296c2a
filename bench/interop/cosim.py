"""Co-simulation of the SSP outside the bench's own master: libcosim, Ecos, Jacobi.

libcosim's ``fixed_step_algorithm`` and Ecos's fixed-step algorithm are
Jacobi masters (see :mod:`bench.interop.ssp`): the plant steps [t_k, t_k+1)
with the command of the step before.  :func:`run_jacobi` runs that scheme
through fmpy with the bench's FMUs (:func:`bench.schemes.drivers.jacobi`
with the FMU steppers, libcosim's or Ecos's clock) so that the tools'
records can be compared with it to rounding; :func:`jacobi_reference` is
its reference solution (the Radau plant in the same Jacobi driver).
:func:`libcosim_record` and :func:`ecos_record` run an SSP file in
libcosim (libcosimpy) and Ecos (ecospy) and return the bench's Record.
"""
import math
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
from hydroservo.errors import BenchError

from bench.experiment.experiment import CONTROLLER_IO, PLANT_OUTPUTS, Record, compare, initial_mode
from bench.fmi.loop import TRAJ_OUTPUTS, FmuLoop
from bench.interop.ssp import PARAMETER_SET, STEP_NS, _component_names, _q, experiment_of
from bench.schemes import drivers

__all__ = ["JACOBI_SCHEME", "CLOCKS", "step_times", "run_jacobi", "run_libcosim",
           "record_of_samples", "libcosim_record", "ecos_record", "relative_difference", "trace_of",
           "jacobi_reference", "tube_check", "run_fmpy_ssp"]

#: Description of libcosim's (and :func:`run_jacobi`'s) master scheme.
JACOBI_SCHEME = drivers.SCHEMES["jacobi"]
#: The importers' clocks: ``name -> clock(n, Ts) -> (times, steps)``.
CLOCKS = {"libcosim": drivers.libcosim_clock, "ecos": drivers.ecos_clock}


def step_times(n: int, step_ns: int = STEP_NS) -> list:
    """t_k as libcosim passes them to fmi2DoStep: (k*step_ns)/1e9.

    Parameters
    ----------
    n : int
        Number of samples.
    step_ns : int
        Step, ns.
    """
    return [k * step_ns / 1e9 for k in range(n)]


def run_jacobi(scenario, rig=None, controller=None, friction=None, duration=None, fmu_dir=None,
               clock: str = "libcosim", overrides=None) -> Record:
    """The experiment through the FMUs with fmpy in libcosim's Jacobi scheme.

    Same FMUs, same calls per FMU and same step times as the tool, so the
    two agree to rounding; the Gauss-Seidel bench run differs by the delay.

    Parameters
    ----------
    scenario : str, Scenario or Experiment
        What to run.
    rig, controller, friction, duration, overrides
        As :func:`bench.experiment.experiment.experiment`.
    fmu_dir : path, optional
        Directory of the FMUs.
    clock : str
        ``libcosim`` (t_k = (k*Ts_ns)/1e9, h_k = t_k+1 - t_k) or ``ecos``
        (t_k+1 = t_k + Ts accumulated in double, h = Ts).

    Returns
    -------
    Record
        The columns of :func:`bench.fmi.loop.run_fmus`.
    """
    if clock not in CLOCKS:
        raise ValueError(f"clock {clock!r}: expected 'libcosim' or 'ecos'")
    exp = experiment_of(scenario, rig, controller, friction, duration, overrides)
    loop = FmuLoop(exp, fmu_dir)
    try:
        rec = loop.run(scheme="jacobi", clock=CLOCKS[clock])
    except Exception as exc:
        if isinstance(exc, BenchError):
            raise
        raise BenchError(f"Jacobi run through fmpy failed: {exc}") from None
    finally:
        loop.close()
    meta = dict(exp.describe(), runner=f"FMUs through fmpy, Jacobi ({clock} clock)",
                master=JACOBI_SCHEME)
    return Record(rec.columns, rec.data, meta)


def _extract_ssp(path, into):
    with zipfile.ZipFile(path) as z:
        z.extractall(into)
    return Path(into)


def run_libcosim(ssp, n=None) -> tuple:
    """Run an SSP file in libcosim (libcosimpy) and record every output of
    every component at every step.  Returns ({component: {variable: array}},
    times); row k is the state after initialisation (k = 0) or after k steps,
    except that the outputs of a doStep at t_k are filed in row k (see
    :func:`libcosim_record`).  ``n``: number of samples (default from the
    DefaultExperiment's stop time).

    Parameters
    ----------
    ssp : path
        The SSP file.
    n : int, optional
        Number of samples (default from the DefaultExperiment's stop time).
    """
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)
    ssp = Path(ssp).resolve()
    with tempfile.TemporaryDirectory(prefix="ssp_libcosim_") as tmp:
        d = _extract_ssp(ssp, tmp)
        ssd = ET.parse(d / "SystemStructure.ssd").getroot()
        de = ssd.find(_q("ssd", "DefaultExperiment"))
        step = float(de.find(".//" + _q("osp", "FixedStepAlgorithm")).get("baseStepSize"))
        if n is None:
            n = int(round(float(de.get("stopTime")) / step)) + 1
        ex = CosimExecution.from_ssp_file(str(ssp))
        obs = CosimObserver.create_time_series(buffer_size=n + 10)
        ex.add_observer(obs)
        slaves = {}
        for info in ex.slave_infos():
            name = info.name.decode() if isinstance(info.name, bytes) else info.name
            idx = info.index
            outs = {}
            for v in ex.slave_variables(idx):
                vname = v.name.decode() if isinstance(v.name, bytes) else v.name
                if v.causality == CosimVariableCausality.OUTPUT.value and v.type == CosimVariableType.REAL.value:
                    outs[vname] = v.reference
                    obs.start_time_series(idx, v.reference, CosimVariableType.REAL)
            slaves[name] = (idx, outs)
        ok = ex.step(n)  # n steps: the controller's outputs of row n-1 too
        if ok is False:
            raise BenchError(f"{ssp}: libcosim failed to step ({ex.status()})")
        result, steps, times = {}, None, None
        for name, (idx, outs) in slaves.items():
            result[name] = {}
            for vname, vr in outs.items():
                vals, st, tt = _real_samples(obs, idx, vr, n + 1)
                result[name][vname] = vals
                if steps is None:
                    steps, times = st, tt
        del ex
    return result, steps, times


def _real_samples(obs, slave, vr, count):
    """(values, step numbers, times in s) of a time series observer, from step 0.

    (libcosimpy 0.0.6's time_series_real_samples trims its result by counting
    zero step numbers, which drops one sample when step 0 is among them; this
    calls libcosimc directly and keeps the count it returns.)"""
    from ctypes import POINTER, c_double, c_int, c_int64, c_size_t, c_uint32

    from libcosimpy._internal import libcosimc, wrap_function
    from libcosimpy.CosimObserver import CosimObserver
    f = wrap_function(lib=libcosimc(), funcname="cosim_observer_slave_get_real_samples",
                      argtypes=[POINTER(CosimObserver), c_int, c_uint32, c_int64, c_size_t,
                                c_double * count, c_int64 * count, c_int64 * count],
                      restype=c_int64)
    vals, steps, tps = (c_double * count)(), (c_int64 * count)(), (c_int64 * count)()
    got = f(obs._CosimObserver__ptr, slave, vr, 0, count, vals, steps, tps)
    if got < 0:
        raise BenchError(f"libcosim: no samples of variable {vr} of slave {slave}")
    return (np.array(vals[:got]), np.array(steps[:got]), np.array(tps[:got]) / 1e9)


def record_of_samples(exp, samples, times, meta) -> Record:
    """A :class:`bench.experiment.experiment.Record` (the layout of :func:`run_jacobi`)
    from the outputs a Jacobi tool recorded.

    ``samples[model][variable]`` is the array of that output after
    initialisation (row 0) and after each step (row k: at t_k).  Row k of the
    record takes the plant's and the trajectory's outputs at t_k and the
    controller's outputs after its step at t_k (sample k+1): u_k, computed
    from the samples at t_k.

    Parameters
    ----------
    exp : Experiment
        The experiment (columns, number of samples n).
    samples : dict
        ``{"Trajectory" | "HydraulicPlant" | <controller model>: {variable: array}}``,
        at least n + 1 samples each.
    times : array
        t_0 .. t_n-1 as the tool gave them (the time column).
    meta : dict
        Meta data (runner, master), added to the experiment's.
    """
    n = exp.n
    cols = exp.columns()
    data = np.full((n, len(cols)), math.nan)
    for j, c in enumerate(cols):
        if c == "time":
            data[:, j] = times[:n]
            continue
        model = ("Trajectory" if c in TRAJ_OUTPUTS else "HydraulicPlant" if c in PLANT_OUTPUTS
                 else exp.controller_fmu)
        if c not in samples.get(model, {}):
            raise BenchError(f"{meta.get('runner', 'the tool')} recorded no output {model}.{c}")
        values = np.asarray(samples[model][c], dtype=float)
        data[:, j] = values[1:n + 1] if model == exp.controller_fmu else values[:n]
    return Record(cols, data, dict(exp.describe(), **meta))


def libcosim_record(ssp, exp) -> Record:
    """A :class:`bench.experiment.experiment.Record` (the layout of :func:`run_jacobi`) from a
    libcosim run of the SSP written for ``exp``.

    libcosim's observer samples every output after initialisation (step 0,
    t_0) and after every step k (t_k+1).  Row k takes the plant's and the
    trajectory's outputs observed at t_k and the controller's outputs
    observed after its doStep at t_k (observed at t_k+1); the time column is
    the observer's times.

    Parameters
    ----------
    ssp : path
        The SSP file.
    exp : Experiment
        The experiment it was written for.
    """
    res, steps, times = run_libcosim(ssp, exp.n)
    n = exp.n
    if steps is None or len(steps) < n + 1:
        raise BenchError(f"libcosim recorded {0 if steps is None else len(steps)} samples, "
                         f"expected {n + 1}")
    return record_of_samples(exp, res, times, dict(
        runner="libcosim (libcosimpy), SSP", master=JACOBI_SCHEME,
        observed_times=[float(times[0]), float(times[-1])]))


def ecos_record(ssp, exp) -> Record:
    """A :class:`bench.experiment.experiment.Record` (the layout of :func:`run_jacobi`) from an
    Ecos (ecospy) run of the SSP written for ``exp``: init with the parameter
    set :data:`PARAMETER_SET`, then n single steps, reading every output
    after each (the controller's outputs of the step at t_k go to row k).

    Parameters
    ----------
    ssp : path
        The SSP file.
    exp : Experiment
        The experiment it was written for.
    """
    from ecospy.EcosSimulation import EcosSimulation

    from bench.interop.ssp import default_experiment
    n = exp.n
    ins, outs = CONTROLLER_IO[exp.controller_fmu]
    cols = exp.columns()
    owner = {c: ("Trajectory" if c in TRAJ_OUTPUTS else "HydraulicPlant" if c in PLANT_OUTPUTS
                 else exp.controller_fmu) for c in cols if c != "time"}
    data = np.full((n, len(cols)), math.nan)
    # ecospy takes the step as an argument: the file's (its osp:FixedStepAlgorithm)
    sim = EcosSimulation(step_size=default_experiment(ssp)["step"], ssp_path=str(Path(ssp).resolve()))
    try:
        if not sim.init(0.0, PARAMETER_SET):
            raise BenchError(f"{ssp}: Ecos failed to initialise")
        times = []
        t = 0.0
        for k in range(n + 1):
            for j, c in enumerate(cols):
                if c == "time":
                    continue
                if owner[c] == exp.controller_fmu:
                    if k > 0:
                        data[k - 1, j] = sim.get_real(f"{owner[c]}::{c}")
                elif k < n:
                    data[k, j] = sim.get_real(f"{owner[c]}::{c}")
            if k < n:
                times.append(t)
                t = sim.step(1)
        data[:, cols.index("time")] = times
        sim.terminate()
    finally:
        sim.free()
    meta = dict(exp.describe(), runner="Ecos (ecospy), SSP", master=JACOBI_SCHEME)
    return Record(cols, data, meta)


def relative_difference(a, b, columns=None, rows=None) -> dict:
    """{column: max |a - b| / max(|a|, |b|)} (bench.experiment.experiment.compare) over ``rows``.

    Parameters
    ----------
    a, b : Record
        The records.
    columns : sequence of str, optional
        Columns (default: the common ones).
    rows : slice or index array, optional
        Rows to compare (default all).
    """
    if rows is not None:
        a = Record(a.columns, a.data[rows], a.meta)
        b = Record(b.columns, b.data[rows], b.meta)
    return compare(a, b, columns)


def trace_of(record) -> dict:
    """{name: array} with time and the stored reference variables (for bench.verify.tube).

    Parameters
    ----------
    record : Record
        A run's record.
    """
    return {"time": np.asarray(record["time"]),
            **{v: np.asarray(record[v]) for v in ("x", "v", "p1", "p2", "F", "u")}}


def jacobi_reference(scenario, controller=None, rig=None, rtol=None, atol=None) -> dict:
    """The reference solution of the loop in libcosim's Jacobi scheme.

    The bench's reference solver (:class:`bench.schemes.core.RadauPlant`,
    Radau with event location, the tolerances of bench/verify/references)
    in :func:`bench.schemes.drivers.jacobi`: the plant steps [t_k, t_k+1) on
    u_{k-1} (u_{-1} = 0).  The stored references (bench/verify/references)
    are of the Gauss-Seidel scheme, in which u_k acts at once; they do not
    hold a Jacobi trace (the extra sample of delay changes the loop by far
    more than the tube: docs/TOOLS.md).

    Parameters
    ----------
    scenario : str, Scenario or Experiment
        What to run.
    controller, rig
        As :func:`bench.experiment.experiment.experiment`.
    rtol, atol : optional
        Solver tolerances (default: the stored references').

    Returns
    -------
    dict
        ``{name: array}`` with time, x, v, p1, p2, F, u (row k: samples at t_k, u_k).
    """
    from bench.verify import reference as refmod
    exp = experiment_of(scenario, rig, controller)
    rtol = refmod.RTOL if rtol is None else rtol
    atol = refmod.ATOL if atol is None else atol
    rec = refmod.solve_reference(exp.P, exp.Pc, exp.Pt, exp.y0, initial_mode(exp), exp.n,
                                 exp.Ts, rtol, atol, scheme="jacobi")
    cols = refmod.COLUMNS
    return {k: rec[:, cols.index(c)].copy() for k, c in
            (("time", "time"), ("x", "x_true"), ("v", "v"), ("p1", "p1_true"),
             ("p2", "p2_true"), ("F", "F"), ("u", "u"))}


def tube_check(trace: dict, ref_trace: dict, name: str = "jacobi") -> list:
    """csv-compare tube checks (bench.verify.tube.compare_traces) of a trace against a
    reference given as ``{name: array}``: list of TubeResult.

    Parameters
    ----------
    trace : dict
        The candidate ``{name: array}``.
    ref_trace : dict
        The reference ``{name: array}``.
    name : str
        A label (unused by the check).
    """
    from bench.verify import tube
    return tube.compare_traces(ref_trace, trace, ("x", "v", "p1", "p2", "F", "u"))


def run_fmpy_ssp(ssp, exp, fmus=None) -> dict:
    """Run an SSP file with ``fmpy.ssp.simulation.simulate_ssp``, its parameters applied.

    fmpy's SSP master is a Jacobi master too (every component stepped with
    the connector values of the step before, then the connections applied),
    with every connector starting at 0 (so the first step of the controller
    sees x = 0: a start transient the other masters do not have).  The
    parameters come from :func:`bench.interop.ssp.fmpy_parameter_set`.

    Parameters
    ----------
    ssp : path
        An SSP file written by :func:`bench.interop.ssp.write_ssp`.
    exp : Experiment
        The experiment it was written for.
    fmus : dict, optional
        The plug-in FMUs it was written with (their components are named
        after the files).

    Returns
    -------
    dict
        ``{name: array}``: ``time`` (the end of each step, s) and every
        output connector by variable name (x, v, p1, p2, F, x_ref, ..., u).
    """
    from fmpy.ssp.simulation import simulate_ssp

    from bench.interop.ssp import default_experiment, fmpy_parameter_set
    de = default_experiment(ssp)   # fmpy reads neither the stop time nor the step of the file
    res = simulate_ssp(str(ssp), start_time=de["start"], stop_time=de["stop"],
                       step_size=de["step"], parameter_set=fmpy_parameter_set(ssp))
    out = {"time": np.asarray(res["time"]) + de["step"]}
    names = _component_names(exp, fmus)
    plant_like = {names["HydraulicPlant"], names["Trajectory"]}
    for name in res.dtype.names[1:]:
        comp, _, var = name.partition(".")
        if var not in out or comp in plant_like:
            out[var] = np.asarray(res[name], dtype=float)
    return out
