"""SSP 1.0 systems of a scenario, for other FMI tools (OMSimulator, libcosim, Ecos, fmpy).

:func:`write_ssp` packs a scenario's three FMUs (Trajectory, the controller,
HydraulicPlant; or a user's plug-in FMU in place of one) into an SSP file: a
zip with ``SystemStructure.ssd`` and ``resources/<Model>.fmu``.  The system is
written in the subset that OMSimulator, fmpy, libcosim and Ecos all accept
(shared/notes/fmi.md):

- one flat ``System`` of ``Component`` elements with
  ``source="resources/<Model>.fmu"``, each listing its connected inputs and
  outputs as ``Connectors``;
- component-to-component ``Connection`` elements only (no system
  connectors: libcosim rejects them; every input is connected, so the
  references come from the Trajectory FMU);
- the parameter values inline and named (``ParameterBinding`` /
  ``ParameterValues`` / ``ssv:ParameterSet name="bench"``, one name for all
  components: Ecos applies a named set across the system), *exactly* the values
  the bench's own loop sets for the scenario (:mod:`bench.experiment.slots` of
  the same :class:`~bench.experiment.experiment.Experiment`, written with
  ``repr``, so they round-trip bit for bit; Integer parameters as
  ``ssv:Integer``);
- every tool's fixed step (the rig's Ts), each in the annotation that tool
  reads: in the ``System``, ``org.openmodelica`` /
  ``oms:SimulationInformation`` / ``oms:FixedStepMaster description="oms-ma"
  stepSize="0.002"`` (OMSimulator builds a system only from it: without it
  the import fails); in the ``DefaultExperiment`` (start and stop time),
  ``com.opensimulationplatform`` / ``osp:FixedStepAlgorithm
  baseStepSize="0.002"`` (libcosim; Ecos's ``ecos simulate``).  fmpy 0.3's
  SSD reader reads no step at all (``simulate_ssp`` defaults to a hundredth of
  the stop time): :func:`default_experiment` reads the file's, and the bench
  passes it to fmpy and to ecospy (whose API takes the step as an argument).

Master schemes.  The bench's own master (:mod:`bench.schemes.drivers`,
docs/INTERFACES.md) is Gauss-Seidel: trajectory -> controller -> plant, the
command u_k computed from the samples at t_k reaches the plant in the same
step.  Every tool that reads SSP files couples the FMUs Jacobi-style:
libcosim's ``fixed_step_algorithm`` (libcosim
``src/cosim/algorithm/fixed_step_algorithm.cpp`` and ``slave_simulator.cpp``)
steps all slaves in parallel with the inputs transferred after the step
before, so the plant steps [t_k, t_k+1) with u_{k-1}: one sample of extra loop
delay; Ecos, OMSimulator's ``oms-ma`` and ``fmpy.simulate_ssp`` likewise (the
tests compare each with :func:`bench.interop.cosim.run_jacobi`).  So the
default target, ``jacobi``, switches the controller's one-sample loop-delay
compensation on (``delay_comp = 1``): with it every tool tracks within 1.5x of
the bench's own run (tests/test_ssp.py, tests/test_omsimulator.py);
``target="gauss-seidel"`` writes the file for the bench's own master.

fmpy 0.3's ``simulate_ssp`` reads but does not apply the inline parameter
sets; :func:`fmpy_parameter_set` gives the ``parameter_set`` argument it
applies.  The runs in the tools are in :mod:`bench.interop.cosim` (libcosim,
Ecos, fmpy, and the Jacobi scheme through fmpy) and
:mod:`bench.interop.omsimulator`; their comparison with the bench in
:mod:`bench.interop.tools`; the Model Exchange loop in
:mod:`bench.interop.me_loop`.
"""
import re
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from hydroservo.errors import BenchError

from bench.experiment import slots
from bench.experiment.experiment import CONTROLLER_IO, PLANT_OUTPUTS, Experiment, experiment
from bench.fmi.freshness import ensure_fmus
from bench.fmi.unit import fmu_path

