"""Parameter studies (sweeps): a TOML spec, batched cases, Dask, a results table.

A sweep runs every *scenario* of the spec for every *point* of its design
(a point is a set of parameter values) and computes the spec's *metrics*
(:mod:`bench.metrics`) for each case (scenario, point).  Cases are grouped
into chunks of one scenario; a chunk is one task that runs
:func:`bench.sweep.batch.make_batch` / :meth:`bench.sweep.batch.Batch.run`, i.e. one
``simulate_batch`` call of the physics core.  Tasks run on a
dask.distributed cluster (a LocalCluster of worker processes by default, or
an existing scheduler) or in process.

Results are written as they arrive: one row per case is appended to
``DIR/results.csv`` (columns ``case_id, scenario, point, label``, one per
parameter, one per metric, ``status, error``) and the file is flushed after
every chunk, so an interrupted sweep keeps what it finished and ``resume``
runs only the case ids that have no row.  A case that cannot run (a
parameter outside its documented range, non-finite metrics, an exception
in the simulation) gets ``status = failed`` and its message; it does not
stop the others.  If a whole chunk raises, its cases are rerun one by one so
that the failure is pinned to its case.

When every case has a row, :func:`write_report` draws the sensitivity
figures (tornado plot of the metric change for the -/+ perturbation of each
parameter, metric against each parameter) and writes ``DIR/report.md``.

Spec layout (see ``bench/sweep/specs/paper_sensitivity.toml``)::

    [sweep]
    name = "..."              # optional; description = "..."
    design = "oat"            # "oat" (one at a time), "grid", "monte_carlo"
    scenarios = ["position_sine_2hz", ...]   # names of bench/experiment/scenarios.toml
    metrics = ["peak_error", "rms_error"]    # names of bench.metrics.METRICS
    settle = 0.5              # s left out of errors and sine fits (default 0)
    levels = [-0.2, 0.2]      # oat: changes of each parameter (default +-20 %)
    samples = 100             # monte_carlo: number of points
    seed = 1                  # monte_carlo: seed of numpy's default_rng
    baseline = true           # include the nominal point 0 (default true)
    chunk = 16                # cases per task (default 16)
    duration = 1.0            # optional: overrides every scenario's duration, s
    rig = "rig.toml"          # optional, relative to the spec file
    controller = "nonlinear"  # optional overrides of the scenarios' law …
    friction = "coulomb"      # … and friction estimate

    [[parameter]]
    target = "model.c"        # bench.sweep.batch target: plant.NAME, model.NAME, gain.NAME, groups
    label = "valve coefficients c1..c4"     # optional
    relative = true           # values are fractional changes of the nominal (default);
                              # false: absolute SI values
    levels = [-0.1, 0.1]      # oat: overrides [sweep].levels
    values = [..]             # grid: the values, or
    range = [lo, hi]          # grid: with n = 5 (linspace); monte_carlo: uniform bounds
    n = 5
    distribution = "uniform"  # monte_carlo: "uniform" (range) or "normal" (mean, sd)
    mean = 0.0
    sd = 0.1
"""
import csv
import io
import itertools
import logging
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydroservo.errors import BenchError
from hydroservo.rig import load_rig

from bench.sweep import batch as bt
from bench import metrics as mt
from bench.experiment.scenarios import load_scenarios

#: Fixed leading and trailing columns of results.csv.
LEAD = ("case_id", "scenario", "point", "label")
TAIL = ("status", "error")
DESIGNS = ("oat", "grid", "monte_carlo")
_SWEEP_KEYS = {"name", "description", "design", "scenarios", "metrics", "settle", "levels",
               "samples", "seed", "baseline", "chunk", "duration", "rig", "controller",
               "friction"}
_PARAM_KEYS = {"target", "label", "relative", "levels", "values", "range", "n",
               "distribution", "mean", "sd"}

#: Categories of targets for the comparison with the paper's section IV.
CATEGORIES = {"c": "valve", "c1": "valve", "c2": "valve", "c3": "valve", "c4": "valve",
              "coulomb": "friction", "coulomb_pos": "friction", "coulomb_neg": "friction",
              "viscous": "friction"}
