"""Candidate models: the recalibrated nominal model and one per unmodelled effect.

Every candidate is the physics core with some parameters free: the
*recalibration* parameters (valve coefficients c1..c4, bulk modulus, mass,
Coulomb levels) that a re-identification of the nominal model adjusts, plus,
for an effect candidate, the physical parameters of that effect.  The
effects are the core's (shared with the emulator); the diagnosis' own
blind test therefore checks identifiability with matched forms, and the
independent examples check robustness to other forms.
"""
import math
from dataclasses import dataclass

import numpy as np

from hydroservo import parameters as prm


@dataclass(frozen=True)
class Free:
    """One free parameter: physical name, unit, bounds, start, log-scaled or not."""

    name: str
    unit: str
    lo: float
    hi: float
    start: float
    log: bool = False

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


def recalibration(P0):
    """Free nominal parameters around the rig's nominal values P0."""
    def rel(name, idx, lo=0.5, hi=1.6):
        return Free(name, prm.PLANT_PARAMETERS[idx].unit, P0[idx] * lo, P0[idx] * hi, P0[idx], log=True)
    fc_hi = max(4.0 * max(P0[prm.FC_POS], P0[prm.FC_NEG]), 100.0)
    return (rel("c1", prm.C1), rel("c2", prm.C2), rel("c3", prm.C3), rel("c4", prm.C4),
            rel("beta", prm.BETA, 0.3, 2.0), rel("mass", prm.MASS, 0.7, 1.4),
            Free("coulomb_pos", "N", 0.0, fc_hi, P0[prm.FC_POS]),
            Free("coulomb_neg", "N", 0.0, fc_hi, P0[prm.FC_NEG]),
            rel("ps", prm.PS, 0.85, 1.15), rel("V10", prm.V10, 0.5, 2.0), rel("V20", prm.V20, 0.5, 2.0))


#: recalibration parameters whose change counts as a "parameter error" (c1..c4, beta, ps)
DEVIATION_PARAMETERS = ("c1", "c2", "c3", "c4", "beta", "ps")


@dataclass(frozen=True)
class Candidate:
    """An effect hypothesis: its free parameters and how they enter the plant."""

    name: str
    description: str
    free: tuple            # effect parameters (on top of the recalibration)
    grid: tuple = ()       # start points for the effect parameters (tuples of values)
    n_sub: int = 5         # RK4 sub-steps per sample for the replay (errors < 2 um, 2 kPa)
    delays: tuple = (0,)   # command delays (samples) to try
    effect: str = ""       # the effect class it stands for (default: its name)
    effect_nfev: int = 10  # residual evaluations for the effect alone, then ...
    joint_nfev: int = 4    # ... jointly with the recalibration

    @property
    def effect_class(self):
        return self.effect or self.name

    def names(self, recal):
        return [f.name for f in recal] + [f.name for f in self.free]


def _set(P, recal_values, effect, values):
    """Plant vector with recalibrated nominal values and the effect's values."""
    P = P.copy()
    c1, c2, c3, c4, beta, mass, fcp, fcn, ps, v10, v20 = recal_values
    P[prm.C1], P[prm.C2], P[prm.C3], P[prm.C4] = c1, c2, c3, c4
    P[prm.BETA], P[prm.MASS] = beta, mass
    P[prm.FC_POS], P[prm.FC_NEG] = fcp, fcn
    P[prm.FS_POS], P[prm.FS_NEG] = fcp, fcn
    P[prm.PS], P[prm.V10], P[prm.V20] = ps, v10, v20
    if effect == "valve_dynamics":
        P[prm.SPOOL_FN], P[prm.SPOOL_ZETA] = values
    elif effect == "line_dynamics":
        P[prm.LINE_F], P[prm.LINE_ZETA], P[prm.LINE_FRAC] = values
    elif effect == "stiction":
        rp, rn, vs = values
        P[prm.FS_POS], P[prm.FS_NEG], P[prm.V_STRIBECK] = rp * fcp, rn * fcn, vs
    elif effect == "stiction_smooth":
        rp, rn, vs, vsm = values
        P[prm.FS_POS], P[prm.FS_NEG], P[prm.V_STRIBECK] = rp * fcp, rn * fcn, vs
        P[prm.V_SMOOTH] = vsm
    elif effect == "leakage":
        P[prm.LEAK_C] = values[0]
    elif effect == "valve_deadband":
        P[prm.U_OVERLAP] = values[0]
    elif effect == "entrained_air":
        P[prm.AIR_FRAC], P[prm.AIR_KAPPA] = values
    elif effect == "supply_droop":
        P[prm.DROOP] = values[0]
    return P


