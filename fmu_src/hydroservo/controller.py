"""Controllers: the paper's nonlinear law, eqs. (7), (10), (16), and P/PD.

Each controller is a sampled-data law: at sample t_k it reads the measured
x, p1, p2 and the references, and returns u_k, held by the valve over
[t_k, t_k + Ts).  It carries its *own* copy of the model parameters in the
vector ``Pc`` (slots below), separate from the plant's.

Velocity and acceleration are estimated inside, from position and pressures
(:func:`observe`): a critically damped alpha-beta observer on the measured
position whose prediction uses the model acceleration a = (F - g_hat(v))/m
of eq. (17) (the linear laws, which have no model, predict with a = 0).
With a friction estimate, a piston that is nearly at rest (|v_hat| < v_eps)
with the fluid force inside the Coulomb band is taken as stuck, a = 0;
otherwise the observer invents a creeping velocity that, through the
v*beta*(A1^2/V1 + A2^2/V2) term of eq. (10), makes the loop hunt in
stick-slip around rest.  Its
bandwidth ``obs_f`` sets both poles at exp(-2*pi*obs_f*Ts).  The
acceleration fed to dF_d/dt is the model acceleration of the same sample, so
no measured signal is differentiated.

The controller's state ``cs`` holds the observer (x_hat, v_hat, a_hat,
started) and, for inspection, the last F, F_d, dF_d/dt, z and u.
"""
import math

import numpy as np

from .jit import kernel

# --- slots of Pc ----------------------------------------------------------------
(C_STROKE, C_A1, C_A2, C_V10, C_V20, C_MASS, C_PS, C_PR, C_BETA, C_C1, C_C2,
 C_C3, C_C4, C_UMAX, KF, KP, KV, LAW, FRICTION, C_FC_POS, C_FC_NEG, V_EPS,
 OBS_F, DP_MIN, C_TS, KP_LIN, KV_LIN, G_V, ) = range(28)
N_TABLE = 8
G_F = G_V + N_TABLE
N_CTRL = G_F + N_TABLE

# laws
POSITION, FORCE, P_LAW, PD_LAW = 0, 1, 2, 3
# friction estimates g_hat
G_NONE, G_COULOMB, G_TABLE = 0, 1, 2

# --- slots of the controller state cs ----------------------------------------------
(S_XHAT, S_VHAT, S_AHAT, S_STARTED, S_F, S_FD, S_FD_DOT, S_Z, S_U) = range(9)
N_CSTATE = 9

#: Default friction table of the shape of Fig. 6 (m/s, N): Coulomb 400 N at
#: speed, stiction rising to about 860 N moving in +x and 590 N in -x.
DEFAULT_TABLE_V = (-0.10, -0.038, -0.01, -0.002, 0.002, 0.01, 0.038, 0.10)
DEFAULT_TABLE_F = (-400.0, -400.0, -474.0, -592.0, 861.0, 577.0, 400.0, 400.0)


@kernel
def friction_estimate(v, Pc):
    """(g_hat(v), dg_hat/dv) of the selected friction estimate, N and N.s/m.

    Coulomb: fc*sat(v/v_eps), a sign function with a narrow linear zone
    |v| < v_eps so that observer noise near v = 0 does not chatter.
    Table: piecewise-linear through the breakpoints (v_i, g_i), constant
    beyond the ends.
    """
    kind = int(Pc[FRICTION])
    if kind == G_COULOMB:
        eps = Pc[V_EPS]
        if v >= 0.0:
            if v >= eps:
                return Pc[C_FC_POS], 0.0
            return Pc[C_FC_POS] * v / eps, Pc[C_FC_POS] / eps
        if v <= -eps:
            return -Pc[C_FC_NEG], 0.0
        return Pc[C_FC_NEG] * v / eps, Pc[C_FC_NEG] / eps
    if kind == G_TABLE:
        if v <= Pc[G_V]:
            return Pc[G_F], 0.0
        for i in range(N_TABLE - 1):
            v0 = Pc[G_V + i]
            v1 = Pc[G_V + i + 1]
            if v <= v1:
                slope = (Pc[G_F + i + 1] - Pc[G_F + i]) / (v1 - v0)
                return Pc[G_F + i] + slope * (v - v0), slope
        return Pc[G_F + N_TABLE - 1], 0.0
    return 0.0, 0.0


