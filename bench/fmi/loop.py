"""The fmpy co-simulation loop: Trajectory -> controller <-> HydraulicPlant.

:func:`open_units` opens the FMUs of an experiment (instantiate,
fmi2SetupExperiment, the experiment's parameters, initialisation): written
once, used by :class:`FmuLoop`, the ME loop and the HIL master.
:class:`FmuLoop` steps the three FMUs in the Gauss-Seidel scheme of
:mod:`bench.schemes.drivers` with the FMU steppers of
:mod:`bench.schemes.fmu`:

    for k = 0 .. n-1, t_k = k*Ts:
        read the trajectory's references and the plant's outputs at t_k
        set the controller's inputs, controller.doStep(t_k, Ts), read u_k
        set the plant's u = u_k, plant.doStep(t_k, Ts), trajectory.doStep(t_k, Ts)

Row k of the record holds the samples at t_k and u_k.  ``run(timing=True)``
runs the same calls in a specialised loop that also times each FMU's share
(its setup, the bus layout and the steppers' value references, is shared).

Plug-in FMUs: ``fmus={"HydraulicPlant": path}`` (or the controller's model
name) replaces one of the bench's FMUs by a user's FMU that follows the
variable contract of docs/INTERFACES.md; ``maps={model: {ours: theirs}}``
renames its variables.  A plug-in FMU gets the experiment's parameters that
it declares (by contract name); the others are listed in the record's
``meta["parameters_not_set"]``.
"""
import time as _time
from pathlib import Path

import numpy as np
from hydroservo import trajectory as traj

from bench.experiment import slots
from bench.experiment.experiment import CONTROLLER_IO, PLANT_OUTPUTS, Experiment, Record, experiment
from bench.fmi import contract
from bench.fmi.unit import FmuUnit, fmu_path
from bench.progress import check_interrupt
from bench.schemes import drivers
from bench.schemes.fmu import FmuController, FmuPlant, FmuSource, fmu_layout

__all__ = ["open_units", "FmuLoop", "run_fmus", "MASTER_SCHEME", "TRAJ_OUTPUTS", "PLANT_OUTPUTS"]

#: How the loop is coupled (recorded in every sidecar).
MASTER_SCHEME = drivers.SCHEMES["gauss-seidel"]
#: Outputs of the Trajectory FMU, in order.
TRAJ_OUTPUTS = traj.OUTPUTS


def _parameters(exp, model):
    if model == "Trajectory":
        return slots.trajectory_parameters(exp), slots.OPTIONAL_TRAJECTORY
    if model == "HydraulicPlant":
        return slots.plant_parameters(exp), ()
    return slots.controller_parameters(exp), slots.OPTIONAL_SETTINGS


def open_units(exp: Experiment, models, fmu_dir=None, suffix: str = "", fmus=None, maps=None,
               skipped=None, extra=None) -> dict:
    """Instantiate, set up, parametrise and initialise FMUs of an experiment.

    Parameters
    ----------
    exp : Experiment
        The experiment (stop time, parameter values).
    models : sequence of str
        Model names (``Trajectory``, ``HydraulicPlant``, the controller's).
    fmu_dir : path, optional
        Directory of the bench's FMUs (default build/fmus).
    suffix : str
        Appended to the instance names (one process may hold several loops).
    fmus : dict, optional
        ``{model: path}`` of plug-in FMUs that replace the bench's.
    maps : dict, optional
        ``{model: {contract name: the FMU's name}}`` for plug-in FMUs.
    skipped : dict, optional
        Filled with ``{model: [parameters the plug-in FMU does not declare]}``.
    extra : dict, optional
        ``{model: {parameter: value}}`` set after the experiment's (parameters
        of a plug-in FMU that the bench's tables do not name).

    Returns
    -------
    dict
        ``{model: FmuUnit}`` (closed again when anything fails).
    """
    fmus = fmus or {}
    maps = maps or {}
    units = {}
    try:
        for m in models:
            plug = ("plant" if m == "HydraulicPlant" else "controller") if m in fmus else False
            path = fmus[m] if plug else fmu_path(m, fmu_dir)
            units[m] = FmuUnit(m, path, instance_name=f"{m}{suffix}" if suffix else None,
                               rename=maps.get(m), plug_in=plug)
        stop = (exp.n - 1) * exp.Ts
        for u in units.values():
            u.setup(stop)
        for m, u in units.items():
            values, optional = _parameters(exp, m)
            if u.plug_in:
                missing = [k for k in values if not u.has(k, ("parameter",))]
                if skipped is not None and missing:
                    skipped[m] = missing
                values = {k: v for k, v in values.items() if k not in missing}
            u.set_parameters(values, optional=optional)
            if extra and extra.get(m):
                u.set_parameters(extra[m])
        for u in units.values():
            u.initialize()
    except BaseException:
        for u in reversed(list(units.values())):
            try:
                u.close()
            except Exception:  # pragma: no cover - teardown must not mask the cause
                pass
        raise
    return units


