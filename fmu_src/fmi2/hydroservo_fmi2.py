"""FMI 2.0 glue of the bench's FMUs (pythonfmu 0.7.0).

Every FMI 2.0 FMU script (``fmu_src/fmi2/<Model>.py``) subclasses
:class:`SlaveBase` and only declares its variables and calls the physics
kernels of :mod:`hydroservo`; this module holds what they have in common:

- declaration of variables with units, descriptions and exact start values,
  taking units and descriptions of plant parameters from
  :data:`hydroservo.parameters.PLANT_PARAMETERS` (one table for everything);
- fast ``get_real``/``set_real``/``get_integer``/``set_integer``: every
  value lives in one Python list indexed by value reference (no per-variable
  lambdas on the hot path), with type and causality checks;
- errors: pythonfmu 0.7.0 turns *any* Python exception into ``fmi2Fatal``
  and releases the Python instance (the component is unusable afterwards),
  and has no way to return ``fmi2Error``.  So no exception ever leaves these
  classes: a bad parameter or input is logged with status error and the
  instance goes into a failed state (``do_step`` returns False, which stock
  pythonfmu reports as ``fmi2Discard``).  The FMUs built by ``fmubuild``
  carry a small C shim in front of the pythonfmu binary that makes every FMI
  call return the worst status logged during the call, so the caller gets
  ``fmi2Error`` together with the message;
- the life cycle and time (:func:`hydroservo_fmu.call_refused`,
  :func:`hydroservo_fmu.step_refused`): the FMI 2.0 co-simulation state
  machine is followed (instantiated -> initialization mode -> step mode ->
  terminated; fmi2Reset gives a fresh instance).  A call in the wrong state
  (doStep before fmi2ExitInitializationMode or after fmi2Terminate, a second
  fmi2EnterInitializationMode, ...) is refused with fmi2Error and a message
  naming the call and the state, and changes nothing.  doStep(t, h) must
  continue the last step (t = the end of the last step, relative tolerance
  1e-9; the first step starts at the start time of fmi2SetupExperiment) and
  have 0 < h <= MAX_STEP (1 s); otherwise it is refused with fmi2Error before
  anything is computed, and the instance stays usable;
- the FMU state: the whole internal state (all variable values, the
  physics state such as the plant's y and mode or the controller's observer,
  the phase of the instance) is saved and restored, and serialised as JSON
  (floats round-trip exactly).

The FMI-neutral helpers (validation, nominal values, state serialisation)
are in :mod:`hydroservo_fmu`, shared with the FMI 3.0 FMUs.

Which ``hydroservo`` an FMU runs: every FMU bundles the package in
``resources/`` and its script simply does ``import hydroservo``.  pythonfmu
inserts the FMU's resources folder at the front of ``sys.path`` at every
fmi2Instantiate, so in a process that has not imported hydroservo yet the
bundled copy of the first FMU instantiated is imported.  If the host
imported hydroservo before (the bench, the tests), that module is used.
Either way all FMUs of a process share the first hydroservo imported, and a
process keeps running the code it loaded first.
"""
import math

from hydroservo import __version__
from hydroservo_fmu import (
    DEFAULT_STEP,
    MAX_STEP,
    MAX_SUBSTEPS,
    NUMERIC_KEYS,
    PLANT_INDEX,
    PLANT_RIG_KEYS,
    BenchError,
    call_refused,
    check_positive,
    check_range,
    nominal_values,
    parameter_info,
    plant_vector_from,
    state_from_bytes,
    state_to_bytes,
    step_refused,
    tolist,
)
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.fmi2slave import Fmi2Slave
from pythonfmu.variables import Integer, Real

__all__ = ["SlaveBase", "PlantSlave", "hold_globals", "DEFAULT_STEP", "MAX_STEP"]

PHASE_INSTANTIATED, PHASE_INIT, PHASE_STEP, PHASE_TERMINATED = range(4)

_HELD_GLOBALS = []


