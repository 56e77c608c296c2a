"""Deprecated: the FMI glue moved out of the physics core (issue 13).

FMI 2.0 glue: ``fmu_src/fmi2/hydroservo_fmi2.py``; FMI-neutral helpers:
``fmu_src/common/hydroservo_fmu.py``; the rig-key list is
:data:`hydroservo.parameters.PLANT_RIG_KEYS`.  Only that name is kept here
for old imports; this module imports no FMI package.
"""
from .parameters import PLANT_RIG_KEYS  # noqa: F401

__all__ = ["PLANT_RIG_KEYS"]
