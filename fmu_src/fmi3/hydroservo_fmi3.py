"""Shared machinery of the bench's FMI 3.0 plant FMUs (pythonfmu3).

HydraulicPlant3 (co-simulation) and HydraulicPlantME (Model Exchange) are
thin wrappers over :mod:`hydroservo`: the co-simulation FMU steps
:class:`hydroservo.plant.Plant` (the FMI 2.0 HydraulicPlant's physics, bit
for bit), the Model Exchange FMU hands :func:`hydroservo.plant.rhs` to the
importer's integrator and reports the friction and end-stop transitions as
event indicators.  This module holds what both have in common:

- variables by value reference in one list with getter/setter closures
  (units and descriptions from the core's tables, via
  :mod:`hydroservo_fmu`); the parameters are the FMI 2.0 plant's,
  with the same names (so :func:`bench.experiment.slots.plant_parameters` applies);
- errors: no exception ever leaves these classes (pythonfmu3 turns one into
  a fatal error): bad parameters and inputs are logged with status error
  and the instance is marked failed; the status shim of build_fmus3.py
  turns the logged status into the call's return status;
- the life cycle and time (:func:`hydroservo_fmu.call_refused`,
  :func:`hydroservo_fmu.step_refused`), as in the FMI 2.0 FMUs: a call in
  the wrong state of the FMI 3.0 state machine is refused with fmi3Error and
  a message naming the call and the state; a co-simulation doStep(t, h) must
  continue the last step with 0 < h <= MAX_STEP (1 s)
  (:meth:`PlantBase3.step_refused`).  pythonfmu3 0.3.4 does not pass the
  startTime of fmi3EnterInitializationMode to Python, so the first step's
  communication point is taken as the start time (if a pythonfmu3 calls
  ``setup_experiment``, the first step must start at that time);
- the FMU state: every variable value plus the physics state, as a dict
  (serialised as JSON, floats round-trip).

The module name must be unique in a process (pythonfmu3 finds modules by
name): hence ``hydroservo_fmi3``.
"""
import math

import hydroservo_fmu as fs
from hydroservo import __version__
from hydroservo.errors import BenchError
from hydroservo.parameters import PLANT_INDEX
from pythonfmu3 import Fmi3Causality, Fmi3Initial, Fmi3SlaveBase, Fmi3Status, Fmi3Variability
from pythonfmu3.default_experiment import DefaultExperiment
from pythonfmu3.variables import Float64, Int32

PHASE_INSTANTIATED, PHASE_INIT, PHASE_RUN, PHASE_TERMINATED = range(4)

OUTPUTS = (("x", "m", "piston position (0 = cap-end stop)"),
           ("v", "m/s", "piston velocity"),
           ("p1", "Pa", "pressure side 1 (cap end), gauge"),
           ("p2", "Pa", "pressure side 2 (rod end), gauge"))
F_DESCRIPTION = "fluid force F = p1*A1 - p2*A2, eq. (5)"


