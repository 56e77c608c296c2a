"""The fast subset of the stored references (``bench check --fast``), importable without numerics."""
__all__ = ["FAST"]

#: Cases of ``bench check --fast``: short runs covering the force law, the
#: position law, the P law and the open loop (a few seconds in all).
FAST = ("force_sine_20hz", "position_sine_8.5hz", "step_rise_0.15s_p")