N_RECAL = 11


def plant_vector(P0, candidate, values, n_recal=N_RECAL):
    """P for a candidate at parameter values (recalibration first, then effect)."""
    P = _set(P0, values[:n_recal], candidate.name, values[n_recal:])
    if candidate.name == "line_dynamics":
        from hydroservo.line import derive_line_parameters
        derive_line_parameters(P)
    return P


#: the nominal model recalibrated, no effect (stands for none / parameter_error)
NOMINAL = Candidate("parameter_error", "nominal model, parameters re-identified", ())

EFFECT_CANDIDATES = (
    Candidate("valve_dynamics", "2nd-order spool dynamics between command and opening", (
        Free("fn", "Hz", 20.0, 500.0, 100.0, log=True),
        Free("zeta", "1", 0.2, 2.0, 0.7, log=True)),
        grid=((40.0, 0.7), (80.0, 0.7), (150.0, 0.7), (300.0, 0.7)), n_sub=8),
    Candidate("line_dynamics", "lumped lines with a standing-wave mode", (
        Free("f", "Hz", 100.0, 245.0, 195.0, log=True),
        Free("zeta", "1", 0.003, 0.3, 0.03, log=True),
        Free("frac", "1", 0.3, 0.95, 0.8)),
        grid=((120.0, 0.03, 0.8), (160.0, 0.03, 0.8), (195.0, 0.03, 0.8), (230.0, 0.03, 0.8),
              (195.0, 0.03, 0.5)), n_sub=10, effect_nfev=15, joint_nfev=6),
    Candidate("stiction", "Stribeck friction above the Coulomb level, by direction", (
        Free("ratio_pos", "1", 1.0, 4.0, 1.5),
        Free("ratio_neg", "1", 1.0, 4.0, 1.5),
        Free("v_s", "m/s", 0.001, 0.08, 0.01, log=True)),
        grid=((1.5, 1.5, 0.005), (2.0, 2.0, 0.01), (2.5, 2.5, 0.02))),
    Candidate("stiction_smooth", "low-speed friction above Coulomb that does not stick "
              "(sign smoothed over v_smooth), by direction", (
        Free("ratio_pos", "1", 1.0, 4.0, 1.5),
        Free("ratio_neg", "1", 1.0, 4.0, 1.5),
        Free("v_s", "m/s", 0.001, 0.08, 0.01, log=True),
        Free("v_smooth", "m/s", 2e-4, 0.02, 0.002, log=True)),
        grid=((1.0, 1.0, 0.01, 0.001), (1.5, 1.5, 0.01, 0.001), (2.0, 1.5, 0.01, 0.003),
              (1.5, 1.5, 0.02, 0.0005)), effect="stiction"),
    Candidate("leakage", "internal leakage across the piston", (
        Free("C", "m3/(s.Pa)", 1e-15, 3e-11, 1e-13, log=True),),
        grid=((1e-14,), (3e-13,), (2e-12,))),
    Candidate("valve_deadband", "valve overlap: no flow near null", (
        Free("u_o", "1", 0.0, 0.12, 0.01),),
        grid=((0.005,), (0.02,), (0.05,))),
    Candidate("entrained_air", "bulk modulus falling at low pressure", (
        Free("alpha", "1", 1e-4, 0.08, 0.005, log=True),
        # polytropic exponent, widened beyond [1, 1.4] as a shape parameter
        Free("kappa", "1", 0.5, 3.0, 1.2, log=True)),
        grid=((0.002, 1.2), (0.006, 1.2), (0.01, 1.2), (0.03, 1.2), (0.01, 0.7), (0.01, 2.5)),
        effect_nfev=25, joint_nfev=12),
    Candidate("supply_droop", "supply pressure falling with flow", (
        Free("droop", "1", 0.0, 0.4, 0.02),),
        grid=((0.02,), (0.06,), (0.15,))),
    Candidate("sensor_delay", "measurements late by whole samples", (), delays=(1, 2, 3, 4)),
)

ALL_EFFECTS = ("none", "parameter_error") + tuple(dict.fromkeys(c.effect_class for c in EFFECT_CANDIDATES))
