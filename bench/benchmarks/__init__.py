"""Benchmarks of the bench's methods on emulated data (run each as python -m bench.benchmarks.NAME)."""
