"""Parameter studies (sweeps): a TOML spec, batched cases, Dask, a results table.

Rooms: :mod:`bench.sweep.spec` (the TOML layout, its checks and limits, the
cases), :mod:`bench.sweep.batch` (one scenario on many parameter sets in one
``simulate_batch`` call), :mod:`bench.sweep.run` (tasks on Dask or in
process, results.csv, resume), :mod:`bench.sweep.analysis` (sensitivity
scores, numerical floor, the paper's statement) and
:mod:`bench.sweep.report` (figures and report.md).
"""
from bench.sweep.analysis import correlation_ratio, numerical_floor, paper_comparison, sensitivity
from bench.sweep.report import summary_line, write_report
from bench.sweep.run import SweepResult, read_results, run_chunk, run_sweep
from bench.sweep.spec import (
                              MAX_CASES,
                              MAX_CHUNK,
                              MAX_DURATION,
                              Case,
                              Parameter,
                              Spec,
                              SweepError,
                              load_spec,
                              parse_spec,
)

__all__ = ["Spec", "Parameter", "Case", "SweepError", "SweepResult", "load_spec", "parse_spec",
           "run_sweep", "run_chunk", "read_results", "write_report", "summary_line",
           "sensitivity", "correlation_ratio", "numerical_floor", "paper_comparison",
           "MAX_CASES", "MAX_DURATION", "MAX_CHUNK"]
