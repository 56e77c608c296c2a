"""HydraulicPlant: the nominal plant of Sohl & Bobrow (1999) as an FMI 2.0
co-simulation FMU (pythonfmu).

A thin wrapper: the physics is :class:`hydroservo.plant.Plant` (eqs. (1)-(7),
(17), event-locating RK4).  ``doStep(t, h)`` advances the plant by h with the
valve command u held; the outputs are the state at the end of the step.
Parameters are the rig keys of ``nominal.toml`` (areas from bore and rod,
unmodelled effects off), the numerics and the initial state.
"""
from hydroservo import fmu_support as fs
from hydroservo.parameters import PLANT_INDEX
from hydroservo.plant import Plant, equilibrium_pressures, substeps


class HydraulicPlant(fs.SlaveBase):
    description = "Hydraulic servo plant (valve, chambers, piston with friction), Sohl & Bobrow 1999"

    def declare(self):
        nom = fs.nominal_values()
        P = fs.plant_vector_from({}, "nominal rig")
        pe1, pe2 = equilibrium_pressures(P)
        x, v, p1, p2, F = Plant(P).outputs()
        self.vr_u = self.input("u", 0.0, "1", "valve command, normalised to [-1, 1] "
                               "(saturated at +-u_max), held over the step")
        self.vr_out = [
            self.output("x", x, "m", "piston position (0 = cap-end stop)"),
            self.output("v", v, "m/s", "piston velocity"),
            self.output("p1", p1, "Pa", "pressure side 1 (cap end) at the transducer, gauge"),
            self.output("p2", p2, "Pa", "pressure side 2 (rod end) at the transducer, gauge"),
            self.output("F", F, "N", "fluid force F = p1*A1 - p2*A2, eq. (5)"),
        ]
        for key in fs.PLANT_RIG_KEYS:
            self.parameter(key, nom[key])
        for key in ("dp_lam", "p_floor"):
            self.parameter(key, P[PLANT_INDEX[key]])
        self.parameter("n_sub", 0, integer=True,
                       description="RK4 sub-steps per communication step (0 = automatic, "
                                   "hydroservo.plant.substeps)")
        self.parameter("x0", 0.5 * nom["stroke"], "m", "initial piston position, in [0, stroke]")
        self.parameter("v0", 0.0, "m/s", "initial piston velocity")
        self.parameter("p1_0", pe1, "Pa", "initial pressure side 1 (default: equilibrium "
                                          "pressure of the nominal rig, plant.equilibrium_pressures)")
        self.parameter("p2_0", pe2, "Pa", "initial pressure side 2 (default: equilibrium "
                                          "pressure of the nominal rig, plant.equilibrium_pressures)")
        self._plant = None
        self._h = None

    def apply_parameters(self):
        src = self._source
        P = fs.plant_vector_from(self.values(fs.PLANT_RIG_KEYS), src,
                                 **self.values(("dp_lam", "p_floor")))
        n_sub = self.value("n_sub")
        fs.check_range(src, "n_sub", n_sub, 0, fs.MAX_SUBSTEPS)
        s = self.values(("x0", "v0", "p1_0", "p2_0"))
        h = fs.DEFAULT_STEP
        self._n_sub_param = n_sub
        self._plant = Plant(P, Ts=h, n_sub=n_sub or None, **s)
        self._h = h
        self._publish()

    def _set_h(self, h):
        pl = self._plant
        pl.Ts = h
        pl.n_sub = self._n_sub_param or substeps(pl.P, h)
        self._h = h

    def _publish(self):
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
            fs.check_positive(None, step_size=h)
            self._set_h(h)
        self._plant.step(self._v[self.vr_u])
        self._publish()

    def save_internal(self):
        y, mode = self._plant.state
        return {"y": y.tolist(), "mode": mode, "h": self._h}

    def restore_internal(self, d):
        self._plant.state = (d["y"], d["mode"])
        self._set_h(d["h"])
        self._publish()
