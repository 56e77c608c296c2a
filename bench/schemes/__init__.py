"""The master schemes: the sampled-data convention, written once.

- :mod:`bench.schemes.drivers`: the Gauss-Seidel and Jacobi drivers, the bus, the clocks;
- :mod:`bench.schemes.core`: the core's trajectory, controller, RK4 and Radau plant steppers;
- :mod:`bench.schemes.fmu`: FMI 2.0 FMU steppers;
- :mod:`bench.schemes.me`: the FMI 3.0 Model Exchange plant with fmpy's CVode;
- :mod:`bench.schemes.radau`: the reference integrator of one sample period.
"""
__all__ = []
