"""Shared fixtures: the nominal rig and its plant; the FMUs built before collection."""
import numpy as np
import pytest
from hydroservo.plant import equilibrium_pressures
from hydroservo.rig import nominal_rig


@pytest.fixture(scope="session")
def rig():
    """The shipped nominal rig (read once)."""
    return nominal_rig()


@pytest.fixture
def P(rig):
    """A fresh copy of the nominal plant vector (tests may modify it)."""
    return rig.plant_vector()


@pytest.fixture(scope="session")
def Ts(rig):
    """The sampling period of the nominal rig, s."""
    return rig.Ts


@pytest.fixture(scope="session")
def p_eq(rig):
    """Chamber pressures (p1, p2) of the nominal rig at rest with F = 0."""
    return equilibrium_pressures(rig.plant_vector())


def record_plant(plant, commands):
    """Step ``plant`` through ``commands``; the states (x, v, p1, p2) before
    each step and after the last one, and the modes, as arrays."""
    n = len(commands)
    states = np.empty((n + 1, 4))
    modes = np.empty(n + 1, dtype=int)
    states[0], modes[0] = plant.y[:4], plant.mode
    for k, u in enumerate(commands):
        plant.step(float(u))
        states[k + 1], modes[k + 1] = plant.y[:4], plant.mode
    return states, modes


def pytest_sessionstart(session):
    """Build build/fmus if missing or stale, so the FMU tests run instead of skipping.

    (Before collection, because the FMU tests decide to skip at collection;
    the build runs in a child process, so no FMU is loaded here.)
    """
    try:
        from bench.fmi.freshness import FMU_NAMES, ensure_fmus
        # the loop's FMUs and the rig emulator (HIL rig, DCP interop and emulator tests)
        ensure_fmus(names=(*FMU_NAMES, "HydraulicRig"), log=lambda msg: print(f"\nconftest: {msg}"))
    except Exception as exc:  # the FMU tests then skip and say why
        print(f"\nconftest: could not build the FMUs ({exc})")