class FmuLoop:
    """The three instantiated FMUs of one experiment, ready to run.

    Parameters
    ----------
    exp : Experiment
        The experiment.
    fmu_dir : path, optional
        Directory of the bench's FMUs.
    fmus, maps, extra : dict, optional
        Plug-in FMUs, their variable names and extra parameters, keyed
        ``plant``/``controller`` or by model name (see :func:`run_fmus`).
    """

    def __init__(self, exp: Experiment, fmu_dir=None, fmus=None, maps=None, extra=None):
        self.exp = exp
        self.units = []
        self.skipped = {}
        fmus, maps, extra = (_by_model(exp, d) for d in (fmus, maps, extra))
        models = ("Trajectory", "HydraulicPlant", exp.controller_fmu)
        opened = open_units(exp, models, fmu_dir, fmus=fmus, maps=maps, skipped=self.skipped,
                            extra=extra)
        self.units = list(opened.values())
        self.traj = opened["Trajectory"]
        self.plant = opened["HydraulicPlant"]
        self.ctrl = opened[exp.controller_fmu]
        try:
            self._layout()
        except BaseException:
            self.close()
            raise

    def _layout(self):
        """Columns of the working record: each FMU's outputs contiguous, and the
        controller's inputs contiguous (plant's tail + trajectory's head)."""
        if self.ctrl.plug_in:
            ins, outs = contract.controller_io(self.ctrl)
        else:
            ins, outs = CONTROLLER_IO[self.exp.controller_fmu]
        needed = [n for n in ins if n in PLANT_OUTPUTS]
        plant_out = contract.plant_io(self.plant, needed) if self.plant.plug_in else PLANT_OUTPUTS
        self.ins, self.outs = ins, outs
        work = fmu_layout(TRAJ_OUTPUTS, plant_out, ins, outs)
        self.plant_order = work[1 + len(outs):1 + len(outs) + len(plant_out)]
        self.traj_order = work[1 + len(outs) + len(plant_out):]
        cols = self.exp.columns()
        #: Record columns no FMU provides (a plug-in FMU without them): NaN.
        self.missing = tuple(c for c in cols if c not in work)
        self.work_columns = tuple(work) + self.missing
        self.columns = cols

    def steppers(self, bus) -> tuple:
        """(trajectory, controller, plant) FMU steppers on ``bus``.

        Parameters
        ----------
        bus : bench.schemes.drivers.Bus
            A bus with :attr:`work_columns`.
        """
        return (FmuSource(self.traj, bus, self.traj_order),
                FmuController(self.ctrl, bus, self.ins, self.outs),
                FmuPlant(self.plant, bus, self.plant_order))

    def run(self, timing: bool = False, scheme: str = "gauss-seidel", clock=None) -> Record:
        """Step the loop through the experiment; returns a Record.

        Parameters
        ----------
        timing : bool
            Time each FMU's calls (doStep plus its set/get) per step, into
            ``meta["fmu_time"]`` (ns per step), in the specialised timed loop.
        scheme : str
            ``gauss-seidel`` (the bench's) or ``jacobi`` (libcosim's, Ecos's).
        clock : callable, optional
            ``clock(n, Ts) -> (times, steps)`` (default
            :func:`bench.schemes.drivers.uniform_clock`).
        """
        exp = self.exp
        n, Ts = exp.n, exp.Ts
        bus = drivers.Bus(self.work_columns, n)
        for c in self.missing:
            bus.work[:, bus.col[c]] = np.nan
        times, steps = (clock or drivers.uniform_clock)(n, Ts)
        t_s, c_s, p_s = self.steppers(bus)
        t0 = _time.perf_counter()
        spent = None
        if timing:
            if scheme != "gauss-seidel" or clock is not None:
                raise ValueError("timing=True runs the bench's Gauss-Seidel loop only")
            bus.work[:n, 0] = times
            spent = self._loop_timed(bus, times, Ts, t_s, c_s, p_s)
        elif scheme == "gauss-seidel":
            drivers.gauss_seidel(bus, t_s, c_s, p_s, times, steps, progress=_interruptible)
        elif scheme == "jacobi":
            drivers.jacobi(bus, t_s, c_s, p_s, times, steps, progress=_interruptible)
        else:
            raise ValueError(f"scheme {scheme!r}: expected 'gauss-seidel' or 'jacobi'")
        wall = _time.perf_counter() - t0
        data = bus.data(self.columns)
        meta = dict(exp.describe(), runner="FMUs through fmpy", master=MASTER_SCHEME,
                    wall_time=wall, fmus={u.name: str(u.path) for u in self.units})
        if scheme != "gauss-seidel":
            meta["master"] = drivers.SCHEMES[scheme]
        warn = {u.name: u.warnings()[:5] for u in self.units if u.warnings()}
        if warn:
            meta["fmu_warnings"] = warn
        plug = {u.plug_in: str(u.path) for u in self.units if u.plug_in}
        if plug:
            meta["plug_in_fmus"] = plug
            meta["runner"] = "FMUs through fmpy (plug-in " + ", ".join(
                f"{role} {Path(p).name}" for role, p in plug.items()) + ")"
        if self.missing:
            meta["columns_not_provided"] = list(self.missing)
        if self.skipped:
            meta["parameters_not_set"] = dict(self.skipped)
        if spent is not None:
            meta["fmu_time"] = spent
        return Record(self.columns, data, meta)

    def _loop_timed(self, bus, times, Ts, t_s, c_s, p_s):
        """The Gauss-Seidel loop with the steppers' calls inlined, timing each
        FMU's share (doStep + the set/get calls addressed to it) per step:
        returns {name: array of ns per step}."""
        clock = _time.perf_counter_ns
        tu, pu, cu = self.traj, self.plant, self.ctrl
        tc, pc, cc = tu.c, pu.c, cu.c
        t_vr, t_n = t_s.vr, t_s.nvr
        p_vr, p_n = p_s.vr, p_s.nvr
        ci_vr, ci_n = c_s.ci_vr, c_s.ci_n
        co_vr, co_n = c_s.co_vr, c_s.co_n
        u_vr = p_s.u_vr
        stride, base = bus.stride, bus.base
        o_t, o_p, o_in, o_c = t_s.off, p_s.off, c_s.o_in, c_s.o_out
        last = len(times) - 1
        ns = [[0, 0, 0] for _ in times]
        for k, t in enumerate(times):
            check_interrupt()
            row = base + k * stride
            acc = ns[k]
            a = clock()
            s = tu.get_real(tc, t_vr, t_n, row + o_t)
            b = clock()
            if s:
                tu.fail(s, "fmi2GetReal", t)
            s = pu.get_real(pc, p_vr, p_n, row + o_p)
            c = clock()
            if s:
                pu.fail(s, "fmi2GetReal", t)
            s1 = cu.set_real(cc, ci_vr, ci_n, row + o_in)
            s2 = cu.do_step(cc, t, Ts, 1) if s1 < 2 else 0
            s3 = cu.get_real(cc, co_vr, co_n, row + o_c) if max(s1, s2) < 2 else 0
            d = clock()
            if s1 or s2 or s3:
                cu.fail(max(s1, s2, s3), "controller set/doStep/get", t)
            acc[0] = b - a
            acc[1] = c - b
            acc[2] = d - c
            if k == last:
                break
            a = clock()
            s1 = pu.set_real(pc, u_vr, 1, row + o_c)
            s2 = pu.do_step(pc, t, Ts, 1) if s1 < 2 else 0
            b = clock()
            if s1 or s2:
                pu.fail(max(s1, s2), "plant set/doStep", t)
            s = tu.do_step(tc, t, Ts, 1)
            c = clock()
            if s:
                tu.fail(s, "fmi2DoStep", t)
            acc[1] += b - a
            acc[0] += c - b
        arr = np.array(ns[:last], dtype=float)  # full steps only
        return {tu.name: arr[:, 0], pu.name: arr[:, 1], cu.name: arr[:, 2]}

    def close(self) -> None:
        """Free the FMU instances (in reverse order)."""
        for u in reversed(self.units):
            try:
                u.close()
            except Exception:  # pragma: no cover - teardown must not mask the cause
                pass
        self.units = []


