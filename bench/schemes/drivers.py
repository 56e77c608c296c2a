"""The master schemes: one Gauss-Seidel and one Jacobi driver, pluggable steppers.

The sampled-data convention (docs/INTERFACES.md) is written here once.
Three steppers take part: a trajectory, a controller and a plant.  They
exchange values through a :class:`Bus`, a work array with one row per
sample and named columns: a stepper's ``sample`` writes its outputs at t_k
into row k, the controller's ``step`` reads its inputs from row k and
writes u_k and its other outputs there, and the plant's ``step`` applies
the ``u`` of a given row over [t_k, t_k+1).

Gauss-Seidel (the bench's scheme)::

    for k = 0 .. n-1:
        trajectory.sample(k, t_k); plant.sample(k, t_k)
        controller.step(k, t_k, h_k)          # u_k from the samples at t_k
        if k < n-1: plant.step(k, t_k, h_k, row=k); trajectory.step(k, t_k, h_k)

Jacobi (libcosim's and Ecos's fixed-step algorithm): the same, but the plant
applies the command of the step before, ``row=k-1`` (for k = 0 the
controller's output after initialisation, kept in the spare row
``bus.init_row``): one sample of extra loop delay.

Steppers (``bench.schemes.core``: the core's trajectory, controller, RK4
plant and the Radau reference plant; ``bench.schemes.fmu``: any FMI 2.0
FMU through :class:`bench.fmi.unit.FmuUnit`; ``bench.schemes.me``: the FMI
3.0 Model Exchange plant with fmpy's CVode) implement::

    sample(k, t)            write the outputs at t into row k
    step(k, t, h[, row])    advance over [t, t + h] (the plant: with row's u)
    initial(row)            (controller, Jacobi only) the outputs before step 0
"""
import numpy as np

__all__ = ["Bus", "gauss_seidel", "jacobi", "uniform_clock", "libcosim_clock", "ecos_clock",
           "SCHEMES"]

#: What each scheme means, for the sidecars.
SCHEMES = {
    "gauss-seidel": ("Gauss-Seidel, trajectory -> controller -> plant, fixed step Ts = 1/rate; "
                     "row k = samples at t_k and u_k computed from them (docs/INTERFACES.md)"),
    "jacobi": ("Jacobi (libcosim fixed_step_algorithm): all FMUs doStep(t_k, Ts) with the "
               "inputs transferred after step k-1; the controller computes u_k from the "
               "samples at t_k, the plant steps [t_k, t_k+1) with u_{k-1}; "
               "t_k = (k*Ts_ns)/1e9 s; row k = samples at t_k and u_k"),
}


class Bus:
    """The values exchanged by the steppers: ``work[k, col[name]]`` at sample k.

    Row ``n`` (:attr:`init_row`) is spare: the controller's outputs before the
    first step (the Jacobi scheme's u_{-1}).

    Parameters
    ----------
    columns : sequence of str
        Names of the work columns (``time`` among them).
    n : int
        Number of samples.
    """

    def __init__(self, columns, n: int):
        self.columns = tuple(columns)
        self.col = {c: i for i, c in enumerate(self.columns)}
        if len(self.col) != len(self.columns):
            raise ValueError(f"duplicate bus columns: {self.columns}")
        self.n = int(n)
        self.work = np.zeros((self.n + 1, len(self.columns)))
        self.init_row = self.n
        self.stride = self.work.shape[1] * 8
        self.base = self.work.ctypes.data

    def offset(self, names) -> int:
        """Column index of the first of ``names``, which must be contiguous and in order.

        Parameters
        ----------
        names : sequence of str
            Column names.
        """
        idx = [self.col[n] for n in names]
        if idx != list(range(idx[0], idx[0] + len(idx))):
            raise ValueError(f"bus columns {list(names)} are not contiguous in {self.columns}")
        return idx[0]

    def data(self, columns) -> np.ndarray:
        """The first n rows of ``columns`` as a new contiguous array.

        Parameters
        ----------
        columns : sequence of str
            Column names, in the order wanted.
        """
        return np.ascontiguousarray(self.work[:self.n, [self.col[c] for c in columns]])


def uniform_clock(n: int, Ts: float) -> tuple:
    """(t_k = k*Ts, h_k = Ts) for k < n: the bench's clock.

    Parameters
    ----------
    n : int
        Number of samples.
    Ts : float
        Step, s.
    """
    return [k * Ts for k in range(n)], [Ts] * n


def libcosim_clock(n: int, Ts: float) -> tuple:
    """libcosim's (t_k, h_k): integer nanoseconds, t_k = (k*Ts_ns)/1e9, h_k = t_k+1 - t_k.

    Parameters
    ----------
    n : int
        Number of samples.
    Ts : float
        Step, s (a whole number of nanoseconds).
    """
    ns = int(round(Ts * 1e9))
    t = [k * ns / 1e9 for k in range(n + 1)]
    return t[:n], [b - a for a, b in zip(t[:-1], t[1:])]


def ecos_clock(n: int, Ts: float) -> tuple:
    """Ecos's (t_k, h_k): t_k+1 = t_k + Ts accumulated in double, h = Ts.

    Parameters
    ----------
    n : int
        Number of samples.
    Ts : float
        Step, s.
    """
    t, acc = [], 0.0
    for _ in range(n):
        t.append(acc)
        acc = acc + Ts
    return t, [Ts] * n


def _run(bus, trajectory, controller, plant, times, steps, delay, progress):
    n = bus.n
    if len(times) != n or len(steps) != n:
        raise ValueError(f"clock of {len(times)} times / {len(steps)} steps for {n} samples")
    if "time" in bus.col:
        bus.work[:n, bus.col["time"]] = times
    if delay:
        controller.initial(bus.init_row)
    t_sample, t_step = trajectory.sample, trajectory.step
    p_sample, p_step = plant.sample, plant.step
    c_step = controller.step
    last = n - 1
    for k in range(n):
        t = times[k]
        h = steps[k]
        t_sample(k, t)
        p_sample(k, t)
        c_step(k, t, h)
        if k < last:
            p_step(k, t, h, (k - 1 if k else bus.init_row) if delay else k)
            t_step(k, t, h)
        if progress is not None:
            progress(k)


def gauss_seidel(bus: Bus, trajectory, controller, plant, times, steps, progress=None) -> None:
    """Run the loop in the bench's Gauss-Seidel scheme (u_k acts over [t_k, t_k+1)).

    Parameters
    ----------
    bus : Bus
        The work array the steppers write into.
    trajectory, controller, plant
        The steppers (see the module docstring).
    times, steps : sequences of float
        t_k and h_k for every sample (e.g. :func:`uniform_clock`).
    progress : callable, optional
        Called with k after every sample.
    """
    _run(bus, trajectory, controller, plant, times, steps, False, progress)


def jacobi(bus: Bus, trajectory, controller, plant, times, steps, progress=None) -> None:
    """Run the loop in the Jacobi scheme (u_{k-1} acts over [t_k, t_k+1)).

    Parameters
    ----------
    bus : Bus
        The work array the steppers write into.
    trajectory, controller, plant
        The steppers; the controller's ``initial(row)`` gives u_{-1}.
    times, steps : sequences of float
        t_k and h_k (e.g. :func:`libcosim_clock`).
    progress : callable, optional
        Called with k after every sample.
    """
    _run(bus, trajectory, controller, plant, times, steps, True, progress)
