"""NonlinearController: the paper's nonlinear law, eqs. (7), (10), (16), as an
FMI 2.0 co-simulation FMU (pythonfmu).

A thin wrapper of :func:`hydroservo.controller.control`.  In ``doStep(t, h)``
the command u_k is computed from the inputs set for time t (measured x, p1,
p2 and the references at t) and is the output ``u`` from then on (the
bench's sampled-data convention, docs/INTERFACES.md).  The controller's
sampling period is the communication step h.  It carries its own copy of the
model parameters (rig keys), separate from the plant's.
"""
import math

import hydroservo_fmi2 as f2
import hydroservo_fmu as fs
from hydroservo import controller as ctl
from hydroservo.controller import C_TS, S_AHAT, S_F, S_FD, S_VHAT, control
from hydroservo.jit import zeros

f2.hold_globals(globals())  # pythonfmu 0.7.0 findClass refcount bug (see hydroservo_fmi2)

#: The controller's Coulomb friction estimate (rig keys, nominal values).
FRICTION_KEYS = ("coulomb_pos", "coulomb_neg")
#: Rig keys of the controller's model copy: the plant's rig keys
#: (hydroservo.parameters.PLANT_RIG_KEYS) but friction, which the controller
#: models by its own estimate (FRICTION_KEYS and the table).
MODEL_KEYS = tuple(k for k in fs.PLANT_RIG_KEYS if k not in FRICTION_KEYS + ("viscous",))
#: Settings of hydroservo.controller.DEFAULTS that the nonlinear law uses.
SETTINGS = fs.controller_settings(ctl, "nonlinear")


class NonlinearController(f2.SlaveBase):
    description = "Nonlinear force/position controller of Sohl & Bobrow 1999, eqs. (10), (16)"

    def declare(self):
        nom = fs.nominal_values()
        inp = self.input
        self.vr_in = [
            inp("x", 0.5 * nom["stroke"], "m", "measured piston position"),
            inp("p1", 0.0, "Pa", "measured pressure side 1 (gauge)"),
            inp("p2", 0.0, "Pa", "measured pressure side 2 (gauge)"),
        ]
        self.vr_ref = [
            inp("x_ref", 0.5 * nom["stroke"], "m", "reference position"),
            inp("v_ref", 0.0, "m/s", "reference velocity"),
            inp("a_ref", 0.0, "m/s2", "reference acceleration"),
            inp("j_ref", 0.0, "m/s3", "reference jerk"),
            inp("F_ref", 0.0, "N", "reference force (force law)"),
            inp("F_ref_dot", 0.0, "N/s", "rate of the reference force (force law)"),
        ]
        self.vr_u = self.output("u", 0.0, "1", "valve command u_k, held until the next step")
        self.vr_vest = self.output("v_est", 0.0, "m/s", "observer's velocity estimate v_hat")
        self.vr_aest = self.output("a_est", 0.0, "m/s2", "model acceleration (F - g_hat(v_hat))/m")
        self.vr_F = self.output("F", 0.0, "N", "fluid force from the measured pressures")
        self.vr_Fd = self.output("F_d", 0.0, "N", "desired force F_d, eq. (16) (F_ref for the force law)")
        for key in MODEL_KEYS:
            unit, desc = fs.parameter_info(key)
            self.parameter(key, nom[key], unit, f"controller's model copy: {desc}")
        for st in SETTINGS:
            self.parameter(st.name, st.default, st.unit, st.description, integer=st.integer)
        for key in FRICTION_KEYS:
            unit, desc = fs.parameter_info(key)
            self.parameter(key, nom[key], unit, f"controller's Coulomb friction estimate: {desc}")
        for i, v in enumerate(ctl.DEFAULT_TABLE_V):
            self.parameter(f"g_v_{i}", v, "m/s", f"friction table: velocity of breakpoint {i} (increasing)")
        for i, f in enumerate(ctl.DEFAULT_TABLE_F):
            self.parameter(f"g_f_{i}", f, "N", f"friction table: friction force at breakpoint {i}")
        self._ref = None

    def apply_parameters(self):
        src = self._source
        rig = fs.rig_from_values(self.values(MODEL_KEYS + FRICTION_KEYS), src)
        s = self.values([st.name for st in SETTINGS])
        fs.check_settings(src, SETTINGS, s)
        fs.check_positive(src, v_eps=s["v_eps"], obs_f=s["obs_f"], dp_min=s["dp_min"])
        law, friction = s["law"], s["friction"]
        fs.check_choice(src, "law", law, (ctl.POSITION, ctl.FORCE))
        fs.check_choice(src, "friction", friction, (ctl.G_NONE, ctl.G_COULOMB, ctl.G_TABLE))
        table_v = [self.value(f"g_v_{i}") for i in range(ctl.N_TABLE)]
        table_f = [self.value(f"g_f_{i}") for i in range(ctl.N_TABLE)]
        fs.check_finite(src, **{f"g_v_{i}": v for i, v in enumerate(table_v)},
                        **{f"g_f_{i}": f for i, f in enumerate(table_f)})
        self._Pc = ctl.controller_vector(rig, table_v=table_v, table_f=table_f, **s)
        self._h = fs.DEFAULT_STEP
        self._Pc[C_TS] = self._h
        self._cs = ctl.new_state()
        self._ref = zeros(7)

    def step(self, t, h):
        Pc = self._Pc
        if h != self._h:
            fs.check_positive(None, step_size=h)
            Pc[C_TS] = self._h = h
        v = self._v
        ref = self._ref
        r0, r1, r2, r3, r4, r5 = self.vr_ref
        ref[0] = v[r0]
        ref[1] = v[r1]
        ref[2] = v[r2]
        ref[3] = v[r3]
        ref[4] = v[r4]
        ref[5] = v[r5]
        ix, ip1, ip2 = self.vr_in
        cs = self._cs
        u = control(v[ix], v[ip1], v[ip2], ref, Pc, cs)
        if not math.isfinite(u):
            raise fs.ParameterError(
                f"command u = {u!r} from inputs x = {v[ix]!r}, p1 = {v[ip1]!r}, p2 = {v[ip2]!r}, "
                f"refs = {fs.tolist(ref)!r} (an input is not a finite number)")
        v[self.vr_u] = u
        v[self.vr_vest] = cs[S_VHAT]
        v[self.vr_aest] = cs[S_AHAT]
        v[self.vr_F] = cs[S_F]
        v[self.vr_Fd] = cs[S_FD]

    def save_internal(self):
        return {"cs": fs.tolist(self._cs), "h": self._h}

    def restore_internal(self, d):
        self._cs[:] = d["cs"]
        self._Pc[C_TS] = self._h = d["h"]
