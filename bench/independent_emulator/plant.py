"""The independent emulator's plant: right-hand side and fixed-step RK4 with event location.

Nominal plant (an independent oracle of the core's, written from the paper):

- orifice flows, eqs. (1)-(2), q = c * o(u) * r(dp), with the signed root
  regularised as r(dp) = dp / (dp^2 + dp_t^2)^(1/4) (laminar near dp = 0,
  |dp|^(1/2) beyond dp_t);
- chamber continuity, eqs. (3)-(4), dp/dt = beta_e(p)/V (q - dV/dt) with
  V1 = V10 + A1 x, V2 = V20 + A2 (s - x), and a cavitation floor: a pressure at
  ``p_floor`` does not fall further;
- motion, eq. (17), m dv/dt = p1 A1 - p2 A2 - g(v) with Coulomb friction and
  sticking as a hybrid system: stuck (v = 0) while the applied force lies
  inside the breakaway band, sliding otherwise, the switching instants located
  inside the step by bisection.

Effects (each off at its slot's 0, see :mod:`.layout`; equations in brief,
sources in docs/blindtest/INDEPENDENT.md):

- entrained air: beta_e(p) from a mixture law (Merritt's linear mixture;
  free gas compressed polytropically, n = 1 isothermal .. 1.4 adiabatic; the
  same with the gas dissolving linearly up to a pressure p_c);
- friction: a Stribeck curve F_c + (F_s - F_c) exp(-(|v|/v_s)^delta) per
  direction, in the hybrid stick-slip model or as the saturation curve of a
  generalised Maxwell-slip model (four elasto-slip elements, pre-sliding);
  a position-dependent level (bump or ripple along the stroke);
- supply: a supply node with capacitance fed through a laminar+turbulent
  resistance, or by a pressure-compensated pump with a first-order
  compensator and a relief valve;
- spool: first or second order with an optional slew-rate limit and a dead
  time;
- lines: one transmission-line model (TLM, delay T = L/c and characteristic
  impedance Zc, losses as a low-pass on the characteristics) per side between
  the valve ports and the chambers;
- internal leakage: C(x) dp + C_t r(dp), with a worn band C(x) along the stroke;
- valve overlap: land opening o(u) with a sharp overlap plus null leakage, a
  flow gain rising quadratically over a band, or a tanh-shaped overlap;
- valve null bias, an external spring-mass load or a sinusoidal disturbance force.
"""
import math

import numpy as np

from .jit import kernel
from .layout import (
    A1,
    A2,
    AIR_LAW,
    AIR_N,
    AIR_PC,
    AIR_X,
    BETA,
    C1,
    C2,
    C3,
    C4,
    CA1,
    CA2,
    CB1,
    CB2,
    DELTA_NEG,
    DELTA_POS,
    DP_T,
    EXT_C,
    EXT_F,
    EXT_FREQ,
    EXT_K,
    EXT_KIND,
    EXT_M,
    EXT_PHASE,
    F_GMS,
    FC_NEG,
    FC_POS,
    FR_MODEL,
    FS_NEG,
    FS_POS,
    GMS_K,
    GMS_TAU,
    GMS_ZETA,
    LEAK_BAND,
    LEAK_CL,
    LEAK_CT,
    LEAK_W,
    LEAK_X,
    LINE_ON,
    LINE_T,
    LINE_TAUF,
    LINE_V1,
    LINE_V2,
    LINE_ZC1,
    LINE_ZC2,
    MASS,
    N_GMS,
    N_Y,
    OVL_CN,
    OVL_KIND,
    OVL_U,
    P1,
    P2,
    P_ATM,
    P_FLOOR,
    PATCH_F,
    PATCH_KIND,
    PATCH_W,
    PATCH_X,
    PR,
    PS,
    PSN,
    QP,
    SPOOL_ORDER,
    SPOOL_RATE,
    SPOOL_TAU,
    SPOOL_WN,
    SPOOL_ZETA,
    STOP_C,
    STOP_K,
    STROKE,
    SUP_CAP,
    SUP_GAIN,
    SUP_K_RELIEF,
    SUP_MODEL,
    SUP_QMAX,
    SUP_R_LAM,
    SUP_R_TURB,
    SUP_RELIEF,
    SUP_TAU,
    U_BIAS,
    US,
    V2,
    V10,
    V20,
    VISCOUS,
    VS,
    VS_NEG,
    VS_POS,
    X2,
    V,
    X,
)

