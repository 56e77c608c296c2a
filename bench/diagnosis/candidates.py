"""Candidate models: the recalibrated nominal model and one per unmodelled effect.

Every candidate is the physics core with some parameters free: the
*recalibration* parameters (valve coefficients c1..c4, bulk modulus, mass,
Coulomb levels, supply pressure, dead volumes) that a re-identification of the
nominal model adjusts, plus, for an effect candidate, the physical parameters
of that effect.  The effects are the core's (shared with the emulator); the
diagnosis' own blind test therefore checks identifiability with matched
forms, and the independent examples check robustness to other forms.

Each recalibration parameter carries what a user knows about it before any
data (:class:`Free`): a Gaussian prior in its fit coordinate, hard search
bounds, and a *plausible* range.  Mass, dead volumes and supply pressure are
known to a few percent from drawings and gauges; valve coefficients and the
bulk modulus much less well; a value outside its plausible range is reported
as a finding (an unmodelled effect is being absorbed), never silently as "the
rig's value".  The effect parameters search the emulator's hard limits
(:data:`bench.emulator.EFFECTS`), so ``record --effects`` and an exported rig
accept every fitted value.
"""
import math
from dataclasses import dataclass

import numpy as np
from hydroservo import parameters as prm
from hydroservo.friction import bristle_damping

from bench.emulator import EFFECTS

__all__ = ["Free", "Candidate", "Model", "recalibration", "plant_vector", "NOMINAL",
           "EFFECT_CANDIDATES", "ALL_EFFECTS", "DEVIATION_PARAMETERS", "N_RECAL", "RECAL_NAMES"]


@dataclass(frozen=True)
class Free:
    """One free parameter: physical name, unit, search bounds, start, coordinate, prior.

    ``log``: fitted in log(value) (else value / scale).  ``prior``: standard
    deviation of a Gaussian prior about ``start`` in that coordinate (None:
    flat).  ``plausible``: (lo, hi) physical values; outside it is a finding.
    """

    name: str
    unit: str
    lo: float
    hi: float
    start: float
    log: bool = False
    prior: float = None
    plausible: tuple = None

    def to_z(self, value):
        return math.log(value) if self.log else value / self.scale

    def from_z(self, z):
        return math.exp(z) if self.log else z * self.scale

    @property
    def scale(self):
        return max(abs(self.lo), abs(self.hi)) or 1.0

    @property
    def z_bounds(self):
        return (self.to_z(self.lo), self.to_z(self.hi))


#: recalibration parameters, in the order of the fit vector
RECAL_NAMES = ("c1", "c2", "c3", "c4", "beta", "mass", "coulomb_pos", "coulomb_neg", "ps", "V10", "V20")
N_RECAL = len(RECAL_NAMES)

#: (search bounds, prior sigma in log, plausible range) as factors on the nominal value
_RECAL_KNOWLEDGE = {
    "c1": ((0.4, 2.0), 0.30, (0.6, 1.5)),     # datasheet flow gain: +-30 % in practice
    "c2": ((0.4, 2.0), 0.30, (0.6, 1.5)),
    "c3": ((0.4, 2.0), 0.30, (0.6, 1.5)),
    "c4": ((0.4, 2.0), 0.30, (0.6, 1.5)),
    "beta": ((0.25, 2.5), 0.40, (0.5, 1.6)),  # effective bulk modulus: hoses, air
    "mass": ((0.9, 1.1), 0.03, (0.95, 1.05)),  # weighed / from drawings
    "ps": ((0.85, 1.15), 0.03, (0.95, 1.05)),  # gauge reading
    "V10": ((0.7, 1.4), 0.05, (0.9, 1.1)),     # from drawings
    "V20": ((0.7, 1.4), 0.05, (0.9, 1.1)),
}
_INDEX = {"c1": prm.C1, "c2": prm.C2, "c3": prm.C3, "c4": prm.C4, "beta": prm.BETA, "mass": prm.MASS,
          "coulomb_pos": prm.FC_POS, "coulomb_neg": prm.FC_NEG, "ps": prm.PS, "V10": prm.V10, "V20": prm.V20}


def recalibration(P0):
    """Free nominal parameters around the rig's nominal values P0 (order of RECAL_NAMES)."""
    out = []
    fc_hi = max(4.0 * max(P0[prm.FC_POS], P0[prm.FC_NEG]), 100.0)
    for name in RECAL_NAMES:
        idx = _INDEX[name]
        unit = prm.PLANT_PARAMETERS[idx].unit
        if name.startswith("coulomb"):
            nom = P0[idx]
            scale = fc_hi
            out.append(Free(name, unit, 0.0, fc_hi, nom, log=False,
                            prior=max(0.5 * nom, 50.0) / scale,
                            plausible=(0.4 * nom, 2.5 * nom + 50.0)))
            continue
        (lo, hi), sigma, (plo, phi) = _RECAL_KNOWLEDGE[name]
        nom = P0[idx]
        out.append(Free(name, unit, nom * lo, nom * hi, nom, log=True, prior=sigma,
                        plausible=(nom * plo, nom * phi)))
    return tuple(out)


