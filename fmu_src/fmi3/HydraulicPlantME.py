"""HydraulicPlantME: the nominal plant of Sohl & Bobrow (1999) as an FMI 3.0
Model Exchange FMU (pythonfmu3).

The importer integrates the continuous states x, v, p1, p2 with its own
solver; the derivatives are :func:`hydroservo.plant.rhs` of the current
state, friction mode and held command (u saturated to +-u_max as
:func:`hydroservo.plant.advance` does).  The friction mode (+1/-1 sliding,
0 stuck: :mod:`hydroservo.friction`) is a discrete state, changed at
events.

The valve command ``u`` is a *discrete* input: importers change it only at
events and hold it in between (zero-order hold, the bench's sampled-data
convention), so the result does not depend on how a tool would interpolate
a continuous input (fmusim, fmpy and the bench agree).  At an event where u
changed, or the friction mode changed, the FMU reports
``valuesOfContinuousStatesChanged``: the right-hand side jumped there, and
the importer restarts its solver (CVode's root finder then starts afresh).

Event indicators (variables ``z_*``, in ModelStructure):

- ``z_slip``      mode*v + V_EVENT while sliding (V_EVENT = 1e-9 m/s; 1 while
  stuck): the velocity reaches zero, stick or reverse.  The offset keeps the
  indicator off zero right after a breakaway, where the piston starts at
  v = 0 with no net force (the breakaway force equals the Coulomb force):
  mode*v alone stays identically zero across that event, which stops CVode
  ("root found at and very near t");
- ``z_stop_lo``   x while sliding towards the cap end (mode -1), else 1;
- ``z_stop_hi``   stroke - x while sliding towards the rod end (mode +1), else 1;
- ``z_break_lo``  F - lo while stuck (lo = -breakaway_neg; 1 at the cap-end
  stop, where the band is open), else 1;
- ``z_break_hi``  hi - F while stuck, else 1.

(The valve's sign change needs no indicator: u changes only at events.)
Every indicator is positive between events.  In event mode
(``update_discrete_states``) the transitions are decided from the state,
as the fixed-step integrator does: sliding with mode*v <= -V_EVENT
-> v = 0 and the mode at rest (:func:`hydroservo.friction.mode_at_rest`); an
end stop crossed -> x on the stop, v = 0 (inelastic impact), mode at rest;
stuck with F on or outside the band edge -> sliding towards F.  (CVode
returns the root at the first point where the indicator has changed sign
*or is zero*; an indicator exactly zero at the restart is not reported again
when it then goes negative, so "on the edge" must count as crossed.)  While
stuck the FMU holds x and v exactly (set_continuous_states), as the
fixed-step integrator does: solver noise must not move a piston off an end
stop.
"""
import math

import hydroservo_fmu as fs
from hydroservo_fmi3 import (
    F_DESCRIPTION,
    OUTPUTS,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3Variability,
    Int32,
    PlantBase3,
    saturate,
)
from pythonfmu3 import Fmi3SlaveBase, ModelExchange

#: Nominal magnitudes of the states (the importer's absolute tolerances are
#: scaled with them): m, m/s, Pa, Pa.
NOMINALS = [0.1, 0.01, 1.0e6, 1.0e6]
INDICATORS = ("z_slip", "z_stop_lo", "z_stop_hi", "z_break_lo", "z_break_hi")
#: Offset of the slip indicator (m/s): a stick or reversal is an event when
#: mode*v falls below -V_EVENT (see the module docstring).
V_EVENT = 1e-9


class DiscreteUpdate:
    """What fmi3UpdateDiscreteStates returns.  pythonfmu3 0.3.4's C++ layer
    reads the attributes ``discreteStatesNeedUpdate`` and
    ``nominalContinuousStatesChanged``, which its own result dataclass spells
    ``discreteStateNeedsUpdate`` and ``nominalsOfContinuousStatesChanged``:
    both spellings are set here."""

    def __init__(self, values_changed):
        self.discreteStatesNeedUpdate = self.discreteStateNeedsUpdate = False
        self.terminateSimulation = False
        self.nominalContinuousStatesChanged = self.nominalsOfContinuousStatesChanged = False
        self.valuesOfContinuousStatesChanged = bool(values_changed)
        self.nextEventTimeDefined = False
        self.nextEventTime = 0.0