#: GMS element shares alpha_i (sum 1) and relative stiffnesses k_i/K
GMS_ALPHA = np.array([0.4, 0.3, 0.2, 0.1])
GMS_KREL = np.array([0.1, 0.2, 0.3, 0.4])
#: history columns per fine step: valve-end pressure and flow, chamber-end pressure and flow, both sides
N_HIST = 8


@kernel
def sroot(dp, dp_t):
    """Signed regularised root dp / (dp^2 + dp_t^2)^(1/4) of the orifice law."""
    return dp / math.sqrt(math.sqrt(dp * dp + dp_t * dp_t))


@kernel
def land_opening(u, P):
    """Opening of the land that a command u >= 0 opens (eqs. 1-2 use o(u) = u)."""
    if u <= 0.0:
        return 0.0
    kind = int(P[OVL_KIND])
    uo = P[OVL_U]
    if kind == 0 or uo <= 0.0:
        return u
    if kind == 1:
        return max(u - uo, 0.0)
    if kind == 2:
        return u * u / (4.0 * uo) if u < 2.0 * uo else u - uo
    return u - uo * math.tanh(u / uo)


@kernel
def port_flows(uv, pa, pb, ps, P):
    """(q_a into side 1, q_b into side 2, q_s drawn from supply) through the valve at opening uv."""
    dpt = P[DP_T]
    pr = P[PR]
    oa = land_opening(uv, P)
    ob = land_opening(-uv, P)
    rs1 = sroot(ps - pa, dpt)
    rr1 = sroot(pa - pr, dpt)
    rs2 = sroot(ps - pb, dpt)
    rr2 = sroot(pb - pr, dpt)
    qa = P[C1] * oa * rs1 - P[C2] * ob * rr1
    qb = P[C4] * ob * rs2 - P[C3] * oa * rr2
    qs = P[C1] * oa * rs1 + P[C4] * ob * rs2
    cn = P[OVL_CN]
    if cn > 0.0:  # clearance flow through all four lands (null leakage)
        qa += cn * (rs1 - rr1)
        qb += cn * (rs2 - rr2)
        qs += cn * (rs1 + rs2)
    return qa, qb, qs


@kernel
def bulk_modulus(p, P):
    """Effective bulk modulus beta_e(p) of oil with entrained air (gauge p)."""
    beta = P[BETA]
    law = int(P[AIR_LAW])
    if law == 0:
        return beta
    p0 = P[P_ATM]
    pa = max(p + p0, 0.05 * p0)
    n = P[AIR_N]
    x = P[AIR_X]
    if law == 1:  # Merritt: a fixed gas share x of the volume, gas modulus n*p
        return 1.0 / (1.0 / beta + x / (n * pa))
    r0 = x / (1.0 - x)              # free gas per liquid volume at atmospheric pressure
    comp = (p0 / pa) ** (1.0 / n)
    if law == 2:                    # free gas compressed polytropically
        g = r0 * comp
        h = g / (n * pa)
    else:                           # ... and dissolving linearly up to p_c (Henry)
        pc = P[AIR_PC]
        f = 1.0 - max(p, 0.0) / pc
        if f <= 0.0:
            return beta
        g = r0 * f * comp
        h = r0 * comp * (1.0 / pc + f / (n * pa))
    return (1.0 + g) / (1.0 / beta + h)