PAPER_SENTENCE = ("The system is most sensitive to errors in the valve coefficients and "
                  "friction terms. Errors in the other parameters only become significant "
                  "at high speeds.")


class SweepError(BenchError):
    """A sweep spec or results directory that cannot be used."""


# --- the spec ----------------------------------------------------------------------

@dataclass
class Parameter:
    """One swept parameter of a spec."""

    target: str
    label: str
    relative: bool
    spec: dict


@dataclass
class Case:
    """One (scenario, point) of a sweep and the absolute changes it makes."""

    case_id: str
    scenario: str
    point: int
    label: str
    values: dict      # {target: value as in the spec (fractional change if relative)}
    changes: dict     # {single-slot target: absolute SI value}


@dataclass
class Spec:
    """A parsed sweep spec (see the module docstring for the layout)."""

    source: str
    name: str
    description: str
    design: str
    scenarios: dict
    metrics: list
    parameters: list
    settle: float = 0.0
    levels: tuple = (-0.2, 0.2)
    samples: int = 0
    seed: int = 0
    baseline: bool = True
    chunk: int = 16
    duration: float = None
    rig: object = None
    controller: str = None
    friction: str = None
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def columns(self):
        """Header of results.csv."""
        return list(LEAD) + [p.target for p in self.parameters] + list(self.metrics) + list(TAIL)

    def points(self):
        """[(label, {target: spec value})] of the design; point 0 is nominal if baseline."""
        pts = []
        nominal = {p.target: (0.0 if p.relative else None) for p in self.parameters}
        if self.baseline:
            pts.append(("nominal", dict(nominal)))
        if self.design == "oat":
            for p in self.parameters:
                for lv in p.spec.get("levels", self.levels):
                    vals = dict(nominal)
                    vals[p.target] = float(lv)
                    tag = f"{lv * 100:+g}%" if p.relative else f"={lv:g}"
                    pts.append((f"{p.target} {tag}", vals))
        elif self.design == "grid":
            axes = [_grid_values(p, self.source) for p in self.parameters]
            for combo in itertools.product(*axes):
                pts.append(("grid", {p.target: float(v) for p, v in zip(self.parameters, combo)}))
        else:
            rng = np.random.default_rng(self.seed)
            draws = np.empty((self.samples, len(self.parameters)))
            for j, p in enumerate(self.parameters):
                s = p.spec
                if s.get("distribution", "uniform") == "uniform":
                    lo, hi = s["range"]
                    draws[:, j] = rng.uniform(lo, hi, self.samples)
                else:
                    draws[:, j] = rng.normal(s.get("mean", 0.0), s["sd"], self.samples)
            for row in draws:
                pts.append(("monte_carlo", {p.target: float(v) for p, v in zip(self.parameters, row)}))
        return pts

    def cases(self):
        """Every Case of the sweep, scenarios outer, points inner."""
        pts = self.points()
        rig = self.rig
        out = []
        for sname, sc in self.scenarios.items():
            nominal = {}
            for p in self.parameters:
                for single in bt.expand(p.target):
                    nominal[single] = bt.nominal_value(single, rig, sc)
            for i, (label, vals) in enumerate(pts):
                changes = {}
                for p in self.parameters:
                    v = vals[p.target]
                    if v is None:
                        continue
                    for single in bt.expand(p.target):
                        changes[single] = nominal[single] * (1.0 + v) if p.relative else v
                out.append(Case(f"{sname}:{i:04d}", sname, i, label, vals, changes))
        return out


def _grid_values(p, source):
    s = p.spec
    if "values" in s:
        return [float(v) for v in s["values"]]
    if "range" in s:
        lo, hi = s["range"]
        return list(np.linspace(float(lo), float(hi), int(s.get("n", 5))))
    raise SweepError(f"{source}: parameter {p.target}: grid needs 'values' or 'range'")


