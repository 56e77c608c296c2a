"""The reference plant stepper's integrator: scipy's Radau with friction-mode events.

:func:`integrate_period` integrates the plant's right-hand side
(:func:`hydroservo.plant.rhs`, shared with the core) over one sample period
with the command held, handling the friction modes with ``solve_ivp``
terminal events:

- sliding (mode +-1): the velocity crossing zero (-> at rest, the new mode
  from :func:`hydroservo.friction.mode_at_rest`) and the piston reaching an
  end stop (inelastic impact: x = bound, v = 0, then at rest);
- stuck (mode 0): the fluid force leaving the breakaway band of
  :func:`hydroservo.friction.stick_band` (-> sliding in the direction of
  the force, from v = 0).

After an event the integration restarts in the new mode from the event
instant.  The valve command is saturated to +-u_max as
:func:`hydroservo.plant.advance` does.  :class:`bench.schemes.core.RadauPlant`
steps it in the master schemes (bench.verify.reference, bench.interop.ssp).
"""
import math

import numpy as np
from hydroservo import plant
from hydroservo.errors import TraceError
from hydroservo.friction import mode_at_rest, stick_band
from hydroservo.parameters import A1, A2, STROKE, U_MAX
from scipy.integrate import solve_ivp

__all__ = ["METHOD", "RTOL", "ATOL", "SolverStats", "integrate_period"]

#: Default solver settings of the reference.
METHOD = "Radau"
RTOL = 1e-10
#: Absolute tolerances per state component: x [m], v [m/s], p1, p2 [Pa].
ATOL = (1e-12, 1e-9, 1e-3, 1e-3)


class SolverStats:
    """Counters of a reference solution: rhs and Jacobian calls, events by kind."""

    def __init__(self):
        self.nfev = 0
        self.njev = 0
        self.events = {"stop_slip": 0, "end_stop": 0, "breakaway": 0, "rest_again": 0}


def _event(fn, direction):
    fn.terminal = True
    fn.direction = direction
    return fn


def integrate_period(y, mode, u: float, P, t0: float, t1: float, rtol: float = RTOL, atol=ATOL,
                     method: str = METHOD, stats=None) -> tuple:
    """Integrate the plant from (y, mode) over [t0, t1] with command u held.

    Parameters
    ----------
    y : array (4,)
        State x, v, p1, p2 at t0.
    mode : int
        Friction mode at t0 (-1, 0 stuck, +1).
    u : float
        Valve command held over the period.
    P : array
        Plant parameter vector.
    t0, t1 : float
        The period, s.
    rtol, atol, method
        solve_ivp settings.
    stats : SolverStats, optional
        Counters to update.

    ``u`` is saturated to +-u_max here (as plant.advance does).  Returns the
    new (y, mode); y is a fresh array.
    """
    um = P[U_MAX]
    u = float(min(max(u, -um), um))
    y = np.array(y, dtype=float)
    mode = int(mode)
    t = t0
    n_events = 0
    atol = np.asarray(atol, dtype=float)
    while t1 - t > 1e-14 * max(1.0, abs(t1)):
        m = mode

        def f(_t, yy, m=m):
            dy = np.empty(yy.shape[0])
            plant.rhs(np.ascontiguousarray(yy), m, u, P, dy)
            return dy

        kinds = []
        evs = []
        if m != 0:
            evs.append(_event(lambda _t, yy: yy[1], -float(m)))
            kinds.append("stop_slip")
            if m < 0:
                evs.append(_event(lambda _t, yy: yy[0], -1.0))
                kinds.append("end_stop_lo")
            else:
                evs.append(_event(lambda _t, yy: yy[0] - P[STROKE], 1.0))
                kinds.append("end_stop_hi")
        else:
            lo, hi = stick_band(y[0], P)
            if math.isfinite(hi):
                evs.append(_event(lambda _t, yy, hi=hi: P[A1] * yy[2] - P[A2] * yy[3] - hi, 1.0))
                kinds.append("break_pos")
            if math.isfinite(lo):
                evs.append(_event(lambda _t, yy, lo=lo: P[A1] * yy[2] - P[A2] * yy[3] - lo, -1.0))
                kinds.append("break_neg")
        sol = solve_ivp(f, (t, t1), y, method=method, rtol=rtol, atol=atol,
                        events=evs or None)
        if stats is not None:
            stats.nfev += sol.nfev
            stats.njev += sol.njev
        if sol.status < 0:
            raise TraceError(f"reference solver failed at t = {t:.6g} s: {sol.message}")
        if sol.status == 0:
            y = sol.y[:, -1].copy()
            t = t1
            break
        # a terminal event: the earliest one
        te, k = min((sol.t_events[i][0], i) for i in range(len(evs)) if len(sol.t_events[i]))
        y = sol.y_events[k][0].copy()
        kind = kinds[k]
        n_events += 1
        if n_events > 1000:
            raise TraceError(f"reference solver: more than 1000 mode events in one period at t = {t:.6g} s")
        if kind.startswith("break"):
            y[1] = 0.0
            mode = 1 if kind == "break_pos" else -1
            if stats is not None:
                stats.events["breakaway"] += 1
        else:
            if kind == "end_stop_lo":
                y[0] = 0.0
            elif kind == "end_stop_hi":
                y[0] = P[STROKE]
            y[1] = 0.0
            new = int(mode_at_rest(P[A1] * y[2] - P[A2] * y[3], y[0], P))
            if stats is not None:
                key = "end_stop" if kind.startswith("end") else "stop_slip"
                if te <= t:
                    key = "rest_again"
                stats.events[key] += 1
            if te <= t and new == mode:
                # released but pushed straight back, and at rest the force
                # still says "slide": cannot happen with g continuous at 0
                raise TraceError(f"reference solver: stuck in mode {mode} at t = {t:.9g} s")
            mode = new
        t = te
    return y, mode
