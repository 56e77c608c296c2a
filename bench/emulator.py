"""The rig emulator: the nominal model plus switchable unmodelled effects.

No physical rig is reachable, so this stands in for one.  Each effect of a
real hydraulic rig that the paper's model leaves out is a named entry of
:data:`EFFECTS` with physical parameters, their documented range and a
default that fits the paper's rig (shared/notes/modeling.md).  The effects
are implemented in the physics core (spool dynamics and overlap in
:mod:`hydroservo.valve`, lines in :mod:`hydroservo.line`, air in
:mod:`hydroservo.chamber`, Stribeck friction in :mod:`hydroservo.friction`,
leakage in :mod:`hydroservo.plant`) and switched on through the plant
parameter vector; with every effect off the emulator *is* the nominal plant.

The sensors (16-bit quantisation over the sensor ranges, Gaussian noise,
a delay of whole samples) sit between the plant and the controller and are
what a recorded trace contains.
"""
import math
from dataclasses import dataclass, field

import numpy as np
from hydroservo import closed_loop
from hydroservo import parameters as prm
from hydroservo.errors import ParameterError
from hydroservo.friction import bristle_damping
from hydroservo.line import derive_line_parameters
from hydroservo.plant import check_plant_parameters, substeps

__all__ = ["EFFECTS", "OUTSIDE_EFFECTS", "EffectParameter", "Effect", "Sensors", "RigEmulator",
           "parse_effects", "check_effect", "apply_effects", "rig_effects", "sensor_offsets", "jitter"]


@dataclass(frozen=True)
class EffectParameter:
    """One parameter of an effect.

    ``lo``/``hi`` is the *soft* range: what real servovalves and rigs show
    (the blind test draws from it; ``record`` warns outside it).  ``hard_lo``/
    ``hard_hi`` are the limits the core accepts (outside: an error); the
    diagnosis' candidates search exactly this range, so every fitted value is
    one that ``record --effects`` and the exported rig accept.
    """

    name: str
    unit: str
    default: float
    lo: float
    hi: float
    description: str
    hard_lo: float = None
    hard_hi: float = None

    def __post_init__(self):
        if self.hard_lo is None:
            object.__setattr__(self, "hard_lo", self.lo)
        if self.hard_hi is None:
            object.__setattr__(self, "hard_hi", self.hi)


@dataclass(frozen=True)
class Effect:
    name: str
    description: str
    parameters: tuple
    #: True for effects outside the diagnosis' candidate classes (blind-test only)
    outside: bool = False

    def defaults(self):
        return {p.name: p.default for p in self.parameters}

    def spec(self, name):
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)


def _p(*args):
    return EffectParameter(*args)


