"""The FMI room: the fmpy adapter, the co-simulation loop, build freshness.

- :mod:`bench.fmi.unit`: :class:`FmuUnit`, one FMI 2.0 instance through fmpy;
- :mod:`bench.fmi.loop`: :func:`open_units`, :class:`FmuLoop`, :func:`run_fmus`;
- :mod:`bench.fmi.freshness`: :func:`ensure_fmus` (rebuild stale FMUs);
"""
__all__ = []
