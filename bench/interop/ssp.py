"""SSP 1.0 systems of a scenario, and running them in other FMI tools.

:func:`write_ssp` packs a scenario's three FMUs (Trajectory, the controller,
HydraulicPlant) into an SSP file: a zip with ``SystemStructure.ssd`` and
``resources/<Model>.fmu``.  The system is written in the subset that fmpy,
libcosim and Ecos all accept (shared/notes/fmi.md):

- one flat ``System`` of ``Component`` elements with
  ``source="resources/<Model>.fmu"``, each listing its connected inputs and
  outputs as ``Connectors``;
- component-to-component ``Connection`` elements only (no system
  connectors: libcosim rejects them; every input is connected, so the
  references come from the Trajectory FMU);
- the parameter values inline and named (``ParameterBinding`` /
  ``ParameterValues`` / ``ssv:ParameterSet name="bench"``, one name for all
  components: Ecos applies a named set across the system), *exactly* the values
  :mod:`bench.fmi.master` sets for the scenario: they come from
  :func:`bench.fmi.master.plant_parameters`, :func:`~bench.fmi.master.controller_parameters`
  and :func:`~bench.fmi.master.trajectory_parameters` of the same
  :class:`~bench.fmi.master.Experiment` (written with ``repr``, so they
  round-trip bit for bit; Integer parameters as ``ssv:Integer``);
- a ``DefaultExperiment`` with start and stop time and the OSP annotation
  ``<osp:FixedStepAlgorithm baseStepSize="0.002"/>`` (libcosim's and Ecos's
  fixed step; the step is the rig's Ts).

Master schemes.  The bench's own master (:mod:`bench.fmi.master`, docs/INTERFACES.md)
is Gauss-Seidel: trajectory -> controller -> plant, the command u_k computed
from the samples at t_k reaches the plant in the same step.  libcosim's
``fixed_step_algorithm`` (libcosim ``src/cosim/algorithm/fixed_step_algorithm.cpp``
and ``slave_simulator.cpp``) is Jacobi:

- initialisation: every slave's inputs are set (``do_iteration``: set
  inputs, get outputs in initialisation mode, repeated n_slaves times), then
  ``start_simulation`` = fmi2ExitInitializationMode followed by reading the
  outputs, then one transfer of every connection (outputs -> inputs);
- step k at t_k (the time is integer nanoseconds, ``t_k = k*2000000 ns``
  converted to seconds as ``(k*2000000)/1e9``, the step size passed to
  fmi2DoStep as ``t_k+1 - t_k`` in double, libcosim's ``to_double_duration``,
  so it varies in the last bits from step to step): all slaves are stepped *in
  parallel* (a worker pool), each one setting its buffered inputs, calling
  fmi2DoStep(t_k, h) and reading its outputs; only after all have finished
  are the outputs transferred to the connected inputs.

So in libcosim the controller still computes u_k from x(t_k), p(t_k) and the
references at t_k, but the plant steps [t_k, t_k+1) with the command of the
step before, u_{k-1} (u_{-1} = the controller's output after
initialisation, its start value 0): one sample of extra delay in the loop.
:func:`run_jacobi` runs the very same scheme through fmpy (same FMUs, same
call order per FMU, same step times) so that the two can be compared to
rounding; the Gauss-Seidel bench run differs from it by the delay.

Ecos (:func:`ecos_record`) steps the same Jacobi scheme with t_k+1 = t_k + h
accumulated in double (``run_jacobi(..., clock="ecos")``).
:func:`jacobi_reference` is the reference solution of the Jacobi loop (the
bench's Radau reference solver), for tube checks of these runs: the stored
references are Gauss-Seidel.

Records: row k holds the samples at t_k (plant outputs, references) and the
controller's outputs computed from them (u_k ...), as in bench.fmi.master; in
the Jacobi scheme the plant applied u_{k-1} over [t_k, t_k+1).

Also here, as the other way of running the plant outside the bench's
master: :func:`run_me_loop`, the closed loop with the FMI 3.0 Model Exchange
plant (fmu_src/fmi3/HydraulicPlantME.py) integrated by fmpy's CVode.
See docs/TOOLS.md for what was measured.
"""
import math
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from hydroservo.errors import BenchError

