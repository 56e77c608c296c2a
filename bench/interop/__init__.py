"""The interop room: the bench's experiments in other FMI tools.

- :mod:`bench.interop.ssp`: SSP 1.0 files of a scenario;
- :mod:`bench.interop.cosim`: libcosim, Ecos and the Jacobi scheme they use;
- :mod:`bench.interop.me_loop`: the FMI 3.0 Model Exchange plant with CVode.
"""
__all__ = []
