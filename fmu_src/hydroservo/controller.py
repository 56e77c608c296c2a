"""Controllers: the paper's nonlinear law, eqs. (7), (10), (16), and P/PD.

Each controller is a sampled-data law: at sample t_k it reads the measured
x, p1, p2 and the references, and returns u_k, held by the valve over
[t_k, t_k + Ts).  It carries its *own* copy of the model parameters in the
vector ``Pc`` (slots below), separate from the plant's.  Its settings (gains,
law, friction estimate, sampled form, loop-delay compensation) are described
once, with units, ranges and defaults, in :data:`CONTROLLER_SETTINGS`; the
FMUs declare their parameters from that table.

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

The sampled form of eq. (10) (``sampling``)
------------------------------------------
Eq. (10) makes dF/dt = dF_d/dt - kF (F - F_d) at every instant.  Held over a
sample, u gives a (nearly) constant dF/dt over [t_k, t_k + Ts), so the
continuous law (``sampling = 0``) fed dF_d/dt(t_k) is forward Euler in time:
F misses F_d(t_k + Ts) by about Ts^2/2 * d2F_d/dt2 per sample, which on the
nominal model overshoots a 30 Hz force sine by 11 % at 500 Hz (1/Ts scaling).
The sampled law (``sampling = 1``, the default) is derived for the held
(zero-order-hold) input: it asks for the slope that reaches F_d at the *next*
sample, i.e. dF_d/dt at mid-interval, estimated from the last two samples
(second-order Adams-Bashforth extrapolation, dF_d/dt(t_k + Ts/2) ~
1.5 dF_d/dt(t_k) - 0.5 dF_d/dt(t_k - Ts), exact to O(Ts^2)); the friction
estimate's part of F_d enters as its change over the sample,
(g_hat(v + a Ts) - g_hat(v))/Ts, instead of dg_hat/dv * a.  That secant is
bounded by the estimate's jump divided by Ts: with the Coulomb estimate's
narrow linear zone the derivative form feeds dg_hat/dv * a ~ 2e5 N s/m * a
into dF_d/dt at every velocity reversal and drives u to its limit for a
sample (single-sample u = +-1 spikes); the secant does not.

Friction tables (``table_v``, ``table_f``)
-----------------------------------------
Across its zero crossing a table acts in the observer's prediction like a
damper of slope S = dg_hat/dv: the discrete prediction is well damped only
while Ts*S/m <= 1 (:data:`TABLE_SLOPE_LIMIT`; it oscillates above 1 and is
unstable above 2).  :func:`controller_vector` flattens a steeper table
segment to that limit and warns, naming the breakpoints
(:func:`limit_table_slope`); :data:`DEFAULT_TABLE_V`/``_F`` respect it.

Loop-delay compensation (``delay_comp``)
----------------------------------------
A Jacobi co-simulation master applies the command computed at t_k over
[t_k + Ts, t_k + 2 Ts): one sample of loop delay.  With ``delay_comp = 1``
the controller computes u_k for the state it predicts at t_k + Ts: x and v
by one step of the model acceleration (eq. 17), F by one step of eq. (6)
with the command that is being applied meanwhile (its previous output),
the references by their Taylor series.  Use it only under a Jacobi master
(Gauss-Seidel applies u_k at once; the prediction would then add a lead).

The controller's state ``cs`` holds the observer (x_hat, v_hat, a_hat,
started), for inspection the last F, F_d, dF_d/dt, z and u, and the
previous smooth part of dF_d/dt (for the sampled law).
"""
import math
import warnings
from collections import namedtuple

from .errors import ParameterError
from .jit import kernel, np

__all__ = ["CONTROLLER_SETTINGS", "DEFAULTS", "LINEAR_BASELINE", "DEFAULT_TABLE_V",
           "DEFAULT_TABLE_F", "TABLE_SLOPE_LIMIT", "friction_estimate", "observe", "valve_gain",
           "force_law", "control", "controller_vector", "new_state", "table_slope_numbers",
           "limit_table_slope"]