def hold_globals(namespace):
    """Call as ``hold_globals(globals())`` at module level of every FMU script.

    pythonfmu 0.7.0's C++ ``findClass`` re-executes the FMU script in its
    module's globals at every fmi2Instantiate and then ``Py_DECREF``s that
    dict, which ``PyModule_GetDict`` returned as a *borrowed* reference: each
    instantiation steals one reference to the script module's ``__dict__``.
    (A leak in the same function, of the MRO list, keeps each re-executed
    class and hence its methods' references to the dict alive, which hides
    the bug for scripts whose class defines methods; a script defining none
    crashed at the second instantiation.)  The re-execution runs this call
    too, so each instantiation adds the reference that it then steals.
    """
    _HELD_GLOBALS.append(namespace)


class _Real(Real):
    """pythonfmu's Real with a unit and exact (shortest round-trip) start."""

    def __init__(self, name, unit=None, **kwargs):
        super().__init__(name, **kwargs)
        self.unit = unit

    def to_xml(self):
        node = super().to_xml()
        child = node.find("Real")
        if self.start is not None:
            child.set("start", repr(float(self.start)))
        if self.unit:
            child.set("unit", self.unit)
        return node


class SlaveBase(Fmi2Slave):
    """Base of the bench's FMUs.  Subclasses implement

    - ``declare()``: declare the variables (:meth:`output`, :meth:`input`,
      :meth:`parameter`), in __init__ order; start values are the values
      the variables hold after ``declare()``;
    - ``apply_parameters()``: build the physics objects from the parameter
      values, raising :class:`BenchError` (or ValueError) for bad values, and
      set the outputs for the start time;
    - ``step(t, h)``: one communication step; may raise BenchError;
    - ``save_internal()`` / ``restore_internal(d)``: the physics state beyond
      the variable values, as a JSON-able dict.
    """

    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=DEFAULT_STEP)
    author = "hydroservo bench"
    license = "MIT"
    version = __version__
    log_categories = dict(Fmi2Slave.log_categories)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._v = []            # value of every variable, by value reference
        self._real = set()      # value references of Real variables
        self._int = set()       # ... of Integer variables
        self._params = []       # value references of parameters
        self._inputs = []       # ... of inputs
        self._names = {}        # name -> value reference
        self._phase = PHASE_INSTANTIATED
        self._failed = False
        self._t_start = 0.0
        self._t_end = None      # end of the last doStep (None: no step yet)
        self._source = f"{type(self).__name__} '{self.instance_name}'"
        self.declare()
        self._update_settable()

    # --- declarations -------------------------------------------------------
    def _register(self, name, start, causality, variability, unit, description,
                  initial=None, integer=False):
        vr = len(self._v)
        assert vr == len(self.vars), "declare every variable through SlaveBase"
        assert description, f"variable {name} needs a description"
        self._v.append(int(start) if integer else float(start))
        cls = Integer if integer else _Real
        kw = dict(causality=causality, variability=variability, initial=initial,
                  description=description)
        if not integer:
            kw["unit"] = unit
        var = cls(name, **kw)
        v = self._v
        var.getter = lambda vr=vr: v[vr]
        var.setter = lambda x, vr=vr: v.__setitem__(vr, x)
        self.register_variable(var)
        assert var.value_reference == vr
        (self._int if integer else self._real).add(vr)
        self._names[name] = vr
        return vr

    def output(self, name, start, unit, description, integer=False):
        """Declare an output (initial exact; continuous, or discrete if Integer)."""
        return self._register(name, start, Fmi2Causality.output,
                              Fmi2Variability.discrete if integer else Fmi2Variability.continuous,
                              unit, description, initial=Fmi2Initial.exact, integer=integer)

    def input(self, name, start, unit, description):
        """Declare a continuous Real input."""
        vr = self._register(name, start, Fmi2Causality.input, Fmi2Variability.continuous,
                            unit, description)
        self._inputs.append(vr)
        return vr

    def parameter(self, name, start, unit=None, description=None, integer=False):
        """Declare a fixed parameter; unit/description default to the core's table."""
        if unit is None and description is None and not integer:
            unit, description = parameter_info(name)
        vr = self._register(name, start, Fmi2Causality.parameter, Fmi2Variability.fixed,
                            unit, description, integer=integer)
        self._params.append(vr)
        return vr

    def value(self, name):
        """Current value of a variable by name (not for the hot path)."""
        return self._v[self._names[name]]

    def values(self, names):
        """{name: value} of several variables."""
        return {n: self._v[self._names[n]] for n in names}

    def _update_settable(self):
        settable = set(self._inputs)
        if self._phase < PHASE_STEP:
            settable.update(self._params)
        self._set_real_ok = frozenset(settable & self._real)
        self._set_int_ok = frozenset(settable & self._int)

    # --- errors ---------------------------------------------------------------
    def fail(self, msg):
        """Log an error (prefixed with model and instance name) and put the
        instance into the failed state; returns False."""
        if not msg.startswith(self._source):
            msg = f"{self._source}: {msg}"
        self.log(msg, Fmi2Status.error)
        self._failed = True
        return False

    def refuse(self, msg):
        """Log an error for a call refused before it changed anything (the
        instance stays usable); returns False."""
        self.log(f"{self._source}: {msg}", Fmi2Status.error)
        return False

    def _wrong_phase(self, call, *allowed):
        """True (and the refusal logged) unless the phase is one of ``allowed``."""
        msg = call_refused(call, self._phase, allowed)
        if msg is None:
            return False
        self.refuse(msg)
        return True

    def _reject(self, what, vrs):
        names = [self.vars[vr].name if vr in self.vars else f"#{vr}" for vr in vrs]
        self.log(f"{self._source}: {what} {', '.join(names)}", Fmi2Status.error)

    # --- life cycle -----------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._wrong_phase("fmi2SetupExperiment", PHASE_INSTANTIATED):
            return
        if not math.isfinite(start_time):
            self.refuse(f"fmi2SetupExperiment: startTime = {start_time!r} is not a finite number")
            return
        self._t_start = float(start_time)

    def enter_initialization_mode(self):
        if self._wrong_phase("fmi2EnterInitializationMode", PHASE_INSTANTIATED):
            return
        self._phase = PHASE_INIT
        self._update_settable()

    def exit_initialization_mode(self):
        if self._wrong_phase("fmi2ExitInitializationMode", PHASE_INIT):
            return
        self._t_end = None
        try:
            self.apply_parameters()
        except (BenchError, ValueError, KeyError) as exc:
            self.fail(str(exc))
        except Exception as exc:  # a bug: report it, never let it reach pythonfmu
            self.fail(f"internal error in exitInitializationMode: {exc!r}")
        self._phase = PHASE_STEP
        self._update_settable()

    def do_step(self, current_time, step_size):
        if self._phase != PHASE_STEP:
            return self.refuse(call_refused("fmi2DoStep", self._phase, (PHASE_STEP,)))
        if self._failed:
            return self.fail("doStep called on a failed instance (restore an FMU state or reset)")
        first = self._t_end is None
        msg = step_refused("fmi2DoStep", current_time, step_size,
                           self._t_start if first else self._t_end, first)
        if msg is not None:
            return self.refuse(msg)
        try:
            self.step(current_time, step_size)
            self._t_end = current_time + step_size
            return True
        except (BenchError, ValueError) as exc:
            return self.fail(f"doStep at t = {current_time!r} s: {exc}")
        except Exception as exc:
            return self.fail(f"internal error in doStep at t = {current_time!r} s: {exc!r}")

    def terminate(self):
        if self._wrong_phase("fmi2Terminate", PHASE_STEP):
            return
        self._phase = PHASE_TERMINATED
        self._update_settable()

    # --- fast value access ----------------------------------------------------
    def get_real(self, vrs):
        v = self._v
        if self._real.issuperset(vrs):
            return [v[i] for i in vrs]
        self._reject("getReal of non-Real variable(s)", [i for i in vrs if i not in self._real])
        return [math.nan] * len(vrs)

    def get_integer(self, vrs):
        v = self._v
        if self._int.issuperset(vrs):
            return [v[i] for i in vrs]
        self._reject("getInteger of non-Integer variable(s)", [i for i in vrs if i not in self._int])
        return [0] * len(vrs)

    def set_real(self, vrs, values):
        v = self._v
        if self._set_real_ok.issuperset(vrs):
            for i, x in zip(vrs, values):
                v[i] = x
            return
        self._reject("setReal not allowed (not a Real input, or a fixed parameter after "
                     "initialization) for", [i for i in vrs if i not in self._set_real_ok])

    def set_integer(self, vrs, values):
        v = self._v
        if self._set_int_ok.issuperset(vrs):
            for i, x in zip(vrs, values):
                v[i] = int(x)
            return
        self._reject("setInteger not allowed (not an Integer parameter, or after "
                     "initialization) for", [i for i in vrs if i not in self._set_int_ok])

    def get_boolean(self, vrs):
        self._reject("getBoolean: no Boolean variables; asked for", vrs)
        return [False] * len(vrs)

    def get_string(self, vrs):
        self._reject("getString: no String variables; asked for", vrs)
        return [""] * len(vrs)

    def set_boolean(self, vrs, values):
        self._reject("setBoolean: no Boolean variables; asked for", vrs)

    def set_string(self, vrs, values):
        self._reject("setString: no String variables; asked for", vrs)

    # --- FMU state --------------------------------------------------------------
    def _get_fmu_state(self):
        try:
            state = {"model": type(self).__name__, "v": list(self._v), "phase": self._phase,
                     "failed": self._failed, "t_start": self._t_start, "t_end": self._t_end}
            if self._phase >= PHASE_STEP and not self._failed:
                state["internal"] = self.save_internal()
            return state
        except Exception as exc:
            self.log(f"{self._source}: cannot save the FMU state: {exc!r}", Fmi2Status.error)
            return {"invalid": repr(exc)}

    def _set_fmu_state(self, state):
        try:
            if "invalid" in state:
                raise ValueError(f"the FMU state is invalid ({state['invalid']})")
            if state.get("model") != type(self).__name__ or len(state["v"]) != len(self._v):
                raise ValueError(f"the FMU state is of model {state.get('model')!r}, "
                                 f"not {type(self).__name__}")
            old_params = [self._v[i] for i in self._params]
            was_ready = self._phase >= PHASE_STEP and not self._failed
            self._v[:] = state["v"]
            self._phase = int(state["phase"])
            self._t_start = float(state["t_start"])
            t_end = state.get("t_end")   # the next doStep continues the restored time
            self._t_end = None if t_end is None else float(t_end)
            self._failed = bool(state["failed"])
            if "internal" in state:
                if not was_ready or old_params != [self._v[i] for i in self._params]:
                    self.apply_parameters()
                self.restore_internal(state["internal"])
            self._update_settable()
        except Exception as exc:
            self.fail(f"cannot restore the FMU state: {exc}")

    @staticmethod
    def _fmu_state_to_bytes(state):
        return state_to_bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data):
        return state_from_bytes(data, "v")

    # --- to be implemented ------------------------------------------------------
    def declare(self):
        raise NotImplementedError

    def apply_parameters(self):
        raise NotImplementedError

    def step(self, t, h):
        raise NotImplementedError

    def save_internal(self):
        return {}

    def restore_internal(self, d):
        pass