def _number(source, where, value, positive=False, integer=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and integer:
        ok = float(value).is_integer()
    if ok and positive:
        ok = value > 0
    if not ok:
        kind = "a positive " if positive else "a "
        raise SweepError(f"{source}: {where} = {value!r} must be {kind}{'integer' if integer else 'number'}")
    return int(value) if integer else float(value)


def parse_spec(data, source="<spec>", base=None):
    """A :class:`Spec` from parsed TOML; every mistake is a SweepError naming the field."""
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise SweepError(f"{source}: missing [sweep] table")
    unknown = set(data) - {"sweep", "parameter"}
    if unknown:
        raise SweepError(f"{source}: unknown table(s) {sorted(unknown)} (expected [sweep], [[parameter]])")
    unknown = set(sw) - _SWEEP_KEYS
    if unknown:
        raise SweepError(f"{source}: [sweep]: unknown key(s) {sorted(unknown)}")
    design = sw.get("design", "oat")
    if design not in DESIGNS:
        raise SweepError(f"{source}: [sweep] design = {design!r}; expected one of {', '.join(DESIGNS)}")
    known = load_scenarios()
    names = sw.get("scenarios")
    if not isinstance(names, list) or not names:
        raise SweepError(f"{source}: [sweep] scenarios must be a non-empty list of scenario names")
    for n in names:
        if n not in known:
            raise SweepError(f"{source}: [sweep] scenarios: unknown scenario {n!r} "
                             f"(known: {', '.join(known)})")
    metrics = sw.get("metrics", ["peak_error", "rms_error"])
    if not isinstance(metrics, list) or not metrics:
        raise SweepError(f"{source}: [sweep] metrics must be a non-empty list")
    for m in metrics:
        if m not in mt.METRICS:
            raise SweepError(f"{source}: [sweep] metrics: unknown metric {m!r} "
                             f"(known: {', '.join(mt.METRICS)})")
    params = []
    for i, ps in enumerate(data.get("parameter", [])):
        where = f"[[parameter]] {i + 1}"
        if not isinstance(ps, dict) or "target" not in ps:
            raise SweepError(f"{source}: {where}: missing key 'target'")
        unknown = set(ps) - _PARAM_KEYS
        if unknown:
            raise SweepError(f"{source}: {where}: unknown key(s) {sorted(unknown)}")
        try:
            bt.expand(ps["target"])
        except BenchError as exc:
            raise SweepError(f"{source}: {where}: {exc}") from None
        if any(p.target == ps["target"] for p in params):
            raise SweepError(f"{source}: {where}: target {ps['target']!r} appears twice")
        p = Parameter(ps["target"], ps.get("label", ps["target"]), bool(ps.get("relative", True)), ps)
        if design == "grid":
            _grid_values(p, source)
        if design == "monte_carlo":
            dist = ps.get("distribution", "uniform")
            if dist == "uniform":
                r = ps.get("range")
                if not (isinstance(r, list) and len(r) == 2):
                    raise SweepError(f"{source}: {where}: uniform distribution needs range = [lo, hi]")
            elif dist == "normal":
                _number(source, f"{where} sd", ps.get("sd"), positive=True)
            else:
                raise SweepError(f"{source}: {where}: distribution = {dist!r}; expected uniform or normal")
        for lv in ps.get("levels", []):
            _number(source, f"{where} levels", lv)
        params.append(p)
    if not params:
        raise SweepError(f"{source}: no [[parameter]] to sweep")
    rig = None
    if "rig" in sw:
        rig_path = Path(sw["rig"])
        if base is not None and not rig_path.is_absolute():
            rig_path = Path(base) / rig_path
        rig = load_rig(rig_path)
    spec = Spec(source=source, name=str(sw.get("name", Path(source).stem)),
                description=str(sw.get("description", "")), design=design,
                scenarios={n: known[n] for n in names}, metrics=list(metrics), parameters=params,
                rig=rig or load_rig(None), raw=data)
    if "settle" in sw:
        spec.settle = _number(source, "[sweep] settle", sw["settle"])
    if "levels" in sw:
        spec.levels = tuple(_number(source, "[sweep] levels", v) for v in sw["levels"])
    if design == "monte_carlo":
        spec.samples = _number(source, "[sweep] samples", sw.get("samples"), positive=True, integer=True)
        spec.seed = _number(source, "[sweep] seed", sw.get("seed", 0), integer=True)
    spec.baseline = bool(sw.get("baseline", True))
    if "chunk" in sw:
        spec.chunk = _number(source, "[sweep] chunk", sw["chunk"], positive=True, integer=True)
    if "duration" in sw:
        spec.duration = _number(source, "[sweep] duration", sw["duration"], positive=True)
    spec.controller = sw.get("controller")
    spec.friction = sw.get("friction")
    for sc in spec.scenarios.values():
        try:
            sc.controller_settings(spec.controller, spec.friction)
        except BenchError as exc:
            raise SweepError(f"{source}: {exc}") from None
    if not spec.points():
        raise SweepError(f"{source}: the design has no points")
    return spec


def load_spec(path):
    """Read and check a sweep spec TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SweepError(f"{path}: cannot read sweep spec ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML ({exc})") from None
    return parse_spec(data, str(path), base=path.parent)


# --- one task: a chunk of cases of one scenario -------------------------------------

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


def _run_cases(task, cases):
    inject = task.get("inject", ())
    for c in cases:
        if c.case_id in inject:
            raise RuntimeError(f"injected failure in case {c.case_id} (test hook)")
    b = bt.make_batch(task["scenario"], [c.changes for c in cases], task["rig"],
                      task["controller"], task["friction"], task["duration"])
    rec = b.run()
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


def run_chunk(task):
    """Run one chunk (a task of the cluster): rows of results.csv as dicts.

    ``task`` holds the Scenario and Rig objects themselves (picklable), so a
    worker needs nothing but the installed ``bench`` package.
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

def read_results(path, columns=None):
    """Rows of a results.csv as dicts of strings (in file order).

    Rows with a wrong number of fields (a line cut by an interruption) are
    dropped; with ``columns`` the header must match it.
    """
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text(encoding="utf-8")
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
    report: Path = None
    figures: list = field(default_factory=list)


def _chunks(cases, size):
    by_scenario = {}
    for c in cases:
        by_scenario.setdefault(c.scenario, []).append(c)
    for cs in by_scenario.values():
        for i in range(0, len(cs), size):
            yield cs[i:i + size]


def run_sweep(spec, out, scheduler=None, workers=2, resume=False, chunk=None,
              in_process=False, progress=True, stop_after=None, inject=(), report=True):
    """Run (or complete, with ``resume``) a sweep into directory ``out``.

    ``scheduler``: address of an existing dask scheduler; otherwise a
    LocalCluster of ``workers`` processes (one thread each, numba threads
    shared out over the cores), or no Dask at all with ``in_process``.
    Test hooks: ``stop_after`` chunks written, then stop as if interrupted;
    ``inject`` case ids whose simulation raises.
    """
    if isinstance(spec, (str, Path)):
        spec = load_spec(spec)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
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
        (out / "spec.toml").write_text(Path(spec.source).read_text(encoding="utf-8"), encoding="utf-8")
    done = {r["case_id"] for r in kept}
    todo = [c for c in cases if c.case_id not in done]
    size = int(chunk or spec.chunk)
    n_workers = max(1, int(workers))
    # numba threads per task: all cores in process; the cores shared out over a
    # LocalCluster's single-threaded workers; 1 on a remote cluster (its
    # workers run as many tasks at once as they have threads)
    threads = 0 if in_process else 1 if scheduler else max(1, (os.cpu_count() or 1) // n_workers)
    tasks = [dict(scenario=spec.scenarios[cs[0].scenario], rig=spec.rig, cases=cs,
                  metrics=spec.metrics, settle=spec.settle, duration=spec.duration,
                  controller=spec.controller, friction=spec.friction, threads=threads,
                  inject=set(inject))
             for cs in _chunks(todo, size)]
    writer = _Writer(results, columns, kept)
    n_failed = sum(1 for r in kept if r["status"] != "ok")
    n_run = 0
    n_chunks = 0
    interrupted = False
    bar = _progress(len(todo), progress)
    try:
        for rows in _execute(tasks, scheduler, n_workers, in_process):
            writer.write(rows)
            n_run += len(rows)
            n_failed += sum(1 for r in rows if r["status"] != "ok")
            if bar is not None:
                bar.update(len(rows))
                bar.set_postfix(failed=n_failed)
            n_chunks += 1
            if stop_after is not None and n_chunks >= stop_after and n_run < len(todo):
                interrupted = True
                break
    finally:
        writer.close()
        if bar is not None:
            bar.close()
    res = SweepResult(out, len(cases), len(kept), n_run, n_failed, interrupted)
    if report and not interrupted:
        res.report, res.figures = write_report(out, spec)
    return res


def _progress(total, enabled):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="case", desc="sweep", dynamic_ncols=True)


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
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    futures = []
    try:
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
            client.close()
            if cluster is not None:
                cluster.close()


# --- analysis, figures, report ------------------------------------------------------------

def _float(s):
    try:
        return float(s)
    except (TypeError, ValueError):
        return math.nan


def correlation_ratio(x, y, bins=None):
    """eta^2 = Var(E[y | x]) / Var(y), with x cut into equal-count bins.

    The share of the variance of y explained by x alone (first-order
    sensitivity index); ``bins`` defaults to n/5 between 2 and 10 (the
    distinct values of x for a grid).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.size < 4 or not np.var(y) > 0:
        return math.nan
    distinct = np.unique(x)
    if distinct.size <= 10:
        labels = np.searchsorted(distinct, x)
    else:
        nb = bins or int(min(10, max(2, x.size // 5)))
        edges = np.quantile(x, np.linspace(0.0, 1.0, nb + 1)[1:-1])
        labels = np.searchsorted(edges, x, side="right")
    mean = y.mean()
    between = sum(np.sum(labels == g) * (y[labels == g].mean() - mean) ** 2
                  for g in np.unique(labels))
    return float(between / (y.size * np.var(y)))


def sensitivity(spec, rows):
    """{(scenario, metric): {target: dict(score, low, high, base)}} from result rows.

    One-at-a-time designs: ``low``/``high`` are the metric changes in % of
    the nominal point at the most negative / most positive level, ``score``
    is the larger of the two magnitudes.  Grid and Monte Carlo: ``score`` is
    the first-order sensitivity index estimated as the correlation ratio
    (:func:`correlation_ratio`, also right for the V-shaped effect of an
    error on an error metric), ``src`` the standardised regression
    coefficient (signed, linear part only), over the successful cases;
    low/high are NaN.
    """
    ok = [r for r in rows if r["status"] == "ok"]
    out = {}
    for sname in spec.scenarios:
        srows = [r for r in ok if r["scenario"] == sname]
        for m in spec.metrics:
            res = {}
            if spec.design == "oat":
                base = [r for r in srows if r["label"] == "nominal"]
                b = _float(base[0][m]) if base else math.nan
                for p in spec.parameters:
                    levels = list(p.spec.get("levels", spec.levels))
                    lo_l, hi_l = min(levels), max(levels)
                    vals = {}
                    for r in srows:
                        if r["label"].startswith(p.target + " "):
                            vals[_float(r[p.target])] = _float(r[m])
                    low = 100.0 * (vals.get(float(lo_l), math.nan) - b) / b if b else math.nan
                    high = 100.0 * (vals.get(float(hi_l), math.nan) - b) / b if b else math.nan
                    score = np.nanmax(np.abs([low, high])) if np.isfinite([low, high]).any() else math.nan
                    res[p.target] = dict(score=float(score), low=low, high=high, base=b,
                                         low_abs=vals.get(float(lo_l), math.nan) - b,
                                         high_abs=vals.get(float(hi_l), math.nan) - b,
                                         levels=sorted(vals.items()))
            else:
                X = np.array([[_float(r[p.target]) for p in spec.parameters] for r in srows])
                y = np.array([_float(r[m]) for r in srows])
                good = np.all(np.isfinite(X), axis=1) & np.isfinite(y) if len(srows) else []
                coef = np.full(len(spec.parameters), math.nan)
                if len(srows) and good.sum() > len(spec.parameters) + 1 and np.std(y[good]) > 0:
                    Xg, yg = X[good], y[good]
                    sx = Xg.std(axis=0)
                    sx[sx == 0] = 1.0
                    Z = np.column_stack([np.ones(len(yg)), (Xg - Xg.mean(axis=0)) / sx])
                    c, *_ = np.linalg.lstsq(Z, (yg - yg.mean()) / yg.std(), rcond=None)
                    coef = c[1:]
                for j, (p, c) in enumerate(zip(spec.parameters, coef)):
                    eta2 = correlation_ratio(X[good, j], y[good]) if len(srows) else math.nan
                    res[p.target] = dict(score=eta2, low=math.nan, high=math.nan,
                                         base=math.nan, src=float(c))
            out[(sname, m)] = res
    return out


def numerical_floor(spec):
    """{(scenario, metric): % change of the nominal metric when n_sub is doubled}.

    The closed loop with stick-slip can amplify integration differences
    (tests/test_numerics.py: "hunting" on steps and paths); a sensitivity
    no larger than a few times this floor is not resolved.
    """
    out = {}
    for sname, sc in spec.scenarios.items():
        b = bt.make_batch(sc, [{}, {}], spec.rig, spec.controller, spec.friction, spec.duration)
        b.n_sub[1] *= 2
        rec = b.run()
        m1 = mt.evaluate(rec[0], sc, spec.metrics, settle=spec.settle)
        m2 = mt.evaluate(rec[1], sc, spec.metrics, settle=spec.settle)
        for m in spec.metrics:
            a, c = m1[m], m2[m]
            out[(sname, m)] = (100.0 * abs(c - a) / abs(a) if a not in (None, 0.0) and c is not None
                               and math.isfinite(a) and math.isfinite(c) else math.nan)
    return out


def _peaks(scenario):
    """(peak |v_ref| m/s, peak |a_ref| m/s^2) of a scenario's reference."""
    from hydroservo import trajectory as traj
    t = np.arange(0.0, scenario.duration, 0.002)
    ref = traj.sample(scenario.trajectory_vector(), t)
    return float(np.max(np.abs(ref[:, 1]))), float(np.max(np.abs(ref[:, 2])))


def _peak_speed(scenario):
    return _peaks(scenario)[0]


def _category(target):
    return CATEGORIES.get(target.split(".", 1)[1], "other")


def _figures(out, spec, rows, sens):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figs = []
    names = list(spec.scenarios)
    labels = {p.target: p.label for p in spec.parameters}
    for m in spec.metrics:
        if spec.design == "oat":
            fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 0.6 * len(spec.parameters) + 1.8),
                                     squeeze=False)
            for ax, sname in zip(axes[0], names):
                res = sens[(sname, m)]
                order = sorted(res, key=lambda t: -1 if math.isnan(res[t]["score"]) else res[t]["score"])
                ypos = np.arange(len(order))
                low = [res[t]["low"] for t in order]
                high = [res[t]["high"] for t in order]
                ax.barh(ypos + 0.19, low, height=0.38, color="tab:blue", label="- level")
                ax.barh(ypos - 0.19, high, height=0.38, color="tab:red", label="+ level")
                ax.axvline(0.0, color="k", lw=0.8)
                ax.set_yticks(ypos, [labels[t] for t in order], fontsize=8)
                ax.set_title(f"{sname}", fontsize=9)
                ax.set_xlabel(f"change of {m}, % of nominal")
            axes[0][0].legend(fontsize=7, loc="lower right")
            fig.suptitle(f"Sensitivity of {m} to controller-model / plant errors (tornado)", fontsize=10)
            fig.tight_layout()
            path = out / f"tornado_{m}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            figs.append(path)
        # metric against each parameter
        P = len(spec.parameters)
        fig, axes = plt.subplots(1, P, figsize=(3.2 * P, 3.0), squeeze=False, sharey=True)
        for ax, p in zip(axes[0], spec.parameters):
            for sname in names:
                srows = [r for r in rows if r["scenario"] == sname and r["status"] == "ok"]
                if spec.design == "oat":
                    srows = [r for r in srows if r["label"] == "nominal" or r["label"].startswith(p.target + " ")]
                    srows.sort(key=lambda r: _float(r[p.target]))
                    ax.plot([_float(r[p.target]) * (100 if p.relative else 1) for r in srows],
                            [_float(r[m]) for r in srows], "o-", ms=3, label=sname)
                else:
                    ax.plot([_float(r[p.target]) * (100 if p.relative else 1) for r in srows],
                            [_float(r[m]) for r in srows], ".", ms=3, label=sname)
            ax.set_xlabel(f"{p.label}" + (", change %" if p.relative else ""), fontsize=8)
            ax.set_yscale("log")
            ax.grid(True, which="both", lw=0.3)
        axes[0][0].set_ylabel(f"{m} [{mt.METRICS[m].split(' ')[0]}]")
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        path = out / f"{m}_vs_parameters.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        figs.append(path)
    return figs


