"""Piston friction g(v) of eq. (17), with sticking (Karnopp).

The mechanical mode is an integer: +1 sliding in +x, -1 sliding in -x, 0
stuck.  While sliding, g = s*(Fc_s + (Fs_s - Fc_s)*exp(-(v/v_s)^2)) + b*v with
s the mode's direction (the Stribeck term only on the emulator; the nominal
model has Fs = Fc, pure Coulomb plus viscous).  While stuck the piston stays
put as long as the fluid force F lies in the breakaway band
[-Fs_neg, Fs_pos]; at an end stop the band is open towards the stop.  The
integrator (:mod:`plant`) locates the velocity zero crossings and the
breakaway instants inside each sub-step.

With ``v_smooth`` > 0 (a diagnosis candidate for rigs whose friction does not
stick) the sign is replaced by tanh(v/v_smooth): the friction passes through
zero smoothly, the piston never sticks away from the end stops and the mode
only records the direction.

With ``lugre_sigma0`` > 0 the friction is the LuGre model (Canudas de Wit et
al., IEEE TAC 1995): a bristle deflection z, one more plant state, with

    dz/dt = v - sigma0 |v| z / g(v),   F_f = sigma0 z + sigma1 dz/dt + b v,

where g(v) is the Stribeck curve above, so steady sliding gives the same
friction as the Karnopp model while reversals and breakaway go through a
pre-sliding displacement of about g/sigma0 instead of a jump.  The piston
does not stick (the mode records the direction) except at an end stop.
"""
import math

from .jit import kernel
from .parameters import (
    FC_NEG,
    FC_POS,
    FS_NEG,
    FS_POS,
    LUGRE_SIGMA0,
    LUGRE_SIGMA1,
    STROKE,
    V_SMOOTH,
    V_STRIBECK,
    VISCOUS,
)

INF = math.inf


@kernel
def sticks(P):
    """True for Karnopp sticking (the default); False for smoothed or LuGre friction."""
    return P[V_SMOOTH] <= 0.0 and P[LUGRE_SIGMA0] <= 0.0


@kernel
def stribeck_level(v, direction, P):
    """Magnitude of the steady sliding friction (N) at speed v moving in ``direction`` (+1/-1):
    Fc + (Fs - Fc) exp(-(v/v_s)^2), eq. (17) with the Stribeck term."""
    vs = P[V_STRIBECK]
    if direction > 0:
        fc = P[FC_POS]
        fs = P[FS_POS]
    else:
        fc = P[FC_NEG]
        fs = P[FS_NEG]
    if vs > 0.0 and fs > fc:
        r = v / vs
        return fc + (fs - fc) * math.exp(-r * r)
    return fc


@kernel
def slip_force(v, mode, P):
    """Friction force g (N) while sliding in direction ``mode`` (+1/-1)."""
    vsm = P[V_SMOOTH]
    if vsm > 0.0:
        mode = 1 if v >= 0.0 else -1
    mag = stribeck_level(v, mode, P)
    if vsm > 0.0:
        return mag * math.tanh(v / vsm) + P[VISCOUS] * v
    return mode * mag + P[VISCOUS] * v


#: smallest friction level (N) the LuGre bristle law divides by
G_MIN = 1e-6


@kernel
def lugre_rates(v, z, P):
    """LuGre friction: (force F_f in N, bristle rate dz/dt in m/s) at velocity v, deflection z."""
    s0 = P[LUGRE_SIGMA0]
    g = max(stribeck_level(v, 1 if v >= 0.0 else -1, P), G_MIN)
    dz = v - s0 * abs(v) * z / g
    return s0 * z + P[LUGRE_SIGMA1] * dz + P[VISCOUS] * v, dz


def bristle_damping(zeta_b, sigma0, mass):
    """LuGre bristle damping sigma1 (N s/m) as a share ``zeta_b`` of critical, 2 sqrt(sigma0 m)."""
    return zeta_b * 2.0 * math.sqrt(sigma0 * mass)


def presliding_state(P, v, F):
    """LuGre bristle deflection z (m) for a piston at velocity v under fluid force F.

    Sliding (|v| above 1e-4 m/s): the steady value sign(v) g(v) / sigma0.  At rest:
    the deflection that balances F, within the breakaway band.  0 without LuGre.
    """
    s0 = float(P[LUGRE_SIGMA0])
    if s0 <= 0.0:
        return 0.0
    if abs(v) > 1e-4:
        d = 1 if v > 0 else -1
        return d * stribeck_level(abs(v), d, P) / s0
    hi = max(P[FS_POS], P[FC_POS])
    lo = -max(P[FS_NEG], P[FC_NEG])
    return min(max(F, lo), hi) / s0


@kernel
def stick_band(x, P):
    """Breakaway band (lo, hi) of the fluid force at position x, N."""
    lo = -max(P[FS_NEG], P[FC_NEG])
    hi = max(P[FS_POS], P[FC_POS])
    if x <= 0.0:
        lo = -INF
    if x >= P[STROKE]:
        hi = INF
    return lo, hi


@kernel
def mode_at_rest(F, x, P):
    """Mode of a piston at rest under fluid force F: 0 stuck, else +-1."""
    lo, hi = stick_band(x, P)
    if not sticks(P) and 0.0 < x < P[STROKE]:
        return 1 if F >= 0.0 else -1
    if F > hi:
        return 1
    if F < lo:
        return -1
    return 0