#: recalibration parameters whose change counts as a "parameter error" (c1..c4, beta, ps)
DEVIATION_PARAMETERS = ("c1", "c2", "c3", "c4", "beta", "ps")


@dataclass(frozen=True)
class Candidate:
    """An effect hypothesis: its free parameters and how they enter the plant."""

    name: str
    description: str
    free: tuple            # effect parameters (on top of the recalibration)
    grid: tuple = ()       # start points for the effect parameters (tuples of values)
    n_sub: int = 3         # RK4 sub-steps per sample for the replay (nominal: errors < 0.2 um, 1.1 kPa)
    delays: tuple = (0,)   # command delays (samples) to try
    effect: str = ""       # the effect class it stands for (default: its name)
    iterations: int = 3    # Gauss-Newton iterations of the screening fit
    reset: tuple = ()      # recalibration parameters restarted from nominal (they absorb the effect)
    presliding: bool = False  # LuGre: each window's start bristle deflection is a nuisance (projected out)

    @property
    def effect_class(self):
        return self.effect or self.name


def _set_recal(P, recal_values):
    P = P.copy()
    c1, c2, c3, c4, beta, mass, fcp, fcn, ps, v10, v20 = recal_values
    P[prm.C1], P[prm.C2], P[prm.C3], P[prm.C4] = c1, c2, c3, c4
    P[prm.BETA], P[prm.MASS] = beta, mass
    P[prm.FC_POS], P[prm.FC_NEG] = fcp, fcn
    P[prm.FS_POS], P[prm.FS_NEG] = fcp, fcn
    P[prm.PS], P[prm.V10], P[prm.V20] = ps, v10, v20
    return P


def _set_effect(P, effect, values):
    """Switch one effect on in P (in place) at its parameter values."""
    fcp, fcn = P[prm.FC_POS], P[prm.FC_NEG]
    if effect == "valve_dynamics":
        P[prm.SPOOL_FN], P[prm.SPOOL_ZETA] = values
    elif effect == "line_dynamics":
        P[prm.LINE_F], P[prm.LINE_ZETA], P[prm.LINE_FRAC] = values
    elif effect == "stiction":
        rp, rn, vs = values
        P[prm.FS_POS], P[prm.FS_NEG], P[prm.V_STRIBECK] = rp * fcp, rn * fcn, vs
    elif effect == "stiction_lugre":
        rp, rn, vs, s0, zb = values
        P[prm.FS_POS], P[prm.FS_NEG], P[prm.V_STRIBECK] = rp * fcp, rn * fcn, vs
        P[prm.LUGRE_SIGMA0] = s0
        P[prm.LUGRE_SIGMA1] = bristle_damping(zb, s0, P[prm.MASS])
    elif effect == "leakage":
        P[prm.LEAK_C] = values[0]
    elif effect == "valve_deadband":
        P[prm.U_OVERLAP] = values[0]
    elif effect == "entrained_air":
        P[prm.AIR_FRAC], P[prm.AIR_KAPPA] = values
    elif effect == "supply_droop":
        P[prm.DROOP] = values[0]
    elif effect in ("sensor_delay", "parameter_error"):
        pass
    else:  # pragma: no cover - a programming error
        raise KeyError(effect)


def _hard(effect, name):
    return EFFECTS[effect].spec(name)


def _eff(effect, name, start, log=False, lo=None, hi=None, unit=None):
    """An effect parameter searching the emulator's hard limits (optionally narrower)."""
    spec = _hard(effect, name)
    lo = spec.hard_lo if lo is None else lo
    hi = spec.hard_hi if hi is None else hi
    return Free(name, unit or spec.unit, lo, hi, start, log=log, plausible=(spec.hard_lo, spec.hard_hi))


#: the nominal model recalibrated, no effect (stands for none / parameter_error)
NOMINAL = Candidate("parameter_error", "nominal model, parameters re-identified", ())

