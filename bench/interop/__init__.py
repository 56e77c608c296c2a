"""The interop room: the bench's experiments in other FMI tools.

- :mod:`bench.interop.ssp`: SSP 1.0 files of a scenario (by default for the
  tools' Jacobi masters, with each tool's step annotation);
- :mod:`bench.interop.cosim`: libcosim, Ecos, fmpy.simulate_ssp and the Jacobi scheme they use;
- :mod:`bench.interop.omsimulator`: OMSimulator's command line and Python package;
- :mod:`bench.interop.tools`: an SSP in each of these tools, compared with the bench's own run;
- :mod:`bench.interop.me_loop`: the FMI 3.0 Model Exchange plant with CVode.
"""
__all__ = []