#: The catalogue of unmodelled effects (names as in the diagnosis).  Soft
#: ranges widened to what real servovalves show (issue 16): spool bandwidth
#: down to 30 Hz, overlap to 6 %, sensor delay to 4 samples, air to 3.5 %.
EFFECTS = {e.name: e for e in (
    Effect("valve_dynamics", "servovalve spool dynamics, 2nd order from command to opening", (
        _p("fn", "Hz", 100.0, 30.0, 200.0, "spool natural frequency", 15.0, 600.0),
        _p("zeta", "1", 0.7, 0.5, 0.9, "spool damping ratio", 0.2, 2.0),
        _p("rate", "1/s", 0.0, 0.0, 1e4, "spool rate limit |d opening/dt| (0: none)", 0.0, 1e5))),
    Effect("line_dynamics", "lumped lines valve-cylinder with a standing-wave mode", (
        _p("f", "Hz", 195.0, 150.0, 240.0, "first line mode at mid-stroke (about c/(4L))", 100.0, 245.0),
        _p("zeta", "1", 0.02, 0.005, 0.05, "damping ratio of the line mode", 0.003, 0.3),
        _p("frac", "1", 0.8, 0.5, 0.9, "share of V10/V20 that lies in the lines", 0.05, 0.95))),
    Effect("stiction", "Stribeck friction above the Coulomb level, asymmetric (Fig. 6)", (
        _p("ratio_pos", "1", 2.2, 1.5, 2.5, "breakaway / Coulomb friction moving in +x", 1.0, 4.0),
        _p("ratio_neg", "1", 1.5, 1.2, 2.5, "breakaway / Coulomb friction moving in -x", 1.0, 4.0),
        _p("v_s", "m/s", 0.01, 0.003, 0.03, "Stribeck velocity", 0.001, 0.08),
        # LuGre pre-sliding (0: Karnopp sticking); the blind test draws half its stiction rigs with it
        _p("sigma0", "N/m", 0.0, 0.0, 1e7, "LuGre bristle stiffness (0: no pre-sliding, Karnopp sticking)",
           0.0, 1e8),
        _p("zeta_b", "1", 0.5, 0.3, 1.0, "LuGre bristle damping, share of critical 2*sqrt(sigma0*m)",
           0.0, 3.0))),
    Effect("leakage", "internal leakage across the piston, q = C (p1 - p2)", (
        _p("C", "m3/(s.Pa)", 1e-12, 1e-13, 5e-12, "leakage coefficient", 1e-15, 3e-11),)),
    Effect("valve_deadband", "overlapped valve: no flow for |u| below the overlap", (
        _p("u_o", "1", 0.02, 0.005, 0.06, "overlap as a fraction of full command", 0.0, 0.12),)),
    Effect("entrained_air", "air in the oil: bulk modulus falling at low pressure", (
        _p("alpha", "1", 0.01, 0.005, 0.035, "air volume fraction at atmospheric pressure", 1e-4, 0.08),
        _p("kappa", "1", 1.4, 1.0, 1.4, "polytropic exponent", 0.5, 3.0))),
    Effect("supply_droop", "supply pressure falling with flow (pump, accumulator)", (
        _p("droop", "1", 0.05, 0.01, 0.10, "fractional supply drop at rated flow", 0.0, 0.4),)),
    Effect("sensor_delay", "measurements arriving whole samples late", (
        _p("samples", "1", 2.0, 1.0, 4.0, "delay in samples", 0.0, 6.0),)),
    Effect("parameter_error", "rig parameters off the nominal datasheet", (
        _p("c_scale", "1", 0.85, 0.65, 1.35, "factor on all valve coefficients c1..c4", 0.3, 2.0),
        _p("c_skew", "1", 1.0, 0.8, 1.2, "extra factor on c2 and c4 (asymmetric valve)", 0.5, 2.0),
        _p("beta_scale", "1", 0.8, 0.65, 1.35, "factor on the bulk modulus", 0.3, 2.0),
        _p("mass_scale", "1", 1.0, 0.8, 1.2, "factor on the moving mass", 0.5, 2.0),
        _p("coulomb_scale", "1", 1.0, 0.7, 1.5, "factor on the Coulomb friction", 0.0, 4.0))),
    # --- effects OUTSIDE the diagnosis' classes: for its blind test of "unexplained" only ---
    Effect("viscous_friction", "viscous friction in seals and guides, F = b v (not a candidate)", (
        _p("b", "N.s/m", 4000.0, 2000.0, 8000.0, "viscous friction coefficient", 0.0, 1e5),), outside=True),
    Effect("return_pressure", "back pressure in the return line (filter, cooler) (not a candidate)", (
        _p("pr", "Pa", 5e5, 3e5, 8e5, "return-line gauge pressure", 0.0, 2e6),), outside=True),
    Effect("pressure_offset", "zero offset of the rod-end pressure transducer (not a candidate)", (
        _p("p2", "Pa", 2e5, 1e5, 3e5, "offset added to the p2 reading", -2e6, 2e6),), outside=True),
)}

#: effects outside the diagnosis' candidate classes
OUTSIDE_EFFECTS = tuple(n for n, e in EFFECTS.items() if e.outside)


@dataclass(frozen=True)
class Sensors:
    """Sensor model: noise (std dev), converter resolution, ranges, delay."""

    noise_x: float = 5e-6          # m
    noise_p: float = 3e3           # Pa
    adc_bits: int = 16
    position_range: float = 1.22   # m
    pressure_range: float = 20.7e6  # Pa
    delay: int = 0                 # samples

    @classmethod
    def for_rig(cls, rig, **kw):
        return cls(adc_bits=int(rig["adc_bits"]), position_range=rig["position_range"],
                   pressure_range=rig["pressure_range"], **kw)

    @classmethod
    def ideal(cls):
        return cls(noise_x=0.0, noise_p=0.0, adc_bits=0)

    def vector(self):
        """closed_loop's ``sens``: (position step, pressure step, delay)."""
        qx = self.position_range / 2 ** self.adc_bits if self.adc_bits else 0.0
        qp = self.pressure_range / 2 ** self.adc_bits if self.adc_bits else 0.0
        return np.array([qx, qp, float(self.delay)])

    def noise(self, n, rng):
        """Additive noise of n samples (columns x, p1, p2)."""
        out = np.zeros((n, 3))
        if self.noise_x > 0:
            out[:, 0] = rng.normal(0.0, self.noise_x, n)
        if self.noise_p > 0:
            out[:, 1:] = rng.normal(0.0, self.noise_p, (n, 2))
        return out