@kernel
def observe(x_meas, a_model, Pc, cs):
    """Update the alpha-beta observer with a position sample; returns v_hat."""
    Ts = Pc[C_TS]
    if cs[S_STARTED] == 0.0:
        cs[S_XHAT] = x_meas
        cs[S_VHAT] = 0.0
        cs[S_STARTED] = 1.0
    else:
        r = math.exp(-2.0 * math.pi * Pc[OBS_F] * Ts)
        alpha = 1.0 - r * r
        beta = (1.0 - r) * (1.0 - r)
        a = cs[S_AHAT]
        x_pred = cs[S_XHAT] + Ts * cs[S_VHAT] + 0.5 * Ts * Ts * a
        v_pred = cs[S_VHAT] + Ts * a
        res = x_meas - x_pred
        cs[S_XHAT] = x_pred + alpha * res
        cs[S_VHAT] = v_pred + beta / Ts * res
    return cs[S_VHAT]


@kernel
def valve_gain(x, p1, p2, positive, Pc):
    """z of eq. (7) for the branch u >= 0 (positive) or u < 0, 1/s * N."""
    V1 = Pc[C_V10] + Pc[C_A1] * x
    V2 = Pc[C_V20] + Pc[C_A2] * (Pc[C_STROKE] - x)
    dm = Pc[DP_MIN]
    if positive:
        return Pc[C_BETA] * (Pc[C_A2] * Pc[C_C3] / V2 * math.sqrt(max(p2 - Pc[C_PR], dm))
                             + Pc[C_A1] * Pc[C_C1] / V1 * math.sqrt(max(Pc[C_PS] - p1, dm)))
    return Pc[C_BETA] * (Pc[C_A2] * Pc[C_C4] / V2 * math.sqrt(max(Pc[C_PS] - p2, dm))
                         + Pc[C_A1] * Pc[C_C2] / V1 * math.sqrt(max(p1 - Pc[C_PR], dm)))


@kernel
def force_law(x, v, F, Fd, Fd_dot, p1, p2, Pc, cs):
    """u of eq. (10): (dF_d/dt - kF (F - F_d) + v beta (A2^2/V2 + A1^2/V1)) / z.

    z > 0 in both branches, so the branch follows the sign of the numerator.
    Saturated to +-u_max.
    """
    xc = min(max(x, 0.0), Pc[C_STROKE])
    V1 = Pc[C_V10] + Pc[C_A1] * xc
    V2 = Pc[C_V20] + Pc[C_A2] * (Pc[C_STROKE] - xc)
    kh = Pc[C_BETA] * (Pc[C_A2] ** 2 / V2 + Pc[C_A1] ** 2 / V1)
    num = Fd_dot - Pc[KF] * (F - Fd) + v * kh
    z = valve_gain(xc, p1, p2, num >= 0.0, Pc)
    u = num / z
    um = Pc[C_UMAX]
    u = min(max(u, -um), um)
    cs[S_F] = F
    cs[S_FD] = Fd
    cs[S_FD_DOT] = Fd_dot
    cs[S_Z] = z
    cs[S_U] = u
    return u