@kernel
def friction_level(speed, d, x, P):
    """Friction magnitude at speed |v| moving in direction d (+1/-1): the Stribeck curve."""
    if d > 0:
        fc, fs, vs, de = P[FC_POS], P[FS_POS], P[VS_POS], P[DELTA_POS]
    else:
        fc, fs, vs, de = P[FC_NEG], P[FS_NEG], P[VS_NEG], P[DELTA_NEG]
    lvl = fc
    if vs > 0.0 and fs > fc:
        lvl += (fs - fc) * math.exp(-((speed / vs) ** de))
    return lvl + friction_patch(x, P)


@kernel
def breakaway(d, x, P):
    """Static (breakaway) friction in direction d."""
    if d > 0:
        fs = P[FS_POS] if P[VS_POS] > 0.0 and P[FS_POS] > P[FC_POS] else P[FC_POS]
    else:
        fs = P[FS_NEG] if P[VS_NEG] > 0.0 and P[FS_NEG] > P[FC_NEG] else P[FC_NEG]
    return fs + friction_patch(x, P)


@kernel
def friction_patch(x, P):
    """Extra friction along the stroke: a rough patch (Gaussian bump) or a ripple."""
    kind = int(P[PATCH_KIND])
    if kind == 0:
        return 0.0
    if kind == 1:
        z = (x - P[PATCH_X]) / P[PATCH_W]
        return P[PATCH_F] * math.exp(-z * z)
    return P[PATCH_F] * (0.5 + 0.5 * math.sin(2.0 * math.pi * (x - P[PATCH_X]) / P[PATCH_W]))


@kernel
def stop_force(x, v, P):
    """End stops as stiff penalty springs with damping."""
    s = P[STROKE]
    if x < 0.0:
        return -P[STOP_K] * x - P[STOP_C] * v
    if x > s:
        return -P[STOP_K] * (x - s) - P[STOP_C] * v
    return 0.0


@kernel
def external_force(t, y, P):
    """Force of an external load on the piston (against +x)."""
    kind = int(P[EXT_KIND])
    if kind == 1:
        return P[EXT_K] * (y[X] - y[X2]) + P[EXT_C] * (y[V] - y[V2])
    if kind == 2:
        return P[EXT_F] * math.sin(2.0 * math.pi * P[EXT_FREQ] * t + P[EXT_PHASE])
    return 0.0


@kernel
def applied_force(t, y, P):
    """Fluid force p1 A1 - p2 A2 minus the external load, plus the stops."""
    return y[P1] * P[A1] - y[P2] * P[A2] - external_force(t, y, P) + stop_force(y[X], y[V], P)


@kernel
def leak_flow(x, dp, P):
    """Internal leakage side 1 -> side 2: laminar C(x) dp plus a turbulent part."""
    cl = P[LEAK_CL]
    if P[LEAK_BAND] != 0.0:
        z = (x - P[LEAK_X]) / P[LEAK_W]
        cl *= 1.0 + P[LEAK_BAND] * math.exp(-z * z)
    q = cl * dp
    if P[LEAK_CT] > 0.0:
        q += P[LEAK_CT] * sroot(dp, P[DP_T])
    return q


@kernel
def history_at(H, t, h, m_now, col):
    """Linear interpolation of history column col at time t (fine grid m*h, ring buffer)."""
    NB = H.shape[0]
    s = t / h
    if s <= 0.0:
        return H[0, col] if m_now < NB else H[(m_now + 1) % NB, col]
    i = int(math.floor(s))
    if i >= m_now:
        return H[m_now % NB, col]
    f = s - i
    return (1.0 - f) * H[i % NB, col] + f * H[(i + 1) % NB, col]