# --- slots of Pc ----------------------------------------------------------------
(C_STROKE, C_A1, C_A2, C_V10, C_V20, C_MASS, C_PS, C_PR, C_BETA, C_C1, C_C2,
 C_C3, C_C4, C_UMAX, KF, KP, KV, LAW, FRICTION, C_FC_POS, C_FC_NEG, V_EPS,
 OBS_F, DP_MIN, C_TS, KP_LIN, KV_LIN, SAMPLING, DELAY_COMP, G_V, ) = range(30)
N_TABLE = 8
G_F = G_V + N_TABLE
N_CTRL = G_F + N_TABLE

# laws
POSITION, FORCE, P_LAW, PD_LAW = 0, 1, 2, 3
# friction estimates g_hat
G_NONE, G_COULOMB, G_TABLE = 0, 1, 2
# sampled forms of eq. (10)
CONTINUOUS, SAMPLED = 0, 1

# --- slots of the controller state cs ----------------------------------------------
(S_XHAT, S_VHAT, S_AHAT, S_STARTED, S_F, S_FD, S_FD_DOT, S_Z, S_U,
 S_FD_DOT_PREV, S_FD_PREV) = range(11)
N_CSTATE = 11

#: Observer-stability limit on a friction table's slope, Ts*S/m (module docstring).
TABLE_SLOPE_LIMIT = 1.0

#: Default friction table of the shape of Fig. 6 (m/s, N): Coulomb 400 N at
#: speed, stiction rising to about 860 N moving in +x and 590 N in -x.  The
#: inner breakpoints at +-4 mm/s keep Ts*S/m = 0.80 at 500 Hz and 454 kg
#: (below :data:`TABLE_SLOPE_LIMIT`; the earlier +-2 mm/s gave 1.6 and made the
#: loop hunt at rest).
DEFAULT_TABLE_V = (-0.10, -0.038, -0.012, -0.004, 0.004, 0.012, 0.038, 0.10)
DEFAULT_TABLE_F = (-400.0, -400.0, -474.0, -592.0, 861.0, 577.0, 400.0, 400.0)

#: One controller setting: FMU parameter name, unit, default, description, range.
Setting = namedtuple("Setting", "name unit default description lo hi integer")

#: The controller's settings, in one place: the FMUs declare their parameters
#: from this table and :func:`controller_vector` takes its defaults from it.
#: Gains: kF*Ts = 0.3, outer loop 8 Hz with zeta 1 (kp = m w^2, kv = 2 m w).
#: kP = 25 1/m is the P baseline matched to the paper's 0.4 s settling; the
#: paper's own procedure (raise kP until a step oscillates) is measured by
#: ``bench paper`` (its Ku and 0.5 Ku are reported beside it).
CONTROLLER_SETTINGS = (
    Setting("kF", "1/s", 150.0, "force-loop gain kF of eq. (10)", 0.0, 1e4, False),
    Setting("kp", "N/m", 1.15e6, "position gain kp of the desired force, eq. (16)", 0.0, 1e9, False),
    Setting("kv", "N.s/m", 4.6e4, "velocity gain kv of the desired force, eq. (16)", 0.0, 1e8, False),
    Setting("law", "", POSITION, "control law: 0 position tracking (16)+(10), 1 force tracking "
            "(10), 2 P, 3 PD", 0, 3, True),
    Setting("friction", "", G_COULOMB, "friction estimate g_hat: 0 none, 1 Coulomb, 2 table "
            "g_v_i -> g_f_i", 0, 2, True),
    Setting("v_eps", "m/s", 0.002, "half-width of the linear zone of the Coulomb estimate and "
            "of the stuck test", 1e-6, 1.0, False),
    Setting("obs_f", "Hz", 40.0, "bandwidth of the velocity observer (both poles)", 1e-3, 1e4, False),
    Setting("dp_min", "Pa", 1.0e4, "smallest pressure drop in the valve gain z of eq. (7)",
            1.0, 1e7, False),
    Setting("kP", "1/m", 25.0, "P/PD position gain kP (valve command per metre); 25 1/m is "
            "the P baseline matched to the paper's 0.4 s settling", 0.0, 1e4, False),
    Setting("kV", "s/m", 0.0, "P/PD velocity gain kV (0: P law)", 0.0, 1e3, False),
    Setting("sampling", "", SAMPLED, "sampled form of eq. (10): 0 continuous law (dF_d/dt at "
            "t_k, forward Euler in time), 1 held-input law (dF_d/dt at mid-interval, friction "
            "estimate by its change over the sample)", 0, 1, True),
    Setting("delay_comp", "", 0, "loop-delay compensation in samples: 0 none, 1 one-step model "
            "prediction of the measured state (for a Jacobi master, which applies u one "
            "sample late)", 0, 1, True),
)
#: Default gains and settings, by name (from :data:`CONTROLLER_SETTINGS`).
DEFAULTS = {s.name: s.default for s in CONTROLLER_SETTINGS}
#: The P and PD baselines of the bench (section VIII.B): kP from the table,
#: kV = 0.6 s/m for PD.
LINEAR_BASELINE = {"p": {"kP": DEFAULTS["kP"], "kV": 0.0},
                   "pd": {"kP": DEFAULTS["kP"], "kV": 0.6}}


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
def _stiffness(x, Pc):
    """beta (A2^2/V2 + A1^2/V1) of eq. (6) at x (clamped to the stroke), N/m."""
    xc = min(max(x, 0.0), Pc[C_STROKE])
    V1 = Pc[C_V10] + Pc[C_A1] * xc
    V2 = Pc[C_V20] + Pc[C_A2] * (Pc[C_STROKE] - xc)
    return Pc[C_BETA] * (Pc[C_A2] ** 2 / V2 + Pc[C_A1] ** 2 / V1)


