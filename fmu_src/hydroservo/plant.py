"""The plant: eqs. (1)-(7) and (17) composed, and its fixed-step integrator.

State ``y`` (float64 array) and mechanical mode ``mode`` (int, see
:mod:`friction`):

    y[0] x   piston position, m (0 = cap-end stop)
    y[1] v   piston velocity, m/s
    y[2] p1  chamber pressure side 1, Pa (gauge)
    y[3] p2  chamber pressure side 2, Pa (gauge)
    y[4:6]   spool position and rate (spool-dynamics effect)
    y[6:22]  line node pressures and segment flows, side 1 then side 2
    y[-1]    LuGre bristle deflection z, m (pre-sliding friction effect)

Only the first 4 slots exist for the nominal model (6 with spool dynamics,
22 with lines, one more at the end with LuGre friction): :func:`state_size`.

Integration: the valve command u is held over each sampling period Ts
(zero-order hold) and the period is split into ``n_sub`` classic RK4
sub-steps.  Friction transitions are located inside a sub-step: when the
velocity crosses zero, the piston reaches an end stop, or a stuck piston's
fluid force leaves the breakaway band, the crossing instant is found on the
sub-step's cubic Hermite interpolant, the step is redone up to that instant,
the mode switched (an end stop is an inelastic impact: v = 0), and the rest
of the sub-step integrated in the new mode.  Pressures are floored at
``p_floor`` at the end of every RK4 step (cavitation; the stages see the
unfloored intermediate states, and :func:`chamber.pressure_rate` already
fades a falling pressure smoothly towards the floor).
"""
import math

from .chamber import pressure_rate, volumes
from .errors import ParameterError
from .friction import lugre_rates, mode_at_rest, presliding_state, slip_force, stick_band, sticks
from .jit import kernel, np, parallel_kernel, prange
from .line import derive_line_parameters, line_rates
from .parameters import (
    A1,
    A2,
    BETA,
    C1,
    C2,
    C3,
    C4,
    DP_LAM,
    FC_NEG,
    FC_POS,
    LEAK_C,
    LINE_F,
    LINE_FRAC,
    LINE_SEGMENTS,
    LUGRE_SIGMA0,
    MASS,
    P_FLOOR,
    PLANT_PARAMETERS,
    PR,
    PS,
    SPOOL_FN,
    STROKE,
    U_MAX,
    U_OVERLAP,
    V10,
    V20,
)
from .valve import flows, overlap, spool_rates

X, V, P1, P2, XS, VS = 0, 1, 2, 3, 4, 5
LINE1 = 6
LINE2 = LINE1 + 2 * LINE_SEGMENTS
N_STATE_MAX = LINE2 + 2 * LINE_SEGMENTS

#: Default largest RK4 sub-step of the nominal model, s (see tests/test_numerics).
H_NOMINAL = 2.0e-4
#: Sub-steps per period of the fastest effect mode (spool, line) at least.
STEPS_PER_FAST_PERIOD = 25
#: Largest lambda*h of the laminar-region pressure mode (RK4 is stable below 2.785).
LAMINAR_STEP = 2.5


def state_size(P):
    """Length of the state vector the parameters ``P`` need."""
    extra = 1 if P[LUGRE_SIGMA0] > 0.0 else 0
    if P[LINE_F] > 0.0:
        return N_STATE_MAX + extra
    if P[SPOOL_FN] > 0.0:
        return 6 + extra
    return 4 + extra


