"""HydraulicPlant: the nominal plant of Sohl & Bobrow (1999) as an FMI 2.0
co-simulation FMU (pythonfmu).

A thin wrapper (:class:`hydroservo_fmi2.PlantSlave`): the physics is
:class:`hydroservo.plant.Plant` (eqs. (1)-(7), (17), event-locating RK4).
``doStep(t, h)`` advances the plant by h with the valve command u held; the
outputs are the state at the end of the step.  Parameters are the rig keys
of ``nominal.toml`` (:data:`hydroservo.parameters.PLANT_RIG_KEYS`: areas
from bore and rod, unmodelled effects off), the numerics
(:data:`~hydroservo.parameters.NUMERIC_KEYS`) and ``n_sub``, and the
initial state.
"""
from hydroservo_fmi2 import PlantSlave, hold_globals

hold_globals(globals())  # pythonfmu 0.7.0 findClass refcount bug (see hydroservo_fmi2)


class HydraulicPlant(PlantSlave):
    description = "Hydraulic servo plant (valve, chambers, piston with friction), Sohl & Bobrow 1999"