from bench.fmi import master as M

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
#: Description of libcosim's (and this module's Jacobi run's) master scheme.
JACOBI_SCHEME = ("Jacobi (libcosim fixed_step_algorithm): all FMUs doStep(t_k, Ts) with the "
                 "inputs transferred after step k-1; the controller computes u_k from the "
                 "samples at t_k, the plant steps [t_k, t_k+1) with u_{k-1}; "
                 "t_k = (k*Ts_ns)/1e9 s; row k = samples at t_k and u_k")
#: Name of every component's inline parameter set.  libcosim applies a
#: component's first set whatever its name; Ecos merges the sets of all
#: components by name and applies one at ``init(parameter_set=NAME)``.
PARAMETER_SET = "bench"
#: The step of the DefaultExperiment, ns (the bench's 2 ms).
STEP_NS = 2_000_000


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


for _p, _u in NS.items():
    ET.register_namespace(_p, _u)


# --------------------------------------------------------------------------- system
def components(exp):
    """[(component name, model, {parameter: value})] of the experiment, in the
    order the bench steps them (trajectory, controller, plant)."""
    return [("Trajectory", "Trajectory", M.trajectory_parameters(exp)),
            (exp.controller_fmu, exp.controller_fmu, M.controller_parameters(exp)),
            ("HydraulicPlant", "HydraulicPlant", M.plant_parameters(exp))]


def connections(exp):
    """[(start element, start connector, end element, end connector)]."""
    ctrl = exp.controller_fmu
    ins, _ = M.CONTROLLER_IO[ctrl]
    out = []
    for name in ins:
        src = "HydraulicPlant" if name in M.PLANT_OUTPUTS else "Trajectory"
        out.append((src, name, ctrl, name))
    out.append((ctrl, "u", "HydraulicPlant", "u"))
    return out


def _model_variables(fmu):
    from fmpy import read_model_description
    md = read_model_description(str(fmu), validate=False)
    return {v.name: v for v in md.modelVariables}


