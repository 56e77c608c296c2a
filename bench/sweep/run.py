"""Running a sweep: chunks of cases as tasks, Dask or in process, results.csv.

Cases are grouped into chunks of one scenario; a chunk is one task that runs
:func:`bench.sweep.batch.make_batch` / :meth:`bench.sweep.batch.Batch.run`,
i.e. one ``simulate_batch`` call of the physics core.  Tasks run on a
dask.distributed cluster (a LocalCluster of worker processes by default, or
an existing scheduler) or in process.

Results are written as they arrive: one row per case is appended to
``DIR/results.csv`` (columns ``case_id, scenario, point, label``, one per
parameter, one per metric, ``status, error``) and the file is flushed after
every chunk, so an interrupted sweep (Ctrl-C, kill) keeps what it finished
and ``resume`` runs only the case ids that have no row.  A case that cannot
run (a parameter outside its documented range, non-finite metrics, an
exception in the simulation) gets ``status = failed`` and its message; it
does not stop the others.  If a whole chunk raises, its cases are rerun one
by one so that the failure is pinned to its case.

When every case has a row, :func:`bench.sweep.report.write_report` draws the
figures and writes ``DIR/report.md``.
"""
from __future__ import annotations

import csv
import io
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench import metrics as mt
from bench.sweep import batch as bt
from bench.sweep.spec import Spec, SweepError, load_spec

__all__ = ["SweepResult", "run_sweep", "run_chunk", "read_results", "check_out_dir",
           "MAX_TASK_ROWS"]

#: Most record rows (cases x samples) one task holds in memory; larger chunks are cut.
MAX_TASK_ROWS = 2_000_000


def _fmt(value):
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _row(case, metric_names, metric_values, status, error=""):
    row = {"case_id": case.case_id, "scenario": case.scenario, "point": case.point,
           "label": case.label}
    row.update(case.values)
    for m in metric_names:
        row[m] = None if metric_values is None else metric_values.get(m)
    row["status"] = status
    row["error"] = " ".join(str(error).split())  # one line in the CSV
    return row


def _simulate(task, cases):
    """(batch, records) of a chunk: the seam tests replace to make a case raise."""
    b = bt.make_batch(task["scenario"], [c.changes for c in cases], task["rig"],
                      task["controller"], task["friction"], task["duration"])
    return b, b.run()


def _run_cases(task, cases):
    b, rec = _simulate(task, cases)
    rows = []
    for k, c in enumerate(cases):
        if b.errors[k] is not None:
            rows.append(_row(c, task["metrics"], None, "failed", b.errors[k]))
            continue
        vals = mt.evaluate(rec[k], task["scenario"], task["metrics"], settle=task["settle"])
        bad = [m for m, v in vals.items() if v is not None and math.isnan(v)]
        if bad or not np.all(np.isfinite(rec[k])):
            what = f"metric(s) {', '.join(bad)} are NaN" if bad else "the record is not finite"
            rows.append(_row(c, task["metrics"], vals, "failed", f"{what} (simulation diverged?)"))
        else:
            rows.append(_row(c, task["metrics"], vals, "ok"))
    return rows


def run_chunk(task: dict) -> list[dict]:
    """Run one chunk (a task of the cluster): rows of results.csv as dicts.

    Parameters
    ----------
    task : dict
        ``scenario`` and ``rig`` (the objects themselves, picklable, so a
        worker needs nothing but the installed ``bench`` package),
        ``cases`` (:class:`~bench.sweep.spec.Case` list of one scenario),
        ``metrics``, ``settle``, ``duration``, ``controller``, ``friction``
        and ``threads`` (numba threads, 0: leave as is).

    Returns
    -------
    list of dict
        One row per case, keyed by the columns of results.csv.
    """
    threads = task.get("threads")
    if threads:
        try:
            import numba
            numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
        except ImportError:  # pragma: no cover
            pass
    cases = task["cases"]
    try:
        return _run_cases(task, cases)
    except Exception:  # noqa: BLE001 - isolate the failing case(s)
        if len(cases) == 1:
            raise
    rows = []
    for c in cases:
        try:
            rows += _run_cases(task, [c])
        except Exception as exc:  # noqa: BLE001 - recorded, the others go on
            rows.append(_row(c, task["metrics"], None, "failed", f"{type(exc).__name__}: {exc}"))
    return rows