@kernel
def control(x, p1, p2, ref, Pc, cs):
    """One sample of the selected law; ref = trajectory outputs (x_ref … u_ref).

    P/PD: u = -kP (x - x_ref) - kV (v - v_ref) + u_ref (section VIII.B; the
    command u_ref is zero except in open-loop and identification runs).
    """
    law = int(Pc[LAW])
    F = Pc[C_A1] * p1 - Pc[C_A2] * p2
    if law == P_LAW or law == PD_LAW:
        v = observe(x, 0.0, Pc, cs)
        u = -Pc[KP_LIN] * (x - ref[0]) + ref[6]
        if law == PD_LAW:
            u -= Pc[KV_LIN] * (v - ref[1])
        um = Pc[C_UMAX]
        u = min(max(u, -um), um)
        cs[S_F] = F
        cs[S_U] = u
        return u
    v = observe(x, cs[S_AHAT], Pc, cs)
    g, dg = friction_estimate(v, Pc)
    a = (F - g) / Pc[C_MASS]
    if (int(Pc[FRICTION]) != G_NONE and abs(v) < Pc[V_EPS]
            and -Pc[C_FC_NEG] <= F <= Pc[C_FC_POS]):
        a = 0.0  # sticking: the fluid force is inside the friction band
    cs[S_AHAT] = a
    if law == FORCE:
        return force_law(x, v, F, ref[4], ref[5], p1, p2, Pc, cs)
    m = Pc[C_MASS]
    ev = v - ref[1]
    Fd = m * ref[2] - Pc[KV] * ev - Pc[KP] * (x - ref[0]) + g            # eq. (16)
    Fd_dot = m * ref[3] - Pc[KV] * (a - ref[2]) - Pc[KP] * ev + dg * a  # d/dt of (16)
    return force_law(x, v, F, Fd, Fd_dot, p1, p2, Pc, cs)


#: Default gains and settings (see README: kF*Ts = 0.3, outer loop 8 Hz, zeta 1).
DEFAULTS = dict(kF=150.0, kp=1.15e6, kv=4.6e4, law=POSITION, friction=G_COULOMB,
                v_eps=0.002, obs_f=40.0, dp_min=1.0e4, kP=20.0, kV=0.0)


def controller_vector(rig, **settings):
    """Pc from a rig (the controller's own model copy) and settings.

    ``settings`` may override any of DEFAULTS and the model copy
    (beta, c1..c4, mass, coulomb_pos, coulomb_neg), and set the friction
    table with ``table_v``/``table_f``.
    """
    s = dict(DEFAULTS)
    model = dict(beta=rig["beta"], c1=rig["c1"], c2=rig["c2"], c3=rig["c3"], c4=rig["c4"],
                 mass=rig["mass"], coulomb_pos=rig["coulomb_pos"], coulomb_neg=rig["coulomb_neg"])
    table_v = list(DEFAULT_TABLE_V)
    table_f = list(DEFAULT_TABLE_F)
    for k, val in settings.items():
        if k in s:
            s[k] = val
        elif k in model:
            model[k] = val
        elif k == "table_v":
            table_v = list(val)
        elif k == "table_f":
            table_f = list(val)
        else:
            raise KeyError(f"unknown controller setting '{k}'")
    if len(table_v) != N_TABLE or len(table_f) != N_TABLE:
        raise ValueError(f"friction table needs {N_TABLE} breakpoints")
    if any(b <= a for a, b in zip(table_v, table_v[1:])):
        raise ValueError(f"friction table velocities must increase: {table_v}")
    Pc = np.zeros(N_CTRL)
    Pc[C_STROKE], Pc[C_A1], Pc[C_A2] = rig["stroke"], rig.A1, rig.A2
    Pc[C_V10], Pc[C_V20], Pc[C_MASS] = rig["V10"], rig["V20"], model["mass"]
    Pc[C_PS], Pc[C_PR], Pc[C_BETA] = rig["ps"], rig["pr"], model["beta"]
    Pc[C_C1], Pc[C_C2], Pc[C_C3], Pc[C_C4] = model["c1"], model["c2"], model["c3"], model["c4"]
    Pc[C_UMAX] = rig["u_max"]
    Pc[KF], Pc[KP], Pc[KV] = s["kF"], s["kp"], s["kv"]
    Pc[LAW], Pc[FRICTION] = s["law"], s["friction"]
    Pc[C_FC_POS], Pc[C_FC_NEG] = model["coulomb_pos"], model["coulomb_neg"]
    Pc[V_EPS], Pc[OBS_F], Pc[DP_MIN] = s["v_eps"], s["obs_f"], s["dp_min"]
    Pc[C_TS] = 1.0 / rig["rate"]
    Pc[KP_LIN], Pc[KV_LIN] = s["kP"], s["kV"]
    Pc[G_V:G_V + N_TABLE] = table_v
    Pc[G_F:G_F + N_TABLE] = table_f
    return Pc


def new_state():
    """A fresh controller state (observer not started)."""
    return np.zeros(N_CSTATE)
