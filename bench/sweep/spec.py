"""Sweep specs: the TOML layout, its checks, and the cases it defines.

A sweep runs every *scenario* of the spec for every *point* of its design
(a point is a set of parameter values) and computes the spec's *metrics*
(:mod:`bench.metrics`) for each case (scenario, point).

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
    controller = "nonlinear"  # optional overrides of the scenarios' law ...
    friction = "coulomb"      # ... and friction estimate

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

Limits (checked before anything is allocated or run, each refusal is a
:class:`SweepError` that names the field and the limit): at most
:data:`MAX_CASES` cases (points x scenarios, so also ``samples`` and the
product of the grid sizes), case durations up to :data:`MAX_DURATION` s,
``chunk`` up to :data:`MAX_CHUNK`.
"""
from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hydroservo.errors import BenchError
from hydroservo.rig import load_rig

from bench import metrics as mt
from bench.experiment.scenarios import load_scenarios
from bench.sweep import batch as bt

__all__ = ["SweepError", "Parameter", "Case", "Spec", "parse_spec", "load_spec",
           "LEAD", "TAIL", "DESIGNS", "MAX_CASES", "MAX_DURATION", "MAX_CHUNK"]

#: Fixed leading and trailing columns of results.csv.
LEAD = ("case_id", "scenario", "point", "label")
TAIL = ("status", "error")
DESIGNS = ("oat", "grid", "monte_carlo")
#: Most cases (points x scenarios) one sweep may have.
MAX_CASES = 100_000
#: Longest simulated duration of one case, s (10 minutes: 300k samples at 500 Hz).
MAX_DURATION = 600.0
#: Most cases per task.
MAX_CHUNK = 1024
_SWEEP_KEYS = {"name", "description", "design", "scenarios", "metrics", "settle", "levels",
               "samples", "seed", "baseline", "chunk", "duration", "rig", "controller",
               "friction"}
_PARAM_KEYS = {"target", "label", "relative", "levels", "values", "range", "n",
               "distribution", "mean", "sd"}


class SweepError(BenchError):
    """A sweep spec or results directory that cannot be used."""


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
    duration: float | None = None
    rig: Any = None
    controller: str | None = None
    friction: str | None = None
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def columns(self) -> list[str]:
        """Header of results.csv."""
        return list(LEAD) + [p.target for p in self.parameters] + list(self.metrics) + list(TAIL)

    def n_points(self) -> int:
        """Number of points of the design, computed without building them."""
        n = 1 if self.baseline else 0
        if self.design == "oat":
            return n + sum(len(p.spec.get("levels", self.levels)) for p in self.parameters)
        if self.design == "grid":
            return n + math.prod(_grid_size(p, self.source) for p in self.parameters)
        return n + int(self.samples)

    def points(self) -> list[tuple[str, dict]]:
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
            axes = [grid_values(p, self.source) for p in self.parameters]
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

    def cases(self) -> list[Case]:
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

    def case_duration(self, scenario: str) -> float:
        """Simulated duration of the cases of ``scenario``, s."""
        return float(self.duration if self.duration is not None else self.scenarios[scenario].duration)


def _grid_size(p, source):
    s = p.spec
    return len(s["values"]) if "values" in s else int(s.get("n", 5))


def grid_values(p: Parameter, source: str) -> list[float]:
    """The grid axis of a parameter (``values``, or ``n`` points of ``range``)."""
    s = p.spec
    if "values" in s:
        return [float(v) for v in s["values"]]
    if "range" in s:
        lo, hi = s["range"]
        return list(np.linspace(float(lo), float(hi), int(s.get("n", 5))))
    raise SweepError(f"{source}: parameter {p.target}: grid needs 'values' or 'range'")


def _number(source, where, value, positive=False, integer=False, limit=None):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and integer:
        ok = float(value).is_integer()
    if ok and positive:
        ok = value > 0
    if not ok:
        kind = "a positive " if positive else "a "
        shown = value if isinstance(value, (str, int, float, bool)) else type(value).__name__
        raise SweepError(f"{source}: {where} = {shown!r} must be {kind}{'integer' if integer else 'number'}")
    if limit is not None and value > limit:
        raise SweepError(f"{source}: {where} = {value:g} is more than the limit of {limit:g}")
    return int(value) if integer else float(value)


