"""Steppers of the physics core for the master schemes (bench.schemes.drivers).

- :class:`CoreTrajectory`: :func:`hydroservo.trajectory.evaluate`;
- :class:`CoreController`: :func:`hydroservo.controller.control` on the
  measured x, p1, p2 of the bus row (sensors exact);
- :class:`Rk4Plant`: :class:`hydroservo.plant.Plant` (the fixed-step RK4
  sub-steps of the FMUs);
- :class:`RadauPlant`: :func:`bench.schemes.radau.integrate_period` (the
  reference solver).

They write the columns of the bus they find: the trajectory's outputs
(``x_ref`` .. ``u_ref``, contiguous), the plant's ``x, v, p1, p2, F`` and,
when present, ``x_true, p1_true, p2_true, mode``, the controller's ``u``
and, when present, ``v_est, F_d, a_est``.
"""
import numpy as np
from hydroservo import controller as ctl
from hydroservo import trajectory as traj
from hydroservo.parameters import A1, A2
from hydroservo.plant import Plant

from bench.schemes import radau

__all__ = ["CoreTrajectory", "CoreController", "Rk4Plant", "RadauPlant"]


class CoreTrajectory:
    """The trajectory kernel: references at t written to the bus.

    Parameters
    ----------
    bus : bench.schemes.drivers.Bus
        The work array (columns ``x_ref`` .. ``u_ref`` contiguous; without
        them the references are kept in :attr:`ref` only, for a controller
        that reads them there).
    Pt : array
        Trajectory parameter vector.
    """

    def __init__(self, bus, Pt):
        self.bus = bus
        self.Pt = np.asarray(Pt, dtype=float)
        self.ref = np.zeros(traj.N_OUT)
        self.recorded = all(n in bus.col for n in traj.OUTPUTS)
        self.i0 = bus.offset(traj.OUTPUTS) if self.recorded else 0
        self.i1 = self.i0 + traj.N_OUT

    def sample(self, k: int, t: float) -> None:
        """Evaluate the references at t (into row k when the bus records them)."""
        traj.evaluate(t, self.Pt, self.ref)
        if self.recorded:
            self.bus.work[k, self.i0:self.i1] = self.ref

    def step(self, k: int, t: float, h: float) -> None:
        """Nothing to integrate: the references are a function of time."""


class CoreController:
    """The controller kernel on the bus row's x, p1, p2 and references.

    Parameters
    ----------
    bus : bench.schemes.drivers.Bus
        The work array.
    Pc : array
        Controller parameter vector.
    ref : array, optional
        The references array of a :class:`CoreTrajectory` (read directly;
        default: read from the bus row).
    """

    def __init__(self, bus, Pc, ref=None):
        self.bus = bus
        self.Pc = np.asarray(Pc, dtype=float)
        self.cs = ctl.new_state()
        self.ref = ref
        self.r0 = bus.offset(traj.OUTPUTS) if ref is None else 0
        c = bus.col
        self.cx, self.cp1, self.cp2, self.cu = c["x"], c["p1"], c["p2"], c["u"]
        self.extra = [(c[name], slot) for name, slot in
                      (("v_est", ctl.S_VHAT), ("F_d", ctl.S_FD), ("a_est", ctl.S_AHAT))
                      if name in c]

    def step(self, k: int, t: float, h: float) -> None:
        """u_k = control(x, p1, p2, ref) of row k, written with the extra outputs."""
        row = self.bus.work[k]
        ref = self.ref if self.ref is not None else row[self.r0:self.r0 + traj.N_OUT]
        cs = self.cs
        row[self.cu] = ctl.control(row[self.cx], row[self.cp1], row[self.cp2], ref, self.Pc, cs)
        if self.extra:
            for j, slot in self.extra:
                row[j] = cs[slot]

    def initial(self, row: int) -> None:
        """The output before the first step: u = 0 (the FMUs' start value)."""
        self.bus.work[row, self.cu] = 0.0


def _plant_columns(bus):
    c = bus.col
    return [(c[name], i) for name, i in (("x", 0), ("v", 1), ("p1", 2), ("p2", 3), ("F", 4),
                                          ("x_true", 0), ("p1_true", 2), ("p2_true", 3))
            if name in c]


class Rk4Plant:
    """The core's fixed-step plant (:class:`hydroservo.plant.Plant`).

    Parameters
    ----------
    bus : bench.schemes.drivers.Bus
        The work array.
    P : array
        Plant parameter vector.
    Ts : float
        Sample period, s.
    n_sub : int
        RK4 sub-steps per sample.
    y0 : array (4,)
        Initial state x, v, p1, p2.
    """

    def __init__(self, bus, P, Ts, n_sub, y0):
        self.bus = bus
        self.plant = Plant(P, Ts, n_sub, x0=y0[0], v0=y0[1], p1_0=y0[2], p2_0=y0[3])
        self.cols = _plant_columns(bus)
        self.cu = bus.col["u"]

    def sample(self, k: int, t: float) -> None:
        """Write the plant's outputs (x, v, p1, p2, F) into row k."""
        out = self.plant.outputs()
        row = self.bus.work[k]
        for j, i in self.cols:
            row[j] = out[i]

    def step(self, k: int, t: float, h: float, row: int) -> None:
        """One sample period with the u of ``row`` held."""
        self.plant.step(self.bus.work[row, self.cu])


class RadauPlant:
    """The reference plant: Radau with friction-mode events over each period.

    Parameters
    ----------
    bus : bench.schemes.drivers.Bus
        The work array (a ``mode`` column gets the friction mode).
    P : array
        Plant parameter vector.
    Ts : float
        Sample period, s (the period of sample k is [k*Ts, (k+1)*Ts]).
    y0 : array (4,)
        Initial state.
    mode0 : int
        Initial friction mode.
    rtol, atol, method, stats
        As :func:`bench.schemes.radau.integrate_period`.
    """

    def __init__(self, bus, P, Ts, y0, mode0, rtol=radau.RTOL, atol=radau.ATOL,
                 method=radau.METHOD, stats=None):
        self.bus = bus
        self.P = np.asarray(P, dtype=float)
        self.Ts = Ts
        self.y = np.array(y0, dtype=float)
        self.mode = int(mode0)
        self.rtol, self.atol, self.method, self.stats = rtol, atol, method, stats
        c = bus.col
        self.cols = [(c[name], i) for name, i in (("x", 0), ("p1", 2), ("p2", 3), ("x_true", 0),
                                                   ("v", 1), ("p1_true", 2), ("p2_true", 3))
                     if name in c]
        self.cF = c.get("F")
        self.cmode = c.get("mode")
        self.cu = c["u"]

    def sample(self, k: int, t: float) -> None:
        """Write the state (and F, mode) into row k."""
        y, P = self.y, self.P
        row = self.bus.work[k]
        for j, i in self.cols:
            row[j] = y[i]
        if self.cF is not None:
            row[self.cF] = P[A1] * y[2] - P[A2] * y[3]
        if self.cmode is not None:
            row[self.cmode] = self.mode

    def step(self, k: int, t: float, h: float, row: int) -> None:
        """Integrate [k*Ts, (k+1)*Ts] with the u of ``row`` held."""
        self.y, self.mode = radau.integrate_period(
            self.y, self.mode, self.bus.work[row, self.cu], self.P, t, (k + 1) * self.Ts,
            self.rtol, self.atol, self.method, self.stats)