@kernel
def force_law(x, v, F, Fd, Fd_dot, p1, p2, Pc, cs):
    """u of eq. (10): (dF_d/dt - kF (F - F_d) + v beta (A2^2/V2 + A1^2/V1)) / z.

    z > 0 in both branches, so the branch follows the sign of the numerator.
    Saturated to +-u_max.  ``Fd_dot`` is the slope asked of F over the
    sample (dF_d/dt(t_k) for the continuous law; see :func:`control`).
    """
    xc = min(max(x, 0.0), Pc[C_STROKE])
    num = Fd_dot - Pc[KF] * (F - Fd) + v * _stiffness(xc, Pc)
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
def _mid_interval(dF, Pc, cs):
    """dF_d/dt at mid-interval from this sample's and the last one's (AB2),
    for the sampled law; dF itself for the continuous law.  Remembers dF."""
    if int(Pc[SAMPLING]) != SAMPLED:
        cs[S_FD_DOT_PREV] = dF
        return dF
    prev = cs[S_FD_DOT_PREV] if cs[S_STARTED] >= 2.0 else dF
    cs[S_FD_DOT_PREV] = dF
    cs[S_STARTED] = 2.0
    return 1.5 * dF - 0.5 * prev


@kernel
def _secant(Fd, dFd, Ts, cs):
    """(F_d(t_k + Ts) - F_d(t_k))/Ts of a smooth (noise-free) reference: the
    cubic through F_d and dF_d/dt at t_k - Ts and t_k, one sample ahead
    (error Ts^3/6 * d4F_d/dt4).  Remembers F_d and dF_d/dt."""
    if cs[S_STARTED] >= 2.0:
        out = 5.0 * (cs[S_FD_PREV] - Fd) / Ts + 2.0 * cs[S_FD_DOT_PREV] + 4.0 * dFd
    else:
        out = dFd
    cs[S_FD_PREV] = Fd
    cs[S_FD_DOT_PREV] = dFd
    cs[S_STARTED] = 2.0
    return out


