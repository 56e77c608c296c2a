"""The plant's parameter vector: one table of names, units and meanings.

The compiled kernels take the plant parameters as one float64 array ``P``;
the index constants below (``STROKE``, ``A1`` …) name its slots.  The table
:data:`PLANT_PARAMETERS` gives each slot its unit, description and the range
inside which the model is documented to work; the FMUs declare their
parameters from it and the rig loader fills it, so a parameter is described
in exactly one place.

Effect slots (spool, line, stiction, pre-sliding, leakage, overlap, air, droop) belong to
the rig emulator; their "off" value makes the plant the paper's nominal
model, eqs. (1)-(7) and (17).
"""
from collections import namedtuple

from .jit import np

Parameter = namedtuple("Parameter", "name unit description lo hi")

# --- nominal model, eqs. (1)-(7), (17) ---------------------------------------
STROKE = 0
A1 = 1
A2 = 2
V10 = 3
V20 = 4
MASS = 5
PS = 6
PR = 7
BETA = 8
C1 = 9
C2 = 10
C3 = 11
C4 = 12
U_MAX = 13
FC_POS = 14
FC_NEG = 15
VISCOUS = 16
# --- numerics ----------------------------------------------------------------
DP_LAM = 17
P_FLOOR = 18
# --- unmodelled effects of a real rig (the emulator); 0 = off ------------------
SPOOL_FN = 19
SPOOL_ZETA = 20
SPOOL_RATE = 21
LINE_F = 22
LINE_ZETA = 23
LINE_FRAC = 24
LINE_L1 = 25
LINE_R1 = 26
LINE_L2 = 27
LINE_R2 = 28
FS_POS = 29
FS_NEG = 30
V_STRIBECK = 31
LEAK_C = 32
U_OVERLAP = 33
AIR_FRAC = 34
AIR_KAPPA = 35
P_ATM = 36
DROOP = 37
V_SMOOTH = 38
LUGRE_SIGMA0 = 39
LUGRE_SIGMA1 = 40
N_PLANT = 41

#: Number of lumped segments per hydraulic line (line-dynamics effect).
LINE_SEGMENTS = 4

PLANT_PARAMETERS = (
    Parameter("stroke", "m", "cylinder stroke s; x in [0, s]", 0.1, 5.0),
    Parameter("A1", "m2", "piston area, side 1 (cap end)", 1e-5, 1e-1),
    Parameter("A2", "m2", "annulus area, side 2 (rod end)", 1e-5, 1e-1),
    Parameter("V10", "m3", "line and fitting volume, side 1 (V1 = V10 + A1*x)", 1e-6, 1e-2),
    Parameter("V20", "m3", "line and fitting volume, side 2 (V2 = V20 + A2*(s - x))", 1e-6, 1e-2),
    Parameter("mass", "kg", "moving mass m, eq. (17)", 1.0, 1e5),
    Parameter("ps", "Pa", "supply pressure (gauge)", 1e5, 1e8),
    Parameter("pr", "Pa", "reservoir (return) pressure (gauge)", 0.0, 1e6),
    Parameter("beta", "Pa", "effective bulk modulus, eqs. (3)-(4)", 1e7, 1e11),
    Parameter("c1", "m3/(s.Pa0.5)", "orifice coefficient supply -> side 1 (u >= 0), eq. (1)", 1e-9, 1e-5),
    Parameter("c2", "m3/(s.Pa0.5)", "orifice coefficient side 1 -> return (u < 0), eq. (1)", 1e-9, 1e-5),
    Parameter("c3", "m3/(s.Pa0.5)", "orifice coefficient side 2 -> return (u >= 0), eq. (2)", 1e-9, 1e-5),
    Parameter("c4", "m3/(s.Pa0.5)", "orifice coefficient supply -> side 2 (u < 0), eq. (2)", 1e-9, 1e-5),
    Parameter("u_max", "1", "valve command saturation |u| <= u_max", 0.01, 1.0),
    Parameter("coulomb_pos", "N", "Coulomb friction moving in +x", 0.0, 1e5),
    Parameter("coulomb_neg", "N", "Coulomb friction moving in -x (magnitude)", 0.0, 1e5),
    Parameter("viscous", "N.s/m", "viscous friction coefficient", 0.0, 1e6),
    Parameter("dp_lam", "Pa", "half-width of the laminar region of the orifice law around dp = 0", 1.0, 1e6),
    Parameter("p_floor", "Pa", "cavitation floor of the chamber pressures (gauge)", -1e5, 0.0),
    Parameter("spool_fn", "Hz", "servovalve spool natural frequency (0: ideal valve)", 0.0, 2000.0),
    Parameter("spool_zeta", "1", "servovalve spool damping ratio", 0.05, 3.0),
    Parameter("spool_rate", "1/s", "spool rate limit |du/dt| (0: none)", 0.0, 1e5),
    Parameter("line_f", "Hz", "first standing-wave mode of the lines at mid-stroke (0: no line dynamics)", 0.0, 2000.0),
    Parameter("line_zeta", "1", "damping ratio of the line mode", 0.001, 0.5),
    Parameter("line_frac", "1", "share of V10/V20 that lies in the lines", 0.05, 0.95),
    Parameter("line_L1", "Pa.s2/m3", "inertance of one line segment, side 1 (derived from line_f)", 0.0, 1e15),
    Parameter("line_R1", "Pa.s/m3", "resistance of one line segment, side 1 (derived from line_zeta)", 0.0, 1e15),
    Parameter("line_L2", "Pa.s2/m3", "inertance of one line segment, side 2 (derived from line_f)", 0.0, 1e15),
    Parameter("line_R2", "Pa.s/m3", "resistance of one line segment, side 2 (derived from line_zeta)", 0.0, 1e15),
    Parameter("breakaway_pos", "N", "static (breakaway) friction in +x; = coulomb_pos without stiction", 0.0, 1e5),
    Parameter("breakaway_neg", "N", "static (breakaway) friction in -x; = coulomb_neg without stiction", 0.0, 1e5),
    Parameter("v_stribeck", "m/s", "Stribeck velocity of the stiction decay (0: no Stribeck curve)", 0.0, 1.0),
    Parameter("leak_C", "m3/(s.Pa)", "internal leakage coefficient across the piston, q = C*(p1 - p2)", 0.0, 1e-10),
    Parameter("u_overlap", "1", "valve overlap: no flow while |u| < u_overlap", 0.0, 0.3),
    Parameter("air_frac", "1", "entrained air volume fraction at atmospheric pressure", 0.0, 0.1),
    Parameter("air_kappa", "1", "polytropic exponent of the entrained air", 1.0, 1.4),
    Parameter("p_atm", "Pa", "atmospheric pressure (absolute) for the air model", 5e4, 2e5),
    Parameter("supply_droop", "1", "fractional supply pressure drop at rated flow c*u_max*sqrt(ps)", 0.0, 0.5),
    Parameter("v_smooth", "m/s", "friction without sticking: sign(v) smoothed as tanh(v/v_smooth) "
              "(0: Karnopp sticking)", 0.0, 0.1),
    Parameter("lugre_sigma0", "N/m", "bristle stiffness of LuGre (pre-sliding) friction; the Stribeck "
              "curve is its steady state (0: no pre-sliding, Karnopp sticking)", 0.0, 1e9),
    Parameter("lugre_sigma1", "N.s/m", "bristle damping of LuGre friction", 0.0, 1e8),
)
assert len(PLANT_PARAMETERS) == N_PLANT