@kernel
def rhs(y, mode, u, P, dy):
    """Time derivative of the state at command u (held), into ``dy``."""
    x = y[X]
    v = y[V]
    p1 = y[P1]
    p2 = y[P2]
    line = P[LINE_F] > 0.0
    lugre = P[LUGRE_SIGMA0] > 0.0
    iz = len(y) - 1
    if P[SPOOL_FN] > 0.0:
        opening = y[XS]
        dy[XS], dy[VS] = spool_rates(u, y[XS], y[VS], P)
    else:
        opening = u
        if iz + (0 if lugre else 1) > 4:
            dy[XS] = 0.0
            dy[VS] = 0.0
    opening = overlap(min(max(opening, -1.0), 1.0), P[U_OVERLAP])
    if line:
        q1, q2 = flows(opening, y[LINE1], y[LINE2], P)
        q1 = line_rates(y, LINE1, q1, p1, 0, P, dy)
        q2 = line_rates(y, LINE2, q2, p2, 1, P, dy)
    else:
        q1, q2 = flows(opening, p1, p2, P)
    q_leak = P[LEAK_C] * (p1 - p2)
    V1, V2 = volumes(x, P)
    vel = v if mode != 0 else 0.0
    dy[P1] = pressure_rate(p1, V1, q1 - q_leak, P[A1] * vel, P)
    dy[P2] = pressure_rate(p2, V2, q2 + q_leak, -P[A2] * vel, P)
    if mode == 0:
        dy[X] = 0.0
        dy[V] = 0.0
        if lugre:
            dy[iz] = 0.0
    else:
        F = P[A1] * p1 - P[A2] * p2
        dy[X] = v
        if lugre:
            f_fric, dy[iz] = lugre_rates(v, y[iz], P)
        else:
            f_fric = slip_force(v, mode, P)
        dy[V] = (F - f_fric) / P[MASS]


@kernel
def _floor_pressures(y, P):
    pf = P[P_FLOOR]
    if y[P1] < pf:
        y[P1] = pf
    if y[P2] < pf:
        y[P2] = pf
    if P[LINE_F] > 0.0:
        for j in range(LINE_SEGMENTS):
            if y[LINE1 + j] < pf:
                y[LINE1 + j] = pf
            if y[LINE2 + j] < pf:
                y[LINE2 + j] = pf


@kernel
def rk4(y, mode, u, P, h, w, out):
    """One classic RK4 step of size h from y into ``out``; w[0] holds f(y)."""
    n = len(y)
    k1 = w[0]
    k2 = w[1]
    k3 = w[2]
    k4 = w[3]
    yt = w[4]
    rhs(y, mode, u, P, k1)
    for i in range(n):
        yt[i] = y[i] + 0.5 * h * k1[i]
    rhs(yt, mode, u, P, k2)
    for i in range(n):
        yt[i] = y[i] + 0.5 * h * k2[i]
    rhs(yt, mode, u, P, k3)
    for i in range(n):
        yt[i] = y[i] + h * k3[i]
    rhs(yt, mode, u, P, k4)
    for i in range(n):
        out[i] = y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    _floor_pressures(out, P)


@kernel
def _hermite(w0, w1, d0, d1, t):
    t2 = t * t
    t3 = t2 * t
    return ((2 * t3 - 3 * t2 + 1) * w0 + (t3 - 2 * t2 + t) * d0
            + (-2 * t3 + 3 * t2) * w1 + (t3 - t2) * d1)


@kernel
def hermite_root(w0, w1, d0, d1):
    """First-found root in [0, 1] of the cubic Hermite interpolant (w0*w1 <= 0)."""
    lo = 0.0
    hi = 1.0
    flo = w0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        fm = _hermite(w0, w1, d0, d1, mid)
        if (fm <= 0.0) == (flo <= 0.0) and fm != 0.0:
            lo = mid
            flo = fm
        else:
            hi = mid
    return hi


