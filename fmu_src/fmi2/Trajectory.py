"""Trajectory: the reference signals of the paper's experiments as an FMI 2.0
co-simulation FMU (pythonfmu).

A thin wrapper of :func:`hydroservo.trajectory.evaluate`.  The outputs are
the references at the current time: at exitInitializationMode they are
evaluated at the start time, after ``doStep(t, h)`` at t + h.
"""
import hydroservo_fmi2 as f2
import hydroservo_fmu as fs
from hydroservo import trajectory as tr
from hydroservo.jit import zeros

f2.hold_globals(globals())  # pythonfmu 0.7.0 findClass refcount bug (see hydroservo_fmi2)

KINDS = (tr.SINE, tr.STEPS, tr.FORCE_SINE)
OUTPUT_INFO = {
    "x_ref": ("m", "reference position"),
    "v_ref": ("m/s", "reference velocity"),
    "a_ref": ("m/s2", "reference acceleration"),
    "j_ref": ("m/s3", "reference jerk"),
    "F_ref": ("N", "reference force (force sine)"),
    "F_ref_dot": ("N/s", "rate of the reference force"),
    "u_ref": ("1", "valve-command signal (offset plus chirp) for open-loop runs"),
}


class Trajectory(f2.SlaveBase):
    description = "Reference trajectories (sine, smooth moves, force sine, command chirp)"

    def declare(self):
        nom = fs.nominal_values()
        x0 = 0.5 * nom["stroke"]
        self._out = zeros(tr.N_OUT)
        defaults = dict(kind=tr.SINE, x0=x0, amp=0.1, freq=1.0, f0=0.0, famp=1000.0, ffreq=1.0,
                        n_moves=0, u_off=0.0, u_amp=0.0, u_f0=0.0, u_f1=0.0, u_T=0.0)
        self._Pt = tr.sine(x0, defaults["amp"], defaults["freq"])
        tr.evaluate(0.0, self._Pt, self._out)
        self.vr_out = [self.output(name, float(val), *OUTPUT_INFO[name])
                       for name, val in zip(tr.OUTPUTS, self._out)]
        assert self.vr_out == list(range(tr.N_OUT))
        P = self.parameter
        P("kind", defaults["kind"], integer=True,
          description="trajectory kind: 0 position sine, 1 smooth moves, 2 force sine")
        P("x0", x0, "m", "centre / start position")
        P("amp", defaults["amp"], "m", "sine amplitude (kind 0)")
        P("freq", defaults["freq"], "Hz", "sine frequency (kind 0)")
        P("f0", defaults["f0"], "N", "force offset (kind 2)")
        P("famp", defaults["famp"], "N", "force amplitude (kind 2)")
        P("ffreq", defaults["ffreq"], "Hz", "force frequency (kind 2)")
        P("n_moves", 0, integer=True, description=f"number of moves used (kind 1), 0..{tr.MAX_MOVES}")
        for i in range(tr.MAX_MOVES):
            P(f"move_t_{i}", float(i), "s", f"start time of move {i}")
            P(f"move_d_{i}", 0.0, "m", f"distance of move {i}")
            P(f"move_T_{i}", 1.0, "s", f"rise time of move {i} (> 0)")
        P("u_off", 0.0, "1", "valve-command offset of u_ref")
        P("u_amp", 0.0, "1", "valve-command chirp amplitude of u_ref (0: no chirp)")
        P("u_f0", 0.0, "Hz", "chirp start frequency")
        P("u_f1", 0.0, "Hz", "chirp end frequency")
        P("u_T", 0.0, "s", "chirp duration (then held at u_f1)")
        P("u_prbs", 0.0, "1", "amplitude of the pseudo-random binary signal added to u_ref (0: none)")
        P("u_prbs_dt", 0.0, "s", "switching interval of the PRBS")

    def apply_parameters(self):
        src = self._source
        kind, n = self.value("kind"), self.value("n_moves")
        fs.check_choice(src, "kind", kind, KINDS)
        fs.check_range(src, "n_moves", n, 0, tr.MAX_MOVES)
        reals = self.values([self.vars[vr].name for vr in self._params
                             if vr in self._real])
        fs.check_finite(src, **reals)
        g = reals
        if kind == tr.SINE:
            Pt = tr.sine(g["x0"], g["amp"], g["freq"])
        elif kind == tr.FORCE_SINE:
            Pt = tr.force_sine(g["x0"], g["f0"], g["famp"], g["ffreq"])
        else:
            Pt = tr.moves(g["x0"], [(g[f"move_t_{i}"], g[f"move_d_{i}"], g[f"move_T_{i}"])
                                    for i in range(n)])
        self._Pt = tr.with_command(Pt, g["u_off"], g["u_amp"], g["u_f0"], g["u_f1"], g["u_T"],
                                   g["u_prbs"], g["u_prbs_dt"])
        self._t = self._t_start
        self._publish()

    def _publish(self):
        out = self._out
        tr.evaluate(self._t, self._Pt, out)
        self._v[0:tr.N_OUT] = fs.tolist(out)

    def step(self, t, h):
        # on the sample grid t_start + k*h exactly (t + h accumulates rounding)
        self._t = self._t_start + round((t + h - self._t_start) / h) * h
        self._publish()

    def save_internal(self):
        return {"t": self._t}

    def restore_internal(self, d):
        self._t = d["t"]
        self._publish()