def paper_comparison(spec, sens, metric=None):
    """Sentences comparing the ranking with the paper's section IV statement."""
    if metric is None:
        metric = next((m for m in spec.metrics if m.startswith("rms")), spec.metrics[0])
    speeds = {s: _peak_speed(sc) for s, sc in spec.scenarios.items()}
    slow = min(speeds, key=speeds.get)
    lines = [f"Paper (section IV): \"{PAPER_SENTENCE}\"", "",
             f"Measured on `{metric}` (score: largest |change| in % of nominal for the "
             f"-/+ levels{'' if spec.design == 'oat' else '; here the correlation ratio eta^2'}):", ""]
    for s in sorted(speeds, key=speeds.get):
        res = sens[(s, metric)]
        rank = sorted((t for t in res if not math.isnan(res[t]["score"])), key=lambda t: -res[t]["score"])
        lines.append(f"- `{s}` (peak reference speed {speeds[s]:.3f} m/s, acceleration "
                     f"{_peaks(spec.scenarios[s])[1]:.3g} m/s^2): "
                     + ", ".join(f"{t} {res[t]['score']:.3g}" for t in rank))
    lines.append("")
    cats = {p.target: _category(p.target) for p in spec.parameters}
    key = [t for t in cats if cats[t] in ("valve", "friction")]
    other = [t for t in cats if cats[t] == "other"]

    def ranking(s):
        res = sens[(s, metric)]
        return sorted((t for t in res if not math.isnan(res[t]["score"])), key=lambda t: -res[t]["score"])

    if not (key and other and ranking(slow)):
        lines.append("- (the spec does not sweep both valve/friction and other parameters: no comparison)")
        return lines
    top = ranking(slow)[:len(key)]
    first = set(top) == set(key)
    lines.append(f"- First sentence: at the slowest scenario (`{slow}`) the {len(key)} largest "
                 f"effects are {', '.join(top)}: "
                 + ("**agrees** (the valve coefficients and friction terms lead)." if first else
                    f"**does not fully agree** ({', '.join(t for t in top if t not in key)} "
                    f"ranks among them)."))
    overtakes = []
    for s in sorted(speeds, key=speeds.get):
        if s == slow or speeds[s] <= speeds[slow]:
            continue
        res = sens[(s, metric)]
        weakest_key = min(res[k]["score"] for k in key)
        for t in other:
            if res[t]["score"] > weakest_key:
                overtakes.append(f"{t} at `{s}` ({res[t]['score']:.3g} > {weakest_key:.3g})")
    small_slow = all(sens[(slow, metric)][t]["score"] < min(sens[(slow, metric)][k]["score"] for k in key)
                     for t in other)
    if small_slow and overtakes:
        verdict = "**agrees**"
    elif small_slow or overtakes:
        verdict = "**partly agrees**"
    else:
        verdict = "**does not agree**"
    lines.append(f"- Second sentence: at `{slow}` the other parameters' effects are "
                 f"{'all smaller' if small_slow else 'not all smaller'} than those of the valve "
                 f"coefficients and friction terms; at higher speeds "
                 + (f"they overtake one of those: {'; '.join(overtakes)}" if overtakes else
                    "none of them overtakes those")
                 + f": {verdict}.")
    return lines