def parse_effects(text):
    """``NAME[=k=v,...][,NAME...]`` -> {name: {param: value}} (defaults filled).

    Example: ``valve_dynamics=fn=80,zeta=0.6,leakage``; ``none`` or "" for no effect.
    """
    effects = {}
    current = None
    for token in (t.strip() for t in (text or "").split(",")):
        if not token or token == "none":
            continue
        head, _, rest = token.partition("=")
        if head in EFFECTS:
            if head in effects:
                raise ParameterError(f"--effects: effect '{head}' given twice")
            current = head
            effects[head] = EFFECTS[head].defaults()
            if not rest:
                continue
            head, _, rest = rest.partition("=")
        if current is None:
            raise ParameterError(f"--effects: unknown effect '{head}' "
                                 f"(known: {', '.join(EFFECTS)})")
        if not rest:
            raise ParameterError(f"--effects: unknown effect '{head}' "
                                 f"(known: {', '.join(EFFECTS)})")
        try:
            spec = EFFECTS[current].spec(head)
        except KeyError:
            names = ", ".join(p.name for p in EFFECTS[current].parameters)
            raise ParameterError(f"--effects: {current} has no parameter '{head}' "
                                 f"(parameters: {names})") from None
        try:
            value = float(rest)
        except ValueError:
            raise ParameterError(f"--effects: {current}.{head} = '{rest}' is not a number") from None
        effects[current][spec.name] = value
    for name, params in effects.items():
        check_effect(name, params)
    return effects


def check_effect(name, params, warn=True):
    """Check effect parameters: an error outside the hard limits, a warning outside the soft range.

    Raises ParameterError naming the effect, parameter, value and limits when a
    value is outside what the core accepts; emits a ``UserWarning`` (once per
    value) when it is outside the range real rigs show but still accepted.
    Returns the list of warning texts.
    """
    eff = EFFECTS[name]
    notes = []
    for key, val in params.items():
        spec = eff.spec(key)
        if not (math.isfinite(val) and spec.hard_lo <= val <= spec.hard_hi):
            raise ParameterError(f"effect {name}: {key} = {float(val):g} {spec.unit} outside its "
                                 f"limits [{spec.hard_lo:g}, {spec.hard_hi:g}]")
        if name == "sensor_delay" and val != round(val):
            raise ParameterError(f"effect {name}: {key} = {float(val):g} must be a whole number of samples")
        if not spec.lo <= val <= spec.hi:
            notes.append(f"effect {name}: {key} = {float(val):g} {spec.unit} is outside the usual range "
                         f"[{spec.lo:g}, {spec.hi:g}] (accepted)")
    if warn:
        import warnings
        for n in notes:
            warnings.warn(n, stacklevel=3)
    return notes


def sensor_offsets(effects):
    """Constant offsets (x, p1, p2) that the effects add to the sensor readings."""
    off = np.zeros(3)
    if "pressure_offset" in effects:
        off[2] += effects["pressure_offset"]["p2"]
    return off


def rig_effects(rig):
    """The ``[effects.NAME]`` tables of a rig TOML (e.g. one written by ``diagnose --export``), checked.

    Returns {name: {param: value}} with defaults filled; raises ParameterError
    naming the file, effect and parameter for an unknown or out-of-limits one.
    """
    raw = rig.effects
    out = {}
    for name, params in raw.items():
        if name not in EFFECTS or not isinstance(params, dict):
            raise ParameterError(f"{rig.source}: [effects.{name}]: unknown effect (known: {', '.join(EFFECTS)})")
        vals = EFFECTS[name].defaults()
        for k, v in params.items():
            try:
                EFFECTS[name].spec(k)
            except KeyError:
                raise ParameterError(f"{rig.source}: [effects.{name}] has no parameter '{k}'") from None
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                raise ParameterError(f"{rig.source}: [effects.{name}] {k} = {v!r} is not a number")
            vals[k] = float(v)
        try:
            check_effect(name, vals)
        except ParameterError as exc:
            raise ParameterError(f"{rig.source}: {exc}") from None
        out[name] = vals
    return out


