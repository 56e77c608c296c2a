"""A second rig emulator for the blind test, written from the physics literature.

Independent of ``bench.emulator`` and of the core's effect code: its own plant
right-hand side (:mod:`.plant`, the paper's eqs. 1-6 and 17 re-derived as an
independent oracle, plus its own effect equations), its own integrator (RK4 at
h = 50 us with friction switches located by bisection), its own acquisition
chain (:mod:`.loop`), effect families (:mod:`.effects`) and case sets
(:mod:`.cases`).  From the bench it takes only the lab procedure: the
scenarios, the trajectory generator and the controller under test, the
nominal rig loader and the trace writer.
"""