@kernel
def valve_end_pressure(c, zc, uv, pb_or_pa, ps, side, P):
    """Pressure at a line's valve end: p = c + Zc q(p), solved by safeguarded Newton."""
    lo = -1.0e7
    hi = 3.0 * ps + 1.0e7
    p = min(max(c, lo), hi)
    for _ in range(40):
        if side == 1:
            q, _, _ = port_flows(uv, p, pb_or_pa, ps, P)
            q2, _, _ = port_flows(uv, p + 1.0, pb_or_pa, ps, P)
        else:
            _, q, _ = port_flows(uv, pb_or_pa, p, ps, P)
            _, q2, _ = port_flows(uv, pb_or_pa, p + 1.0, ps, P)
        f = c + zc * q - p
        if abs(f) < 0.5:
            return p
        if f > 0.0:
            lo = p
        else:
            hi = p
        df = zc * (q2 - q) - 1.0
        pn = p - f / df
        if not (lo < pn < hi):
            pn = 0.5 * (lo + hi)
        p = pn
    return p


@kernel
def valve_opening(t, y, u_old, u_new, t_sw, P):
    """Spool opening (command held, dead time, spool dynamics, null bias), |opening| <= 1."""
    if int(P[SPOOL_ORDER]) == 0:
        uv = u_new if t >= t_sw else u_old
    else:
        uv = y[US]
    uv += P[U_BIAS]
    return min(max(uv, -1.0), 1.0)


@kernel
def valve_ports(t, y, u_old, u_new, t_sw, P):
    """(pa, pb, qa, qb, q into chamber 1, q into chamber 2, qs): valve-end and chamber-end flows."""
    uv = valve_opening(t, y, u_old, u_new, t_sw, P)
    ps = y[PSN] if int(P[SUP_MODEL]) != 0 else P[PS]
    if int(P[LINE_ON]) == 0:
        qa, qb, qs = port_flows(uv, y[P1], y[P2], ps, P)
        return y[P1], y[P2], qa, qb, qa, qb, qs
    z1 = P[LINE_ZC1]
    z2 = P[LINE_ZC2]
    # a line end that would fall below the floor cavitates: held at the floor, the wave leaving it
    # carries (p_floor - c)/Zc (the vapour cavity takes up the difference to the valve's flow)
    pf = P[P_FLOOR]
    pa = max(valve_end_pressure(y[CA1], z1, uv, 0.0, ps, 1, P), pf)
    pb = max(valve_end_pressure(y[CA2], z2, uv, 0.0, ps, 2, P), pf)
    _, _, qs = port_flows(uv, pa, pb, ps, P)
    qa = (pa - y[CA1]) / z1
    qb = (pb - y[CA2]) / z2
    q1 = (y[CB1] - y[P1]) / z1
    q2 = (y[CB2] - y[P2]) / z2
    return pa, pb, qa, qb, q1, q2, qs