def _safe_chunk(task):
    try:
        return run_chunk(task)
    except Exception as exc:  # noqa: BLE001 - a one-case chunk that failed
        return [_row(c, task["metrics"], None, "failed", f"{type(exc).__name__}: {exc}")
                for c in task["cases"]]


# --- the results table ---------------------------------------------------------------

def read_results(path: str | Path, columns: list[str] | None = None) -> list[dict]:
    """Rows of a results.csv as dicts of strings (in file order).

    Parameters
    ----------
    path : str or Path
        The results.csv; a missing file gives no rows.
    columns : list of str, optional
        The header it must have (:attr:`Spec.columns`).

    Returns
    -------
    list of dict
        Rows with a wrong number of fields (a line cut by an interruption)
        are dropped.
    """
    path = Path(path)
    if not path.exists():
        return []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise SweepError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    if not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        return []
    if columns is not None and header != list(columns):
        raise SweepError(f"{path}: its columns {header} are not those of this spec "
                         f"{list(columns)}; use another --out directory")
    return [dict(zip(header, r)) for r in reader if len(r) == len(header)]


class _Writer:
    def __init__(self, path, columns, rows_kept):
        self.path = Path(path)
        self.columns = list(columns)
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(self.columns)
            for r in rows_kept:
                w.writerow([r.get(c, "") for c in self.columns])
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        self.f = open(self.path, "a", newline="", encoding="utf-8")
        self.w = csv.writer(self.f)

    def write(self, rows):
        for r in rows:
            self.w.writerow([_fmt(r.get(c)) for c in self.columns])
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self):
        self.f.close()


def check_out_dir(out: str | Path) -> Path:
    """Make sure ``out`` is (or can become) a writable directory, before any work.

    Parameters
    ----------
    out : str or Path
        The output directory.

    Returns
    -------
    Path
        ``out``, created if missing.  A file in its place, a read-only
        location or any other OSError is a :class:`SweepError` naming the path.
    """
    from bench.outputs import OutputError, check_dir
    try:
        return check_dir(out)
    except OutputError as exc:
        raise SweepError(str(exc)) from None


# --- running a sweep ----------------------------------------------------------------

@dataclass
class SweepResult:
    """What a run of a sweep did."""

    out: Path
    n_cases: int
    n_before: int       #: cases that had a row already (resume)
    n_run: int          #: cases run now
    n_failed: int       #: failed cases in the whole table
    interrupted: bool
    report: Path | None = None
    figures: list = field(default_factory=list)
    status: int = 0     #: exit status of an interruption: 130 SIGINT, 143 SIGTERM


def _chunks(cases, size):
    by_scenario = {}
    for c in cases:
        by_scenario.setdefault(c.scenario, []).append(c)
    for cs in by_scenario.values():
        for i in range(0, len(cs), size):
            yield cs[i:i + size]


