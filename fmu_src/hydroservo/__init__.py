"""hydroservo: the physics core of the Sohl & Bobrow (1999) servo bench.

The paper's equations written once, imported by every FMU and by the bench:
valve (1)-(2), chambers (3)-(4), force and motion (5)-(7), (17), the
controller (10), (16) and the trajectories.  Modules, one per concept:

- :mod:`parameters` the plant parameter vector (names, units, ranges)
- :mod:`rig`        rigs read from TOML (layout of ``nominal.toml``)
- :mod:`valve`      orifice law, spool dynamics, overlap, supply droop
- :mod:`chamber`    volumes, bulk modulus (with entrained air), dp/dt
- :mod:`friction`   Coulomb/Stribeck friction with sticking
- :mod:`line`       lumped hydraulic lines (standing waves)
- :mod:`plant`      the composed model and its event-locating RK4 integrator
- :mod:`controller` the nonlinear law (10)/(16) and the P/PD laws
- :mod:`trajectory` sines, smooth steps, paths, force sines
- :mod:`closed_loop` trajectory + controller + plant in process, batched
"""
__version__ = "0.1.0"