def apply_effects(P, effects):
    """Plant vector with the effects switched on (returns (P, sensor delay))."""
    P = np.array(P, dtype=float)
    delay = 0
    for name, e in effects.items():
        if name == "valve_dynamics":
            P[prm.SPOOL_FN], P[prm.SPOOL_ZETA], P[prm.SPOOL_RATE] = e["fn"], e["zeta"], e["rate"]
        elif name == "line_dynamics":
            P[prm.LINE_F], P[prm.LINE_ZETA], P[prm.LINE_FRAC] = e["f"], e["zeta"], e["frac"]
        elif name == "stiction":
            P[prm.FS_POS] = e["ratio_pos"] * P[prm.FC_POS]
            P[prm.FS_NEG] = e["ratio_neg"] * P[prm.FC_NEG]
            P[prm.V_STRIBECK] = e["v_s"]
            P[prm.LUGRE_SIGMA0] = e.get("sigma0", 0.0)
            P[prm.LUGRE_SIGMA1] = bristle_damping(e.get("zeta_b", 0.5), P[prm.LUGRE_SIGMA0], P[prm.MASS])
        elif name == "leakage":
            P[prm.LEAK_C] = e["C"]
        elif name == "valve_deadband":
            P[prm.U_OVERLAP] = e["u_o"]
        elif name == "entrained_air":
            P[prm.AIR_FRAC], P[prm.AIR_KAPPA] = e["alpha"], e["kappa"]
        elif name == "supply_droop":
            P[prm.DROOP] = e["droop"]
        elif name == "sensor_delay":
            delay = int(round(e["samples"]))
        elif name == "viscous_friction":
            P[prm.VISCOUS] += e["b"]
        elif name == "return_pressure":
            P[prm.PR] = e["pr"]
        elif name == "pressure_offset":
            pass  # in the sensors (sensor_offsets)
        elif name == "parameter_error":
            for i in (prm.C1, prm.C2, prm.C3, prm.C4):
                P[i] *= e["c_scale"]
            P[prm.C2] *= e["c_skew"]
            P[prm.C4] *= e["c_skew"]
            P[prm.BETA] *= e["beta_scale"]
            P[prm.MASS] *= e["mass_scale"]
            for i in (prm.FC_POS, prm.FC_NEG, prm.FS_POS, prm.FS_NEG):
                P[i] *= e["coulomb_scale"]
        else:
            raise ParameterError(f"unknown effect '{name}'")
    derive_line_parameters(P)
    check_plant_parameters(P)
    return P, delay


def jitter(P, rng, size=0.02):
    """Nuisance tolerances: every physical nominal parameter times (1 +- size), uniform."""
    P = np.array(P, dtype=float)
    for i in (prm.V10, prm.V20, prm.MASS, prm.PS, prm.BETA, prm.C1, prm.C2, prm.C3,
              prm.C4, prm.FC_POS, prm.FC_NEG):
        P[i] *= 1.0 + rng.uniform(-size, size)
    P[prm.FS_POS] = P[prm.FC_POS]
    P[prm.FS_NEG] = P[prm.FC_NEG]
    return P


@dataclass
class RigEmulator:
    """A rig: nominal rig + effects + sensors (+ optional tolerance jitter)."""

    rig: object
    effects: dict = field(default_factory=dict)
    sensors: Sensors = None
    seed: int = 0
    jitter: float = 0.0

    def __post_init__(self):
        # effects stored in the rig file ([effects.NAME], e.g. from diagnose --export) come first
        self.effects = {**rig_effects(self.rig), **(self.effects or {})}
        if self.sensors is None:
            self.sensors = Sensors.for_rig(self.rig)
        self.rng = np.random.default_rng(self.seed)
        P = self.rig.plant_vector()
        if self.jitter > 0:
            P = jitter(P, self.rng, self.jitter)
        self.P, delay = apply_effects(P, self.effects)
        if delay:
            self.sensors = Sensors(**{**self.sensors.__dict__, "delay": delay})
        self.n_sub = substeps(self.P, self.rig.Ts)

    def initial_state(self, y4):
        """Full-length state from (x, v, p1, p2), lines at chamber pressure."""
        from hydroservo.friction import presliding_state
        from hydroservo.plant import LINE1, LINE2, fluid_force, state_size
        y = np.zeros(state_size(self.P))
        y[:4] = y4
        if self.P[prm.LINE_F] > 0.0:
            y[LINE1:LINE1 + prm.LINE_SEGMENTS] = y4[2]
            y[LINE2:LINE2 + prm.LINE_SEGMENTS] = y4[3]
        if self.P[prm.LUGRE_SIGMA0] > 0.0:
            y[-1] = presliding_state(self.P, y4[1], fluid_force(y, self.P))
        return y

    def run(self, scenario, controller=None, friction=None, model=None, duration=None):
        """Closed-loop record of a scenario on this rig (closed_loop.COLUMNS).

        ``model`` overrides the controller's model copy (e.g. identified values).
        """
        Ts = self.rig.Ts
        n = scenario.n_samples(Ts) if duration is None else int(round(duration / Ts)) + 1
        Pc = scenario.controller_vector(self.rig, controller, friction, **(model or {}))
        y0 = self.initial_state(scenario.initial_state(self.P))
        noise = self.sensors.noise(n, self.rng) + sensor_offsets(self.effects)[None, :]
        return closed_loop.simulate(self.P, Pc, scenario.trajectory_vector(), y0, 0, n, Ts,
                                    self.n_sub, self.sensors.vector(), noise)

    def describe(self):
        """The settings, for the withheld effects file."""
        return {"effects": self.effects, "sensors": self.sensors.__dict__,
                "seed": self.seed, "jitter": self.jitter, "n_sub": self.n_sub}
