"""Compatibility module: the fmpy master's public names, from their rooms.

The master was split (issue 13) into:

- :mod:`bench.experiment.experiment`: :class:`Experiment`, :func:`experiment`,
  :class:`Record`, :func:`run_in_process`, :func:`initial_mode`, :func:`compare`,
  :func:`tracking_errors`, the FMUs' I/O (``CONTROLLER_IO`` ...);
- :mod:`bench.experiment.slots`: the FMU parameter values of an experiment
  (:func:`plant_parameters`, :func:`controller_parameters`,
  :func:`trajectory_parameters`), derived from the core's tables;
- :mod:`bench.fmi.unit`: :class:`FmuUnit` (the fmpy adapter), :func:`load_fmu`,
  :func:`fmu_path`;
- :mod:`bench.fmi.loop`: :func:`open_units`, :class:`FmuLoop`, :func:`run_fmus`
  (the loop through :mod:`bench.schemes`);
- :mod:`bench.fmi.freshness`: :func:`ensure_fmus`, :func:`stale_fmus`,
  ``DEFAULT_FMU_DIR``.

Import from those modules in new code; the names stay importable here.
"""
from bench.experiment.experiment import (  # noqa: F401
                                         CONTROLLER_FMU,
                                         CONTROLLER_IO,
                                         FMU_COLUMNS,
                                         PLANT_OUTPUTS,
                                         Experiment,
                                         Record,
                                         compare,
                                         experiment,
                                         initial_mode,
                                         run_in_process,
                                         tracking_errors,
)
from bench.experiment.slots import controller_parameters, plant_parameters, trajectory_parameters  # noqa: F401
from bench.fmi.freshness import DEFAULT_FMU_DIR, FMU_NAMES, ROOT, ensure_fmus, stale_fmus  # noqa: F401
from bench.fmi.loop import MASTER_SCHEME, TRAJ_OUTPUTS, FmuLoop, open_units, run_fmus  # noqa: F401
from bench.fmi.unit import FmuUnit, fmu_path, load_fmu  # noqa: F401

__all__ = ["FmuUnit", "FmuLoop", "Record", "Experiment", "experiment", "run_fmus",
           "run_in_process", "controller_parameters", "plant_parameters",
           "trajectory_parameters", "fmu_path", "load_fmu", "DEFAULT_FMU_DIR", "CONTROLLER_IO",
           "ensure_fmus", "stale_fmus", "initial_mode", "compare", "tracking_errors",
           "open_units", "MASTER_SCHEME", "TRAJ_OUTPUTS", "PLANT_OUTPUTS", "FMU_COLUMNS",
           "CONTROLLER_FMU", "FMU_NAMES", "ROOT"]

# private names the tests of other rooms use (tests/test_cli.py, test_master.py)
from bench.fmi.freshness import _import_builder  # noqa: E402,F401
from bench.fmi.unit import _fmu_message  # noqa: E402,F401
