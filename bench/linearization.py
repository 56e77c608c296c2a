"""The plant linearized about rest, and the sampled P loop's poles.

At rest (v = 0, valve at null u = 0) the plant of eqs. (1)-(7) and (17) is
linearized by numerical differences of the core's own right-hand side
(:func:`hydroservo.plant.rhs`) and valve flows (:func:`hydroservo.valve.flows`);
no equation is written here a second time, so every effect the plant vector
switches on (spool dynamics, lines, leakage, viscous friction, overlap ...)
is in the linear model too.

What comes out, per position x along the stroke:

- the hydraulic stiffness k_h = -d(dF/dt)/dv = beta (A1^2/V1 + A2^2/V2) of
  eq. (6) and omega_h = sqrt(k_h / m);
- the valve's flow gains Kq = dq/du and flow-pressure coefficients
  Kc = -dq/dp of eqs. (1)-(2).  At null the orifice law q = c u sqrt(dp) has
  Kc = 0 (a critically centred valve): the valve adds no damping;
- z = d(dF/dt)/du of eqs. (6)-(7), and the velocity gain Kv = z / k_h (m/s
  per unit command), one-sided: the branch u >= 0 (extending) and u < 0
  (retracting) have different gains, and a sinusoid through null sees their
  mean (the describing function of a two-slope gain);
- the poles of the sampled P loop u_k = -kP x_{k-d} (zero-order hold over
  Ts, d samples of computation or sensor delay).  Without damping the loop
  is kP Kv omega_h^2 / (s (s^2 + omega_h^2)): unstable for every kP > 0, with
  a growth rate of about kP Kv / 2 at omega_h.

The growth rate of a pole lambda of the sampled loop is ln|lambda| / Ts.
The mode in which p1 and p2 change together at constant force
(A1 dp1 = A2 dp2) does not move the piston; with Kc = 0 it is a pole at
lambda = 1 that the position never sees, and :func:`loop_poles` leaves it
(and any other mode the position does not see) out of the growth rate.
"""
import math
from dataclasses import dataclass, field

import numpy as np
from hydroservo.parameters import A1, A2, LINE_F, LINE_SEGMENTS, LUGRE_SIGMA0, MASS, P_FLOOR, SPOOL_FN, STROKE
from hydroservo.plant import LINE1, LINE2, P1, P2, VS, XS, Plant, V, X, equilibrium_pressures, rhs
from hydroservo.valve import flows

__all__ = ["RestLinearization", "linearize", "loop_poles", "LoopPoles", "ultimate_gain",
           "along_stroke"]

#: Relative step of the central differences in the states (of each state's scale).
_REL = 1e-4
#: Command step of the one-sided differences in u.
_DU = 1e-7


def _scales(P, n):
    """A typical size of each state slot (m, m/s, Pa, spool opening and rate, line
    flows in m^3/s, LuGre deflection in m): the differences' steps and the units in
    which the loop's modes are compared."""
    s = np.full(n, 1e5)                      # pressures: chambers and line nodes
    s[X], s[V] = 1e-3, 1e-2
    if n > XS and P[SPOOL_FN] > 0.0:
        s[XS], s[VS] = 1e-2, 1e-2 * 2.0 * math.pi * P[SPOOL_FN]
    if P[LINE_F] > 0.0:
        for base in (LINE1, LINE2):
            s[base + LINE_SEGMENTS:base + 2 * LINE_SEGMENTS] = 1e-5
    if P[LUGRE_SIGMA0] > 0.0:
        s[-1] = 1e-6
    return s


