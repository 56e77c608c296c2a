"""The experiment room: scenarios, their resolution into the core's vectors, name <-> slot.

- :mod:`bench.experiment.scenarios`: the named scenarios (``scenarios.toml``
  or a user's file of the same schema);
- :mod:`bench.experiment.experiment`: :class:`Experiment` (a scenario on a rig
  with a controller, ``--set`` overrides), :class:`Record`, the in-process run;
- :mod:`bench.experiment.slots`: every mapping between the FMUs' parameter
  names and the slots of the core's vectors, derived from the core's tables.
"""
__all__ = []