@kernel
def rhs(t, y, dy, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now):
    """dy/dt of the plant in mechanical mode ``mode`` (0 stuck, +1/-1 sliding; GMS: ignored)."""
    for i in range(y.shape[0]):
        dy[i] = 0.0
    x = y[X]
    v = y[V]
    pa, pb, qa, qb, q1, q2, qs = valve_ports(t, y, u_old, u_new, t_sw, P)
    # lines: characteristics low-pass filtered towards the far end's wave of time T ago
    if int(P[LINE_ON]) != 0:
        tl = t - P[LINE_T]
        tf = P[LINE_TAUF]
        z1 = P[LINE_ZC1]
        z2 = P[LINE_ZC2]
        ca1 = history_at(H, tl, h, m_now, 2) + z1 * history_at(H, tl, h, m_now, 3)
        cb1 = history_at(H, tl, h, m_now, 0) + z1 * history_at(H, tl, h, m_now, 1)
        ca2 = history_at(H, tl, h, m_now, 6) + z2 * history_at(H, tl, h, m_now, 7)
        cb2 = history_at(H, tl, h, m_now, 4) + z2 * history_at(H, tl, h, m_now, 5)
        dy[CA1] = (ca1 - y[CA1]) / tf
        dy[CB1] = (cb1 - y[CB1]) / tf
        dy[CA2] = (ca2 - y[CA2]) / tf
        dy[CB2] = (cb2 - y[CB2]) / tf
    # chambers, eqs. (3)-(4)
    s = P[STROKE]
    xc = min(max(x, 0.0), s)
    vol1 = P[V10] - P[LINE_V1] + P[A1] * xc
    vol2 = P[V20] - P[LINE_V2] + P[A2] * (s - xc)
    ql = leak_flow(x, y[P1] - y[P2], P)
    dp1 = bulk_modulus(y[P1], P) / vol1 * (q1 - P[A1] * v - ql)
    dp2 = bulk_modulus(y[P2], P) / vol2 * (q2 + P[A2] * v + ql)
    pf = P[P_FLOOR]
    if y[P1] <= pf and dp1 < 0.0:
        dp1 = 0.0
    if y[P2] <= pf and dp2 < 0.0:
        dp2 = 0.0
    dy[P1] = dp1
    dy[P2] = dp2
    # motion, eq. (17)
    Fa = applied_force(t, y, P)
    m = P[MASS]
    if int(P[FR_MODEL]) == 1:
        fr = P[VISCOUS] * v
        nst = 0.0
        for i in range(N_GMS):
            fr += y[F_GMS + i]
            if gstick[i]:
                nst += GMS_ALPHA[i]
        fr += P[GMS_ZETA] * 2.0 * math.sqrt(P[GMS_K] * m) * nst * v
        dy[X] = v
        dy[V] = (Fa - fr) / m
        sgn = 1.0 if v >= 0.0 else -1.0
        lvl = sgn * friction_level(abs(v), sgn, x, P)
        for i in range(N_GMS):
            if gstick[i]:
                dy[F_GMS + i] = GMS_KREL[i] * P[GMS_K] * v
            else:
                dy[F_GMS + i] = (GMS_ALPHA[i] * lvl - y[F_GMS + i]) / P[GMS_TAU]
    elif mode == 0:
        dy[X] = 0.0
        dy[V] = 0.0
    else:
        fr = mode * friction_level(abs(v), mode, x, P) + P[VISCOUS] * v
        dy[X] = v
        dy[V] = (Fa - fr) / m
    # external spring-mass
    if int(P[EXT_KIND]) == 1:
        dy[X2] = y[V2]
        dy[V2] = external_force(t, y, P) / P[EXT_M]
    # spool
    order = int(P[SPOOL_ORDER])
    if order != 0:
        uc = u_new if t >= t_sw else u_old
        rate = P[SPOOL_RATE]
        if order == 1:
            d = (uc - y[US]) / P[SPOOL_TAU]
            if rate > 0.0:
                d = min(max(d, -rate), rate)
            dy[US] = d
        else:
            wn = P[SPOOL_WN]
            dy[US] = y[VS]
            a = wn * wn * (uc - y[US]) - 2.0 * P[SPOOL_ZETA] * wn * y[VS]
            if rate > 0.0 and ((y[VS] >= rate and a > 0.0) or (y[VS] <= -rate and a < 0.0)):
                a = 0.0
            dy[VS] = a
    # supply node
    sm = int(P[SUP_MODEL])
    if sm == 1:
        dps = P[PS] - y[PSN]
        rl = P[SUP_R_LAM]
        qf = 2.0 * dps / (rl + math.sqrt(rl * rl + 4.0 * P[SUP_R_TURB] * abs(dps)))
        dy[PSN] = (qf - qs) / P[SUP_CAP]
    elif sm == 2:
        qcmd = min(max(P[SUP_GAIN] * (P[PS] - y[PSN]), 0.0), P[SUP_QMAX])
        dy[QP] = (qcmd - y[QP]) / P[SUP_TAU]
        qrel = P[SUP_K_RELIEF] * max(y[PSN] - P[SUP_RELIEF], 0.0)
        dy[PSN] = (y[QP] - qs - qrel) / P[SUP_CAP]


