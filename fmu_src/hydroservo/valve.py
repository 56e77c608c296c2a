"""Servovalve: the orifice law of eqs. (1)-(2) and the valve's unmodelled effects.

The paper's flows are q = c*u*sqrt(dp).  Here the root is *signed*,
sign(dp)*sqrt(|dp|), so flow reverses when a chamber pressure passes the
supply (decelerating mass) or falls below the return.  Near dp = 0 the root
has an infinite slope; inside |dp| < dp_lam it is replaced by the odd cubic
``(dp/sqrt(dp_lam)) * (5/4 - (dp/dp_lam)**2 / 4)``, which matches the root's
value and slope at |dp| = dp_lam and bounds the slope at 5/(4*sqrt(dp_lam))
(the laminar region; dp_lam = 1 bar by default).
"""
import math

from .jit import kernel
from .parameters import C1, C2, C3, C4, DP_LAM, DROOP, PR, PS, SPOOL_FN, SPOOL_RATE, SPOOL_ZETA, U_MAX


@kernel
def signed_root(dp, dp_lam):
    """sign(dp)*sqrt(|dp|), with the C1 cubic laminar region |dp| < dp_lam."""
    a = abs(dp)
    if a >= dp_lam:
        r = math.sqrt(a)
        return r if dp >= 0.0 else -r
    s = dp / dp_lam
    return dp / math.sqrt(dp_lam) * (1.25 - 0.25 * s * s)


@kernel
def overlap(opening, u_o):
    """Valve overlap (dead band): no flow while |opening| < u_o, full flow at 1."""
    if u_o <= 0.0:
        return opening
    a = abs(opening)
    if a <= u_o:
        return 0.0
    e = (a - u_o) / (1.0 - u_o)
    return e if opening > 0.0 else -e


@kernel
def drooped_supply(c, opening, p_load, P):
    """Supply pressure seen by the open supply orifice under flow droop.

    Static droop ps_eff = ps - R*q with R = droop*ps/(c1*u_max*sqrt(ps));
    since q = c*opening*sqrt(ps_eff - p_load) the pair is solved in closed
    form (one supply orifice is open at a time).  Without droop: ps.
    """
    ps = P[PS]
    d = P[DROOP]
    if d <= 0.0 or ps <= p_load:
        return ps
    R = d * ps / (P[C1] * P[U_MAX] * math.sqrt(ps))
    b = R * c * abs(opening)
    s = 0.5 * (-b + math.sqrt(b * b + 4.0 * (ps - p_load)))
    return p_load + s * s


@kernel
def flows(opening, p1, p2, P):
    """Valve flows (q1 into side 1, q2 into side 2), eqs. (1)-(2), m^3/s.

    ``opening`` is the normalised spool opening (= u for the ideal valve).
    """
    dl = P[DP_LAM]
    pr = P[PR]
    if opening >= 0.0:
        ps = drooped_supply(P[C1], opening, p1, P)
        q1 = P[C1] * opening * signed_root(ps - p1, dl)
        q2 = -P[C3] * opening * signed_root(p2 - pr, dl)
    else:
        ps = drooped_supply(P[C4], opening, p2, P)
        q1 = P[C2] * opening * signed_root(p1 - pr, dl)
        q2 = -P[C4] * opening * signed_root(ps - p2, dl)
    return q1, q2


@kernel
def spool_rates(u, xs, vs, P):
    """Second-order spool dynamics xs'' = wn^2 (u - xs) - 2 zeta wn xs'.

    Returns (xs', xs'').  With a rate limit, xs' is clipped to +-spool_rate
    (and its acceleration stops pushing past the limit).
    """
    wn = 2.0 * math.pi * P[SPOOL_FN]
    acc = wn * wn * (u - xs) - 2.0 * P[SPOOL_ZETA] * wn * vs
    rate = P[SPOOL_RATE]
    if rate > 0.0:
        if (vs >= rate and acc > 0.0) or (vs <= -rate and acc < 0.0):
            acc = 0.0
        return min(max(vs, -rate), rate), acc
    return vs, acc
