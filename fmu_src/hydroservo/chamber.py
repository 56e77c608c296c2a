"""Chambers: volumes and compressibility, eqs. (3)-(4).

p_i' = beta_e(p_i)/V_i * (q_i - V_i'),  V1 = V10 + A1*x,  V2 = V20 + A2*(s - x).

beta_e is the oil's beta; with entrained air (an emulator effect) it falls at
low pressure: a gas fraction alpha at atmospheric pressure compressed
polytropically, x_a(p) = alpha*(p_atm/(p + p_atm))**(1/kappa), and
1/beta_e = (1 - x_a)/beta + x_a/(kappa*(p + p_atm)).
"""
import math

from .jit import kernel
from .parameters import A1, A2, AIR_FRAC, AIR_KAPPA, BETA, LINE_F, LINE_FRAC, P_ATM, P_FLOOR, STROKE, V10, V20


@kernel
def volumes(x, P):
    """Chamber volumes (V1, V2) in m^3 at piston position x.

    With line dynamics on, the share ``line_frac`` of V10/V20 lies in the
    lines (see :mod:`line`) and only the rest stays at the chamber.
    """
    v10 = P[V10]
    v20 = P[V20]
    if P[LINE_F] > 0.0:
        v10 = v10 * (1.0 - P[LINE_FRAC])
        v20 = v20 * (1.0 - P[LINE_FRAC])
    return v10 + P[A1] * x, v20 + P[A2] * (P[STROKE] - x)


@kernel
def bulk_modulus(p, P):
    """Effective bulk modulus at gauge pressure p (beta without air)."""
    alpha = P[AIR_FRAC]
    if alpha <= 0.0:
        return P[BETA]
    pa = P[P_ATM]
    pabs = p + pa
    if pabs < 0.05 * pa:
        pabs = 0.05 * pa
    kappa = P[AIR_KAPPA]
    xa = alpha * (pa / pabs) ** (1.0 / kappa)
    return 1.0 / ((1.0 - xa) / P[BETA] + xa / (kappa * pabs))


#: width of the cavitation transition above p_floor, Pa
FLOOR_WIDTH = 6.0e4


@kernel
def pressure_rate(p, volume, q_in, volume_rate, P):
    """dp/dt of one chamber, eq. (3)/(4), with the cavitation floor.

    A falling pressure slows as it nears ``p_floor`` (factor
    1 - exp(-(p - p_floor)/FLOOR_WIDTH)) and stops there: vapour and
    released air hold it.  The rate stays continuous, so the fixed-step
    integrator keeps its order through cavitation.
    """
    dp = bulk_modulus(p, P) / volume * (q_in - volume_rate)
    if dp < 0.0:
        # falling pressure: vapour and released air hold it above the floor;
        # the rate fades smoothly over FLOOR_WIDTH (no kink for the integrator)
        above = p - P[P_FLOOR]
        if above <= 0.0:
            return 0.0
        dp *= -math.expm1(-above / FLOOR_WIDTH)
    return dp
