"""The FMI 3.0 Model Exchange plant as a stepper: fmpy's CVode between samples.

:class:`MePlant` wraps an instantiated, initialised ME FMU (fmpy's
``FMU3Model``) and fmpy's ``CVodeSolver`` (BDF with root finding on the
event indicators).  ``step`` sets u in event mode (an input event: the
solver restarts at t_k), integrates to t_k+1 = (k+1)*Ts and handles the
state events CVode locates (stick/slip, breakaway, end stops) as fmpy's
``simulate_fmu`` does: enterEventMode, updateDiscreteStates until
converged, enterContinuousTimeMode, solver restart.
"""
import math

import numpy as np
from hydroservo.errors import BenchError

__all__ = ["NoInput", "MePlant", "event_iteration"]


def event_iteration(fmu) -> None:
    """updateDiscreteStates until no new iteration is needed.

    Parameters
    ----------
    fmu : fmpy.fmi3.FMU3Model
        An ME FMU in event mode.
    """
    while True:
        need, term, _, _, _, _ = fmu.updateDiscreteStates()
        if term:
            raise BenchError("HydraulicPlantME requested termination")
        if not need:
            break


class NoInput:
    """fmpy's CVodeSolver calls input.apply(t) in its root function; the plant's
    input is set at the sample events instead."""

    def apply(self, *args, **kwargs):
        """Nothing: the input is held between the sample events."""


class MePlant:
    """The ME plant between samples.

    Parameters
    ----------
    fmu : fmpy.fmi3.FMU3Model
        The instantiated FMU, in continuous-time mode after initialisation
        and the first event iteration (the solver starts from its state).
    md : fmpy model description
        Its model description.
    bus : bench.schemes.drivers.Bus
        The work array (columns ``x, v, p1, p2, F`` and ``u``).
    Ts : float
        Sample period, s.
    rtol : float
        CVode's relative tolerance.
    max_step : float, optional
        CVode's largest step (default Ts).
    log : list
        The FMU's log messages ``(status, message)``; an error stops the run.
    stats : dict
        Counters ``state_events``, ``input_events``, ``roots``.
    """

    OUTPUTS = ("x", "v", "p1", "p2", "F")

    def __init__(self, fmu, md, bus, Ts, rtol, max_step, log, stats):
        from fmpy.sundials import CVodeSolver
        self.fmu, self.bus, self.Ts, self.log, self.stats = fmu, bus, Ts, log, stats
        variables = {v.name: v for v in md.modelVariables}
        self.u_vr = variables["u"].valueReference
        self.out_vr = [variables[k].valueReference for k in self.OUTPUTS]
        self.cols = [bus.col[k] for k in self.OUTPUTS]
        self.cu = bus.col["u"]
        self.names_z = [v.name for v in md.modelVariables if v.name.startswith("z_")]
        self.solver = CVodeSolver(nx=md.numberOfContinuousStates, nz=md.numberOfEventIndicators,
                                  get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates,
                                  get_dx=fmu.getContinuousStateDerivatives,
                                  get_z=fmu.getEventIndicators,
                                  get_nominals=fmu.getNominalsOfContinuousStates,
                                  set_time=fmu.setTime, input=NoInput(), startTime=0.0,
                                  maxStep=max_step or Ts, relativeTolerance=rtol,
                                  maxNumSteps=100000)

    def event_iteration(self) -> None:
        """updateDiscreteStates until no new iteration is needed."""
        event_iteration(self.fmu)

    def sample(self, k: int, t: float) -> None:
        """The outputs at t into row k (an error logged by the FMU stops the run)."""
        row = self.bus.work[k]
        for j, v in zip(self.cols, self.fmu.getFloat64(self.out_vr)):
            row[j] = v
        if any(s >= 3 for s, _ in self.log):
            raise BenchError(f"HydraulicPlantME: {[m for s, m in self.log if s >= 3][0]}")

    def step(self, k: int, t: float, h: float, row: int) -> None:
        """The input event at t with the u of ``row``, then CVode to (k+1)*Ts."""
        fmu, solver, stats = self.fmu, self.solver, self.stats
        fmu.enterEventMode()
        fmu.setFloat64([self.u_vr], [float(self.bus.work[row, self.cu])])
        self.event_iteration()
        fmu.enterContinuousTimeMode()
        solver.reset(t)
        stats["input_events"] += 1
        t_next = (k + 1) * self.Ts
        tc = t
        while tc < t_next and not math.isclose(tc, t_next, rel_tol=0, abs_tol=1e-13):
            state_event, roots, tc = solver.step(tc, t_next)
            fmu.setTime(tc)
            if state_event:
                stats["state_events"] += 1
                for i in np.flatnonzero(roots):
                    nm = self.names_z[i] if i < len(self.names_z) else str(i)
                    stats["roots"][nm] = stats["roots"].get(nm, 0) + 1
                fmu.enterEventMode()
                self.event_iteration()
                fmu.enterContinuousTimeMode()
                solver.reset(tc)
        fmu.setTime(t_next)