class PlantBase3(Fmi3SlaveBase):
    """Variables, parameters, errors and FMU state of the FMI 3.0 plants.

    Subclasses call :meth:`declare_common` and implement ``build()`` (at
    exitInitializationMode, after the parameters are known) and
    ``save_internal``/``restore_internal``.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.author = "hydroservo bench"
        self.license = "MIT"
        self.version = __version__
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0,
                                                    step_size=fs.DEFAULT_STEP)
        self.time = 0.0
        self._get = []        # getter of every variable, by value reference
        self._set = []        # setter (or None)
        self._kind = []       # "f" Float64 / "i" Int32
        self._params = []
        self._inputs = []
        self._names = {}
        self._pv = {}         # parameter values by name
        self._phase = PHASE_INSTANTIATED
        self._failed = False
        self._t_start = None  # start time, when pythonfmu3 tells it (setup_experiment)
        self._t_end = None    # end of the last doStep (None: no step yet)
        self._source = f"{type(self).__name__} '{self.instance_name}'"

    # --- declarations ---------------------------------------------------------
    def _register(self, cls, name, getter, setter, causality, variability, description,
                  initial=None, unit=None, derivative=None, indicator=False):
        vr = len(self._get)
        assert vr == len(self.vars)
        assert description, name
        kw = dict(causality=causality, variability=variability, description=description,
                  initial=initial, getter=getter, setter=setter)
        if cls is Float64:
            kw["unit"] = unit
            if derivative is not None:
                kw["derivative"] = derivative
        var = cls(name, **kw)
        self.register_variable(var, nested=False, has_event_indicator=indicator)
        assert var.value_reference == vr
        self._get.append(getter)
        self._set.append(setter)
        self._kind.append("f" if cls is Float64 else "i")
        self._names[name] = vr
        return vr

    def parameter(self, name, start, unit=None, description=None, integer=False):
        if unit is None and description is None and not integer:
            unit, description = fs.parameter_info(name)
        self._pv[name] = int(start) if integer else float(start)
        pv = self._pv

        def setter(x, name=name, integer=integer):
            pv[name] = int(x) if integer else float(x)
        vr = self._register(Int32 if integer else Float64, name, lambda: pv[name], setter,
                            Fmi3Causality.parameter, Fmi3Variability.fixed, description,
                            unit=unit)
        self._params.append(vr)
        return vr

    def declare_common(self, u_variability=Fmi3Variability.continuous):
        """time, u; the plant parameters as in the FMI 2.0 HydraulicPlant.  ``u`` is
        continuous for co-simulation and discrete for Model Exchange (changed only
        at events: importers hold it, as the bench's sampled-data loop does)."""
        self._register(Float64, "time", lambda: self.time, None, Fmi3Causality.independent,
                       Fmi3Variability.continuous, "simulation time", unit="s")
        self._u = 0.0

        def set_u(x):
            self._u = float(x)
        held = u_variability != Fmi3Variability.continuous
        self.vr_u = self._register(Float64, "u", lambda: self._u, set_u, Fmi3Causality.input,
                                   u_variability,
                                   "valve command, normalised to [-1, 1] (saturated at +-u_max)"
                                   + ("; discrete: set at events and held between them" if held
                                      else ""), unit="1")
        self._inputs.append(self.vr_u)

    def declare_parameters(self, n_sub=False):
        from hydroservo.plant import equilibrium_pressures
        nom = fs.nominal_values()
        P = fs.plant_vector_from({}, "nominal rig")
        pe1, pe2 = equilibrium_pressures(P)
        for key in fs.PLANT_RIG_KEYS:
            self.parameter(key, nom[key])
        for key in fs.NUMERIC_KEYS:
            self.parameter(key, float(P[PLANT_INDEX[key]]))
        if n_sub:
            self.parameter("n_sub", 0, integer=True,
                           description="RK4 sub-steps per communication step (0 = automatic, "
                                       "hydroservo.plant.substeps)")
        self.parameter("x0", 0.5 * nom["stroke"], "m", "initial piston position, in [0, stroke]")
        self.parameter("v0", 0.0, "m/s", "initial piston velocity")
        for i, pe in ((1, pe1), (2, pe2)):
            self.parameter(f"p{i}_0", pe, "Pa", f"initial pressure side {i} (default: the nominal "
                                                f"rig's equilibrium, plant.equilibrium_pressures)")
        return P

    def plant_vector(self):
        """P from the parameter values (areas from bore/rod, effects off)."""
        return fs.plant_vector_from({k: self._pv[k] for k in fs.PLANT_RIG_KEYS}, self._source,
                                    **{k: self._pv[k] for k in fs.NUMERIC_KEYS})

    # --- errors -----------------------------------------------------------------
    def fail(self, msg):
        if not msg.startswith(self._source):
            msg = f"{self._source}: {msg}"
        self.log(msg, Fmi3Status.error)
        self._failed = True
        return False

    def refuse(self, msg):
        """Log an error for a call refused before it changed anything; returns False."""
        self.log(f"{self._source}: {msg}", Fmi3Status.error)
        return False

    def _wrong_phase(self, call, *allowed):
        msg = fs.call_refused(call, self._phase, allowed)
        if msg is None:
            return False
        self.refuse(msg)
        return True

    def step_refused(self, t, h):
        """True (and the refusal logged) unless fmi3DoStep(t, h) is allowed now:
        step mode, not failed, contiguous t, 0 < h <= MAX_STEP."""
        if self._wrong_phase("fmi3DoStep", PHASE_RUN):
            return True
        if self._failed or getattr(self, "_plant", True) is None:
            self.fail("fmi3DoStep on a failed or uninitialised instance")
            return True
        first = self._t_end is None
        t_end = self._t_end if not first else t if self._t_start is None else self._t_start
        msg = fs.step_refused("fmi3DoStep", t, h, t_end, first)
        if msg is not None:
            self.refuse(msg)
            return True
        return False

    def _guard(self, what, fn, *args):
        """Run fn(*args); a BenchError/ValueError (or a bug) becomes a logged error."""
        try:
            return fn(*args)
        except (BenchError, ValueError, KeyError) as exc:
            self.fail(f"{what}: {exc}")
        except Exception as exc:  # a bug: report it, never let it reach pythonfmu3
            self.fail(f"internal error in {what}: {exc!r}")
        return None

    # --- life cycle -----------------------------------------------------------------
    def setup_experiment(self, start_time, *args):
        """Called by pythonfmu3 from fmi3EnterInitializationMode with startTime."""
        if self._phase == PHASE_INSTANTIATED and math.isfinite(start_time):
            self._t_start = float(start_time)
            self.time = self._t_start

    def enter_initialization_mode(self):
        if self._wrong_phase("fmi3EnterInitializationMode", PHASE_INSTANTIATED):
            return
        self._phase = PHASE_INIT

    def exit_initialization_mode(self):
        if self._wrong_phase("fmi3ExitInitializationMode", PHASE_INIT):
            return
        self._t_end = None
        self._guard("exitInitializationMode", self.build)
        self._phase = PHASE_RUN

    def terminate(self):
        if self._wrong_phase("fmi3Terminate", PHASE_RUN):
            return
        self._phase = PHASE_TERMINATED

    # --- values -------------------------------------------------------------------
    def _settable(self, vr):
        if vr in self._inputs:
            return True
        return vr in self._params and self._phase < PHASE_RUN

    def _typed(self, vrs, kind):
        k = self._kind
        return all(0 <= i < len(k) and k[i] == kind for i in vrs)

    def get_float64(self, vrs):
        if not self._typed(vrs, "f"):
            return self._bad("getFloat64 of non-Float64 variable(s)", vrs, math.nan)
        g = self._get
        try:
            return [float(g[i]()) for i in vrs]
        except Exception as exc:
            self.fail(f"getFloat64: {exc!r}")
            return [math.nan] * len(vrs)

    def get_int32(self, vrs):
        if not self._typed(vrs, "i"):
            return self._bad("getInt32 of non-Int32 variable(s)", vrs, 0)
        g = self._get
        return [int(g[i]()) for i in vrs]

    def _bad(self, what, vrs, fill):
        names = [self.vars[i].name if i in self.vars else f"#{i}" for i in vrs]
        self.log(f"{self._source}: {what} among {', '.join(names)}", Fmi3Status.error)
        return [fill] * len(vrs)

    def _set_values(self, vrs, values, kind, what):
        ok = [i for i in vrs if 0 <= i < len(self._kind) and self._kind[i] == kind
              and self._settable(i)]
        if len(ok) != len(vrs):
            bad = [i for i in vrs if i not in ok]
            self._bad(f"{what} not allowed (not an input, or a fixed parameter after "
                      f"initialization)", bad, None)
            return
        for i, x in zip(vrs, values):
            self._set[i](x)

    def set_float64(self, vrs, values):
        self._set_values(vrs, values, "f", "setFloat64")

    def set_int32(self, vrs, values):
        self._set_values(vrs, values, "i", "setInt32")

    # --- FMU state --------------------------------------------------------------------
    def _get_fmu_state(self):
        try:
            state = {"model": type(self).__name__, "pv": dict(self._pv), "u": self._u,
                     "time": self.time, "phase": self._phase, "failed": self._failed,
                     "t_start": self._t_start, "t_end": self._t_end}
            if self._phase >= PHASE_RUN and not self._failed:
                state["internal"] = self.save_internal()
            return state
        except Exception as exc:
            self.log(f"{self._source}: cannot save the FMU state: {exc!r}", Fmi3Status.error)
            return {"invalid": repr(exc)}

    def _set_fmu_state(self, state):
        try:
            if "invalid" in state:
                raise ValueError(f"the FMU state is invalid ({state['invalid']})")
            if state.get("model") != type(self).__name__:
                raise ValueError(f"the FMU state is of model {state.get('model')!r}")
            changed = state["pv"] != self._pv or self._phase < PHASE_RUN
            self._pv.update(state["pv"])
            self._u = float(state["u"])
            self.time = float(state["time"])
            self._phase = int(state["phase"])
            self._failed = bool(state["failed"])
            self._t_start = state.get("t_start", self._t_start)
            t_end = state.get("t_end")   # the next doStep continues the restored time
            self._t_end = None if t_end is None else float(t_end)
            if "internal" in state:
                if changed:
                    self.build()
                self.restore_internal(state["internal"])
        except Exception as exc:
            self.fail(f"cannot restore the FMU state: {exc}")

    @staticmethod
    def _fmu_state_to_bytes(state):
        return fs.state_to_bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data):
        return fs.state_from_bytes(data, "pv")

    # --- to be implemented --------------------------------------------------------------
    def build(self):
        raise NotImplementedError

    def save_internal(self):
        return {}

    def restore_internal(self, d):
        pass


def saturate(u, P):
    """u clipped to +-u_max, as hydroservo.plant.advance does."""
    from hydroservo.parameters import U_MAX
    um = P[U_MAX]
    return min(max(u, -um), um)


__all__ = ["PlantBase3", "OUTPUTS", "F_DESCRIPTION", "saturate", "Float64", "Int32",
           "Fmi3Causality", "Fmi3Variability", "Fmi3Initial", "Fmi3Status", "PHASE_RUN"]