#: Index of every plant parameter by name.
PLANT_INDEX = {p.name: i for i, p in enumerate(PLANT_PARAMETERS)}

#: Values that switch every unmodelled effect off (the nominal model).
EFFECTS_OFF = {
    "dp_lam": 1.0e5,
    "p_floor": -1.0e5,
    "spool_fn": 0.0, "spool_zeta": 0.7, "spool_rate": 0.0,
    "line_f": 0.0, "line_zeta": 0.02, "line_frac": 0.8,
    "line_L1": 0.0, "line_R1": 0.0, "line_L2": 0.0, "line_R2": 0.0,
    "v_stribeck": 0.0, "leak_C": 0.0, "u_overlap": 0.0,
    "air_frac": 0.0, "air_kappa": 1.4, "p_atm": 1.01325e5, "supply_droop": 0.0,
    "v_smooth": 0.0, "lugre_sigma0": 0.0, "lugre_sigma1": 0.0,
}


#: Slots derived from others (not parameters of their own: line_f, line_zeta, line_frac
#: give the line inertances and resistances, :func:`hydroservo.line.derive_line_parameters`).
DERIVED = frozenset({"line_L1", "line_R1", "line_L2", "line_R2"})

#: Units and descriptions of the rig keys that are not plant slots: the rig gives the
#: areas A1, A2 by the bore and rod diameters.
RIG_KEY_INFO = {
    "bore": ("m", "piston (bore) diameter; A1 = pi*bore^2/4"),
    "rod": ("m", "rod diameter (rod on side 2); A2 = pi*(bore^2 - rod^2)/4"),
}

#: Rig keys that define the nominal plant (the TOML names, in the table's order):
#: the nominal-model slots, with the areas A1, A2 replaced by bore and rod.
PLANT_RIG_KEYS = tuple(k for p in PLANT_PARAMETERS[:DP_LAM]
                       for k in {"A1": ("bore", "rod"), "A2": ()}.get(p.name, (p.name,)))
#: Numerics slots of the plant (laminar region, cavitation floor).
NUMERIC_KEYS = tuple(p.name for p in PLANT_PARAMETERS[DP_LAM:SPOOL_FN])
#: Unmodelled-effect slots that are parameters (the rig emulator's).
EFFECT_KEYS = tuple(p.name for p in PLANT_PARAMETERS[SPOOL_FN:] if p.name not in DERIVED)


def parameter_info(name):
    """(unit, description) of a plant slot or rig key, from the tables above."""
    if name in PLANT_INDEX:
        p = PLANT_PARAMETERS[PLANT_INDEX[name]]
        return p.unit, p.description
    return RIG_KEY_INFO[name]


def plant_vector(values):
    """Build ``P`` from a ``{name: value}`` mapping (every slot required)."""
    P = np.empty(N_PLANT)
    for i, p in enumerate(PLANT_PARAMETERS):
        P[i] = float(values[p.name])
    return P