def write_report(out, spec, rows=None, numerics=True):
    """Figures and DIR/report.md from DIR/results.csv; returns (report path, figures).

    With ``numerics`` the nominal point of each scenario is also run at
    twice the sub-steps (:func:`numerical_floor`) and the report flags
    effects that do not stand out of that floor.
    """
    out = Path(out)
    rows = read_results(out / "results.csv", spec.columns) if rows is None else rows
    sens = sensitivity(spec, rows)
    floor = numerical_floor(spec) if numerics else {}
    figs = _figures(out, spec, rows, sens)
    failed = [r for r in rows if r["status"] != "ok"]
    L = [f"# Sweep `{spec.name}`", ""]
    if spec.description:
        L += [spec.description, ""]
    L += [f"Design: {spec.design}; {len(spec.points())} points x {len(spec.scenarios)} scenarios "
          f"= {len(spec.cases())} cases; {len(rows)} in results.csv, {len(failed)} failed.",
          f"Metrics: {', '.join(spec.metrics)} (samples before {spec.settle:g} s left out).", "",
          "## Parameters", ""]
    for p in spec.parameters:
        L.append(f"- `{p.target}`: {p.label} ({'relative change' if p.relative else 'absolute value'})")
    L += ["", "## Ranking (most influential first)", ""]
    for (sname, m), res in sens.items():
        rank = sorted(res, key=lambda t: -(res[t]["score"] if not math.isnan(res[t]["score"]) else -1))
        if spec.design == "oat":
            base = next(iter(res.values()))["base"] if res else math.nan
            fl = floor.get((sname, m), math.nan)
            L.append(f"### {sname} / {m} (nominal {base:.4g}"
                     + (f"; numerical floor {fl:.2g} %" if not math.isnan(fl) else "") + ")")
            L += ["", "| parameter | change at - level, % | change at + level, % "
                  "| change at - level | change at + level | resolved |",
                  "|---|---|---|---|---|---|"]
            for t in rank:
                resolved = ("" if math.isnan(fl) else
                            "yes" if res[t]["score"] > 3.0 * fl else "**no** (< 3x floor)")
                L.append(f"| {t} | {res[t]['low']:+.1f} | {res[t]['high']:+.1f} "
                         f"| {res[t]['low_abs']:+.3g} | {res[t]['high_abs']:+.3g} | {resolved} |")
        else:
            L.append(f"### {sname} / {m}")
            L += ["", "| parameter | first-order index eta^2 | standardised regression coefficient |",
                  "|---|---|---|"]
            for t in rank:
                L.append(f"| {t} | {res[t]['score']:.3f} | {res[t].get('src', math.nan):+.3f} |")
        L.append("")
    if spec.design != "oat":
        n = max(1, len(spec.points()))
        nb = (max(len(_grid_values(p, spec.source)) for p in spec.parameters)
              if spec.design == "grid" else int(min(10, max(2, n // 5))))
        L += [f"eta^2 of a parameter without any effect is about (bins - 1)/n = "
              f"{(nb - 1) / n:.2f} here ({nb} bins, {n} points): smaller values are noise.", ""]
    if floor:
        L += ["Numerical floor: change of the nominal metric when the RK4 sub-steps per "
              "sample are doubled (stick-slip can make the closed loop chaotic, see "
              "tests/test_numerics.py); an effect is *resolved* when it exceeds 3x the floor.", ""]
    L += ["## Comparison with the paper", ""] + paper_comparison(spec, sens) + [""]
    L += ["## Figures", ""] + [f"![{f.stem}]({f.name})" for f in figs] + [""]
    if failed:
        L += ["## Failed cases", ""]
        for r in failed[:50]:
            L.append(f"- `{r['case_id']}` ({r['label']}): {r['error']}")
        if len(failed) > 50:
            L.append(f"- ... and {len(failed) - 50} more (results.csv)")
        L.append("")
    path = out / "report.md"
    path.write_text("\n".join(L), encoding="utf-8")
    return path, figs


def summary_line(res):
    """One line for the command line."""
    state = "interrupted" if res.interrupted else "complete"
    return (f"{state}: {res.n_before + res.n_run}/{res.n_cases} cases in {res.out / 'results.csv'} "
            f"({res.n_run} run now, {res.n_before} kept, {res.n_failed} failed)")