def _chunk_size(spec, size):
    """``size`` cut so that one task holds at most MAX_TASK_ROWS record rows (a case
    larger than the available memory is refused here, before any task starts)."""
    from bench.experiment.sizes import check_samples
    longest = max(spec.scenarios, key=spec.case_duration)
    rows = int(round(spec.case_duration(longest) * spec.rig["rate"])) + 1
    check_samples(rows, f"sweep {spec.name}: a case of {longest} ({spec.case_duration(longest):g} s "
                        f"at {spec.rig['rate']:g} Hz)")
    return max(1, min(size, MAX_TASK_ROWS // rows))


def run_sweep(spec: Spec | str | Path, out: str | Path, scheduler: str | None = None,
              workers: int = 2, resume: bool = False, chunk: int | None = None,
              in_process: bool = False, progress: bool = True, report: bool = True) -> SweepResult:
    """Run (or complete, with ``resume``) a sweep into directory ``out``.

    Parameters
    ----------
    spec : Spec, str or Path
        The spec, or its TOML file.
    out : str or Path
        Output directory (results.csv, spec.toml, figures, report.md);
        checked to be writable before anything runs.
    scheduler : str, optional
        Address of an existing dask scheduler; otherwise a LocalCluster of
        ``workers`` processes (one thread each, numba threads shared out
        over the cores).
    workers : int
        LocalCluster worker processes.
    resume : bool
        Complete an existing results.csv (run only the missing case ids).
    chunk : int, optional
        Cases per task (default the spec's).
    in_process : bool
        No Dask at all.
    progress : bool
        An elapsed/ETA progress line on stderr (:mod:`bench.progress`).
    report : bool
        Write the figures and report.md when every case has a row.

    Returns
    -------
    SweepResult
        Counts; ``interrupted`` after a KeyboardInterrupt (the finished rows
        stay in results.csv for ``resume``).
    """
    from bench.progress import Progress, check_interrupt, interrupt_status

    if isinstance(spec, (str, Path)):
        spec = load_spec(spec)
    out = check_out_dir(out)
    for left in out.glob(".*.tmp*"):   # temporary files of a killed run
        left.unlink(missing_ok=True)
    results = out / "results.csv"
    columns = spec.columns
    cases = spec.cases()
    kept = []
    if results.exists():
        if not resume:
            raise SweepError(f"{results} exists; use --resume to complete it or another --out")
        ids = {c.case_id: c for c in cases}
        seen = set()
        for r in read_results(results, columns):
            c = ids.get(r["case_id"])
            if c is not None and r["label"] != c.label:
                raise SweepError(f"{results}: case {c.case_id} is '{r['label']}' there but "
                                 f"'{c.label}' in this spec: it was written by another spec; "
                                 f"use another --out directory")
            if c is not None and r["case_id"] not in seen:
                seen.add(r["case_id"])
                kept.append(r)
    if Path(spec.source).is_file() and Path(spec.source).resolve() != (out / "spec.toml").resolve():
        from bench.traces import atomic_write
        atomic_write(out / "spec.toml", Path(spec.source).read_text(encoding="utf-8"))
    done = {r["case_id"] for r in kept}
    todo = [c for c in cases if c.case_id not in done]
    size = _chunk_size(spec, int(chunk or spec.chunk))
    n_workers = max(1, int(workers))
    # numba threads per task: all cores in process; the cores shared out over a
    # LocalCluster's single-threaded workers; 1 on a remote cluster (its
    # workers run as many tasks at once as they have threads)
    threads = 0 if in_process else 1 if scheduler else max(1, (os.cpu_count() or 1) // n_workers)
    tasks = [dict(scenario=spec.scenarios[cs[0].scenario], rig=spec.rig, cases=cs,
                  metrics=spec.metrics, settle=spec.settle, duration=spec.duration,
                  controller=spec.controller, friction=spec.friction, threads=threads)
             for cs in _chunks(todo, size)]
    writer = _Writer(results, columns, kept)
    n_failed = sum(1 for r in kept if r["status"] != "ok")
    n_run = 0
    interrupted = False
    try:
        with Progress(total=len(todo), desc="sweep", unit="case", enabled=progress) as bar:
            for rows in _execute(tasks, scheduler, n_workers, in_process):
                check_interrupt()
                writer.write(rows)
                n_run += len(rows)
                n_failed += sum(1 for r in rows if r["status"] != "ok")
                bar.update(len(rows))
                bar.set_postfix(failed=n_failed)
    except KeyboardInterrupt as exc:   # SIGINT, or SIGTERM (bench.progress.Terminated)
        interrupted = True
        status = interrupt_status(exc)[1]
    finally:
        writer.close()
    res = SweepResult(out, len(cases), len(kept), n_run, n_failed, interrupted)
    if interrupted:
        res.status = status
    if report and not interrupted:
        from bench.sweep.report import write_report
        res.report, res.figures = write_report(out, spec)
    return res


def _execute(tasks, scheduler, n_workers, in_process):
    """Yield the rows of each task as it finishes."""
    if not tasks:
        return
    if in_process:
        for task in tasks:
            yield _safe_chunk(task)
        return
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError("dask.distributed is not installed: pip install 'dask[distributed]' "
                         "or run with --in-process") from None
    import dask
    with dask.config.set(_cluster_start.METHOD if not scheduler else {}):
        yield from _execute_dask(tasks, scheduler, n_workers, Client, LocalCluster, as_completed)


def _execute_dask(tasks, scheduler, n_workers, Client, LocalCluster, as_completed):
    cluster = client = None
    futures = []
    try:
        with _cluster_start(local=not scheduler):
            if scheduler:
                client = Client(scheduler)
            else:
                cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.CRITICAL)
                client = Client(cluster)
        futures = client.map(_safe_chunk, tasks, pure=False)
        by_future = dict(zip(futures, tasks))
        for fut in as_completed(futures):
            try:
                rows = fut.result()
            except Exception as exc:  # noqa: BLE001 - worker lost etc.: record, go on
                task = by_future[fut]
                rows = [_row(c, task["metrics"], None, "failed", f"{type(exc).__name__}: {exc}")
                        for c in task["cases"]]
            yield rows
    finally:
        try:
            if futures:
                client.cancel(futures)
        finally:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()


class _cluster_start:
    """Starting a LocalCluster so that SIGINT and SIGTERM act on this process only.

    - The worker processes are forked from multiprocessing's fork server
      (``distributed.worker.multiprocessing-method = forkserver``, Dask's
      preload), which is started here with SIGINT ignored: the workers inherit
      that, so the Ctrl-C of a terminal, which reaches the whole process
      group, no longer makes each of them print a KeyboardInterrupt
      traceback; this process reports the interruption once and shuts them
      down.  A worker killed by a SIGTERM to the group dies silently.
    - While the cluster starts, SIGINT and SIGTERM are held back and raised
      once it is up (:class:`bench.progress.deferred_signals`; a cluster cut
      half-way through its start makes Dask's exit handler fail with a
      traceback); a start that fails because the workers were killed by that
      signal is reported as the interruption.
    """

    METHOD = {"distributed.worker.multiprocessing-method": "forkserver"}

    def __init__(self, local=True):
        self.local = local

    def __enter__(self):
        from bench.progress import deferred_signals
        self.signals = deferred_signals().__enter__()
        if self.local:
            try:
                _start_forkserver_without_sigint()
            except (ImportError, ValueError, OSError):   # no fork server here: spawn
                pass
        return self

    def __exit__(self, exc_type, exc, tb):
        from bench.progress import check_interrupt
        try:
            self.signals.__exit__(exc_type, exc, tb)
        finally:
            if exc_type is not None and not issubclass(exc_type, KeyboardInterrupt):
                check_interrupt()   # the workers died of the signal: that is the news
        return False


def _start_forkserver_without_sigint():
    """Dask's fork server (its preload), started while SIGINT is ignored; and
    multiprocessing's resource tracker before it, told to keep quiet about the
    semaphores of workers shut down by an interruption (it frees them anyway)."""
    import multiprocessing.forkserver
    import multiprocessing.resource_tracker
    import signal
    import sys

    import dask
    from distributed.utils import get_mp_context
    if dask.config.get("distributed.worker.multiprocessing-method") != "forkserver":
        raise ValueError("not the fork server")
    get_mp_context()
    warnoptions = list(sys.warnoptions)   # the tracker's command line takes them
    sys.warnoptions.append("ignore:resource_tracker:UserWarning")
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        multiprocessing.resource_tracker.ensure_running()
        multiprocessing.forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, old)
        sys.warnoptions[:] = warnoptions