def _numbers(source, where, value, length=None, nonempty=True):
    if not isinstance(value, list) or (nonempty and not value) or (length and len(value) != length):
        want = f"a list of {length} numbers" if length else "a non-empty list of numbers"
        raise SweepError(f"{source}: {where} must be {want}, not {value!r}")
    return [_number(source, where, v) for v in value]


def _string(source, where, value):
    if not isinstance(value, str):
        raise SweepError(f"{source}: {where} = {value!r} must be a string")
    return value


def _parameter(source, design, i, ps, params):
    where = f"[[parameter]] {i + 1}"
    if not isinstance(ps, dict) or "target" not in ps:
        raise SweepError(f"{source}: {where}: missing key 'target'")
    unknown = set(ps) - _PARAM_KEYS
    if unknown:
        raise SweepError(f"{source}: {where}: unknown key(s) {sorted(unknown)}")
    target = _string(source, f"{where} target", ps["target"])
    try:
        bt.expand(target)
    except BenchError as exc:
        raise SweepError(f"{source}: {where}: {exc}") from None
    if any(p.target == target for p in params):
        raise SweepError(f"{source}: {where}: target {target!r} appears twice")
    relative = ps.get("relative", True)
    if not isinstance(relative, bool):
        raise SweepError(f"{source}: {where} relative = {relative!r} must be true or false")
    label = _string(source, f"{where} label", ps.get("label", target))
    if "levels" in ps:
        _numbers(source, f"{where} levels", ps["levels"])
    if "values" in ps:
        _numbers(source, f"{where} values", ps["values"])
        if len(ps["values"]) > MAX_CASES:
            raise SweepError(f"{source}: {where} values: {len(ps['values'])} values, more than "
                             f"the limit of {MAX_CASES} cases")
    if "range" in ps:
        lo, hi = _numbers(source, f"{where} range", ps["range"], length=2)
        if not lo <= hi:
            raise SweepError(f"{source}: {where} range = [{lo:g}, {hi:g}]: lo must not exceed hi")
    if "n" in ps:
        _number(source, f"{where} n", ps["n"], positive=True, integer=True, limit=MAX_CASES)
    if "mean" in ps:
        _number(source, f"{where} mean", ps["mean"])
    if "sd" in ps:
        _number(source, f"{where} sd", ps["sd"], positive=True)
    p = Parameter(target, label, relative, ps)
    if design == "grid" and "values" not in ps and "range" not in ps:
        raise SweepError(f"{source}: {where}: grid needs 'values' or 'range'")
    if design == "monte_carlo":
        dist = ps.get("distribution", "uniform")
        if dist == "uniform":
            if "range" not in ps:
                raise SweepError(f"{source}: {where}: uniform distribution needs range = [lo, hi]")
        elif dist == "normal":
            _number(source, f"{where} sd", ps.get("sd"), positive=True)
        else:
            raise SweepError(f"{source}: {where}: distribution = {dist!r}; expected uniform or normal")
    return p


