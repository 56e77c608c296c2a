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
"""
import math

from .jit import kernel
from .parameters import FC_NEG, FC_POS, FS_NEG, FS_POS, STROKE, V_SMOOTH, V_STRIBECK, VISCOUS

INF = math.inf


@kernel
def slip_force(v, mode, P):
    """Friction force g (N) while sliding in direction ``mode`` (+1/-1)."""
    vs = P[V_STRIBECK]
    vsm = P[V_SMOOTH]
    if vsm > 0.0:
        mode = 1 if v >= 0.0 else -1
    if mode > 0:
        fc = P[FC_POS]
        fs = P[FS_POS]
    else:
        fc = P[FC_NEG]
        fs = P[FS_NEG]
    mag = fc
    if vs > 0.0 and fs > fc:
        r = v / vs
        mag = fc + (fs - fc) * math.exp(-r * r)
    if vsm > 0.0:
        return mag * math.tanh(v / vsm) + P[VISCOUS] * v
    return mode * mag + P[VISCOUS] * v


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
    if P[V_SMOOTH] > 0.0 and 0.0 < x < P[STROKE]:
        return 1 if F >= 0.0 else -1
    if F > hi:
        return 1
    if F < lo:
        return -1
    return 0