@kernel
def rk4(t, y, hs, out, k1, k2, k3, k4, tmp, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now):
    """One classical RK4 step of size hs from (t, y) into out."""
    n = y.shape[0]
    rhs(t, y, k1, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now)
    for i in range(n):
        tmp[i] = y[i] + 0.5 * hs * k1[i]
    rhs(t + 0.5 * hs, tmp, k2, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now)
    for i in range(n):
        tmp[i] = y[i] + 0.5 * hs * k2[i]
    rhs(t + 0.5 * hs, tmp, k3, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now)
    for i in range(n):
        tmp[i] = y[i] + hs * k3[i]
    rhs(t + hs, tmp, k4, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now)
    for i in range(n):
        out[i] = y[i] + hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    pf = P[P_FLOOR]
    out[P1] = max(out[P1], pf)
    out[P2] = max(out[P2], pf)


@kernel
def switch_margin(t, y, mode, P):
    """Event function of the hybrid friction: > 0 while the mode holds."""
    if mode == 0:
        Fa = applied_force(t, y, P)
        x = y[X]
        return min(breakaway(1, x, P) - Fa, Fa + breakaway(-1, x, P))
    return mode * y[V]


@kernel
def mode_after(t, y, P):
    """Mode at v = 0: stuck inside the breakaway band, else sliding the way the force pushes."""
    Fa = applied_force(t, y, P)
    if Fa > breakaway(1, y[X], P):
        return 1
    if Fa < -breakaway(-1, y[X], P):
        return -1
    return 0


@kernel
def step(t, y, h, mode, gstick, u_old, u_new, t_sw, P, H, m_now, work):
    """Advance y by one fine step h (in place), locating friction switches; returns the mode."""
    out = work[0]
    k1, k2, k3, k4, tmp, y0 = work[1], work[2], work[3], work[4], work[5], work[6]
    hybrid = int(P[FR_MODEL]) == 0
    tt = t
    left = h
    for _ in range(8):
        rk4(tt, y, left, out, k1, k2, k3, k4, tmp, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now)
        if not hybrid or switch_margin(tt + left, out, mode, P) >= 0.0:
            y[:] = out
            return mode
        # bisect the switching instant
        lo = 0.0
        hi = left
        y0[:] = y
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            rk4(tt, y0, mid, out, k1, k2, k3, k4, tmp, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now)
            if switch_margin(tt + mid, out, mode, P) >= 0.0:
                lo = mid
            else:
                hi = mid
            if hi - lo < 1e-10:
                break
        rk4(tt, y0, hi, out, k1, k2, k3, k4, tmp, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now)
        y[:] = out
        tt += hi
        left -= hi
        if mode != 0:
            y[V] = 0.0
            mode = mode_after(tt, y, P)
        else:
            Fa = applied_force(tt, y, P)
            mode = 1 if Fa > 0.0 else -1
        if left <= 1e-12:
            return mode
    rk4(tt, y, left, out, k1, k2, k3, k4, tmp, mode, gstick, u_old, u_new, t_sw, P, H, h, m_now)
    y[:] = out
    return mode


@kernel
def update_gms(y, gstick, v_prev, x, P):
    """GMS element switching after a step: slip at saturation, stick again when v reverses."""
    v = y[V]
    sgn = 1.0 if v >= 0.0 else -1.0
    lvl = friction_level(abs(v), sgn, x, P)
    for i in range(N_GMS):
        fi = y[F_GMS + i]
        if gstick[i]:
            cap = GMS_ALPHA[i] * lvl
            if abs(fi) >= cap:
                gstick[i] = False
                y[F_GMS + i] = math.copysign(cap, fi)
        elif v_prev * v <= 0.0:
            gstick[i] = True


@kernel
def new_work():
    """Scratch vectors of :func:`step`."""
    return np.zeros((7, N_Y))
