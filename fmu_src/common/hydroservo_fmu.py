"""FMI-neutral helpers of the bench's FMUs (FMI 2.0 and FMI 3.0 alike).

No FMI package is imported here: :mod:`hydroservo_fmi2` (pythonfmu) and
:mod:`hydroservo_fmi3` (pythonfmu3) build their variables and life cycle on
these helpers, and every FMU bundles this module beside the core.

- parameter lists and defaults from the core's tables
  (:data:`hydroservo.parameters.PLANT_PARAMETERS` and its derived key lists,
  :data:`hydroservo.controller.DEFAULTS`), so a slot added to a table
  appears in the FMUs;
- validation of parameter values with one-line messages naming the value;
- the FMU state as compact JSON (floats round-trip exactly);
- the life cycle and time guard of co-simulation (:func:`call_refused`,
  :func:`step_refused`, :data:`MAX_STEP`): the FMI 2.0 / 3.0 state machine
  (instantiated -> initialization mode -> step mode -> terminated; reset
  returns to instantiated), contiguous communication points, and a bound on
  the communication step size h.

The module name is unique in a process (pythonfmu and pythonfmu3 find
modules by name).
"""
import json
import math

from hydroservo.errors import BenchError, ParameterError
from hydroservo.parameters import (
    EFFECT_KEYS,
    EFFECTS_OFF,
    NUMERIC_KEYS,
    PLANT_INDEX,
    PLANT_PARAMETERS,
    PLANT_RIG_KEYS,
    RIG_KEY_INFO,
    parameter_info,
    plant_vector,
)
from hydroservo.plant import check_plant_parameters
from hydroservo.rig import nominal_rig, validate_rig

__all__ = ["BenchError", "ParameterError", "PLANT_RIG_KEYS", "NUMERIC_KEYS", "EFFECT_KEYS",
           "EFFECTS_OFF", "PLANT_INDEX", "RIG_KEY_INFO", "DEFAULT_STEP", "MAX_SUBSTEPS",
           "parameter_info", "nominal_values", "rig_from_values", "plant_vector_from",
           "check_finite", "check_choice", "check_range", "check_positive",
           "state_to_bytes", "state_from_bytes", "controller_settings", "check_settings",
           "Setting", "SETTING_FAMILY", "tolist", "MAX_STEP", "PHASE_NAMES", "call_refused",
           "step_refused", "TIME_RTOL"]

#: Communication step of the DefaultExperiment (the bench's 2 ms master step).
DEFAULT_STEP = 0.002
#: Largest n_sub accepted (a typo guard: 1e5 RK4 steps per 2 ms step).
MAX_SUBSTEPS = 100000
#: Largest communication step size h accepted by doStep, s.  The plant
#: integrates a step with RK4 sub-steps whose number grows with h
#: (:func:`hydroservo.plant.substeps`); the bench steps with h = Ts (2 ms), and
#: a step above 1 s is a unit or typo error that would otherwise run for
#: minutes.  doStep with h > MAX_STEP (or h <= 0, or not finite) is refused
#: with fmi2Error / fmi3Error before anything is computed.
MAX_STEP = 1.0
#: Relative tolerance of the communication point check: doStep(t, h) must
#: have |t - t_end| <= TIME_RTOL * max(1, |t_end|), t_end the end of the last
#: step (or the start time, for the first step).
TIME_RTOL = 1e-9

#: Phases of an instance (the FMI 2.0 / 3.0 co-simulation states), by index.
PHASE_NAMES = ("instantiated", "initialization mode", "step mode", "terminated")

#: Names of the plant slots in messages (the areas are derived from bore, rod).
_PLANT_NAMES = [{"A1": "A1 (from bore)", "A2": "A2 (from bore, rod)"}.get(p.name, p.name)
                for p in PLANT_PARAMETERS]

_nominal = None


