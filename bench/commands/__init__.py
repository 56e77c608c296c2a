"""One module per ``python -m bench`` command (see :mod:`bench.cli`)."""
