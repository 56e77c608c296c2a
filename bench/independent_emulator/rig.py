"""An emulated rig: nominal values with tolerances, effects and transducers, run through the lab's scenarios.

:class:`IndependentRig` turns a nominal rig (``hydroservo.rig``), a
per-parameter tolerance, effect settings (:mod:`.effects`) and transducer
settings (:class:`Transducers`) into the plant vector ``plant`` and the
acquisition vector ``acq`` of :mod:`.layout`, and runs a scenario of the
bench (``bench.experiment.scenarios``) with the bench's controller on it.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from . import layout as L
from .effects import apply_effects
from .loop import simulate

#: fine RK4 steps per 2 ms sample (h = 50 us)
N_SUB = 40
#: plant values that get the nuisance tolerance (the areas, not bore and rod: an area is the parameter)
TOLERANCED = ("A1", "A2", "V10", "V20", "mass", "ps", "beta", "c1", "c2", "c3", "c4",
              "coulomb_pos", "coulomb_neg")


@dataclass
class Transducers:
    """Transducer and acquisition properties (SI units)."""

    x_noise: float = 5e-6          # m, position noise (std)
    p_noise: float = 2e3           # Pa, pressure noise (std)
    hum: tuple = ()                # ((frequency Hz, amplitude Pa, phase rad), ...) on both pressures
    gains: tuple = (1.0, 1.0, 1.0)     # x, p1, p2
    offsets: tuple = (0.0, 0.0, 0.0)   # m, Pa, Pa
    p_range: tuple = (-2.6e5, 22.8e6)  # Pa, output range of the pressure channels (clipping)
    bits: int = 16
    realistic: bool = False

    @classmethod
    def lab(cls, rng):
        """Clean lab transducers: little noise, offsets and gains well inside spec."""
        return cls(x_noise=float(rng.uniform(3e-6, 8e-6)), p_noise=float(rng.uniform(1.5e3, 3e3)),
                   gains=(1.0 + float(rng.uniform(-5e-4, 5e-4)), 1.0 + float(rng.uniform(-2e-3, 2e-3)),
                          1.0 + float(rng.uniform(-2e-3, 2e-3))),
                   offsets=(float(rng.uniform(-2e-5, 2e-5)), float(rng.uniform(-5e3, 5e3)),
                            float(rng.uniform(-5e3, 5e3))))

    @classmethod
    def realistic_set(cls, rng):
        """Transducers as a real rig has them: noise, mains hum with harmonics, offsets,
        gain errors inside spec (0.5 %), an output range that clips (-1 bar to 70/100/207 bar
        transducers, +-1.5 % of span beyond)."""
        f = 50.0 + float(rng.uniform(-0.05, 0.05))
        a1 = float(rng.uniform(10e3, 15e3))
        hum = [(f, a1, float(rng.uniform(0, 2 * math.pi)))]
        for k in (2, 3):
            hum.append((k * f, a1 * float(rng.uniform(0.1, 0.5)), float(rng.uniform(0, 2 * math.pi))))
        top = float(rng.choice([7.0e6, 10.0e6, 20.7e6]))
        span = top + 1e5
        return cls(x_noise=30e-6, p_noise=8e3, hum=tuple(hum),
                   gains=(1.0 + float(rng.uniform(-1e-3, 1e-3)), 1.0 + float(rng.uniform(-5e-3, 5e-3)),
                          1.0 + float(rng.uniform(-5e-3, 5e-3))),
                   offsets=(float(rng.uniform(-1e-4, 1e-4)), float(rng.uniform(-25e3, 25e3)),
                            float(rng.uniform(-25e3, 25e3))),
                   p_range=(-1e5 - 0.015 * span, top + 0.015 * span), realistic=True)

    def describe(self):
        """The settings as a JSON-able dict."""
        return {"x_noise": self.x_noise, "p_noise": self.p_noise, "hum": [list(h) for h in self.hum],
                "gains": list(self.gains), "offsets": list(self.offsets), "p_range": list(self.p_range),
                "bits": self.bits, "realistic": self.realistic}


@dataclass
class IndependentRig:
    """One emulated rig: ``IndependentRig(rig, effects, transducers, seed, tolerance)``.

    ``effects``: {name: {setting: value}} as drawn by :func:`.effects.draw`;
    ``tolerance``: half-width of the uniform nuisance deviation of every
    toleranced rig value (0.01-0.03 in the blind test).
    """

    rig: object
    effects: dict = field(default_factory=dict)
    transducers: Transducers = field(default_factory=Transducers)
    seed: int = 0
    tolerance: float = 0.0
    exact_sensors: bool = False

    def __post_init__(self):
        rng = np.random.default_rng(self.seed)
        vals = dict(self.rig.values)
        vals["A1"] = math.pi * vals["bore"] ** 2 / 4.0
        vals["A2"] = math.pi * (vals["bore"] ** 2 - vals["rod"] ** 2) / 4.0
        self.deviations = {}
        for k in TOLERANCED:
            d = float(rng.uniform(-self.tolerance, self.tolerance)) if self.tolerance else 0.0
            self.deviations[k] = d
            vals[k] = vals[k] * (1.0 + d)
        self.true_values = vals
        self.plant = self._nominal_plant(vals)
        self.acq = self._acquisition()
        apply_effects(self.effects, self.plant, self.acq, vals)
        self._noise_seed = int(rng.integers(1 << 31))

    @staticmethod
    def _nominal_plant(v):
        P = np.zeros(L.N_P)
        P[L.STROKE] = v["stroke"]
        P[L.A1], P[L.A2] = v["A1"], v["A2"]
        P[L.V10], P[L.V20], P[L.MASS] = v["V10"], v["V20"], v["mass"]
        P[L.PS], P[L.PR], P[L.BETA] = v["ps"], v["pr"], v["beta"]
        P[L.C1], P[L.C2], P[L.C3], P[L.C4] = v["c1"], v["c2"], v["c3"], v["c4"]
        P[L.U_MAX] = v["u_max"]
        P[L.FC_POS], P[L.FC_NEG], P[L.VISCOUS] = v["coulomb_pos"], v["coulomb_neg"], v["viscous"]
        P[L.FS_POS], P[L.FS_NEG] = v["coulomb_pos"], v["coulomb_neg"]
        P[L.DP_T] = 1.0e5
        P[L.P_FLOOR] = -1.0e5
        P[L.STOP_K], P[L.STOP_C] = 1e9, 1e6
        P[L.P_ATM] = 1.01325e5
        P[L.AIR_N] = 1.0
        return P

    def _acquisition(self):
        S = np.zeros(L.N_S)
        tr = self.transducers
        v = self.true_values
        S[L.S_XNL_LEN] = 1.0
        S[L.S_GX], S[L.S_G1], S[L.S_G2] = (1.0, 1.0, 1.0) if self.exact_sensors else tr.gains
        S[L.S_OX], S[L.S_O1], S[L.S_O2] = (0.0, 0.0, 0.0) if self.exact_sensors else tr.offsets
        S[L.S_X_LO], S[L.S_X_HI] = (-1e9, 1e9) if self.exact_sensors else (0.0, v["position_range"])
        S[L.S_P_LO], S[L.S_P_HI] = (-1e12, 1e12) if self.exact_sensors else tr.p_range
        if not self.exact_sensors:
            S[L.S_QX] = v["position_range"] / 2 ** tr.bits
            S[L.S_QP] = v["pressure_range"] / 2 ** tr.bits
        return S

    @property
    def P(self):
        """The rig's true nominal values in the core's plant-vector layout (for parameter checks)."""
        vals = dict(self.rig.plant_values())
        v = self.true_values
        vals.update(A1=self.plant[L.A1], A2=self.plant[L.A2], V10=v["V10"], V20=v["V20"], mass=v["mass"],
                    ps=v["ps"], beta=self.plant[L.BETA], c1=self.plant[L.C1], c2=self.plant[L.C2],
                    c3=self.plant[L.C3], c4=self.plant[L.C4], coulomb_pos=self.plant[L.FC_POS],
                    coulomb_neg=self.plant[L.FC_NEG], breakaway_pos=self.plant[L.FC_POS],
                    breakaway_neg=self.plant[L.FC_NEG])
        from hydroservo.parameters import plant_vector
        return plant_vector(vals)

    def initial_state(self, scenario):
        """At rest at the scenario's x0, pressures as the lab procedure starts them."""
        y0 = scenario.initial_state(self.P)
        y = np.zeros(L.N_Y)
        y[L.X], y[L.V], y[L.P1], y[L.P2] = y0[0], 0.0, y0[2], y0[3]
        y[L.PSN] = self.plant[L.PS]
        y[L.CA1] = y[L.CB1] = y[L.P1]
        y[L.CA2] = y[L.CB2] = y[L.P2]
        y[L.X2] = y[L.X]
        return y

    def run(self, scenario, controller_rig=None):
        """Run a bench scenario; returns (record in hydroservo.closed_loop.COLUMNS layout, truth)."""
        rig = controller_rig or self.rig
        Ts = rig.Ts
        n = scenario.n_samples(Ts)
        Pc = scenario.controller_vector(rig)
        Pt = scenario.trajectory_vector()
        noise, hum = self._noise(scenario.name, n, Ts)
        aa = (self.acq[L.S_AA_WN], self.acq[L.S_AA_ZETA]) if self.acq[L.S_AA_ON] else (0.0, 0.7)
        rec, truth, _ = simulate(self.plant, self.acq, Pc, Pt, self.initial_state(scenario), n, Ts,
                                 N_SUB, aa, noise, hum)
        return rec, truth

    def _noise(self, name, n, Ts):
        if self.exact_sensors:
            return np.zeros((n, 3)), np.zeros((n, 2))
        tr = self.transducers
        rng = np.random.default_rng([self._noise_seed, sum(map(ord, name))])
        noise = rng.standard_normal((n, 3)) * np.array([tr.x_noise, tr.p_noise, tr.p_noise])
        t = np.arange(n) * Ts
        hum = np.zeros((n, 2))
        for f, a, ph in tr.hum:
            hum[:, 0] += a * np.sin(2 * np.pi * f * t + ph)
            hum[:, 1] += a * np.sin(2 * np.pi * f * t + ph + 0.3)
        return noise, hum

    def describe(self):
        """Everything that was drawn, JSON-able (what withheld.json keeps)."""
        return {"effects": self.effects, "tolerance": self.tolerance, "deviations": self.deviations,
                "transducers": self.transducers.describe(), "seed": self.seed}