EFFECT_CANDIDATES = (
    Candidate("valve_dynamics", "2nd-order spool dynamics between command and opening", (
        _eff("valve_dynamics", "fn", 100.0, log=True),
        _eff("valve_dynamics", "zeta", 0.7, log=True)),
        grid=((35.0, 0.7), (70.0, 0.7), (150.0, 0.7), (300.0, 0.7)), n_sub=4),
    Candidate("line_dynamics", "lumped lines with a standing-wave mode", (
        _eff("line_dynamics", "f", 195.0, log=True),
        _eff("line_dynamics", "zeta", 0.03, log=True),
        _eff("line_dynamics", "frac", 0.8, lo=0.3)),
        grid=((125.0, 0.03, 0.8), (165.0, 0.03, 0.8), (205.0, 0.03, 0.8), (235.0, 0.03, 0.5)),
        n_sub=8, iterations=3),
    Candidate("stiction", "Stribeck friction above the Coulomb level, by direction", (
        _eff("stiction", "ratio_pos", 1.5),
        _eff("stiction", "ratio_neg", 1.5),
        _eff("stiction", "v_s", 0.01, log=True)),
        grid=((1.5, 1.5, 0.005), (2.0, 2.0, 0.01), (2.5, 2.5, 0.02), (2.0, 1.5, 0.02)),
        reset=("coulomb_pos", "coulomb_neg")),
    Candidate("stiction_lugre", "Stribeck friction with LuGre pre-sliding (bristle stiffness and "
              "damping), by direction", (
        _eff("stiction", "ratio_pos", 1.5),
        _eff("stiction", "ratio_neg", 1.5),
        _eff("stiction", "v_s", 0.01, log=True),
        # the bristle stiffness the candidate's RK4 sub-step (6 per sample) keeps stable up to 0.3 m/s
        _eff("stiction", "sigma0", 3e6, log=True, lo=3e5, hi=1e7),
        _eff("stiction", "zeta_b", 0.5, log=True, lo=0.05, hi=2.0)),
        grid=((1.5, 1.5, 0.01, 1.5e6, 0.5), (1.8, 1.4, 0.008, 5e6, 0.6)),
        n_sub=6, effect="stiction", reset=("coulomb_pos", "coulomb_neg"), presliding=True),
    Candidate("leakage", "internal leakage across the piston", (
        _eff("leakage", "C", 1e-13, log=True),),
        grid=((1e-14,), (3e-13,), (2e-12,))),
    Candidate("valve_deadband", "valve overlap: no flow near null", (
        _eff("valve_deadband", "u_o", 0.01),),
        grid=((0.005,), (0.02,), (0.05,))),
    Candidate("entrained_air", "bulk modulus falling at low pressure", (
        _eff("entrained_air", "alpha", 0.005, log=True),
        # polytropic exponent, widened beyond [1, 1.4] as a shape parameter
        _eff("entrained_air", "kappa", 1.2, log=True)),
        grid=((0.002, 1.2), (0.006, 1.2), (0.015, 1.2), (0.035, 1.2), (0.01, 0.7), (0.01, 2.5)),
        iterations=6, reset=("beta",)),
    Candidate("supply_droop", "supply pressure falling with flow", (
        _eff("supply_droop", "droop", 0.02),),
        grid=((0.02,), (0.06,), (0.15,))),
    Candidate("sensor_delay", "measurements late by whole samples", (), delays=(1, 2, 3, 4, 5, 6)),
)
CANDIDATES = {c.name: c for c in EFFECT_CANDIDATES}

ALL_EFFECTS = ("none", "parameter_error") + tuple(dict.fromkeys(c.effect_class for c in EFFECT_CANDIDATES))


@dataclass(frozen=True)
class Model:
    """Recalibration + zero or more effect candidates (one per class) + a command delay."""

    candidates: tuple = ()
    delay: int = 0

    @property
    def name(self):
        names = [c.name for c in self.candidates] + (["sensor_delay"] if self.delay else [])
        return "+".join(names) or "parameter_error"

    @property
    def classes(self):
        return tuple(c.effect_class for c in self.candidates)

    @property
    def n_sub(self):
        return max([NOMINAL.n_sub] + [c.n_sub for c in self.candidates])

    @property
    def presliding(self):
        return any(c.presliding for c in self.candidates)

    def free(self, recal):
        out = list(recal)
        for c in self.candidates:
            out += list(c.free)
        return tuple(out)

    def plant_vector(self, P0, values):
        """P at parameter values (recalibration first, then each effect's)."""
        P = _set_recal(P0, values[:N_RECAL])
        k = N_RECAL
        line = False
        for c in self.candidates:
            n = len(c.free)
            _set_effect(P, c.name, values[k:k + n])
            k += n
            line |= c.name == "line_dynamics"
        if line:
            from hydroservo.line import derive_line_parameters
            derive_line_parameters(P)
        return P

    def with_candidate(self, cand, delay=None):
        return Model(self.candidates + ((cand,) if cand.free else ()),
                     self.delay if delay is None else delay)


def plant_vector(P0, candidate, values, n_recal=N_RECAL):
    """P for one candidate at parameter values (recalibration first, then effect)."""
    assert n_recal == N_RECAL
    return Model((candidate,) if candidate.free else ()).plant_vector(P0, np.asarray(values))