@kernel
def substep(y, mode, u, P, h, w, ynew):
    """Advance y in place by one sub-step h, locating friction events. Returns mode."""
    n = len(y)
    kend = w[5]
    t_left = h
    for _ in range(8):
        rk4(y, mode, u, P, t_left, w, ynew)
        if mode != 0:
            theta = 2.0
            bound = -1.0
            if mode * ynew[V] < 0.0 and not sticks(P):
                mode = -mode  # smooth or LuGre friction: the velocity passes through zero
            elif mode * ynew[V] < 0.0:
                if y[V] == 0.0:
                    # released but pushed straight back: at rest again
                    x_rest = y[X]
                    for i in range(n):
                        y[i] = ynew[i]
                    y[V] = 0.0
                    y[X] = x_rest
                    mode = mode_at_rest(P[A1] * y[P1] - P[A2] * y[P2], y[X], P)
                    return mode
                rhs(ynew, mode, u, P, kend)
                theta = hermite_root(y[V], ynew[V], t_left * w[0][V], t_left * kend[V])
            if ynew[X] < 0.0 or ynew[X] > P[STROKE]:
                b = 0.0 if ynew[X] < 0.0 else P[STROKE]
                rhs(ynew, mode, u, P, kend)
                th = hermite_root(y[X] - b, ynew[X] - b, t_left * w[0][X], t_left * kend[X])
                if th < theta:
                    theta = th
                    bound = b
            if theta > 1.0:
                break
            rk4(y, mode, u, P, theta * t_left, w, ynew)
            for i in range(n):
                y[i] = ynew[i]
            y[V] = 0.0
            if bound >= 0.0:
                y[X] = bound
            else:
                # a velocity reversal located right at a stop: the root's
                # tolerance may leave x a hair outside [0, stroke]
                y[X] = min(max(y[X], 0.0), P[STROKE])
            mode = mode_at_rest(P[A1] * y[P1] - P[A2] * y[P2], y[X], P)
            t_left = t_left * (1.0 - theta)
            if t_left <= 1e-13:
                return mode
        else:
            lo, hi = stick_band(y[X], P)
            F1 = P[A1] * ynew[P1] - P[A2] * ynew[P2]
            if lo <= F1 <= hi:
                break
            edge = hi if F1 > hi else lo
            F0 = P[A1] * y[P1] - P[A2] * y[P2]
            rhs(ynew, mode, u, P, kend)
            dF0 = P[A1] * w[0][P1] - P[A2] * w[0][P2]
            dF1 = P[A1] * kend[P1] - P[A2] * kend[P2]
            theta = hermite_root(F0 - edge, F1 - edge, t_left * dF0, t_left * dF1)
            rk4(y, mode, u, P, theta * t_left, w, ynew)
            for i in range(n):
                y[i] = ynew[i]
            mode = 1 if F1 > hi else -1
            t_left = t_left * (1.0 - theta)
            if t_left <= 1e-13:
                return mode
    for i in range(n):
        y[i] = ynew[i]
    return mode


@kernel
def advance(y, mode, u, P, Ts, n_sub, w, ynew):
    """Advance the plant over one sampling period Ts with u held. Returns mode.

    u is saturated to +-u_max here, the one place every caller goes through.
    """
    um = P[U_MAX]
    u = min(max(u, -um), um)
    h = Ts / n_sub
    for _ in range(n_sub):
        mode = substep(y, mode, u, P, h, w, ynew)
    return mode


@kernel
def sensor_pressures(y, P):
    """Pressures at the transducers, which sit at the cylinder ports (chambers).

    (With lines, transducers at the valve manifold would see the first line
    node, whose small volume makes the force loop of eq. (10) unstable at
    500 Hz; the paper's rig was stable, so its transducers were at the ports.)
    """
    return y[P1], y[P2]


@kernel
def fluid_force(y, P):
    """F = p1*A1 - p2*A2, eq. (5), N."""
    return P[A1] * y[P1] - P[A2] * y[P2]


def work_arrays(n):
    """Scratch arrays for :func:`advance` for a state of length n."""
    return np.zeros((6, n)), np.zeros(n)


