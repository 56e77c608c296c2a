"""Scenario checks: run the reference cases and tube-check them (``bench check``).

:func:`check_scenarios` runs every named reference case with a runner (in
process: :func:`in_process_runner`; through the FMUs: :func:`fmu_runner`,
optionally with plug-in FMUs) and checks the trace against the stored
reference with :func:`bench.verify.tube.check_trace`.  :func:`select` and
:func:`print_table` are the command's logic (``bench check``).
"""
import sys

import numpy as np
from hydroservo import closed_loop
from hydroservo.errors import BenchError

from bench.verify import reference as refmod
from bench.verify.fast import FAST
from bench.verify.reference import RECORD_COLUMN, STORED, run_rk4
from bench.verify.tube import REL_TOL, CheckResult, TubeResult, check_trace

__all__ = ["FAST", "trace_from_record", "in_process_runner", "fmu_runner", "check_scenarios",
           "select", "print_table", "summary"]



def trace_from_record(rec, columns) -> dict:
    """{time, x, v, p1, p2, F, u} of a record array with ``columns`` (true states where present).

    Parameters
    ----------
    rec : array
        A record array.
    columns : sequence of str
        Its columns.
    """
    idx = {c: i for i, c in enumerate(columns)}
    out = {"time": rec[:, idx["time"]]}
    for v in STORED:
        col = RECORD_COLUMN[v] if RECORD_COLUMN[v] in idx else v
        out[v] = rec[:, idx[col]]
    return out


def in_process_runner(case) -> dict:
    """Run a reference case on hydroservo.closed_loop.simulate (RK4, nominal rig).

    Parameters
    ----------
    case : Case
        The reference case.
    """
    return trace_from_record(run_rk4(case.setup()), closed_loop.COLUMNS)


def fmu_runner(case, fmu_dir=None, **run_options) -> dict:
    """Run a reference case through the FMUs with bench.fmi.loop.run_fmus (fmpy).

    Parameters
    ----------
    case : Case
        The reference case.
    fmu_dir : path, optional
        Directory of the bench's FMUs.
    run_options
        More arguments of :func:`bench.fmi.loop.run_fmus` (plug-in ``fmus``, ``maps``).
    """
    from bench.fmi.loop import run_fmus
    rec = run_fmus(case.scenario, controller=case.controller, fmu_dir=fmu_dir, **run_options)
    return {"time": np.asarray(rec["time"]), **{v: np.asarray(rec[v]) for v in
                                                ("x", "v", "p1", "p2", "F", "u")}}


def check_scenarios(names=None, runner=in_process_runner, directory=None, progress=None,
                    rel_tol: float = REL_TOL) -> list:
    """Run every named reference case (default: all stored) with ``runner``
    (a callable Case -> trace dict) and tube-check it: list of CheckResult.

    Parameters
    ----------
    names : sequence of str, optional
        References (default: all stored).
    runner : callable
        Case -> trace dict.
    directory : path, optional
        Reference directory.
    progress : callable, optional
        Called with each name when done.
    rel_tol : float
        Relative tube tolerance.
    """
    directory = refmod.REFERENCE_DIR if directory is None else directory
    stored = refmod.stored_references(directory)
    names = stored if names is None else list(names)
    results = []
    for name in names:
        ref = refmod.load_reference(name, directory)
        case = refmod.get_case(name)
        if refmod.is_stale(ref, case):
            res = TubeResult("-", False, np.inf, np.nan, np.nan, np.nan, np.nan, 1.0, 0, False,
                             "stale reference: the scenario, controller or rig changed since it was "
                             f"made (python -m bench reference --regenerate --only {name})")
            results.append(CheckResult(name, "stale", res))
            continue
        try:
            trace = runner(case)
        except BenchError as exc:  # the run failed: a failed row, the others go on
            res = TubeResult("-", False, np.inf, np.nan, np.nan, np.nan, np.nan, 1.0, 0, False,
                             f"run failed: {exc}")
            results.append(CheckResult(name, "run", res))
        else:
            results.extend(check_trace(ref, trace, rel_tol))
        if progress is not None:
            progress(name)
    return results


def select(directory=None, only=None, fast: bool = False) -> list:
    """The reference names to check: ``only``, the :data:`FAST` subset, or all stored.

    Parameters
    ----------
    directory : path, optional
        Reference directory (default bench/verify/references).
    only : sequence of str, optional
        Exactly these (each must be stored).
    fast : bool
        Only the fast subset.
    """
    directory = refmod.REFERENCE_DIR if directory is None else directory
    stored = refmod.stored_references(directory)
    if not stored:
        raise BenchError(f"no references in {directory} (python -m bench reference --regenerate)")
    if only:
        missing = [n for n in only if n not in stored]
        if missing:
            raise BenchError(f"no stored reference for {', '.join(missing)} "
                             f"(stored: {', '.join(stored)})")
        return list(only)
    if fast:
        return [n for n in FAST if n in stored]
    return stored


def _fmt(v, unit=""):
    if v != v:  # nan
        return "-"
    if v in (float("inf"), float("-inf")):
        return "inf"
    return f"{v:.3g}{unit}"


def print_table(results, failures_only: bool = False, out=None) -> None:
    """The check results as a table.

    Parameters
    ----------
    results : list of CheckResult
        From :func:`check_scenarios`.
    failures_only : bool
        Print only the failing rows.
    out : file, optional
        Where to print (default stdout).
    """
    out = out or sys.stdout
    head = (f"{'reference':24s} {'segment':22s} {'var':4s} {'max excursion':>14s} "
            f"{'tube +-dy':>10s} {'rel':>7s} {'outside':>8s}  result")
    print(head, file=out)
    print("-" * len(head), file=out)
    for r in results:
        if failures_only and r.passed:
            continue
        t = r.tube
        rel = t.relative_excursion
        print(f"{r.reference:24s} {r.segment:22s} {t.variable:4s} {_fmt(t.max_excursion):>14s} "
              f"{_fmt(t.half_width):>10s} {_fmt(rel):>7s} {100 * t.share_outside:7.2f}%  "
              f"{'pass' if t.passed else 'FAIL'}{('  ' + t.note) if t.note else ''}", file=out)


def summary(results, names) -> str:
    """The last line of ``bench check``.

    Parameters
    ----------
    results : list of CheckResult
        From :func:`check_scenarios`.
    names : sequence of str
        The references checked.
    """
    failed = [r for r in results if not r.passed]
    n_ref_failed = len({r.reference for r in failed})
    return (f"{len(results) - len(failed)}/{len(results)} variable checks passed; "
            f"{n_ref_failed} of {len(names)} reference(s) failed")