@dataclass(frozen=True)
class RestLinearization:
    """The plant linearized at rest at one position (SI units).

    ``A`` (n x n) and ``B[branch]`` (n) are d(dy/dt)/dy and d(dy/dt)/du of the
    core's state vector at rest; ``branch`` is ``"extend"`` (u >= 0),
    ``"retract"`` (u < 0) or ``"mean"``.
    """

    x: float
    p1: float
    p2: float
    mass: float
    A: np.ndarray
    B: dict
    k_h: float
    Kq: dict
    Kc: tuple
    z: dict
    damping: float
    scales: np.ndarray
    _held: dict = field(default_factory=dict, compare=False, repr=False)

    def held(self, Ts, branch="mean") -> tuple:
        """(Phi, Gamma) of the plant held over Ts (zero-order hold), in scaled states
        (computed once per Ts and branch).

        Parameters
        ----------
        Ts : float
            Sampling period, s.
        branch : str
            Valve branch of B.
        """
        key = (float(Ts), branch)
        if key not in self._held:
            s = self.scales
            self._held[key] = _zoh(self.A * s[None, :] / s[:, None], self.B[branch] / s, Ts)
        return self._held[key]

    @property
    def omega_h(self) -> float:
        """Hydraulic natural frequency sqrt(k_h / m), rad/s."""
        return math.sqrt(self.k_h / self.mass)

    @property
    def f_h(self) -> float:
        """Hydraulic natural frequency, Hz."""
        return self.omega_h / (2.0 * math.pi)

    @property
    def Kv(self) -> dict:
        """Velocity gain z / k_h per branch, m/s per unit command."""
        return {k: v / self.k_h for k, v in self.z.items()}

    def poles(self, kP, Ts, delay=0, branch="mean") -> "LoopPoles":
        """The sampled P loop's poles at gain kP (:func:`loop_poles`).

        Parameters
        ----------
        kP : float
            P gain, 1/m (valve command per metre).
        Ts : float
            Sampling period, s.
        delay : int
            Samples between the position sample and the command it sets.
        branch : str
            Valve branch of B: "mean", "extend" or "retract".
        """
        return loop_poles(self, kP, Ts, delay, branch)


def _rest_state(P, x, p1, p2):
    """The core's full state at rest at x (lines at chamber pressure, spool at null)
    and the parameter vector with its derived slots, from :class:`hydroservo.plant.Plant`."""
    pl = Plant(P, x0=x, p1_0=p1, p2_0=p2)
    return pl.y.copy(), pl.P


def _f(y, u, P):
    dy = np.zeros(len(y))
    rhs(y, 1, u, P, dy)   # sliding mode: Coulomb friction is a constant, its slope is viscous
    return dy


def _jacobians(y0, P):
    """(A, {branch: B}) of the core's rhs at (y0, u = 0) by differences."""
    n = len(y0)
    h = _REL * _scales(P, n)
    A = np.empty((n, n))
    for j in range(n):
        yp, ym = y0.copy(), y0.copy()
        yp[j] += h[j]
        ym[j] -= h[j]
        A[:, j] = (_f(yp, 0.0, P) - _f(ym, 0.0, P)) / (2.0 * h[j])
    f0 = _f(y0, 0.0, P)
    B = {"extend": (_f(y0, _DU, P) - f0) / _DU, "retract": (f0 - _f(y0, -_DU, P)) / _DU}
    B["mean"] = 0.5 * (B["extend"] + B["retract"])
    return A, B


