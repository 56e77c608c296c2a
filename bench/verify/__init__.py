"""The verification room: reference solutions, csv-compare tubes, scenario checks.

- :mod:`bench.verify.reference`: the Radau reference of every scenario, stored
  in bench/verify/references;
- :mod:`bench.verify.tube`: the tube comparison (pure, no bench imports);
- :mod:`bench.verify.check`: run the cases and tube-check them (``bench check``).
"""
__all__ = []
