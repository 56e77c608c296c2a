"""HydraulicRig: the rig emulator as an FMI 2.0 co-simulation FMU (pythonfmu).

HydraulicPlant's variables plus every unmodelled-effect slot of the plant
parameter vector (names and ranges from
:data:`hydroservo.parameters.PLANT_PARAMETERS`, off by default as in
:data:`~hydroservo.parameters.EFFECTS_OFF`; the line inertances and
resistances are derived, :func:`hydroservo.line.derive_line_parameters`)
and the sensors between the plant and the controller:

- the outputs ``x, p1, p2`` are measurements: the true value plus Gaussian
  noise (std ``noise_x``, ``noise_p``, seeded by ``seed``), rounded to the
  converter step range/2**adc_bits (``adc_bits`` 0: no quantisation) with
  :func:`hydroservo.closed_loop.quantise`, and delayed by ``delay`` whole
  communication steps (until the delay line is full the first sample is
  held), as in :func:`hydroservo.closed_loop.simulate_into`;
- ``F`` is the fluid force from the measured pressures (:func:`plant.fluid_force`);
- ``v`` (the rig has no velocity sensor) is the true velocity, delayed with
  the measurements;
- ``x_true, p1_true, p2_true`` are the plant's state now.

With the effects off and ideal sensors (the defaults) it equals
HydraulicPlant bit for bit.  Sub-steps: ``n_sub`` 0 (default) is automatic,
:func:`hydroservo.plant.substeps`, finer for fast effects.
"""
from collections import deque

import hydroservo_fmi2 as f2
import hydroservo_fmu as fs
from hydroservo.closed_loop import quantise
from hydroservo.jit import zeros
from hydroservo.parameters import EFFECT_KEYS, EFFECTS_OFF
from hydroservo.plant import fluid_force

f2.hold_globals(globals())  # pythonfmu 0.7.0 findClass refcount bug (see hydroservo_fmi2)
SENSOR_REALS = ("noise_x", "noise_p", "position_range", "pressure_range")


def _rng(seed, noisy, source):
    """numpy's PCG64 generator of the sensor noise (None without noise).  The
    noise needs numpy (its PCG64 and ziggurat normals define the numbers);
    everything else of this FMU runs without it."""
    try:
        import numpy as np
    except ImportError:
        if noisy:
            raise fs.ParameterError(f"{source}: sensor noise (noise_x, noise_p > 0) needs numpy, "
                                    "which this Python does not have; set them to 0") from None
        return None
    return np.random.default_rng(seed)