def system_description(exp, fmus, name=None):
    """The SystemStructure.ssd of the experiment (bytes); ``fmus`` maps a model
    name to its FMU file (read for the variables' types and units)."""
    name = name or exp.scenario.name
    stop = (exp.n - 1) * exp.Ts
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": name})
    system = ET.SubElement(root, _q("ssd", "System"), {
        "name": name, "description": f"{exp.scenario.description}; controller {exp.controller}, "
                                     f"friction estimate {exp.friction}, rig {exp.rig.source}"})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    conns = connections(exp)
    for comp, model, params in components(exp):
        variables = _model_variables(fmus[model])
        el = ET.SubElement(elements, _q("ssd", "Component"), {
            "name": comp, "source": f"resources/{model}.fmu",
            "type": "application/x-fmu-sharedlibrary"})
        cons = ET.SubElement(el, _q("ssd", "Connectors"))
        used = [c for c in conns if c[0] == comp or c[2] == comp]
        names = []
        for a, ac, b, bc in used:
            names.append((bc, "input") if b == comp else (ac, "output"))
        # every output of the FMU is a connector (recorded by the importers)
        names += [(v.name, "output") for v in variables.values()
                  if v.causality == "output" and (v.name, "output") not in names]
        for cname, kind in names:
            v = variables[cname]
            c = ET.SubElement(cons, _q("ssd", "Connector"), {"name": cname, "kind": kind})
            attrs = {"unit": v.unit} if v.type == "Real" and v.unit else {}
            ET.SubElement(c, _q("ssc", "Real" if v.type == "Real" else "Integer"), attrs)
        bindings = ET.SubElement(el, _q("ssd", "ParameterBindings"))
        binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
        pv = ET.SubElement(binding, _q("ssd", "ParameterValues"))
        pset = ET.SubElement(pv, _q("ssv", "ParameterSet"),
                             {"version": "1.0", "name": PARAMETER_SET})
        plist = ET.SubElement(pset, _q("ssv", "Parameters"))
        for pname, val in params.items():
            v = variables.get(pname)
            if v is None:
                if val == 0 and pname in ("u_prbs", "u_prbs_dt"):
                    continue  # as bench.fmi.master: an older FMU without the feature
                raise BenchError(f"{fmus[model]}: FMU {model} has no parameter '{pname}'")
            p = ET.SubElement(plist, _q("ssv", "Parameter"), {"name": pname})
            if v.type == "Real":
                ET.SubElement(p, _q("ssv", "Real"), {"value": repr(float(val))})
            else:
                if float(val) != int(val):
                    raise BenchError(f"{model}: parameter {pname} = {val!r} must be an integer")
                ET.SubElement(p, _q("ssv", "Integer"), {"value": str(int(val))})
    cel = ET.SubElement(system, _q("ssd", "Connections"))
    for a, ac, b, bc in conns:
        ET.SubElement(cel, _q("ssd", "Connection"), {
            "startElement": a, "startConnector": ac, "endElement": b, "endConnector": bc})
    de = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                       {"startTime": "0.0", "stopTime": repr(float(stop))})
    ann = ET.SubElement(ET.SubElement(de, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        {"type": "com.opensimulationplatform"})
    algo = ET.SubElement(ann, _q("osp", "Algorithm"))
    ET.SubElement(algo, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": repr(float(exp.Ts))})
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def write_ssp(scenario, out, rig=None, controller=None, friction=None, duration=None,
              fmu_dir=None):
    """Write the SSP of a scenario (a name, Scenario or Experiment) to ``out``;
    returns (path, Experiment)."""
    exp = experiment_of(scenario, rig, controller, friction, duration)
    if abs(exp.Ts * 1e9 - round(exp.Ts * 1e9)) > 1e-6:
        raise BenchError(f"Ts = {exp.Ts!r} s is not a whole number of nanoseconds (libcosim)")
    models = [m for _, m, _ in components(exp)]
    d = M.ensure_fmus(fmu_dir, names=tuple(models), log=lambda *_: None)
    fmus = {m: M.fmu_path(m, d) for m in models}
    ssd = system_description(exp, fmus)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        for m, path in fmus.items():
            z.write(path, f"resources/{m}.fmu")
    tmp.replace(out)
    return out, exp


def experiment_of(scenario, rig=None, controller=None, friction=None, duration=None):
    """An :class:`bench.fmi.master.Experiment` from a scenario name, Scenario or Experiment."""
    if isinstance(scenario, M.Experiment):
        return scenario
    if isinstance(scenario, str):
        from bench.experiment.scenarios import get_scenario
        scenario = get_scenario(scenario)
    return M.experiment(scenario, rig, controller, friction, duration)


# --------------------------------------------------------------------------- runs
def step_times(n, step_ns=STEP_NS):
    """t_k as libcosim passes them to fmi2DoStep: (k*step_ns)/1e9."""
    return [k * step_ns / 1e9 for k in range(n)]


def _clock(n, Ts, clock):
    """(t_k, h_k) for k < n as the importer passes them to fmi2DoStep."""
    if clock == "libcosim":
        ns = int(round(Ts * 1e9))
        t = step_times(n + 1, ns)
        return t[:n], [b - a for a, b in zip(t[:-1], t[1:])]
    if clock == "ecos":  # Ecos: currentTime += stepSize, h constant
        t, acc = [], 0.0
        for _ in range(n):
            t.append(acc)
            acc = acc + Ts
        return t, [Ts] * n
    raise ValueError(f"clock {clock!r}: expected 'libcosim' or 'ecos'")


def run_jacobi(scenario, rig=None, controller=None, friction=None, duration=None, fmu_dir=None,
               clock="libcosim"):
    """The experiment through the FMUs with fmpy in libcosim's Jacobi scheme
    (see the module docstring); returns a :class:`bench.fmi.master.Record` with the
    columns of :func:`bench.fmi.master.run_fmus`.  ``clock`` "libcosim" passes
    libcosim's step times and sizes, "ecos" Ecos's (t_k+1 = t_k + Ts
    accumulated in double, h = Ts); Ecos's fixed-step algorithm is the same
    Jacobi scheme."""
    exp = experiment_of(scenario, rig, controller, friction, duration)
    loop = M.FmuLoop(exp, fmu_dir)
    try:
        tu, pu, cu = loop.traj, loop.plant, loop.ctrl
        ins, outs = M.CONTROLLER_IO[exp.controller_fmu]
        t_names = list(M.TRAJ_OUTPUTS)
        p_names = list(M.PLANT_OUTPUTS)
        t_vr = [tu.var(n).valueReference for n in t_names]
        p_vr = [pu.var(n).valueReference for n in p_names]
        c_vr = [cu.var(n).valueReference for n in outs]
        ci_vr = [cu.var(n).valueReference for n in ins]
        u_vr = [pu.var("u").valueReference]
        src = {**{n: ("t", i) for i, n in enumerate(t_names)},
               **{n: ("p", i) for i, n in enumerate(p_names)}}
        n = exp.n
        times, steps = _clock(n, exp.Ts, clock)
        T = np.zeros((n, len(t_names)))
        P = np.zeros((n, len(p_names)))
        C = np.zeros((n, len(outs)))
        # after initialisation: outputs read, one transfer
        tv = tu.fmu.getReal(t_vr)
        pv = pu.fmu.getReal(p_vr)
        cv = cu.fmu.getReal(c_vr)
        for k, t in enumerate(times):
            # libcosim's step size: to_double_duration(h, t_k) = t_k+1 - t_k in double
            Ts = steps[k]
            T[k], P[k] = tv, pv
            ctrl_in = [tv[src[nm][1]] if src[nm][0] == "t" else pv[src[nm][1]] for nm in ins]
            u_in = [cv[0]]
            # "parallel" step: every FMU sees only the values transferred before it
            cu.fmu.setReal(ci_vr, ctrl_in)
            cu.fmu.doStep(t, Ts)
            cv = cu.fmu.getReal(c_vr)
            C[k] = cv
            if k == n - 1:
                break
            pu.fmu.setReal(u_vr, u_in)
            pu.fmu.doStep(t, Ts)
            pv = pu.fmu.getReal(p_vr)
            tu.fmu.doStep(t, Ts)
            tv = tu.fmu.getReal(t_vr)
    except Exception as exc:
        if isinstance(exc, BenchError):
            raise
        raise BenchError(f"Jacobi run through fmpy failed: {exc}") from None
    finally:
        loop.close()
    cols = exp.columns()
    data = np.zeros((n, len(cols)))
    for j, c in enumerate(cols):
        if c == "time":
            data[:, j] = times
        elif c in t_names:
            data[:, j] = T[:, t_names.index(c)]
        elif c in p_names:
            data[:, j] = P[:, p_names.index(c)]
        else:
            data[:, j] = C[:, list(outs).index(c)]
    meta = dict(exp.describe(), runner=f"FMUs through fmpy, Jacobi ({clock} clock)",
                master=JACOBI_SCHEME)
    return M.Record(cols, data, meta)


def _extract_ssp(path, into):
    with zipfile.ZipFile(path) as z:
        z.extractall(into)
    return Path(into)


def run_libcosim(ssp, n=None):
    """Run an SSP file in libcosim (libcosimpy) and record every output of
    every component at every step.  Returns ({component: {variable: array}},
    times); row k is the state after initialisation (k = 0) or after k steps,
    except that the outputs of a doStep at t_k are filed in row k (see
    :func:`libcosim_record`).  ``n``: number of samples (default from the
    DefaultExperiment's stop time)."""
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


def libcosim_record(ssp, exp):
    """A :class:`bench.fmi.master.Record` (the layout of :func:`run_jacobi`) from a
    libcosim run of the SSP written for ``exp``.

    libcosim's observer samples every output after initialisation (step 0,
    t_0) and after every step k (t_k+1).  Row k takes the plant's and the
    trajectory's outputs observed at t_k and the controller's outputs
    observed after its doStep at t_k (observed at t_k+1)."""
    res, steps, times = run_libcosim(ssp, exp.n)
    n = exp.n
    if steps is None or len(steps) < n + 1:
        raise BenchError(f"libcosim recorded {0 if steps is None else len(steps)} samples, "
                         f"expected {n + 1}")
    ins, outs = M.CONTROLLER_IO[exp.controller_fmu]
    cols = exp.columns()
    data = np.full((n, len(cols)), math.nan)
    for j, c in enumerate(cols):
        if c == "time":
            data[:, j] = step_times(n, int(round(exp.Ts * 1e9)))
        elif c in M.TRAJ_OUTPUTS:
            data[:, j] = res["Trajectory"][c][:n]
        elif c in M.PLANT_OUTPUTS:
            data[:, j] = res["HydraulicPlant"][c][:n]
        else:
            data[:, j] = res[exp.controller_fmu][c][1:n + 1]
    meta = dict(exp.describe(), runner="libcosim (libcosimpy), SSP", master=JACOBI_SCHEME,
                observed_times=[float(times[0]), float(times[-1])])
    return M.Record(cols, data, meta)


def ecos_record(ssp, exp):
    """A :class:`bench.fmi.master.Record` (the layout of :func:`run_jacobi`) from an
    Ecos (ecospy) run of the SSP written for ``exp``: init with the parameter
    set :data:`PARAMETER_SET`, then n single steps, reading every output
    after each (the controller's outputs of the step at t_k go to row k)."""
    from ecospy.EcosSimulation import EcosSimulation

    n = exp.n
    ins, outs = M.CONTROLLER_IO[exp.controller_fmu]
    cols = exp.columns()
    owner = {c: ("Trajectory" if c in M.TRAJ_OUTPUTS else "HydraulicPlant" if c in M.PLANT_OUTPUTS
                 else exp.controller_fmu) for c in cols if c != "time"}
    data = np.full((n, len(cols)), math.nan)
    sim = EcosSimulation(step_size=exp.Ts, ssp_path=str(Path(ssp).resolve()))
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
    return M.Record(cols, data, meta)


def relative_difference(a, b, columns=None, rows=None):
    """{column: max |a - b| / max(|a|, |b|)} (bench.fmi.master.compare) over ``rows``."""
    if rows is not None:
        a = M.Record(a.columns, a.data[rows], a.meta)
        b = M.Record(b.columns, b.data[rows], b.meta)
    return M.compare(a, b, columns)


def trace_of(record):
    """{name: array} with time and the stored reference variables (for bench.verify.tube)."""
    return {"time": np.asarray(record["time"]),
            **{v: np.asarray(record[v]) for v in ("x", "v", "p1", "p2", "F", "u")}}


# --------------------------------------------------------------------------- reference
def jacobi_reference(scenario, controller=None, rig=None, rtol=None, atol=None):
    """The reference solution of the loop in libcosim's Jacobi scheme: the
    bench's reference solver (:func:`bench.verify.reference.integrate_period`,
    Radau with event location, the tolerances of bench/verify/references) with the
    plant stepping [t_k, t_k+1) on u_{k-1} (u_{-1} = 0).  Returns
    ``{name: array}`` with time, x, v, p1, p2, F, u (row k: samples at t_k, u_k).

    The stored references (bench/verify/references) are of the Gauss-Seidel scheme,
    in which u_k acts at once; they do not hold a Jacobi trace (the extra
    sample of delay changes the loop by far more than the tube: docs/TOOLS.md).
    """
    from hydroservo.controller import N_CSTATE, control
    from hydroservo.parameters import A1, A2
    from hydroservo.trajectory import evaluate

    from bench.verify import reference as R
    exp = experiment_of(scenario, rig, controller)
    P, Pc, Pt = exp.P, exp.Pc, exp.Pt
    rtol = R.RTOL if rtol is None else rtol
    atol = R.ATOL if atol is None else atol
    y = np.array(exp.y0, float)
    mode = M.initial_mode(exp)
    cs = np.zeros(N_CSTATE)
    ref = np.zeros(7)
    n, Ts = exp.n, exp.Ts
    out = {k: np.zeros(n) for k in ("time", "x", "v", "p1", "p2", "F", "u")}
    u_prev = 0.0
    for k in range(n):
        t = k * Ts
        evaluate(t, Pt, ref)
        u = control(y[0], y[2], y[3], ref, Pc, cs)
        out["time"][k] = t
        out["x"][k], out["v"][k], out["p1"][k], out["p2"][k] = y[0], y[1], y[2], y[3]
        out["F"][k] = P[A1] * y[2] - P[A2] * y[3]
        out["u"][k] = u
        if k + 1 < n:
            y, mode = R.integrate_period(y, mode, u_prev, P, t, (k + 1) * Ts, rtol, atol)
        u_prev = u
    return out


def tube_check(trace, ref_trace, name="jacobi"):
    """csv-compare tube checks (bench.verify.tube.compare_traces) of a trace against a
    reference given as ``{name: array}``: list of TubeResult."""
    from bench.verify import tube
    return tube.compare_traces(ref_trace, trace, ("x", "v", "p1", "p2", "F", "u"))


# --------------------------------------------------------------------------- FMI 3 ME
class _NoInput:
    """fmpy's CVodeSolver calls input.apply(t) in its root function; the plant's
    input is set at the sample events instead."""

    def apply(self, *args, **kwargs):
        pass


def run_me_loop(scenario, me_fmu, rig=None, controller=None, duration=None, rtol=1e-9,
                max_step=None, fmu_dir=None):
    """The closed loop with the FMI 3.0 Model Exchange plant (HydraulicPlantME)
    integrated by fmpy's own CVode solver (fmpy.sundials.CVodeSolver, BDF with
    root finding on the event indicators), the trajectory and the controller
    in process (hydroservo.trajectory.evaluate, hydroservo.controller.control:
    the numbers of the Trajectory and controller FMUs) sampled every Ts, in
    the bench's Gauss-Seidel scheme (with ``fmu_dir``: the Trajectory and
    controller FMI 2.0 co-simulation FMUs of that directory instead, stepped
    by this loop; pythonfmu and pythonfmu3 FMUs in one process): at t_k the
    controller reads the plant's
    outputs and the references at t_k, u_k is set in event mode (an input
    event: the solver restarts at t_k) and held over [t_k, t_k+1).

    State events located by CVode (stick/slip, breakaway, end stops) are
    handled as fmpy's simulate_fmu does: enterEventMode, updateDiscreteStates
    until converged, enterContinuousTimeMode, solver restart.

    Returns (Record with the bench.fmi.master columns that apply, stats dict)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Model
    from fmpy.sundials import CVodeSolver
    from hydroservo.controller import N_CSTATE, S_AHAT, S_FD, S_VHAT, control
    from hydroservo.trajectory import evaluate

    exp = experiment_of(scenario, rig, controller, None, duration)
    me_fmu = str(me_fmu)
    md = read_model_description(me_fmu, validate=False)
    if md.modelExchange is None:
        raise BenchError(f"{me_fmu}: not a Model Exchange FMU")
    unzip = extract(me_fmu)
    variables = {v.name: v for v in md.modelVariables}
    vr = {n: variables[n].valueReference for n in ("u", "x", "v", "p1", "p2", "F", "mode")}
    log = []

    def logger(env, status, category, message):
        log.append((int(status), (message or b"").decode("utf-8", "replace")))

    fmu = FMU3Model(guid=md.guid, unzipDirectory=unzip,
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plantME")
    stats = {"state_events": 0, "input_events": 0, "roots": {}, "rtol": rtol}
    try:
        fmu.instantiate(logMessage=logger)
        params = {k: v for k, v in M.plant_parameters(exp).items() if k in variables}
        reals = {variables[k].valueReference: float(v) for k, v in params.items()
                 if variables[k].type == "Float64"}
        fmu.setFloat64(list(reals), list(reals.values()))
        fmu.enterInitializationMode(startTime=0.0, stopTime=(exp.n - 1) * exp.Ts)
        fmu.exitInitializationMode()

        def event_iteration():
            while True:
                need, term, _, _, _, _ = fmu.updateDiscreteStates()
                if term:
                    raise BenchError("HydraulicPlantME requested termination")
                if not need:
                    break

        event_iteration()
        fmu.enterContinuousTimeMode()
        nz = md.numberOfEventIndicators
        names_z = [v.name for v in md.modelVariables if v.name.startswith("z_")]
        solver = CVodeSolver(nx=md.numberOfContinuousStates, nz=nz,
                             get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates,
                             get_dx=fmu.getContinuousStateDerivatives,
                             get_z=fmu.getEventIndicators,
                             get_nominals=fmu.getNominalsOfContinuousStates,
                             set_time=fmu.setTime, input=_NoInput(), startTime=0.0,
                             maxStep=max_step or exp.Ts, relativeTolerance=rtol,
                             maxNumSteps=100000)
        P, Pc, Pt = exp.P, exp.Pc, exp.Pt
        if fmu_dir is not None:
            units = _sampled_fmus(exp, fmu_dir)
            stats["controller"] = "FMI 2.0 FMUs: Trajectory, " + exp.controller_fmu
        cs = np.zeros(N_CSTATE)
        ref = np.zeros(7)
        cols = exp.columns()
        data = np.zeros((exp.n, len(cols)))
        out_vr = [vr[k] for k in ("x", "v", "p1", "p2", "F")]
        Ts = exp.Ts
        for k in range(exp.n):
            t = k * Ts
            x, v, p1, p2, F = fmu.getFloat64(out_vr)
            if fmu_dir is None:
                evaluate(t, Pt, ref)
                u = control(x, p1, p2, ref, Pc, cs)
                ctl_out = {"u": u, "v_est": cs[S_VHAT], "F_d": cs[S_FD], "a_est": cs[S_AHAT]}
            else:
                ref[:], ctl_out = units.sample(t, Ts, {"x": x, "p1": p1, "p2": p2})
                u = ctl_out["u"]
            row = {"time": t, "x": x, "v": v, "p1": p1, "p2": p2, "F": F,
                   "x_ref": ref[0], "v_ref": ref[1], "a_ref": ref[2], "j_ref": ref[3],
                   "F_ref": ref[4], "F_ref_dot": ref[5], "u_ref": ref[6], **ctl_out}
            data[k] = [row[c] for c in cols]
            if any(s >= 3 for s, _ in log):
                raise BenchError(f"HydraulicPlantME: {[m for s, m in log if s >= 3][0]}")
            if k == exp.n - 1:
                break
            # the input event at t_k
            fmu.enterEventMode()
            fmu.setFloat64([vr["u"]], [u])
            event_iteration()
            fmu.enterContinuousTimeMode()
            solver.reset(t)
            stats["input_events"] += 1
            t_next = (k + 1) * Ts
            tc = t
            while tc < t_next and not math.isclose(tc, t_next, rel_tol=0, abs_tol=1e-13):
                state_event, roots, tc = solver.step(tc, t_next)
                fmu.setTime(tc)
                if state_event:
                    stats["state_events"] += 1
                    for i in np.flatnonzero(roots):
                        nm = names_z[i] if i < len(names_z) else str(i)
                        stats["roots"][nm] = stats["roots"].get(nm, 0) + 1
                    fmu.enterEventMode()
                    event_iteration()
                    fmu.enterContinuousTimeMode()
                    solver.reset(tc)
            fmu.setTime(t_next)
        fmu.terminate()
        del solver
    finally:
        try:
            fmu.freeInstance()
        except Exception:
            pass
        shutil.rmtree(unzip, ignore_errors=True)
        if fmu_dir is not None and "units" in locals():
            units.close()
    meta = dict(exp.describe(), runner="HydraulicPlantME (FMI 3.0 ME) with fmpy's CVode; "
                                       "trajectory and controller in process",
                master=M.MASTER_SCHEME, solver=f"fmpy.sundials.CVodeSolver (BDF), rtol {rtol}, "
                                               f"atol rtol*nominal, max step {max_step or exp.Ts}")
    return M.Record(cols, data, meta), stats


class _SampledFmus:
    """The Trajectory and controller FMI 2.0 FMUs, sampled by run_me_loop."""

    def __init__(self, exp, fmu_dir):
        self.units = []
        self.traj = self._unit("Trajectory", fmu_dir)
        self.ctrl = self._unit(exp.controller_fmu, fmu_dir)
        stop = (exp.n - 1) * exp.Ts
        for u in self.units:
            u.setup(stop)
        self.traj.set_parameters(M.trajectory_parameters(exp), optional=("u_prbs", "u_prbs_dt"))
        self.ctrl.set_parameters(M.controller_parameters(exp))
        for u in self.units:
            u.initialize()
        self.ins, self.outs = M.CONTROLLER_IO[exp.controller_fmu]
        self.t_vr = [self.traj.var(n).valueReference for n in M.TRAJ_OUTPUTS]
        self.ci_vr = [self.ctrl.var(n).valueReference for n in self.ins]
        self.co_vr = [self.ctrl.var(n).valueReference for n in self.outs]

    def _unit(self, name, fmu_dir):
        u = M.FmuUnit(name, M.fmu_path(name, fmu_dir), instance_name=f"{name}_me_loop")
        self.units.append(u)
        return u

    def sample(self, t, Ts, plant):
        """References at t, controller step at t with the plant's samples; the
        trajectory is stepped to t + Ts.  Returns (refs[7], {output: value})."""
        refs = self.traj.fmu.getReal(self.t_vr)
        vals = dict(zip(M.TRAJ_OUTPUTS, refs), **plant)
        self.ctrl.fmu.setReal(self.ci_vr, [vals[n] for n in self.ins])
        self.ctrl.fmu.doStep(t, Ts)
        out = dict(zip(self.outs, self.ctrl.fmu.getReal(self.co_vr)))
        self.traj.fmu.doStep(t, Ts)
        return refs, out

    def close(self):
        for u in reversed(self.units):
            try:
                u.close()
            except Exception:
                pass


def _sampled_fmus(exp, fmu_dir):
    return _SampledFmus(exp, fmu_dir)