def nominal_values():
    """The shipped nominal rig's values (``{key: float}``), read once."""
    global _nominal
    if _nominal is None:
        _nominal = dict(nominal_rig().values)
    return _nominal


def rig_from_values(values, source):
    """A validated :class:`~hydroservo.rig.Rig` from (some) rig keys; the keys
    not given (sampling, sensors) come from the nominal rig."""
    vals = dict(nominal_values())
    vals.update(values)
    return validate_rig(vals, source)


def tolist(a):
    """A plain list of floats from an array or a list (the numpy-free path has lists)."""
    return [float(x) for x in a]


def plant_vector_from(values, source, **slots):
    """The plant vector P from rig keys (areas from bore/rod, effects off as
    in :meth:`Rig.plant_values`), with plant slots overridden by ``slots``."""
    pv = rig_from_values(values, source).plant_values()
    for k, v in slots.items():
        if k not in pv:
            raise KeyError(k)
        pv[k] = v
    P = plant_vector(pv)
    # checked on Python floats: the core's message shows repr(value), which
    # for a numpy scalar reads "np.float64(...)" (numpy >= 2)
    check_plant_parameters(tolist(P), _PLANT_NAMES)
    return P


def _where(source):
    return f"{source}: " if source else ""


def check_finite(source, **values):
    """Raise ParameterError naming the first non-finite value."""
    for name, val in values.items():
        if not math.isfinite(val):
            raise ParameterError(f"{_where(source)}{name} = {val!r} is not a finite number")


def check_choice(source, name, value, choices):
    """Raise ParameterError unless the Integer ``value`` is one of ``choices``."""
    if value not in choices:
        raise ParameterError(f"{_where(source)}{name} = {value!r} must be one of "
                             f"{', '.join(str(c) for c in choices)}")


def check_range(source, name, value, lo, hi):
    """Raise ParameterError unless lo <= value <= hi."""
    if not lo <= value <= hi:
        raise ParameterError(f"{_where(source)}{name} = {value!r} is outside [{lo}, {hi}]")


def check_positive(source, **values):
    """Raise ParameterError naming the first value that is not > 0."""
    for name, val in values.items():
        if not (math.isfinite(val) and val > 0.0):
            raise ParameterError(f"{_where(source)}{name} = {val!r} must be > 0")


def call_refused(call, phase, allowed):
    """None if ``call`` is allowed in ``phase`` (an index of
    :data:`PHASE_NAMES`), else the message that refuses it."""
    if phase in allowed:
        return None
    ok = " or ".join(PHASE_NAMES[p] for p in allowed)
    return (f"{call} called in state '{PHASE_NAMES[phase]}' (allowed only in {ok}); "
            f"the call is refused and changes nothing")


def step_refused(call, t, h, t_end, first):
    """None if doStep(t, h) continues the last step (ending at ``t_end``;
    ``first``: no step yet, ``t_end`` is the start time) with
    0 < h <= :data:`MAX_STEP`, else the message that refuses it."""
    if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0.0):
        return f"{call}: communication step size h = {h!r} s must be > 0"
    if h > MAX_STEP:
        return (f"{call}: communication step size h = {h!r} s is larger than the largest "
                f"accepted, {MAX_STEP!r} s (MAX_STEP, docs/INTERFACES.md): take shorter steps")
    if not (isinstance(t, (int, float)) and math.isfinite(t)
            and abs(t - t_end) <= TIME_RTOL * max(1.0, abs(t_end))):
        if first:
            return (f"{call}: currentCommunicationPoint = {t!r} s, but the first step must "
                    f"start at the start time {t_end!r} s")
        how = ("is not a finite number" if not math.isfinite(t)
               else "steps backwards" if t < t_end else "skips ahead")
        return (f"{call}: currentCommunicationPoint = {t!r} s {how}: the last step ended at "
                f"{t_end!r} s (steps must be contiguous; restore an FMU state to go back)")
    return None


