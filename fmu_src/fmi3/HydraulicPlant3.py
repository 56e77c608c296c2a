"""HydraulicPlant3: the nominal plant of Sohl & Bobrow (1999) as an FMI 3.0
co-simulation FMU (pythonfmu3).

The physics of the FMI 2.0 HydraulicPlant, unchanged: ``doStep(t, h)``
advances :class:`hydroservo.plant.Plant` by h with the valve command u held
(RK4 sub-steps with located friction events, ``n_sub`` 0 = automatic); the
outputs are the state at the end of the step.  Same variable and parameter
names as HydraulicPlant (docs/INTERFACES.md), so the two generations give
the same numbers bit for bit.
"""
import hydroservo_fmu as fs
from hydroservo_fmi3 import F_DESCRIPTION, OUTPUTS, Float64, Fmi3Causality, Fmi3Initial, Fmi3Variability, PlantBase3
from pythonfmu3 import Fmi3SlaveBase
from pythonfmu3.cosimulation import CoSimulation


class HydraulicPlant3(PlantBase3, Fmi3SlaveBase, CoSimulation):

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = ("Hydraulic servo plant (valve, chambers, piston with friction), "
                            "Sohl & Bobrow 1999; FMI 3.0 co-simulation")
        from hydroservo.plant import Plant
        self.declare_common()
        P = fs.plant_vector_from({}, "nominal rig")
        self._out = list(Plant(P, Ts=fs.DEFAULT_STEP).outputs())
        out = self._out
        for i, (name, unit, desc) in enumerate(OUTPUTS):
            self._register(Float64, name, lambda i=i: out[i], None, Fmi3Causality.output,
                           Fmi3Variability.continuous, desc, initial=Fmi3Initial.exact, unit=unit)
        self._register(Float64, "F", lambda: out[4], None, Fmi3Causality.output,
                       Fmi3Variability.continuous, F_DESCRIPTION, initial=Fmi3Initial.exact,
                       unit="N")
        self.declare_parameters(n_sub=True)
        self._plant = None
        self._h = None

    def build(self):
        from hydroservo.plant import Plant
        P = self.plant_vector()
        n_sub = self._pv["n_sub"]
        fs.check_range(self._source, "n_sub", n_sub, 0, fs.MAX_SUBSTEPS)
        pv = self._pv
        self._plant = Plant(P, Ts=fs.DEFAULT_STEP, n_sub=n_sub or None, x0=pv["x0"], v0=pv["v0"],
                            p1_0=pv["p1_0"], p2_0=pv["p2_0"])
        self._h = fs.DEFAULT_STEP
        self._publish()

    def _publish(self):
        self._out[:] = [float(v) for v in self._plant.outputs()]

    def _set_h(self, h):
        from hydroservo.plant import substeps
        pl = self._plant
        pl.Ts = h
        pl.n_sub = self._pv["n_sub"] or substeps(pl.P, h)
        self._h = h

    def do_step(self, current_time, step_size):
        if self.step_refused(current_time, step_size):
            return False
        try:
            if step_size != self._h:
                fs.check_positive(None, step_size=step_size)
                self._set_h(step_size)
            self._plant.step(self._u)
            self._publish()
            self.time = self._t_end = current_time + step_size
            return True
        except (fs.BenchError, ValueError) as exc:
            return self.fail(f"doStep at t = {current_time!r} s: {exc}")
        except Exception as exc:
            return self.fail(f"internal error in doStep at t = {current_time!r} s: {exc!r}")

    def save_internal(self):
        y, mode = self._plant.state
        return {"y": fs.tolist(y), "mode": mode, "h": self._h}

    def restore_internal(self, d):
        self._plant.state = (d["y"], d["mode"])
        self._set_h(d["h"])
        self._publish()