def linearize(P, x, p1=None, p2=None) -> RestLinearization:
    """The plant ``P`` linearized at rest at position ``x`` (valve at null).

    Parameters
    ----------
    P : array
        Plant parameter vector (effects applied, e.g. ``RigEmulator.P``).
    x : float
        Piston position, m (0 = cap-end stop).
    p1, p2 : float or None
        Resting chamber pressures, Pa (default: the plant's equilibrium
        pressures, F = 0 with the extending flow balance,
        :func:`hydroservo.plant.equilibrium_pressures`).

    Returns
    -------
    RestLinearization
    """
    P = np.asarray(P, dtype=float)
    if not 0.0 < x < P[STROKE]:
        raise ValueError(f"x = {x!r} m is not inside the stroke (0, {P[STROKE]:g})")
    pe1, pe2 = equilibrium_pressures(P)
    p1 = pe1 if p1 is None else float(p1)
    p2 = pe2 if p2 is None else float(p2)
    if min(p1, p2) <= P[P_FLOOR]:
        raise ValueError(f"resting pressures p1 = {p1:g}, p2 = {p2:g} Pa must lie above the "
                         f"cavitation floor {P[P_FLOOR]:g} Pa")
    y0, Pf = _rest_state(P, x, p1, p2)
    A, B = _jacobians(y0, Pf)
    # the quasi-static gains (k_h, z, Kv) of the valve and chambers, eqs. (6)-(7): spool
    # at its steady state (opening = u) and the lines' oil counted in the chambers
    Pq = P.copy()
    Pq[SPOOL_FN] = 0.0
    Pq[LINE_F] = 0.0
    yq, Pq = _rest_state(Pq, x, p1, p2)
    Aq, Bq = _jacobians(yq, Pq)
    a1, a2 = Pq[A1], Pq[A2]

    def force_rate(col):  # d(dF/dt) = A1 dp1' - A2 dp2', eq. (5)
        return a1 * col[P1] - a2 * col[P2]

    k_h = -force_rate(Aq[:, V])
    z = {k: force_rate(b) for k, b in Bq.items()}
    Kq = {}
    for name, du in (("extend", _DU), ("retract", -_DU)):
        q1, q2 = flows(du, p1, p2, Pq)
        Kq[name] = (q1 / du, -q2 / du)
    Kc = []
    for i in (0, 1):                             # -dq_i/dp_i at null, eqs. (1)-(2)
        hi, lo = [p1, p2], [p1, p2]
        hi[i] += 1.0
        lo[i] -= 1.0
        Kc.append(0.0 - (flows(0.0, hi[0], hi[1], Pq)[i] - flows(0.0, lo[0], lo[1], Pq)[i]) / 2.0)
    damping = -Aq[V, V] * Pq[MASS]
    return RestLinearization(float(x), p1, p2, float(Pq[MASS]), A, B, float(k_h), Kq, tuple(Kc),
                             z, float(damping), _scales(Pf, len(y0)))


@dataclass(frozen=True)
class LoopPoles:
    """Poles of the sampled P loop: all of them (z-plane), and the dominant one
    the position sees (largest magnitude): its growth rate (1/s) and frequency (Hz)."""

    poles: np.ndarray
    seen: np.ndarray
    growth_rate: float
    frequency: float
    kP: float
    Ts: float
    delay: int

    @property
    def stable(self) -> bool:
        """True when every pole the position sees is inside the unit circle."""
        return self.growth_rate < 0.0


def _zoh(A, B, Ts):
    """Zero-order-hold discretization: (Phi, Gamma) from expm of [[A, B], [0, 0]] Ts."""
    from scipy.linalg import expm
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = B
    E = expm(M * Ts)
    return E[:n, :n], E[:n, n]


def loop_poles(lin, kP, Ts, delay=0, branch="mean") -> LoopPoles:
    """Poles of the sampled loop u_k = -kP x_{k - delay} on the linearized plant.

    The plant is held over each period (zero-order hold, as the bench's
    closed loop); ``delay`` samples of computation or sensor delay are
    delay registers of x.  A pole whose mode the position does not see
    (the pressure level at constant force) is left out of the growth rate.

    Parameters
    ----------
    lin : RestLinearization
        The linearized plant.
    kP : float
        P gain, 1/m.
    Ts : float
        Sampling period, s.
    delay : int
        Samples of delay (0: the command is computed from the current sample).
    branch : str
        Valve branch of B: "mean" (a sinusoid through null), "extend" or "retract".

    Returns
    -------
    LoopPoles
    """
    delay = int(delay)
    if delay < 0:
        raise ValueError(f"delay = {delay} samples must be >= 0")
    if branch not in lin.B:
        raise ValueError(f"branch '{branch}' is not one of {', '.join(lin.B)}")
    s = lin.scales                                 # scaled states: y = s * ys
    Phi, Gam = lin.held(Ts, branch)
    n = len(s)
    N = n + delay
    M = np.zeros((N, N))
    M[:n, :n] = Phi
    gain = kP * s[X]                               # u per unit of the scaled x
    if delay == 0:
        M[:n, X] -= Gam * gain
    else:
        M[:n, n + delay - 1] -= Gam * gain         # u_k from the oldest register
        M[n, X] = 1.0                              # register 0 <- x_k
        for i in range(1, delay):
            M[n + i, n + i - 1] = 1.0
    lam, W = np.linalg.eig(M)
    # the position sees a mode when its eigenvector has an x component and the
    # command moves it (controllable through Gamma): the PBH tests, on scaled states
    Bc = np.zeros(N)
    Bc[:n] = Gam
    Winv = np.linalg.inv(W)
    obs = np.abs(W[X, :]) / np.linalg.norm(W, axis=0)
    ctr = np.abs(Winv @ Bc) / (np.linalg.norm(Winv, axis=1) * max(np.linalg.norm(Bc), 1e-300))
    seen = (obs > 1e-6) & (ctr > 1e-6)
    if not seen.any():
        seen[:] = True
    mag = np.abs(lam[seen])
    k = int(np.argmax(mag))
    dom = lam[seen][k]
    return LoopPoles(lam, seen, float(math.log(abs(dom)) / Ts),
                     float(abs(np.angle(dom)) / (2.0 * math.pi * Ts)), float(kP), float(Ts), delay)