def state_to_bytes(state):
    """A serialised FMU state: compact JSON (floats round-trip exactly)."""
    return json.dumps(state, separators=(",", ":")).encode("utf-8")


def state_from_bytes(data, key):
    """The FMU state of :func:`state_to_bytes`, or {"invalid": reason} (``key``
    is the entry every state of that FMU kind has)."""
    try:
        state = json.loads(data.decode("utf-8"))
        if not isinstance(state, dict) or key not in state:
            raise ValueError("not an FMU state of the bench")
        return state
    except Exception as exc:
        return {"invalid": f"cannot deserialize: {exc}"}


# --- controller settings --------------------------------------------------------------
#: Settings that only one controller family uses ("nonlinear": eqs. (10),
#: (16); "linear": P/PD); every other setting of the controller's table goes
#: into both controller FMUs.
SETTING_FAMILY = {"kF": "nonlinear", "kp": "nonlinear", "kv": "nonlinear", "law": "nonlinear",
                  "friction": "nonlinear", "v_eps": "nonlinear", "dp_min": "nonlinear",
                  "sampling": "nonlinear", "kP": "linear", "kV": "linear"}

#: Units and descriptions used when the controller module has no settings
#: table (older cores: only ``DEFAULTS``).
_FALLBACK_INFO = {
    "kF": ("1/s", "force-loop gain kF of eq. (10)"),
    "kp": ("N/m", "position gain kp of the desired force, eq. (16)"),
    "kv": ("N.s/m", "velocity gain kv of the desired force, eq. (16)"),
    "law": ("", "control law: 0 position tracking (16)+(10), 1 force tracking (10)"),
    "friction": ("", "friction estimate g_hat: 0 none, 1 Coulomb, 2 table g_v_i -> g_f_i"),
    "v_eps": ("m/s", "half-width of the linear zone of the Coulomb estimate"),
    "obs_f": ("Hz", "bandwidth of the velocity observer (both poles)"),
    "dp_min": ("Pa", "smallest pressure drop in the valve gain z of eq. (7)"),
    "kP": ("1/m", "position gain kP (valve command per metre)"),
    "kV": ("s/m", "velocity gain kV (0: P law, else PD law)"),
}


class Setting:
    """One controller setting as an FMU parameter: name, default, unit ("" for
    an Integer), description, range [lo, hi] (None: unchecked), integer."""

    __slots__ = ("name", "default", "unit", "description", "lo", "hi", "integer")

    def __init__(self, name, default, unit, description, lo=None, hi=None, integer=False):
        self.name, self.default, self.unit, self.description = name, default, unit, description
        self.lo, self.hi, self.integer = lo, hi, bool(integer)


def controller_settings(ctl, family):
    """The :class:`Setting` list of a controller family ("nonlinear" or
    "linear"), in the order of the controller module's table
    ``CONTROLLER_SETTINGS`` (name, unit, default, description, lo, hi,
    integer), or of ``DEFAULTS`` with the units above for a core without it.
    A setting added to the table appears in the FMUs of the families that use
    it (:data:`SETTING_FAMILY`; both when not listed there)."""
    table = getattr(ctl, "CONTROLLER_SETTINGS", None)
    if table is not None:
        rows = [Setting(s.name, s.default, s.unit or "", s.description, s.lo, s.hi,
                        s.integer) for s in table]
    else:
        rows = [Setting(name, default, *_FALLBACK_INFO[name], integer=isinstance(default, int))
                for name, default in ctl.DEFAULTS.items()]
    return [s for s in rows if SETTING_FAMILY.get(s.name, family) == family]


def check_settings(source, settings, values):
    """Validate controller setting values (finite; inside the table's range)."""
    for s in settings:
        val = values[s.name]
        check_finite(source, **{s.name: val})
        if s.lo is not None and s.hi is not None:
            check_range(source, s.name, val, s.lo, s.hi)