def _interruptible(k):
    """After every sample: raise the SIGINT/SIGTERM received meanwhile, which the FMUs'
    Python code (called through their C interface) catches and drops."""
    check_interrupt()


def _by_model(exp, d):
    """Keys ``plant``/``controller`` (the CLI's) as model names."""
    key = {"plant": "HydraulicPlant", "controller": exp.controller_fmu}
    return {key.get(k, k): v for k, v in (d or {}).items() if v}


def run_fmus(scenario, rig=None, controller=None, friction=None, duration=None,
             fmu_dir=None, timing: bool = False, fmus=None, maps=None, overrides=None,
             scheme: str = "gauss-seidel", clock=None, extra=None) -> Record:
    """Run an experiment through the FMUs; returns a Record.

    Parameters
    ----------
    scenario : str, Scenario or Experiment
        What to run (a scenario name such as ``"position_sine_6hz"`` works).
    rig, controller, friction, duration, overrides
        As :func:`bench.experiment.experiment.experiment`.
    fmu_dir : path, optional
        Directory of the bench's FMUs (default build/fmus).
    timing : bool
        Time each FMU's share per step (``meta["fmu_time"]``).
    fmus, maps : dict, optional
        Plug-in FMUs ``{"plant"|"controller": path}`` and their variable names
        ``{"plant"|"controller": {contract name: theirs}}`` (docs/INTERFACES.md).
    scheme, clock
        Master scheme and clock (see :meth:`FmuLoop.run`).
    extra : dict, optional
        ``{"plant"|"controller": {parameter: value}}``: parameters of a plug-in
        FMU that the bench's tables do not name.
    """
    exp = experiment(scenario, rig, controller, friction, duration, overrides)
    loop = FmuLoop(exp, fmu_dir, fmus=fmus, maps=maps, extra=extra)
    try:
        return loop.run(timing=timing, scheme=scheme, clock=clock)
    finally:
        loop.close()