def ultimate_gain(lin, Ts, delay=0, branch="mean", k_max=1e4, rtol=1e-4) -> float:
    """The linear ultimate gain: the smallest kP (1/m) at which the sampled loop's
    dominant seen pole reaches the unit circle.

    0.0 when the loop is unstable for every kP > 0 (no damping: Kc = 0 and no
    viscous friction); inf when it stays stable up to ``k_max``.  With viscous
    damping b and no sampling it is b / (m Kv): the mode is damped at b / (2 m)
    and the P loop feeds it kP Kv / 2.

    Parameters
    ----------
    lin : RestLinearization
        The linearized plant.
    Ts : float
        Sampling period, s.
    delay : int
        Samples of delay.
    branch : str
        Valve branch of B.
    k_max : float
        Largest gain searched, 1/m.
    rtol : float
        Relative tolerance of the bisection.
    """
    def growth(k):
        return loop_poles(lin, k, Ts, delay, branch).growth_rate

    lo = 1e-3
    if growth(lo) >= 0.0:
        return 0.0
    hi = 1.0
    while growth(hi) < 0.0:
        lo, hi = hi, 2.0 * hi
        if hi > k_max:
            return math.inf
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if growth(mid) < 0.0:
            lo = mid
        else:
            hi = mid
    return hi


def along_stroke(P, positions, kP, Ts, delays=(0, 1), pressures=None) -> list:
    """The linearization and the P loop's dominant pole at each position.

    Parameters
    ----------
    P : array
        Plant parameter vector.
    positions : sequence of float
        Positions, m.
    kP : float
        P gain, 1/m.
    Ts : float
        Sampling period, s.
    delays : sequence of int
        Delays (samples) to evaluate the poles at.
    pressures : dict or None
        {position: (p1, p2)} resting pressures (default: the equilibrium).

    Returns
    -------
    list of dict
        Per position: ``x`` (m), ``p1``, ``p2`` (Pa), ``k_h`` (N/m),
        ``f_h`` (Hz), ``Kq`` and ``Kv`` per branch, ``Kc``, ``damping``
        (N s/m), and ``growth`` {delay: (growth rate 1/s, frequency Hz)}.
    """
    out = []
    for x in positions:
        p1, p2 = (pressures or {}).get(x, (None, None))
        lin = linearize(P, float(x), p1, p2)
        row = {"x": lin.x, "p1": lin.p1, "p2": lin.p2, "k_h": lin.k_h, "f_h": lin.f_h,
               "Kq": lin.Kq, "Kv": lin.Kv, "Kc": lin.Kc, "damping": lin.damping, "growth": {}}
        for d in delays:
            lp = lin.poles(kP, Ts, d)
            row["growth"][int(d)] = (lp.growth_rate, lp.frequency)
        out.append(row)
    return out
