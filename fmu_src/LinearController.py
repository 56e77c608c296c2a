"""LinearController: the P and PD position laws (section VIII.B) as an FMI 2.0
co-simulation FMU (pythonfmu).

A thin wrapper of :func:`hydroservo.controller.control` with the law
``P_LAW`` (kV = 0) or ``PD_LAW``: u = -kP (x - x_ref) - kV (v_hat - v_ref)
+ u_ref, saturated at +-u_max; v_hat from the controller's observer (no model
acceleration).  u_k is computed in ``doStep(t, h)`` from the inputs set for
time t; the sampling period is the communication step h.
"""
import math

import numpy as np

from hydroservo import controller as ctl
from hydroservo import fmu_support as fs
from hydroservo.controller import C_TS, S_VHAT, control

fs.hold_globals(globals())  # pythonfmu 0.7.0 findClass refcount bug (see fmu_support)


class LinearController(fs.SlaveBase):
    description = "P/PD position controller (Sohl & Bobrow 1999, section VIII.B)"

    def declare(self):
        nom = fs.nominal_values()
        d = ctl.DEFAULTS
        self.vr_x = self.input("x", 0.5 * nom["stroke"], "m", "measured piston position")
        self.vr_xref = self.input("x_ref", 0.5 * nom["stroke"], "m", "reference position")
        self.vr_vref = self.input("v_ref", 0.0, "m/s", "reference velocity (PD law)")
        self.vr_uref = self.input("u_ref", 0.0, "1", "feed-forward valve command (open-loop tests)")
        self.vr_u = self.output("u", 0.0, "1", "valve command u_k, held until the next step")
        self.vr_vest = self.output("v_est", 0.0, "m/s", "observer's velocity estimate v_hat")
        self.parameter("kP", d["kP"], "1/m", "position gain kP (valve command per metre)")
        self.parameter("kV", d["kV"], "s/m", "velocity gain kV (0: P law, else PD law)")
        unit, desc = fs.parameter_info("u_max")
        self.parameter("u_max", nom["u_max"], unit, desc)
        self.parameter("obs_f", d["obs_f"], "Hz", "bandwidth of the velocity observer (both poles)")

    def apply_parameters(self):
        src = self._source
        s = self.values(("kP", "kV", "obs_f"))
        fs.check_finite(src, **s)
        fs.check_positive(src, obs_f=s["obs_f"])
        rig = fs.rig_from_values({"u_max": self.value("u_max")}, src)
        law = ctl.P_LAW if s["kV"] == 0.0 else ctl.PD_LAW
        self._Pc = ctl.controller_vector(rig, law=law, **s)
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
        ref[0] = v[self.vr_xref]
        ref[1] = v[self.vr_vref]
        ref[6] = v[self.vr_uref]
        cs = self._cs
        u = control(v[self.vr_x], 0.0, 0.0, ref, Pc, cs)
        if not math.isfinite(u):
            raise fs.ParameterError(
                f"command u = {u!r} from inputs x = {v[self.vr_x]!r}, refs = "
                f"{ref.tolist()!r} (an input is not a finite number)")
        v[self.vr_u] = u
        v[self.vr_vest] = cs[S_VHAT]

    def save_internal(self):
        return {"cs": self._cs.tolist(), "h": self._h}

    def restore_internal(self, d):
        self._cs[:] = d["cs"]
        self._Pc[C_TS] = self._h = d["h"]