class PlantSlave(SlaveBase):
    """The plant FMU: :class:`hydroservo.plant.Plant` stepped by doStep.

    The plant state is (Plant.y, Plant.mode); ``doStep(t, h)`` advances it by
    h with u held (Plant with Ts = h; ``n_sub`` 0 = :func:`plant.substeps`).
    Parameters are applied at exitInitializationMode.  Subclasses may add
    plant-vector slots (:meth:`plant_slots`) and post-process the outputs
    (:meth:`publish`).
    """

    output_descriptions = {
        "x": "piston position (0 = cap-end stop)",
        "v": "piston velocity",
        "p1": "pressure side 1 (cap end) at the transducer, gauge",
        "p2": "pressure side 2 (rod end) at the transducer, gauge",
        "F": "fluid force F = p1*A1 - p2*A2, eq. (5)",
    }

    def declare(self):
        from hydroservo.plant import Plant, equilibrium_pressures
        nom = nominal_values()
        P = plant_vector_from({}, "nominal rig")
        pe1, pe2 = equilibrium_pressures(P)
        x, v, p1, p2, F = Plant(P, Ts=DEFAULT_STEP).outputs()
        self.vr_u = self.input("u", 0.0, "1", "valve command, normalised to [-1, 1] "
                               "(saturated at +-u_max), held over the step")
        d = self.output_descriptions
        self.vr_out = [self.output(name, val, unit, d[name]) for name, val, unit in
                       (("x", x, "m"), ("v", v, "m/s"), ("p1", p1, "Pa"), ("p2", p2, "Pa"),
                        ("F", F, "N"))]
        self.declare_outputs()
        for key in PLANT_RIG_KEYS:
            self.parameter(key, nom[key])
        for key in NUMERIC_KEYS:
            self.parameter(key, float(P[PLANT_INDEX[key]]))
        self.parameter("n_sub", 0, integer=True,
                       description="RK4 sub-steps per communication step (0 = automatic, "
                                   "hydroservo.plant.substeps)")
        self.parameter("x0", 0.5 * nom["stroke"], "m", "initial piston position, in [0, stroke]")
        self.parameter("v0", 0.0, "m/s", "initial piston velocity")
        for i, pe in ((1, pe1), (2, pe2)):
            self.parameter(f"p{i}_0", pe, "Pa", f"initial pressure side {i} (default: the nominal "
                                                f"rig's equilibrium, plant.equilibrium_pressures)")
        self.declare_parameters(P)
        self._plant = None
        self._h = None

    def declare_outputs(self):
        """More outputs (subclasses)."""

    def declare_parameters(self, P):
        """More parameters (subclasses); P is the nominal plant vector."""

    def plant_slots(self):
        """Plant-vector slots set from parameters beyond the rig keys."""
        return self.values(NUMERIC_KEYS)

    def apply_parameters(self):
        from hydroservo.plant import Plant
        src = self._source
        P = plant_vector_from(self.values(PLANT_RIG_KEYS), src, **self.plant_slots())
        n_sub = self.value("n_sub")
        check_range(src, "n_sub", n_sub, 0, MAX_SUBSTEPS)
        self._n_sub_param = n_sub
        self._plant = Plant(P, Ts=DEFAULT_STEP, n_sub=n_sub or None,
                            **self.values(("x0", "v0", "p1_0", "p2_0")))
        self._h = DEFAULT_STEP
        self.publish()

    def _set_h(self, h):
        from hydroservo.plant import substeps
        pl = self._plant
        pl.Ts = h
        pl.n_sub = self._n_sub_param or substeps(pl.P, h)
        self._h = h

    def publish(self):
        """Set the outputs from the plant's state."""
        v = self._v
        vx, vv, vp1, vp2, vF = self.vr_out
        x, vel, p1, p2, F = self._plant.outputs()
        v[vx] = x
        v[vv] = vel
        v[vp1] = p1
        v[vp2] = p2
        v[vF] = F

    def step(self, t, h):
        if h != self._h:
            check_positive(None, step_size=h)
            self._set_h(h)
        self._plant.step(self._v[self.vr_u])
        self.publish()

    def save_internal(self):
        y, mode = self._plant.state
        return {"y": tolist(y), "mode": mode, "h": self._h}

    def restore_internal(self, d):
        self._plant.state = (d["y"], d["mode"])
        self._set_h(d["h"])
        self.publish()
