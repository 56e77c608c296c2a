"""FMU steppers for the master schemes: any FMI 2.0 co-simulation FMU on the bus.

Each exchange is one raw ``fmi2GetReal``/``fmi2SetReal`` call that reads or
writes a bus row in place (the columns of one call are contiguous; see
:func:`fmu_layout`), so no Python value crosses the FMI boundary one by
one.  Statuses above warning raise through :meth:`bench.fmi.unit.FmuUnit.fail`.
"""
__all__ = ["FmuSource", "FmuController", "FmuPlant", "fmu_layout"]


def fmu_layout(traj_outputs, plant_outputs, ctrl_inputs, ctrl_outputs) -> tuple:
    """Bus columns in which each FMU's outputs and the controller's inputs are
    contiguous: time, controller outputs, plant outputs (those the controller
    reads last), trajectory outputs (those the controller reads first).

    Parameters
    ----------
    traj_outputs, plant_outputs : sequence of str
        Outputs of the trajectory and the plant.
    ctrl_inputs : sequence of str
        Controller inputs: plant-sourced first, then trajectory-sourced.
    ctrl_outputs : sequence of str
        Controller outputs (``u`` first).
    """
    from_plant = [n for n in ctrl_inputs if n in plant_outputs]
    from_traj = [n for n in ctrl_inputs if n in traj_outputs]
    if list(ctrl_inputs) != from_plant + from_traj:
        raise ValueError(f"controller inputs {list(ctrl_inputs)}: expected the plant's "
                         f"outputs first, then the trajectory's")
    plant_order = [n for n in plant_outputs if n not in from_plant] + from_plant
    traj_order = from_traj + [n for n in traj_outputs if n not in from_traj]
    return tuple(["time"] + list(ctrl_outputs) + plant_order + traj_order)


class FmuSource:
    """An FMU without inputs (the Trajectory): outputs at t, doStep to t + h.

    Parameters
    ----------
    unit : bench.fmi.unit.FmuUnit
        The initialised FMU.
    bus : bench.schemes.drivers.Bus
        The work array.
    outputs : sequence of str
        Bus columns (contiguous) = the FMU's output variables read at t.
    """

    def __init__(self, unit, bus, outputs):
        self.unit = unit
        self.bus = bus
        self.vr, self.nvr = unit.vr_array(outputs, ("output",))
        self.off = 8 * bus.offset(outputs)
        self.addr0, self.stride = bus.base + self.off, bus.stride
        self.c = unit.c
        self.get, self.do_step = unit.get_real, unit.do_step

    def sample(self, k: int, t: float) -> None:
        """fmi2GetReal of the outputs into row k."""
        s = self.get(self.c, self.vr, self.nvr, self.addr0 + k * self.stride)
        if s:
            self.unit.fail(s, "fmi2GetReal", t)

    def step(self, k: int, t: float, h: float) -> None:
        """fmi2DoStep(t, h)."""
        s = self.do_step(self.c, t, h, 1)
        if s:
            self.unit.fail(s, "fmi2DoStep", t)


class FmuController:
    """A controller FMU: inputs from row k, doStep(t_k, h), outputs to row k.

    Parameters
    ----------
    unit : bench.fmi.unit.FmuUnit
        The initialised FMU.
    bus : bench.schemes.drivers.Bus
        The work array.
    inputs, outputs : sequence of str
        Bus columns (each contiguous) = the FMU's input and output variables.
    """

    def __init__(self, unit, bus, inputs, outputs):
        self.unit = unit
        self.bus = bus
        self.ci_vr, self.ci_n = unit.vr_array(inputs, ("input",))
        self.co_vr, self.co_n = unit.vr_array(outputs, ("output",))
        self.o_in = 8 * bus.offset(inputs)
        self.o_out = 8 * bus.offset(outputs)
        self.base, self.stride = bus.base, bus.stride
        self.c = unit.c
        self.set, self.get, self.do_step = unit.set_real, unit.get_real, unit.do_step

    def step(self, k: int, t: float, h: float) -> None:
        """Set the inputs of row k, doStep(t, h), read the outputs into row k."""
        c = self.c
        row = self.base + k * self.stride
        s = self.set(c, self.ci_vr, self.ci_n, row + self.o_in)
        if s:
            self.unit.fail(s, "fmi2SetReal", t)
        s = self.do_step(c, t, h, 1)
        if s:
            self.unit.fail(s, "fmi2DoStep", t)
        s = self.get(c, self.co_vr, self.co_n, row + self.o_out)
        if s:
            self.unit.fail(s, "fmi2GetReal", t)

    def initial(self, row: int) -> None:
        """The outputs after initialisation into ``row`` (the Jacobi scheme's u_{-1})."""
        bus = self.bus
        s = self.get(self.c, self.co_vr, self.co_n, bus.base + row * bus.stride + self.o_out)
        if s:
            self.unit.fail(s, "fmi2GetReal")


class FmuPlant:
    """A plant FMU: outputs at t into row k; u of a given row, doStep(t, h).

    Parameters
    ----------
    unit : bench.fmi.unit.FmuUnit
        The initialised FMU.
    bus : bench.schemes.drivers.Bus
        The work array.
    outputs : sequence of str
        Bus columns (contiguous) = the FMU's output variables.
    u : str
        The plant's command input (bus column ``u``).
    """

    def __init__(self, unit, bus, outputs, u="u"):
        self.unit = unit
        self.bus = bus
        self.vr, self.nvr = unit.vr_array(outputs, ("output",))
        self.u_vr, _ = unit.vr_array([u], ("input",))
        self.off = 8 * bus.offset(outputs)
        self.o_u = 8 * bus.col["u"]
        self.addr0, self.u0, self.stride = bus.base + self.off, bus.base + self.o_u, bus.stride
        self.c = unit.c
        self.get, self.set, self.do_step = unit.get_real, unit.set_real, unit.do_step

    def sample(self, k: int, t: float) -> None:
        """fmi2GetReal of the outputs into row k."""
        s = self.get(self.c, self.vr, self.nvr, self.addr0 + k * self.stride)
        if s:
            self.unit.fail(s, "fmi2GetReal", t)

    def step(self, k: int, t: float, h: float, row: int) -> None:
        """Set u from ``row``, fmi2DoStep(t, h)."""
        c = self.c
        s = self.set(c, self.u_vr, 1, self.u0 + row * self.stride)
        if s:
            self.unit.fail(s, "fmi2SetReal", t)
        s = self.do_step(c, t, h, 1)
        if s:
            self.unit.fail(s, "fmi2DoStep", t)