@kernel
def control(x, p1, p2, ref, Pc, cs):
    """One sample of the selected law; ref = trajectory outputs (x_ref … u_ref).

    P/PD: u = -kP (x - x_ref) - kV (v - v_ref) + u_ref (section VIII.B; the
    command u_ref is zero except in open-loop and identification runs).
    """
    law = int(Pc[LAW])
    Ts = Pc[C_TS]
    comp = int(Pc[DELAY_COMP]) == 1 and cs[S_STARTED] != 0.0
    F = Pc[C_A1] * p1 - Pc[C_A2] * p2
    r0 = ref[0]
    r1 = ref[1]
    r2 = ref[2]
    r3 = ref[3]
    r4 = ref[4]
    r5 = ref[5]
    if comp:  # the references one sample ahead (Taylor series)
        r0 = ref[0] + Ts * (ref[1] + Ts * (0.5 * ref[2] + Ts / 6.0 * ref[3]))
        r1 = ref[1] + Ts * (ref[2] + 0.5 * Ts * ref[3])
        r2 = ref[2] + Ts * ref[3]
        r4 = ref[4] + Ts * ref[5]
    if law == P_LAW or law == PD_LAW:
        v = observe(x, 0.0, Pc, cs)
        xp = x
        if comp:
            xp = cs[S_XHAT] + Ts * v
        u = -Pc[KP_LIN] * (xp - r0) + ref[6]
        if law == PD_LAW:
            u -= Pc[KV_LIN] * (v - r1)
        um = Pc[C_UMAX]
        u = min(max(u, -um), um)
        cs[S_F] = F
        cs[S_U] = u
        return u
    was_started = cs[S_STARTED] != 0.0
    v = observe(x, cs[S_AHAT], Pc, cs)
    g, dg = friction_estimate(v, Pc)
    a = (F - g) / Pc[C_MASS]
    stuck = (int(Pc[FRICTION]) != G_NONE and abs(v) < Pc[V_EPS]
             and -Pc[C_FC_NEG] <= F <= Pc[C_FC_POS])
    if stuck:
        a = 0.0  # sticking: the fluid force is inside the friction band
    cs[S_AHAT] = a
    if comp and was_started:
        # one-step model prediction of the state the command will meet:
        # eq. (17) for x and v, eq. (6) with the command applied meanwhile for F
        u_prev = cs[S_U]
        z_prev = valve_gain(min(max(x, 0.0), Pc[C_STROKE]), p1, p2, u_prev >= 0.0, Pc)
        F = F + Ts * (z_prev * u_prev - v * _stiffness(x, Pc))
        x = cs[S_XHAT] + Ts * v + 0.5 * Ts * Ts * a
        v = v + Ts * a
        g, dg = friction_estimate(v, Pc)
        if not stuck:
            a = (F - g) / Pc[C_MASS]
    if law == FORCE:
        dFd = r5
        if int(Pc[SAMPLING]) == SAMPLED:
            dFd = _secant(r4, r5, Ts, cs)
        return force_law(x, v, F, r4, dFd, p1, p2, Pc, cs)
    m = Pc[C_MASS]
    ev = v - r1
    Fd = m * r2 - Pc[KV] * ev - Pc[KP] * (x - r0) + g                     # eq. (16)
    dFd = m * r3 - Pc[KV] * (a - r2) - Pc[KP] * ev                       # d/dt of (16) ...
    if int(Pc[SAMPLING]) == SAMPLED:
        # ... at mid-interval, and g_hat by its change over the sample
        dFd = _mid_interval(dFd, Pc, cs)
        g1, _ = friction_estimate(v + Ts * a, Pc)
        dFd += (g1 - g) / Ts
    else:
        cs[S_FD_DOT_PREV] = dFd
        dFd += dg * a                                                    # ... with dg_hat/dv a
    return force_law(x, v, F, Fd, dFd, p1, p2, Pc, cs)


def _setting(name):
    for s in CONTROLLER_SETTINGS:
        if s.name == name:
            return s
    raise KeyError(name)


def table_slope_numbers(table_v, table_f, mass, Ts) -> list:
    """Ts*S/m of each segment of a friction table (observer-stability numbers), a list.

    Parameters
    ----------
    table_v : sequence of float
        Breakpoint velocities, m/s (increasing).
    table_f : sequence of float
        Friction forces at the breakpoints, N.
    mass : float
        The controller's model mass, kg.
    Ts : float
        Sampling period, s.
    """
    tv = [float(v) for v in table_v]
    tf = [float(f) for f in table_f]
    return [Ts * abs((tf[i + 1] - tf[i]) / (tv[i + 1] - tv[i])) / mass
            for i in range(len(tv) - 1)]


