"""Sim-to-real gap diagnosis: where the gap lies, which effect causes it, how far it shrinks.

Method (see README, "Diagnosis"):

1. :mod:`windows`: cut the recorded traces into short windows (0.3 s) and
   estimate the state at each window start from the measurements.
2. :mod:`replay`: replay the physics core from those states with the recorded
   commands (the bench's own hold and timing), many windows and parameter
   sets at once, and form output-error residuals on x, p1, p2.
3. :mod:`candidates`: the recalibrated nominal model and one candidate model
   per unmodelled effect, each a set of physical parameters on top of it.
4. :mod:`fitting`: output-error least squares of each candidate on the
   training data (all traces but the last).
5. :mod:`analysis`: the gap per signal, frequency band and operating regime
   on the held-out data (the last trace), before and after.
6. :mod:`decision`: which effect, with what confidence, which candidates the
   data cannot tell apart, calibrated on simulated no-effect rigs.
7. :mod:`report`: diagnosis.json and report.html with figures.
"""
