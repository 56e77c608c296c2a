"""Hardware in the loop: the bench's FMUs in a real-time 500 Hz loop across a UDP link.

- :mod:`bench.hil.realtime`: absolute-schedule pacing (sleep, then spin) and
  timing statistics (start lateness, compute, overruns, real-time factor);
- :mod:`bench.hil.dcp`: the DCP 1.0 subset (PDUs, slave description XML from
  an FMU's model description, slave state machine), the UDP link and the
  seeded fault injector;
- :mod:`bench.hil.plant_slave`: the plant side (HydraulicPlant / HydraulicRig FMU as
  a DCP slave, watchdog and fail-safe, the HIL timing convention);
- :mod:`bench.hil.controller_master`: the controller side (Trajectory + controller FMUs
  as the DCP master), the trace and timing report, :func:`replay_offline`.

Command line: ``python -m bench hil plant|rig|controller`` (bench/commands/hil.py);
benchmark: ``python -m bench.benchmarks.hil_bench``.
"""