def substeps(P, Ts):
    """Number of RK4 sub-steps per period: the nominal h, or finer for fast
    effects (spool, line modes) and for a narrow laminar region.

    Inside the laminar region |dp| < dp_lam the orifice flow is linear in
    the pressure drop, q ~ c*u*dp*(5/4)/sqrt(dp_lam), so a chamber draining
    to (or filling from) a port relaxes with the rate
    lambda = beta/V * c * u_max * 5/(4*sqrt(dp_lam)), fastest in the
    smallest chamber (V10 or V20, the piston at a stop) with the largest
    valve coefficient.  Classic RK4 is stable for lambda*h < 2.785; the
    sub-step keeps lambda*h <= :data:`LAMINAR_STEP` (2.5).  At the default
    dp_lam = 1 bar that allows h = 223 us, so the nominal 200 us stands; at
    dp_lam = 1e4 Pa it needs h <= 71 us (29 sub-steps at 500 Hz; with 10 a
    chamber drained against a stop sticks at a spurious 21 kPa).
    """
    P = np.asarray(P, dtype=float)
    f_fast = max(P[SPOOL_FN], derive_line_parameters(P.copy()))
    h = H_NOMINAL
    if f_fast > 0.0:
        h = min(h, 1.0 / (STEPS_PER_FAST_PERIOD * f_fast))
    v_min = min(P[V10], P[V20])
    if P[LINE_F] > 0.0:
        v_min *= 1.0 - P[LINE_FRAC]
    c_max = max(P[C1], P[C2], P[C3], P[C4])
    lam = P[BETA] / v_min * c_max * P[U_MAX] * 1.25 / math.sqrt(P[DP_LAM])
    if lam > 0.0:
        h = min(h, LAMINAR_STEP / lam)
    h = min(h, _lugre_step(P, c_max))
    return max(1, int(math.ceil(Ts / h - 1e-9)))


def _lugre_step(P, c_max):
    """Largest stable RK4 sub-step of the LuGre bristle law (inf without it).

    The deflection relaxes at the rate sigma0 |v| / g(v): bounded with the
    fastest piston speed the valve allows (full opening, full supply drop
    into the smaller area) and the lowest friction level; and the bristle
    mode sqrt(sigma0 / m) is resolved like the other fast modes.
    """
    s0 = P[LUGRE_SIGMA0]
    if s0 <= 0.0:
        return math.inf
    v_max = c_max * P[U_MAX] * math.sqrt(max(P[PS] - P[PR], 1.0)) / min(P[A1], P[A2])
    g_min = max(min(P[FC_POS], P[FC_NEG]), 1.0)
    f_b = math.sqrt(s0 / P[MASS]) / (2.0 * math.pi)
    return min(LAMINAR_STEP * g_min / (s0 * v_max), 1.0 / (STEPS_PER_FAST_PERIOD * f_b))


def check_plant_parameters(P, names=None):
    """Raise ParameterError naming the first parameter outside its range."""
    for i, spec in enumerate(PLANT_PARAMETERS):
        val = P[i]
        name = spec.name if names is None else names[i]
        if not math.isfinite(val):
            raise ParameterError(f"parameter {name} = {float(val)!r} is not a finite number")
        if not spec.lo <= val <= spec.hi:
            raise ParameterError(f"parameter {name} = {float(val)!r} {spec.unit} is outside "
                                 f"[{spec.lo:g}, {spec.hi:g}] ({spec.description})")


def equilibrium_pressures(P):
    """Chamber pressures at rest with F = 0 near valve null (extending balance).

    With q1 = A1*v, q2 = -A2*v through matched orifices:
    ps - p1 = (A1/A2)^2 (p2 - pr) and p1*A1 = p2*A2.
    """
    a = P[A2] / P[A1]
    p2 = (P[PS] + P[PR] / a ** 2) / (a + 1.0 / a ** 2)
    return a * p2, p2