def parse_spec(data: dict, source: str = "<spec>", base: str | Path | None = None) -> Spec:
    """A :class:`Spec` from parsed TOML; every mistake is a :class:`SweepError` naming the field.

    Parameters
    ----------
    data : dict
        The parsed TOML document.
    source : str
        Name of the file, used in messages.
    base : str or Path, optional
        Folder that a relative ``rig`` path is taken from.

    Returns
    -------
    Spec
        The checked spec; its size is within :data:`MAX_CASES` and
        :data:`MAX_DURATION`.
    """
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
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise SweepError(f"{source}: [sweep] scenarios must be a non-empty list of scenario names")
    for n in names:
        if n not in known:
            raise SweepError(f"{source}: [sweep] scenarios: unknown scenario {n!r} "
                             f"(known: {', '.join(known)})")
    metrics = sw.get("metrics", ["peak_error", "rms_error"])
    if not isinstance(metrics, list) or not metrics or not all(isinstance(m, str) for m in metrics):
        raise SweepError(f"{source}: [sweep] metrics must be a non-empty list of metric names")
    for m in metrics:
        if m not in mt.METRICS:
            raise SweepError(f"{source}: [sweep] metrics: unknown metric {m!r} "
                             f"(known: {', '.join(mt.METRICS)})")
    plist = data.get("parameter", [])
    if not isinstance(plist, list):
        raise SweepError(f"{source}: parameter = {plist!r}: expected [[parameter]] tables")
    params = []
    for i, ps in enumerate(plist):
        params.append(_parameter(source, design, i, ps, params))
    if not params:
        raise SweepError(f"{source}: no [[parameter]] to sweep")
    for key in ("name", "description", "rig", "controller", "friction"):
        if key in sw:
            _string(source, f"[sweep] {key}", sw[key])
    if "baseline" in sw and not isinstance(sw["baseline"], bool):
        raise SweepError(f"{source}: [sweep] baseline = {sw['baseline']!r} must be true or false")
    spec = Spec(source=source, name=str(sw.get("name", Path(source).stem)),
                description=str(sw.get("description", "")), design=design,
                scenarios={n: known[n] for n in names}, metrics=list(metrics), parameters=params,
                raw=data)
    if "settle" in sw:
        spec.settle = _number(source, "[sweep] settle", sw["settle"])
    if "levels" in sw:
        spec.levels = tuple(_numbers(source, "[sweep] levels", sw["levels"]))
    if design == "monte_carlo":
        spec.samples = _number(source, "[sweep] samples", sw.get("samples"), positive=True,
                               integer=True, limit=MAX_CASES)
        spec.seed = _number(source, "[sweep] seed", sw.get("seed", 0), integer=True)
        if spec.seed < 0:
            raise SweepError(f"{source}: [sweep] seed = {spec.seed} must be >= 0")
    spec.baseline = sw.get("baseline", True)
    if "chunk" in sw:
        spec.chunk = _number(source, "[sweep] chunk", sw["chunk"], positive=True, integer=True,
                             limit=MAX_CHUNK)
    if "duration" in sw:
        spec.duration = _number(source, "[sweep] duration", sw["duration"], positive=True,
                                limit=MAX_DURATION)
    for sname in spec.scenarios:
        d = spec.case_duration(sname)
        if d > MAX_DURATION:
            raise SweepError(f"{source}: scenario {sname} lasts {d:g} s, more than the limit of "
                             f"{MAX_DURATION:g} s; set [sweep] duration")
    n_points = spec.n_points()
    if n_points == 0:
        raise SweepError(f"{source}: the design has no points")
    if n_points * len(spec.scenarios) > MAX_CASES:
        raise SweepError(f"{source}: {n_points} points x {len(spec.scenarios)} scenario(s) = "
                         f"{n_points * len(spec.scenarios)} cases, more than the limit of "
                         f"{MAX_CASES}")
    spec.controller = sw.get("controller")
    spec.friction = sw.get("friction")
    for sc in spec.scenarios.values():
        try:
            sc.controller_settings(spec.controller, spec.friction)
        except BenchError as exc:
            raise SweepError(f"{source}: {exc}") from None
    rig = None
    if "rig" in sw:
        rig_path = Path(sw["rig"])
        if base is not None and not rig_path.is_absolute():
            rig_path = Path(base) / rig_path
        rig = load_rig(rig_path)
    spec.rig = rig or load_rig(None)
    return spec


def load_spec(path: str | Path) -> Spec:
    """Read and check a sweep spec TOML file.

    Parameters
    ----------
    path : str or Path
        The spec file (UTF-8 TOML).

    Returns
    -------
    Spec
        See :func:`parse_spec`; a file that cannot be read, is not UTF-8 or
        not TOML is a :class:`SweepError` naming it.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SweepError(f"{path}: cannot read sweep spec ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise SweepError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML ({exc})") from None
    return parse_spec(data, str(path), base=path.parent)