class HydraulicRig(f2.PlantSlave):
    description = ("Rig emulator: the hydraulic servo plant with switchable unmodelled effects "
                   "and sensors (noise, quantisation, delay)")

    output_descriptions = {
        "x": "piston position, measured (noise, quantisation, delay)",
        "v": "piston velocity: the true value delayed with the measurements (no sensor)",
        "p1": "pressure side 1 (cap end), measured (noise, quantisation, delay)",
        "p2": "pressure side 2 (rod end), measured (noise, quantisation, delay)",
        "F": "fluid force p1*A1 - p2*A2 from the measured pressures",
    }

    def declare_outputs(self):
        x, v, p1, p2, F = (self._v[i] for i in self.vr_out)
        self.vr_true = [
            self.output("x_true", x, "m", "true piston position"),
            self.output("p1_true", p1, "Pa", "true pressure side 1 (cap end), gauge"),
            self.output("p2_true", p2, "Pa", "true pressure side 2 (rod end), gauge"),
        ]

    def declare_parameters(self, P):
        nom = fs.nominal_values()
        for key in EFFECT_KEYS:
            if key in EFFECTS_OFF:
                start = EFFECTS_OFF[key]
            else:  # breakaway: = Coulomb friction without stiction (Rig.plant_values)
                start = nom[key.replace("breakaway", "coulomb")]
            self.parameter(key, start)
        self.parameter("noise_x", 0.0, "m", "position sensor noise, standard deviation")
        self.parameter("noise_p", 0.0, "Pa", "pressure sensor noise, standard deviation")
        self.parameter("adc_bits", 0, integer=True,
                       description="converter resolution in bits (0: no quantisation; "
                                   "the nominal rig has 16)")
        self.parameter("position_range", nom["position_range"], "m",
                       "full-scale range of the position sensor (step = range/2**adc_bits)")
        self.parameter("pressure_range", nom["pressure_range"], "Pa",
                       "full-scale range of the pressure sensors (step = range/2**adc_bits)")
        self.parameter("delay", 0, integer=True,
                       description="measurement delay in whole communication steps")
        self.parameter("seed", 0, integer=True, description="seed of the sensor noise")
        self._hist = None

    def plant_slots(self):
        slots = super().plant_slots()
        slots.update(self.values(EFFECT_KEYS))
        return slots

    def apply_parameters(self):
        src = self._source
        s = self.values(SENSOR_REALS)
        fs.check_finite(src, **s)
        fs.check_range(src, "noise_x", s["noise_x"], 0.0, float("inf"))
        fs.check_range(src, "noise_p", s["noise_p"], 0.0, float("inf"))
        fs.check_positive(src, position_range=s["position_range"],
                          pressure_range=s["pressure_range"])
        bits, delay, seed = self.value("adc_bits"), self.value("delay"), self.value("seed")
        fs.check_range(src, "adc_bits", bits, 0, 64)
        fs.check_range(src, "delay", delay, 0, 100000)
        fs.check_range(src, "seed", seed, 0, 2 ** 31 - 1)
        self._qx = s["position_range"] / 2 ** bits if bits else 0.0
        self._qp = s["pressure_range"] / 2 ** bits if bits else 0.0
        self._nx, self._np = s["noise_x"], s["noise_p"]
        self._noisy = self._nx > 0.0 or self._np > 0.0
        self._rng = _rng(seed, self._noisy, src)
        self._z = zeros(3)
        self._ym = zeros(4)   # measured (x, v, p1, p2) for fluid_force
        self._hist = deque(maxlen=delay + 1)
        super().apply_parameters()   # builds the plant and publishes sample 0

    def publish(self):
        x, vel, p1, p2, _ = self._plant.outputs()
        v = self._v
        vt = self.vr_true
        v[vt[0]] = x
        v[vt[1]] = p1
        v[vt[2]] = p2
        if self._noisy:
            z = self._rng.standard_normal(3, out=self._z)
            if self._nx > 0.0:
                x = x + self._nx * z[0]
            if self._np > 0.0:
                p1 = p1 + self._np * z[1]
                p2 = p2 + self._np * z[2]
        if self._qx:
            x = quantise(x, self._qx)
            p1 = quantise(p1, self._qp)
            p2 = quantise(p2, self._qp)
        hist = self._hist
        hist.append((x, vel, p1, p2))
        ym = self._ym
        ym[0], ym[1], ym[2], ym[3] = hist[0]
        vx, vv, vp1, vp2, vF = self.vr_out
        v[vx] = ym[0]
        v[vv] = ym[1]
        v[vp1] = ym[2]
        v[vp2] = ym[3]
        v[vF] = fluid_force(ym, self._plant.P)

    def save_internal(self):
        d = super().save_internal()
        d["hist"] = [list(map(float, s)) for s in self._hist]
        d["rng"] = self._rng.bit_generator.state if self._rng is not None else None
        return d

    def restore_internal(self, d):
        self._plant.state = (d["y"], d["mode"])
        self._set_h(d["h"])
        if self._rng is not None:
            self._rng.bit_generator.state = d["rng"]
        self._hist.clear()
        self._hist.extend(tuple(s) for s in d["hist"])
        ym = self._ym
        ym[0], ym[1], ym[2], ym[3] = self._hist[0]
        vx, vv, vp1, vp2, vF = self.vr_out
        v = self._v
        v[vx], v[vv], v[vp1], v[vp2] = fs.tolist(ym)
        v[vF] = fluid_force(ym, self._plant.P)
        x, _, p1, p2, _ = self._plant.outputs()
        v[self.vr_true[0]], v[self.vr_true[1]], v[self.vr_true[2]] = x, p1, p2
