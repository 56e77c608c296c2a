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

import numpy as np

from hydroservo import controller as ctl
from hydroservo import fmu_support as fs
from hydroservo.controller import C_TS, S_AHAT, S_F, S_FD, S_VHAT, control

fs.hold_globals(globals())  # pythonfmu 0.7.0 findClass refcount bug (see fmu_support)

#: Rig keys of the controller's model copy.
MODEL_KEYS = ("stroke", "bore", "rod", "V10", "V20", "mass", "ps", "pr", "beta",
              "c1", "c2", "c3", "c4", "u_max")
FRICTION_KEYS = ("coulomb_pos", "coulomb_neg")
SETTINGS = (("kF", "1/s", "force-loop gain kF of eq. (10)"),
            ("kp", "N/m", "position gain kp of the desired force, eq. (16)"),
            ("kv", "N.s/m", "velocity gain kv of the desired force, eq. (16)"))


class NonlinearController(fs.SlaveBase):
    description = "Nonlinear force/position controller of Sohl & Bobrow 1999, eqs. (10), (16)"

    def declare(self):
        nom = fs.nominal_values()
        d = ctl.DEFAULTS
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
        for name, unit, desc in SETTINGS:
            self.parameter(name, d[name], unit, desc)
        self.parameter("law", d["law"], integer=True,
                       description="control law: 0 position tracking (16)+(10), 1 force tracking (10)")
        self.parameter("friction", d["friction"], integer=True,
                       description="friction estimate g_hat: 0 none, 1 Coulomb, 2 table g_v_i -> g_f_i")
        for key in FRICTION_KEYS:
            unit, desc = fs.parameter_info(key)
            self.parameter(key, nom[key], unit, f"controller's Coulomb friction estimate: {desc}")
        self.parameter("v_eps", d["v_eps"], "m/s", "half-width of the linear zone of the Coulomb estimate")
        self.parameter("obs_f", d["obs_f"], "Hz", "bandwidth of the velocity observer (both poles)")
        self.parameter("dp_min", d["dp_min"], "Pa", "smallest pressure drop in the valve gain z of eq. (7)")
        for i, v in enumerate(ctl.DEFAULT_TABLE_V):
            self.parameter(f"g_v_{i}", v, "m/s", f"friction table: velocity of breakpoint {i} (increasing)")
        for i, f in enumerate(ctl.DEFAULT_TABLE_F):
            self.parameter(f"g_f_{i}", f, "N", f"friction table: friction force at breakpoint {i}")
        self._ref = None

    def apply_parameters(self):
        src = self._source
        rig = fs.rig_from_values(self.values(MODEL_KEYS + FRICTION_KEYS), src)
        s = self.values(("kF", "kp", "kv", "v_eps", "obs_f", "dp_min"))
        fs.check_finite(src, **s)
        fs.check_positive(src, v_eps=s["v_eps"], obs_f=s["obs_f"], dp_min=s["dp_min"])
        law, friction = self.value("law"), self.value("friction")
        fs.check_choice(src, "law", law, (ctl.POSITION, ctl.FORCE))
        fs.check_choice(src, "friction", friction, (ctl.G_NONE, ctl.G_COULOMB, ctl.G_TABLE))
        table_v = [self.value(f"g_v_{i}") for i in range(ctl.N_TABLE)]
        table_f = [self.value(f"g_f_{i}") for i in range(ctl.N_TABLE)]
        fs.check_finite(src, **{f"g_v_{i}": v for i, v in enumerate(table_v)},
                        **{f"g_f_{i}": f for i, f in enumerate(table_f)})
        self._Pc = ctl.controller_vector(rig, law=law, friction=friction, table_v=table_v,
                                         table_f=table_f, **s)
        self._h = fs.DEFAULT_STEP
        self._Pc[C_TS] = self._h
        self._cs = ctl.new_state()
        self._ref = np.zeros(7)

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
                f"refs = {ref.tolist()!r} (an input is not a finite number)")
        v[self.vr_u] = u
        v[self.vr_vest] = cs[S_VHAT]
        v[self.vr_aest] = cs[S_AHAT]
        v[self.vr_F] = cs[S_F]
        v[self.vr_Fd] = cs[S_FD]

    def save_internal(self):
        return {"cs": self._cs.tolist(), "h": self._h}

    def restore_internal(self, d):
        self._cs[:] = d["cs"]
        self._Pc[C_TS] = self._h = d["h"]
