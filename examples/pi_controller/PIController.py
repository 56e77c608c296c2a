"""Template controller FMU: a PI position controller in the bench's variable contract.

Copy this file, rename the class (the FMU's name is the class name) and edit
``do_step``.  Build it with ``python build_fmus.py --script PIController.py --out DIR``
(the bench's own build: status shim, model-description fixes, validation)
and run it against the bench's plant with
``python -m bench run position_sine_2hz --controller-fmu DIR/PIController.fmu``.
pythonfmu's ``Real`` carries no unit: give each variable its unit in the description.
Contract (docs/INTERFACES.md): inputs named as the plant's outputs and the
references (here x [m], x_ref [m]), output u [1] computed in doStep(t_k) from
the inputs at t_k and held until the next step.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class PIController(Fmi2Slave):
    description = "PI position controller (bench template): u = kP (e + I/Ti), e = x_ref - x"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x, self.x_ref, self.u = 0.5, 0.5, 0.0
        self.kP, self.Ti, self.u_max, self.integral = 25.0, 0.2, 1.0, 0.0
        for name, what in (("x", "piston position, m"), ("x_ref", "reference position, m")):
            self.register_variable(Real(name, causality=Fmi2Causality.input, description=what))
        self.register_variable(Real("u", causality=Fmi2Causality.output, description="valve command, 1"))
        for name, what in (("kP", "proportional gain, 1/m"), ("Ti", "integral time, s"),
                           ("u_max", "command limit, 1")):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable, description=what))

    def do_step(self, current_time, step_size):
        e = self.x_ref - self.x
        u = self.kP * (e + self.integral / self.Ti)
        self.u = min(max(u, -self.u_max), self.u_max)
        if self.u == u:  # anti-windup: integrate only while not saturated
            self.integral += step_size * e
        return True
