"""Hardware in the loop: the bench's FMUs in a real-time 500 Hz loop across a UDP link.

- :mod:`bench.hil.realtime`: absolute-schedule pacing (sleep, then spin) and
  timing statistics (start lateness, compute, overruns, real-time factor);
- :mod:`bench.hil.dcp`: DCP 1.0 as DCPLib speaks it (constants, PDUs, slave
  description, state machine and the slave's checks, UDP link and the
  seeded fault injector);
- :mod:`bench.hil.plant_slave`: the plant side (HydraulicPlant / HydraulicRig
  FMU served by :class:`~bench.hil.plant_slave.DcpPlantSlave`, watchdog and
  fail-safe, heartbeat, the HIL timing convention);
- :mod:`bench.hil.controller_master`: the controller side (Trajectory +
  controller FMUs as the DCP master), the trace and timing report,
  :func:`~bench.hil.controller_master.replay_offline`.

Command line: ``python -m bench hil plant|rig|controller`` (bench/commands/hil.py);
with another DCP tool: docs/HIL.md; benchmark: ``python -m bench.benchmarks.hil_bench``.
"""
__all__ = []