class HydraulicPlantME(PlantBase3, Fmi3SlaveBase, ModelExchange):

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = ("Hydraulic servo plant (valve, chambers, piston with friction), "
                            "Sohl & Bobrow 1999; FMI 3.0 Model Exchange: states x, v, p1, p2, "
                            "friction mode and end stops by event indicators")
        from hydroservo.jit import np
        from hydroservo.plant import Plant
        self.declare_common(Fmi3Variability.discrete)
        P = fs.plant_vector_from({}, "nominal rig")
        pl = Plant(P, Ts=fs.DEFAULT_STEP)
        self._P = P
        self._y = np.array(pl.y[:4], dtype=float)
        self._dy = np.zeros(4)
        self._mode = int(pl.mode)
        self._x_stuck = float(self._y[0])
        y = self._y
        self.vr_states = []
        for i, (name, unit, desc) in enumerate(OUTPUTS):
            def setter(x, i=i):
                y[i] = x
            self.vr_states.append(self._register(
                Float64, name, lambda i=i: y[i], setter, Fmi3Causality.output,
                Fmi3Variability.continuous, f"{desc} (continuous state)",
                initial=Fmi3Initial.calculated, unit=unit))
        self._register(Float64, "F", self._force, None, Fmi3Causality.output,
                       Fmi3Variability.continuous, F_DESCRIPTION, initial=Fmi3Initial.calculated,
                       unit="N")
        for i, ((name, _, _), unit) in enumerate(zip(OUTPUTS, ("m/s", "m/s2", "Pa/s", "Pa/s"))):
            self._register(Float64, f"der({name})", lambda i=i: self._derivatives()[i], None,
                           Fmi3Causality.local, Fmi3Variability.continuous,
                           f"time derivative of {name} (hydroservo.plant.rhs)",
                           initial=Fmi3Initial.calculated, unit=unit,
                           derivative=self.vr_states[i])
        self._register(Int32, "mode", lambda: self._mode, None, Fmi3Causality.local,
                       Fmi3Variability.discrete,
                       "friction mode: +1 sliding in +x, -1 sliding in -x, 0 stuck",
                       initial=Fmi3Initial.calculated)
        funcs = self._indicator_functions()
        for name, (fn, unit, desc) in zip(INDICATORS, funcs):
            self._register(Float64, name, fn, None, Fmi3Causality.local,
                           Fmi3Variability.continuous, f"event indicator: {desc}",
                           initial=Fmi3Initial.calculated, unit=unit, indicator=True)
        self.declare_parameters(n_sub=False)
        self._ready = False

    # --- physics ----------------------------------------------------------------
    def build(self):
        from hydroservo.plant import Plant
        pv = self._pv
        P = self.plant_vector()
        # Plant validates the initial state (x0 in the stroke, finite values)
        pl = Plant(P, Ts=fs.DEFAULT_STEP, x0=pv["x0"], v0=pv["v0"], p1_0=pv["p1_0"],
                   p2_0=pv["p2_0"])
        self._P = pl.P
        self._y[:] = pl.y[:4]
        self._mode = int(pl.mode)
        self._x_stuck = float(self._y[0])
        self._ready = True
        self._u_event = self._u

    def _u_sat(self):
        u = self._u
        if not math.isfinite(u):
            raise fs.ParameterError(f"valve command u = {u!r} is not a finite number")
        return saturate(u, self._P)

    def _derivatives(self):
        from hydroservo.plant import rhs
        rhs(self._y, self._mode, self._u_sat(), self._P, self._dy)
        return self._dy

    def _force(self):
        from hydroservo.plant import fluid_force
        return fluid_force(self._y, self._P)

    def _indicator_functions(self):
        from hydroservo.friction import stick_band
        from hydroservo.parameters import A1, A2, STROKE
        y = self._y

        def z_slip():
            return self._mode * y[1] + V_EVENT if self._mode != 0 else 1.0

        def z_stop_lo():
            return y[0] if self._mode < 0 else 1.0

        def z_stop_hi():
            return self._P[STROKE] - y[0] if self._mode > 0 else 1.0

        def band():
            P = self._P
            return P[A1] * y[2] - P[A2] * y[3], stick_band(y[0], P)

        def z_break_lo():
            if self._mode != 0:
                return 1.0
            F, (lo, _) = band()
            return F - lo if math.isfinite(lo) else 1.0

        def z_break_hi():
            if self._mode != 0:
                return 1.0
            F, (_, hi) = band()
            return hi - F if math.isfinite(hi) else 1.0

        return ((z_slip, "m/s", "mode*v + 1e-9 m/s while sliding, 1 while stuck"),
                (z_stop_lo, "m", "x while sliding towards the cap-end stop, else 1"),
                (z_stop_hi, "m", "stroke - x while sliding towards the rod-end stop, else 1"),
                (z_break_lo, "N", "F + breakaway_neg while stuck, else 1"),
                (z_break_hi, "N", "breakaway_pos - F while stuck, else 1"))

    # --- Model Exchange ------------------------------------------------------------------
    def get_continuous_state_derivatives(self):
        if not self._ready or self._failed:
            return [0.0] * 4
        try:
            return fs.tolist(self._derivatives())
        except Exception as exc:
            self.fail(f"derivatives at t = {self.time!r} s: {exc}")
            return [0.0] * 4

    def get_continuous_states(self):
        return fs.tolist(self._y)

    def set_continuous_states(self, values):
        y = self._y
        y[:] = values
        if self._mode == 0:
            # stuck: x and v are constants (rhs gives dx = dv = 0); the
            # integrator's Newton corrections would leave rounding noise on
            # them (1e-30 m), which at an end stop moves x off the stop and
            # closes the open side of the breakaway band (stick_band): a
            # chatter of spurious breakaway/stop events.  Hold them exactly.
            y[0] = self._x_stuck
            y[1] = 0.0

    def get_number_of_continuous_states(self):
        return 4

    def get_nominals_of_continuous_states(self, size=4):
        return list(NOMINALS)

    def get_event_indicators(self):
        if not self._ready or self._failed:
            return [1.0] * len(INDICATORS)
        try:
            return [float(self._get[vr]()) for vr in self.event_indicators]
        except Exception as exc:
            self.fail(f"event indicators at t = {self.time!r} s: {exc}")
            return [1.0] * len(INDICATORS)

    def update_discrete_states(self):
        if not self._ready or self._failed:
            return DiscreteUpdate(False)
        try:
            mode = self._mode
            changed = self._transition()
            # the right-hand side jumped (new u, new friction mode): restart the solver
            changed = changed or mode != self._mode or self._u != self._u_event
            self._u_event = self._u
            return DiscreteUpdate(changed)
        except Exception as exc:
            self.fail(f"event update at t = {self.time!r} s: {exc!r}")
            return DiscreteUpdate(False)

    def _transition(self):
        """Apply the friction / end-stop transition the state calls for; True
        if the continuous states were changed."""
        from hydroservo.friction import mode_at_rest, stick_band
        from hydroservo.parameters import A1, A2, STROKE
        P, y, m = self._P, self._y, self._mode
        F = P[A1] * y[2] - P[A2] * y[3]
        if m != 0:
            stop = None
            if m < 0 and y[0] <= 0.0:
                stop = 0.0
            elif m > 0 and y[0] >= P[STROKE]:
                stop = P[STROKE]
            if stop is not None or m * y[1] + V_EVENT <= 0.0:
                if stop is not None:
                    y[0] = stop
                else:
                    y[0] = min(max(y[0], 0.0), P[STROKE])
                y[1] = 0.0
                self._mode = int(mode_at_rest(F, y[0], P))
                self._x_stuck = float(y[0])
                return True
            return False
        # at an event the located root may sit exactly on the band edge (the
        # indicator is 0.0, not yet negative): an edge reached is left
        # (CVode would not report the crossing again from an exact zero)
        lo, hi = stick_band(y[0], P)
        if F >= hi:
            self._mode = 1
        elif F <= lo:
            self._mode = -1
        return False

    # --- FMU state -----------------------------------------------------------------------
    def save_internal(self):
        return {"y": fs.tolist(self._y), "mode": self._mode, "x_stuck": self._x_stuck}

    def restore_internal(self, d):
        self._y[:] = d["y"]
        self._mode = int(d["mode"])
        self._x_stuck = float(d.get("x_stuck", self._y[0]))