def limit_table_slope(table_v, table_f, mass, Ts, limit=TABLE_SLOPE_LIMIT, warn=True) -> tuple:
    """The table with every segment steeper than Ts*S/m = ``limit`` flattened.

    A segment i -> i+1 that is too steep has its two end values pulled
    towards their mean until its slope is at the limit (repeated until no
    neighbour is pushed over it).  Returns (table_f, [messages]); with
    ``warn`` each message also goes out as a UserWarning naming the
    breakpoints, e.g. "friction table segment 3-4 (v = -0.002 .. 0.002 m/s):
    Ts*S/m = 1.60 > 1; flattened to ...".

    Parameters
    ----------
    table_v : sequence of float
        Breakpoint velocities, m/s (increasing).
    table_f : sequence of float
        Friction forces at the breakpoints, N.
    mass : float
        The controller's model mass, kg.
    Ts : float
        Sampling period, s.
    limit : float
        Largest Ts*S/m allowed (TABLE_SLOPE_LIMIT).
    warn : bool
        Also issue each message as a UserWarning.
    """
    tv = [float(v) for v in table_v]
    tf = [float(f) for f in table_f]
    smax = limit * mass / Ts
    msgs = []
    for _ in range(4 * len(tv)):
        worst, wi = 0.0, -1
        for i in range(len(tv) - 1):
            s = abs(tf[i + 1] - tf[i]) / (tv[i + 1] - tv[i])
            if s > smax * (1.0 + 1e-12) and s - smax > worst:
                worst, wi = s - smax, i
        if wi < 0:
            break
        i = wi
        dv = tv[i + 1] - tv[i]
        num = Ts * abs(tf[i + 1] - tf[i]) / dv / mass
        mid = 0.5 * (tf[i] + tf[i + 1])
        half = 0.5 * smax * dv * (1.0 if tf[i + 1] > tf[i] else -1.0)
        old = (tf[i], tf[i + 1])
        tf[i], tf[i + 1] = mid - half, mid + half
        msgs.append(f"friction table segment {i}-{i + 1} (v = {tv[i]:g} .. {tv[i + 1]:g} m/s, "
                    f"g = {old[0]:g} .. {old[1]:g} N): Ts*S/m = {num:.2f} > {limit:g} (observer "
                    f"limit at Ts = {Ts:g} s, m = {mass:g} kg); flattened to g = {tf[i]:.1f} .. "
                    f"{tf[i + 1]:.1f} N")
    if warn:
        for m in msgs:
            warnings.warn(m, UserWarning, stacklevel=3)
    return tf, msgs


def controller_vector(rig, **settings) -> "np.ndarray":
    """Pc from a rig (the controller's own model copy) and settings.

    Parameters
    ----------
    rig : hydroservo.rig.Rig
        The rig whose geometry, supply and sampling rate the controller uses.
    **settings
        Any name of :data:`CONTROLLER_SETTINGS`, the model copy (beta,
        c1..c4, mass, coulomb_pos, coulomb_neg), and the friction table
        ``table_v``/``table_f`` (a segment steeper than
        :data:`TABLE_SLOPE_LIMIT` is flattened with a warning).

    Returns
    -------
    numpy.ndarray
        The controller vector Pc.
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
    for name in ("sampling", "delay_comp"):
        spec = _setting(name)
        if s[name] not in range(spec.lo, spec.hi + 1):
            raise ParameterError(f"controller setting {name} = {s[name]!r} is not one of "
                                 f"{list(range(spec.lo, spec.hi + 1))} ({spec.description})")
    if len(table_v) != N_TABLE or len(table_f) != N_TABLE:
        raise ValueError(f"friction table needs {N_TABLE} breakpoints")
    if any(b <= a for a, b in zip(table_v, table_v[1:])):
        raise ValueError(f"friction table velocities must increase: {table_v}")
    Ts = 1.0 / rig["rate"]
    table_f, _ = limit_table_slope(table_v, table_f, model["mass"], Ts)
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
    Pc[C_TS] = Ts
    Pc[KP_LIN], Pc[KV_LIN] = s["kP"], s["kV"]
    Pc[SAMPLING], Pc[DELAY_COMP] = s["sampling"], s["delay_comp"]
    Pc[G_V:G_V + N_TABLE] = table_v
    Pc[G_F:G_F + N_TABLE] = table_f
    return Pc


def new_state() -> "np.ndarray":
    """A fresh controller state (observer not started)."""
    return np.zeros(N_CSTATE)
