"""The closed loop with the FMI 3.0 Model Exchange plant, integrated by fmpy's CVode.

The other way of running the plant outside the bench's master:
HydraulicPlantME (fmu_src/fmi3/HydraulicPlantME.py) as the plant stepper
:class:`bench.schemes.me.MePlant` in the bench's Gauss-Seidel driver, the
trajectory and the controller in process (the core's kernels: the numbers of
the Trajectory and controller FMUs) or, with ``fmu_dir``, as the FMI 2.0
co-simulation FMUs of that directory (pythonfmu and pythonfmu3 FMUs in one
process).  See docs/TOOLS.md for what was measured.
"""
import shutil

from hydroservo.errors import BenchError

from bench.experiment import slots
from bench.experiment.experiment import CONTROLLER_IO, PLANT_OUTPUTS, Record
from bench.fmi.loop import MASTER_SCHEME, TRAJ_OUTPUTS, open_units
from bench.interop.ssp import experiment_of
from bench.schemes import core, drivers
from bench.schemes.fmu import FmuController, FmuSource, fmu_layout
from bench.schemes.me import MePlant, event_iteration

__all__ = ["run_me_loop"]


def run_me_loop(scenario, me_fmu, rig=None, controller=None, duration=None, rtol: float = 1e-9,
                max_step=None, fmu_dir=None, overrides=None) -> tuple:
    """The closed loop with the ME plant, sampled every Ts in the Gauss-Seidel scheme.

    At t_k the controller reads the plant's outputs and the references at
    t_k; u_k is set in event mode (an input event: the solver restarts at
    t_k) and held over [t_k, t_k+1).  State events located by CVode are
    handled as fmpy's simulate_fmu does (:class:`bench.schemes.me.MePlant`).

    Parameters
    ----------
    scenario : str, Scenario or Experiment
        What to run.
    me_fmu : path
        HydraulicPlantME.fmu.
    rig, controller, duration, overrides
        As :func:`bench.experiment.experiment.experiment`.
    rtol : float
        CVode's relative tolerance.
    max_step : float, optional
        CVode's largest step (default Ts).
    fmu_dir : path, optional
        Run the trajectory and the controller as the FMI 2.0 FMUs of this
        directory instead of in process.

    Returns
    -------
    tuple
        (Record with the bench.fmi.loop columns that apply, stats dict).
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Model

    exp = experiment_of(scenario, rig, controller, None, duration, overrides)
    me_fmu = str(me_fmu)
    md = read_model_description(me_fmu, validate=False)
    if md.modelExchange is None:
        raise BenchError(f"{me_fmu}: not a Model Exchange FMU")
    unzip = extract(me_fmu)
    variables = {v.name: v for v in md.modelVariables}
    log = []

    def logger(env, status, category, message):
        log.append((int(status), (message or b"").decode("utf-8", "replace")))

    fmu = FMU3Model(guid=md.guid, unzipDirectory=unzip,
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plantME")
    stats = {"state_events": 0, "input_events": 0, "roots": {}, "rtol": rtol}
    units = {}
    ins, outs = CONTROLLER_IO[exp.controller_fmu]
    bus = drivers.Bus(fmu_layout(TRAJ_OUTPUTS, PLANT_OUTPUTS, ins, outs), exp.n)
    try:
        fmu.instantiate(logMessage=logger)
        params = {k: v for k, v in slots.plant_parameters(exp).items() if k in variables}
        reals = {variables[k].valueReference: float(v) for k, v in params.items()
                 if variables[k].type == "Float64"}
        fmu.setFloat64(list(reals), list(reals.values()))
        fmu.enterInitializationMode(startTime=0.0, stopTime=(exp.n - 1) * exp.Ts)
        fmu.exitInitializationMode()
        event_iteration(fmu)
        fmu.enterContinuousTimeMode()
        plant = MePlant(fmu, md, bus, exp.Ts, rtol, max_step, log, stats)
        if fmu_dir is None:
            trajectory = core.CoreTrajectory(bus, exp.Pt)
            ctrl = core.CoreController(bus, exp.Pc, ref=trajectory.ref)
        else:
            units = open_units(exp, ("Trajectory", exp.controller_fmu), fmu_dir, suffix="_me_loop")
            stats["controller"] = "FMI 2.0 FMUs: Trajectory, " + exp.controller_fmu
            trajectory = FmuSource(units["Trajectory"], bus,
                                   [c for c in bus.columns if c in TRAJ_OUTPUTS])
            ctrl = FmuController(units[exp.controller_fmu], bus, ins, outs)
        drivers.gauss_seidel(bus, trajectory, ctrl, plant, *drivers.uniform_clock(exp.n, exp.Ts))
        fmu.terminate()
        del plant
    finally:
        try:
            fmu.freeInstance()
        except Exception:
            pass
        shutil.rmtree(unzip, ignore_errors=True)
        for u in reversed(list(units.values())):
            try:
                u.close()
            except Exception:
                pass
    cols = exp.columns()
    meta = dict(exp.describe(), runner="HydraulicPlantME (FMI 3.0 ME) with fmpy's CVode; "
                                       "trajectory and controller in process",
                master=MASTER_SCHEME, solver=f"fmpy.sundials.CVodeSolver (BDF), rtol {rtol}, "
                                               f"atol rtol*nominal, max step {max_step or exp.Ts}")
    return Record(cols, bus.data(cols), meta), stats