class Plant:
    """The plant with a settable state, stepped one sampling period at a time.

    ``P`` is the plant parameter vector (:mod:`parameters`); ``Ts`` the
    sampling period.  ``state`` is (y, mode); set it to re-initialise, e.g.
    from measured states in a replay window.
    """

    def __init__(self, P, Ts=0.002, n_sub=None, x0=None, v0=0.0, p1_0=None, p2_0=None):
        self.P = np.array(P, dtype=float)
        check_plant_parameters(self.P)
        derive_line_parameters(self.P)
        self.Ts = float(Ts)
        self.n_sub = substeps(self.P, self.Ts) if n_sub is None else int(n_sub)
        n = state_size(self.P)
        self.y = np.zeros(n)
        self.w, self.ynew = work_arrays(n)
        pe1, pe2 = equilibrium_pressures(self.P)
        self.reset(0.5 * self.P[STROKE] if x0 is None else x0, v0,
                   pe1 if p1_0 is None else p1_0, pe2 if p2_0 is None else p2_0)

    def reset(self, x0, v0=0.0, p1_0=None, p2_0=None):
        """Set the state at rest/moving at x0, v0 with the given pressures."""
        s = self.P[STROKE]
        if not (math.isfinite(x0) and 0.0 <= x0 <= s):
            raise ParameterError(f"x0 = {float(x0)!r} m is outside the stroke [0, {s:g}]")
        for name, val in (("v0", v0), ("p1_0", p1_0), ("p2_0", p2_0)):
            if val is None or not math.isfinite(val):
                raise ParameterError(f"{name} = {val!r} is not a finite number")
        self.y[:] = [0.0] * len(self.y)
        self.y[X], self.y[V], self.y[P1], self.y[P2] = x0, v0, p1_0, p2_0
        if self.P[LINE_F] > 0.0:
            self.y[LINE1:LINE1 + LINE_SEGMENTS] = p1_0
            self.y[LINE2:LINE2 + LINE_SEGMENTS] = p2_0
        if self.P[LUGRE_SIGMA0] > 0.0:
            self.y[-1] = presliding_state(self.P, v0, fluid_force(self.y, self.P))
        if v0 > 0:
            self.mode = 1
        elif v0 < 0:
            self.mode = -1
        else:
            self.mode = int(mode_at_rest(fluid_force(self.y, self.P), x0, self.P))

    @property
    def state(self):
        """(copy of y, mode): the whole internal state."""
        return self.y.copy(), int(self.mode)

    @state.setter
    def state(self, value):
        y, mode = value
        self.y[:] = y
        self.mode = int(mode)

    def step(self, u):
        """Advance one period with command u (saturated to +-u_max)."""
        if not math.isfinite(u):
            raise ParameterError(f"valve command u = {u!r} is not a finite number")
        self.mode = advance(self.y, self.mode, u, self.P, self.Ts, self.n_sub, self.w, self.ynew)
        return self.y

    def outputs(self):
        """(x, v, p1, p2, F) as the sensors see them (before quantisation)."""
        pm1, pm2 = sensor_pressures(self.y, self.P)
        return self.y[X], self.y[V], pm1, pm2, fluid_force(self.y, self.P)


@parallel_kernel
def replay(P, y0, mode0, u, Ts, n_sub):
    """Replay many windows at once: batch k starts at y0[k], mode0[k] with
    parameters P[k] and commands u[k, :]; returns x, v, p1, p2 (sensor) of
    every window at the samples 1..T (after each held command).
    """
    K, T = u.shape
    n = y0.shape[1]
    out = np.empty((K, T, 4))
    for k in prange(K):
        y = y0[k].copy()
        w = np.zeros((6, n))
        ynew = np.zeros(n)
        mode = mode0[k]
        Pk = P[k]
        for t in range(T):
            mode = advance(y, mode, u[k, t], Pk, Ts, n_sub, w, ynew)
            out[k, t, 0] = y[X]
            out[k, t, 1] = y[V]
            pm1, pm2 = sensor_pressures(y, Pk)
            out[k, t, 2] = pm1
            out[k, t, 3] = pm2
    return out
