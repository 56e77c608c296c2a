"""LinearController: the P and PD position laws (section VIII.B) as an FMI 2.0
co-simulation FMU (pythonfmu).

A thin wrapper of :func:`hydroservo.controller.control` with the law
``P_LAW`` (kV = 0) or ``PD_LAW``: u = -kP (x - x_ref) - kV (v_hat - v_ref)
+ u_ref, saturated at +-u_max; v_hat from the controller's observer (no model
acceleration).  u_k is computed in ``doStep(t, h)`` from the inputs set for
time t; the sampling period is the communication step h.
"""
import math

import hydroservo_fmi2 as f2
import hydroservo_fmu as fs
from hydroservo import controller as ctl
from hydroservo.controller import C_TS, S_VHAT, control
from hydroservo.jit import zeros

f2.hold_globals(globals())  # pythonfmu 0.7.0 findClass refcount bug (see hydroservo_fmi2)

#: Settings of hydroservo.controller.DEFAULTS that the P/PD laws use.
SETTINGS = fs.controller_settings(ctl, "linear")


class LinearController(f2.SlaveBase):
    description = "P/PD position controller (Sohl & Bobrow 1999, section VIII.B)"

    def declare(self):
        nom = fs.nominal_values()
        self.vr_x = self.input("x", 0.5 * nom["stroke"], "m", "measured piston position")
        self.vr_xref = self.input("x_ref", 0.5 * nom["stroke"], "m", "reference position")
        self.vr_vref = self.input("v_ref", 0.0, "m/s", "reference velocity (PD law)")
        self.vr_uref = self.input("u_ref", 0.0, "1", "feed-forward valve command (open-loop tests)")
        self.vr_u = self.output("u", 0.0, "1", "valve command u_k, held until the next step")
        self.vr_vest = self.output("v_est", 0.0, "m/s", "observer's velocity estimate v_hat")
        for st in SETTINGS:
            self.parameter(st.name, st.default, st.unit, st.description, integer=st.integer)
        unit, desc = fs.parameter_info("u_max")
        self.parameter("u_max", nom["u_max"], unit, desc)

    def apply_parameters(self):
        src = self._source
        s = self.values([st.name for st in SETTINGS])
        fs.check_settings(src, SETTINGS, s)
        fs.check_positive(src, obs_f=s["obs_f"])
        rig = fs.rig_from_values({"u_max": self.value("u_max")}, src)
        law = ctl.P_LAW if s["kV"] == 0.0 else ctl.PD_LAW
        self._Pc = ctl.controller_vector(rig, law=law, **s)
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
        ref[0] = v[self.vr_xref]
        ref[1] = v[self.vr_vref]
        ref[6] = v[self.vr_uref]
        cs = self._cs
        u = control(v[self.vr_x], 0.0, 0.0, ref, Pc, cs)
        if not math.isfinite(u):
            raise fs.ParameterError(
                f"command u = {u!r} from inputs x = {v[self.vr_x]!r}, refs = "
                f"{fs.tolist(ref)!r} (an input is not a finite number)")
        v[self.vr_u] = u
        v[self.vr_vest] = cs[S_VHAT]

    def save_internal(self):
        return {"cs": fs.tolist(self._cs), "h": self._h}

    def restore_internal(self, d):
        self._cs[:] = d["cs"]
        self._Pc[C_TS] = self._h = d["h"]