__all__ = ["NS", "PARAMETER_SET", "STEP_NS", "TARGETS", "DEFAULT_TARGET", "identifier", "components",
           "connections", "system_description", "write_ssp", "default_experiment",
           "fmpy_parameter_set", "experiment_of"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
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
#: Master schemes an SSP file can be written for: the Jacobi master of the
#: tools that read SSP files (OMSimulator, libcosim, Ecos, fmpy; the default)
#: and the bench's own (Gauss-Seidel).  For ``jacobi`` the controller's
#: one-sample loop-delay compensation (``delay_comp = 1``) is switched on in
#: the parameter set.
TARGETS = ("jacobi", "gauss-seidel")
DEFAULT_TARGET = "jacobi"
#: OMSimulator's fixed-step master of a weakly coupled (co-simulation) system,
#: and the relative tolerance it passes to the FMUs (fmi2SetupExperiment; the
#: bench's FMUs step a fixed-step RK4 and ignore it).
OMS_MASTER = "oms-ma"
OMS_TOLERANCE = "1e-4"


def _role_models(exp):
    return {"plant": "HydraulicPlant", "controller": exp.controller_fmu}


def identifier(name: str) -> str:
    """``name`` as an identifier (letters, digits, underscores; not starting with a
    digit): the names of the SSD, its System and its Components.  OMSimulator
    joins them with dots into its names and refuses any other ("is not a valid
    ident"): position_sine_8.5hz becomes position_sine_8_5hz.

    Parameters
    ----------
    name : str
        A scenario's name or a plug-in FMU's file stem.
    """
    out = re.sub(r"\W", "_", str(name), flags=re.ASCII)
    return out if out[:1].isalpha() or out[:1] == "_" else f"s_{out}"


def _component_names(exp, fmus):
    """{model: component name}: the model's name, or a plug-in FMU's file stem (as an
    :func:`identifier`)."""
    names = {m: m for m in ("Trajectory", exp.controller_fmu, "HydraulicPlant")}
    for role, path in (fmus or {}).items():
        names[_role_models(exp)[role]] = identifier(Path(path).stem)
    return names


def _io(exp, fmus=None, maps=None):
    """(controller inputs, plant outputs, {model: FmuDescription}) of the
    experiment; plug-in FMUs checked against the variable contract."""
    from bench.fmi import contract
    from bench.fmi.unit import FmuDescription
    fmus, maps = fmus or {}, maps or {}
    models = _role_models(exp)
    descs = {models[r]: FmuDescription(models[r], path, maps.get(r), r) for r, path in fmus.items()}
    ctrl = descs.get(exp.controller_fmu)
    ins = contract.controller_io(ctrl)[0] if ctrl else CONTROLLER_IO[exp.controller_fmu][0]
    plant = descs.get("HydraulicPlant")
    needed = [n for n in ins if n in PLANT_OUTPUTS]
    outs = contract.plant_io(plant, needed) if plant else PLANT_OUTPUTS
    return ins, outs, descs


def components(exp, fmus=None, maps=None, extra=None) -> list:
    """[(component name, model, {parameter: value})] of the experiment, in the
    order the bench steps them (trajectory, controller, plant).

    Parameters
    ----------
    exp : Experiment
        The experiment.
    fmus, maps : dict, optional
        Plug-in FMUs ``{"plant"|"controller": path}`` and their variable names;
        a plug-in FMU gets the experiment's parameters it declares.
    extra : dict, optional
        ``{"plant"|"controller": {parameter: value}}``: parameters only a
        plug-in FMU declares (``--set``).
    """
    comp = _component_names(exp, fmus)
    out = [(comp["Trajectory"], "Trajectory", slots.trajectory_parameters(exp)),
           (comp[exp.controller_fmu], exp.controller_fmu, slots.controller_parameters(exp)),
           (comp["HydraulicPlant"], "HydraulicPlant", slots.plant_parameters(exp))]
    if fmus:
        descs = _io(exp, fmus, maps)[2]
        out = [(c, m, {k: v for k, v in p.items() if m not in descs or descs[m].has(k, ("parameter",))})
               for c, m, p in out]
    roles = _role_models(exp)
    for role, values in (extra or {}).items():
        out = [(c, m, dict(p, **values) if m == roles[role] else p) for c, m, p in out]
    return out


def connections(exp, fmus=None, maps=None) -> list:
    """[(start element, start connector, end element, end connector)], in the
    FMUs' own variable names.

    Parameters
    ----------
    exp : Experiment
        The experiment.
    fmus, maps : dict, optional
        Plug-in FMUs and their variable names (see :func:`components`).
    """
    ctrl = exp.controller_fmu
    ins, _, descs = _io(exp, fmus, maps)
    comp = _component_names(exp, fmus)

    def name(model, ours):
        return descs[model].rename.get(ours, ours) if model in descs else ours

    out = []
    for n in ins:
        src = "HydraulicPlant" if n in PLANT_OUTPUTS else "Trajectory"
        out.append((comp[src], name(src, n), comp[ctrl], name(ctrl, n)))
    out.append((comp[ctrl], name(ctrl, "u"), comp["HydraulicPlant"], name("HydraulicPlant", "u")))
    return out


def _model_variables(fmu):
    from fmpy import read_model_description
    md = read_model_description(str(fmu), validate=False)
    return {v.name: v for v in md.modelVariables}


def system_description(exp, fmus, name=None, plug_ins=None, maps=None, extra=None) -> bytes:
    """The SystemStructure.ssd of the experiment (bytes).

    Parameters
    ----------
    exp : Experiment
        The experiment.
    fmus : dict
        ``{model: FMU file}`` (read for the variables' types and units).
    name : str, optional
        System name (default: the scenario's), written as an :func:`identifier`.
    plug_ins, maps, extra : dict, optional
        Plug-in FMUs ``{"plant"|"controller": path}``, their variable names and
        their own parameters (see :func:`components`).
    """
    name = identifier(name or exp.scenario.name)
    stop = (exp.n - 1) * exp.Ts
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": name})
    system = ET.SubElement(root, _q("ssd", "System"), {
        "name": name, "description": f"scenario {exp.scenario.name}: {exp.scenario.description}; "
                                     f"controller {exp.controller}, friction estimate "
                                     f"{exp.friction}, rig {exp.rig.source}"})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    conns = connections(exp, plug_ins, maps)
    for comp, model, params in components(exp, plug_ins, maps, extra):
        variables = _model_variables(fmus[model])
        el = ET.SubElement(elements, _q("ssd", "Component"), {
            "name": comp, "source": f"resources/{Path(fmus[model]).stem}.fmu",
            "type": "application/x-fmu-sharedlibrary"})
        cons = ET.SubElement(el, _q("ssd", "Connectors"))
        used = [c for c in conns if c[0] == comp or c[2] == comp]
        names = []
        for _a, ac, b, bc in used:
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
                optional = dict(slots.OPTIONAL_TRAJECTORY, **slots.OPTIONAL_SETTINGS)
                if pname in optional and val == optional[pname]:
                    continue  # as bench.fmi.loop: an FMU without the feature, not used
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
    # OMSimulator: the system's kind and step (its prefixes are matched literally, and
    # ssd:Annotations goes last in ssd:System)
    oms = ET.SubElement(ET.SubElement(system, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        {"type": "org.openmodelica"})
    info = ET.SubElement(ET.SubElement(oms, _q("oms", "Annotations")),
                         _q("oms", "SimulationInformation"))
    ET.SubElement(info, _q("oms", "FixedStepMaster"), {
        "description": OMS_MASTER, "stepSize": repr(float(exp.Ts)),
        "relativeTolerance": OMS_TOLERANCE})
    de = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                       {"startTime": "0.0", "stopTime": repr(float(stop))})
    ann = ET.SubElement(ET.SubElement(de, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        {"type": "com.opensimulationplatform"})
    algo = ET.SubElement(ann, _q("osp", "Algorithm"))
    ET.SubElement(algo, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": repr(float(exp.Ts))})
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def write_ssp(scenario, out, rig=None, controller=None, friction=None, duration=None,
              fmu_dir=None, target: str = DEFAULT_TARGET, fmus=None, maps=None,
              overrides=None, extra=None) -> tuple:
    """Write the SSP of a scenario (a name, Scenario or Experiment) to ``out``.

    Parameters
    ----------
    scenario : str, Scenario or Experiment
        What to run.
    out : path
        The SSP file to write.
    rig, controller, friction, duration, overrides
        As :func:`bench.experiment.experiment.experiment`.
    fmu_dir : path, optional
        Directory of the FMUs (default build/fmus, built when stale).
    target : str
        The master that will run it: ``jacobi`` (the default: OMSimulator,
        libcosim, Ecos, fmpy.simulate_ssp), for which the controller's
        one-sample loop-delay compensation ``delay_comp = 1`` is written into
        its parameter set, or ``gauss-seidel`` (the bench's own master).
    fmus, maps : dict, optional
        Plug-in FMUs ``{"plant"|"controller": path}`` packed instead of the
        bench's, and their variable names (docs/INTERFACES.md).
    extra : dict, optional
        ``{"plant"|"controller": {parameter: value}}`` of plug-in FMUs.

    Returns
    -------
    tuple
        (path, Experiment).
    """
    if target not in TARGETS:
        raise BenchError(f"target master {target!r}: expected one of {', '.join(TARGETS)}")
    exp = experiment_of(scenario, rig, controller, friction, duration, overrides)
    if target == "jacobi":
        exp = experiment_of(exp.scenario, exp.rig, exp.controller, exp.friction,
                            (exp.n - 1) * exp.Ts,
                            dict(exp.overrides, **{f"{exp.controller_fmu}.delay_comp": 1}))
    if abs(exp.Ts * 1e9 - round(exp.Ts * 1e9)) > 1e-6:
        raise BenchError(f"Ts = {exp.Ts!r} s is not a whole number of nanoseconds (libcosim)")
    plug = {_role_models(exp)[r]: Path(p) for r, p in (fmus or {}).items()}
    models = [m for _, m, _ in components(exp)]
    own = tuple(m for m in models if m not in plug)
    d = ensure_fmus(fmu_dir, names=own, log=lambda *_: None)
    files = {m: plug[m] if m in plug else fmu_path(m, d) for m in models}
    ssd = system_description(exp, files, plug_ins=fmus, maps=maps, extra=extra)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        for path in files.values():
            z.write(path, f"resources/{Path(path).stem}.fmu")
    tmp.replace(out)
    return out, exp


def default_experiment(ssp) -> dict:
    """Start, stop and step of an SSP file: ``{"name": SSD name, "system": System name,
    "start": s, "stop": s, "step": s, "steps": {annotation: s}}``.

    ``steps`` holds the step of each tool's annotation found (``osp`` the
    DefaultExperiment's ``osp:FixedStepAlgorithm baseStepSize``, ``oms`` the
    System's ``oms:FixedStepMaster stepSize``); ``step`` is their common value
    (BenchError if they disagree or there is none).

    Parameters
    ----------
    ssp : path
        The SSP file.
    """
    try:
        with zipfile.ZipFile(ssp) as z:
            root = ET.fromstring(z.read("SystemStructure.ssd"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as exc:
        raise BenchError(f"{ssp}: not an SSP file with a SystemStructure.ssd ({exc})") from None
    de = root.find(_q("ssd", "DefaultExperiment"))
    if de is None or de.get("stopTime") is None:
        raise BenchError(f"{ssp}: SystemStructure.ssd has no DefaultExperiment with a stopTime")
    steps = {}
    osp = de.find(".//" + _q("osp", "FixedStepAlgorithm"))
    if osp is not None:
        steps["osp"] = float(osp.get("baseStepSize"))
    oms = root.find(_q("ssd", "System") + "//" + _q("oms", "FixedStepMaster"))
    if oms is not None:
        steps["oms"] = float(oms.get("stepSize"))
    if not steps or len(set(steps.values())) > 1:
        raise BenchError(f"{ssp}: SystemStructure.ssd gives no single fixed step "
                         f"({steps or 'no osp:FixedStepAlgorithm, no oms:FixedStepMaster'})")
    system = root.find(_q("ssd", "System"))
    return {"name": root.get("name"), "system": system.get("name") if system is not None else None,
            "start": float(de.get("startTime", "0")), "stop": float(de.get("stopTime")),
            "step": next(iter(steps.values())), "steps": steps}


def fmpy_parameter_set(ssp) -> object:
    """The inline parameter sets of an SSP as one set that ``fmpy.simulate_ssp`` applies.

    fmpy 0.3 reads the ``ParameterBinding`` elements of an SSD but does not
    apply them; it applies only the ``parameter_set`` argument of
    ``simulate_ssp``, whose names are ``Component.variable``.  This builds that
    argument from the components' inline sets.

    Parameters
    ----------
    ssp : path
        An SSP file written by :func:`write_ssp`.
    """
    from fmpy.ssp.ssd import ParameterSet, find_components, read_ssd
    ssd = read_ssd(str(ssp), validate=False)
    flat = ParameterSet(name=PARAMETER_SET)
    for comp in find_components(ssd.system):
        for binding in comp.parameterBindings:
            for pset in binding.parameterValues:
                for prm in pset.parameters:
                    prm.name = f"{comp.name}.{prm.name}"
                    flat.parameters.append(prm)
    return flat


def experiment_of(scenario, rig=None, controller=None, friction=None, duration=None,
                  overrides=None) -> Experiment:
    """An :class:`~bench.experiment.experiment.Experiment` from a scenario name,
    Scenario or Experiment (:func:`bench.experiment.experiment.experiment`).

    Parameters
    ----------
    scenario : str, Scenario or Experiment
        What to run.
    rig, controller, friction, duration, overrides
        As :func:`bench.experiment.experiment.experiment`.
    """
    return experiment(scenario, rig, controller, friction, duration, overrides)


_MOVED = {"run_jacobi": "cosim", "step_times": "cosim", "run_libcosim": "cosim",
          "libcosim_record": "cosim", "ecos_record": "cosim", "relative_difference": "cosim",
          "trace_of": "cosim", "jacobi_reference": "cosim", "tube_check": "cosim",
          "JACOBI_SCHEME": "cosim", "run_me_loop": "me_loop"}


def __getattr__(name):
    """The runs moved to :mod:`bench.interop.cosim` and :mod:`bench.interop.me_loop`
    (importable from here too)."""
    if name in _MOVED:
        import importlib
        return getattr(importlib.import_module(f"bench.interop.{_MOVED[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
