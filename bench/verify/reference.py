"""Reference solutions of the scenarios, independent of the fixed-step RK4.

The closed loop of a scenario is re-run with the same sampled-data master
scheme as every other runner (docs/INTERFACES.md, "Sampled-data
convention": Gauss-Seidel trajectory -> controller -> plant, zero-order
hold, u_k computed from the samples at t_k and held over [t_k, t_k+1)),
but the plant is integrated by scipy's ``solve_ivp`` (Radau, rtol 1e-10,
per-component absolute tolerances) instead of the core's RK4 sub-steps.

Only the physics right-hand side is shared with the core
(:func:`hydroservo.plant.rhs`); the friction modes are handled here, with
``solve_ivp`` terminal events:

- sliding (mode +-1): the velocity crossing zero (-> at rest, the new mode
  from :func:`hydroservo.friction.mode_at_rest`) and the piston reaching an
  end stop (inelastic impact: x = bound, v = 0, then at rest);
- stuck (mode 0): the fluid force leaving the breakaway band of
  :func:`hydroservo.friction.stick_band` (-> sliding in the direction of
  the force, from v = 0).

After an event the integration restarts in the new mode from the event
instant.  The valve command is saturated to +-u_max as
:func:`hydroservo.plant.advance` does.

Predictability: where the closed loop is exponentially sensitive (the
nonlinear position law hunting in stick-slip at rest), no two numerical
solutions agree to the end, however accurate.  :func:`predictability`
finds the instant from which two independent pairs of solutions (Radau at
rtol 1e-10 vs 1e-8, RK4 at n_sub vs 2*n_sub) part by more than a tenth of
the tube; it is stored as ``predictable_until`` and the tube check is
strict only up to it (:mod:`bench.verify.tube`).

References are stored in the fmi-cross-check layout under
``bench/verify/references/``: ``<name>_ref.csv`` (time and :data:`STORED`
columns), ``<name>_ref.opt`` (StartTime, StopTime, StepSize, RelTol),
``<name>_ref.json`` (master scheme, solver, tolerances, rig, scenario) and,
for scenarios driven by an external command signal, ``<name>_in.csv``.
"""
import datetime as _dt
import json
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hydroservo import closed_loop, plant
from hydroservo.errors import ScenarioError, TraceError
from hydroservo.friction import mode_at_rest
from hydroservo.parameters import A1, A2
from hydroservo.rig import nominal_rig

from bench.experiment.scenarios import load_scenarios
from bench.schemes import core, drivers
from bench.schemes.radau import ATOL, METHOD, RTOL, SolverStats, integrate_period
from bench.verify.tube import FLOORS, REL_TOL

__all__ = ["REFERENCE_DIR", "COLUMNS", "STORED", "METHOD", "RTOL", "ATOL", "P_VARIANTS",
           "RECORD_COLUMN", "MASTER_SCHEME", "Case", "cases", "get_case", "integrate_period",
           "solve_reference", "run_rk4", "compare_records", "Reference", "write_reference",
           "is_stale", "read_opt", "read_csv", "load_reference", "stored_references",
           "first_divergence", "predictability", "generate", "paths", "SolverStats"]

_Stats = SolverStats  # the old private name

#: Directory of the stored references.
REFERENCE_DIR = Path(__file__).with_name("references")

#: Columns of a reference record: those of closed_loop.simulate, plus the mode.
COLUMNS = closed_loop.COLUMNS + ("mode",)
_C = {c: i for i, c in enumerate(COLUMNS)}

#: Variables stored in the reference CSV files (after ``time``).
STORED = ("x", "v", "p1", "p2", "F", "u")

#: Scenarios with a P-controller variant stored as well (name + "_p").
P_VARIANTS = ("step_rise_0.15s", "step_rise_0.11s", "path")

#: Record columns a runner's trace is compared on, by stored variable.
#: ("x" of the record is the measured position; without sensor effects it
#: is the true one.)
RECORD_COLUMN = {"x": "x_true", "v": "v", "p1": "p1_true", "p2": "p2_true", "F": "F", "u": "u"}

MASTER_SCHEME = ("Gauss-Seidel trajectory -> controller -> plant, master step Ts; "
                 "zero-order hold: u_k computed by the controller from the plant outputs "
                 "and the trajectory at t_k is applied over [t_k, t_k+1); row k holds the "
                 "samples at t_k and u_k; sensors exact (no quantisation, noise or delay)")


# ----------------------------------------------------------------------------- cases
@dataclass(frozen=True)
class Case:
    """One reference case: a scenario run with one controller on a rig."""

    name: str
    scenario: object
    controller: str

    def setup(self, rig=None):
        """The core's vectors for this case: dict P, Pc, Pt, y0, mode0, n, Ts, n_sub."""
        rig = nominal_rig() if rig is None else rig
        P = rig.plant_vector()
        Ts = rig.Ts
        y0 = self.scenario.initial_state(P)
        return dict(P=P, Pc=self.scenario.controller_vector(rig, self.controller),
                    Pt=self.scenario.trajectory_vector(), y0=y0,
                    mode0=int(mode_at_rest(P[A1] * y0[2] - P[A2] * y0[3], y0[0], P)),
                    n=self.scenario.n_samples(Ts), Ts=Ts, n_sub=plant.substeps(P, Ts),
                    rig_source=rig.source)

    def fingerprint(self, setup=None):
        """sha256 of everything the run depends on (P, Pc, Pt, y0, mode0, n, Ts):
        a stored reference whose fingerprint differs is stale."""
        import hashlib
        s = self.setup() if setup is None else setup
        h = hashlib.sha256()
        for key in ("P", "Pc", "Pt", "y0"):
            h.update(np.ascontiguousarray(s[key], dtype="<f8").tobytes())
        h.update(np.array([s["mode0"], s["n"]], dtype="<i8").tobytes())
        h.update(np.array([s["Ts"]], dtype="<f8").tobytes())
        return h.hexdigest()

    @property
    def has_input(self):
        """True for cases driven by an external command signal u_ref."""
        spec = self.scenario.spec
        return any(float(spec.get(k, 0.0)) != 0.0 for k in ("u_off", "u_amp", "u_prbs"))


def cases() -> dict:
    """All reference cases by name: every scenario with its default controller,
    and P-controller variants (``<name>_p``) of the step and path scenarios."""
    out = {}
    for name, sc in load_scenarios().items():
        out[name] = Case(name, sc, sc.controller)
        if name in P_VARIANTS:
            out[name + "_p"] = Case(name + "_p", sc, "p")
    return out


def get_case(name: str) -> Case:
    """The reference case ``name``; a ScenarioError lists the known names otherwise.

    Parameters
    ----------
    name : str
        A scenario name, or ``<name>_p`` for a P-controller variant.
    """
    allc = cases()
    if name not in allc:
        raise ScenarioError(f"unknown reference '{name}'; known: {', '.join(allc)}")
    return allc[name]


# ----------------------------------------------------------------------------- solver
def solve_reference(P, Pc, Pt, y0, mode0, n: int, Ts: float, rtol: float = RTOL, atol=ATOL,
                    method: str = METHOD, progress=None, stats=None, scheme: str = "gauss-seidel") -> np.ndarray:
    """The closed loop of n samples on the reference solver: record (n, len(COLUMNS)).

    Same master scheme and columns as hydroservo.closed_loop.simulate (sensors
    exact), plus the friction mode at each sample: the core's trajectory and
    controller with the Radau plant (:class:`bench.schemes.core.RadauPlant`)
    in :func:`bench.schemes.drivers.gauss_seidel` (or ``scheme="jacobi"``).

    Parameters
    ----------
    P, Pc, Pt : array
        Plant, controller and trajectory vectors.
    y0 : array (4,)
        Initial state.
    mode0 : int
        Initial friction mode.
    n : int
        Number of samples.
    Ts : float
        Sample period, s.
    rtol, atol, method
        Solver settings (:func:`bench.schemes.radau.integrate_period`).
    progress : callable, optional
        Called with k after every sample.
    stats : SolverStats, optional
        Counters to update.
    scheme : str
        ``gauss-seidel`` (the bench's) or ``jacobi`` (u_{k-1} over [t_k, t_k+1)).
    """
    bus = drivers.Bus(COLUMNS, n)
    tr = core.CoreTrajectory(bus, Pt)
    ctrl = core.CoreController(bus, Pc, ref=tr.ref)
    plant_ = core.RadauPlant(bus, P, Ts, y0, mode0, rtol, atol, method, stats)
    run = {"gauss-seidel": drivers.gauss_seidel, "jacobi": drivers.jacobi}[scheme]
    run(bus, tr, ctrl, plant_, *drivers.uniform_clock(n, Ts), progress=progress)
    return bus.work[:n].copy()


def run_rk4(setup) -> np.ndarray:
    """The same case on the core's RK4 closed loop (closed_loop.simulate).

    Parameters
    ----------
    setup : dict
        The case's vectors (:meth:`Case.setup`).
    """
    return closed_loop.simulate(setup["P"], setup["Pc"], setup["Pt"], setup["y0"], setup["mode0"],
                                setup["n"], setup["Ts"], setup["n_sub"])


def compare_records(rec_ref, rec_other) -> dict:
    """Max |difference| of x, v, p1, p2, F, u between a reference record and a
    closed_loop record (or another reference record).

    Parameters
    ----------
    rec_ref : array
        A reference record (:data:`COLUMNS`).
    rec_other : array
        A closed_loop record (hydroservo.closed_loop.COLUMNS).
    """
    out = {}
    for var, col in RECORD_COLUMN.items():
        a = rec_ref[:, _C[col]]
        b = rec_other[:, closed_loop.COLUMNS.index(col)]
        out[var] = float(np.max(np.abs(a - b)))
    return out


# ----------------------------------------------------------------------------- storage
@dataclass
class Reference:
    """A stored reference: its arrays by variable name (incl. ``time``),
    the .opt settings and the metadata."""

    name: str
    data: dict
    opt: dict
    meta: dict
    path: Path

    @property
    def time(self):
        return self.data["time"]

    @property
    def variables(self):
        return [k for k in self.data if k != "time"]


def paths(name: str, directory=REFERENCE_DIR) -> dict:
    """The files of reference ``name``: {csv, opt, json, inp} paths.

    Parameters
    ----------
    name : str
        Reference name.
    directory : path
        Reference directory.
    """
    d = Path(directory)
    return dict(csv=d / f"{name}_ref.csv", opt=d / f"{name}_ref.opt",
                json=d / f"{name}_ref.json", inp=d / f"{name}_in.csv")


_paths = paths  # the old private name


def write_reference(name, rec, setup, case, directory=REFERENCE_DIR, extra=None) -> dict:
    """Write the fmi-cross-check files of one reference record.

    Parameters
    ----------
    name : str
        Reference name.
    rec : array
        The reference record.
    setup : dict
        The case's vectors.
    case : Case
        The case.
    directory : path
        Reference directory.
    extra : dict, optional
        More metadata for the JSON file.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    p = _paths(name, directory)
    cols = ["time"] + list(STORED)
    arr = np.column_stack([rec[:, 0]] + [rec[:, _C[RECORD_COLUMN[v]]] for v in STORED])
    header = ",".join(f'"{c}"' for c in cols)
    np.savetxt(p["csv"], arr, fmt="%.10g", delimiter=",", header=header, comments="")
    Ts = setup["Ts"]
    stop = (setup["n"] - 1) * Ts
    p["opt"].write_text(f"StartTime, 0.0\nStopTime, {stop:.10g}\nStepSize, {Ts:.10g}\n"
                        f"RelTol, {RTOL:g}\n", encoding="utf-8")
    if case.has_input:
        uref = rec[:, _C["u_ref"]]
        np.savetxt(p["inp"], np.column_stack([rec[:, 0], uref]), fmt="%.10g", delimiter=",",
                   header='"time","u_ref"', comments="")
    elif p["inp"].exists():
        p["inp"].unlink()
    meta = dict(
        name=name, scenario=case.scenario.name, controller=case.controller,
        description=case.scenario.description,
        master=MASTER_SCHEME, step_size=Ts, samples=int(setup["n"]),
        solver=dict(integrator=f"scipy.integrate.solve_ivp ({METHOD})", scipy=_scipy_version(),
                    rtol=RTOL, atol=dict(zip(("x", "v", "p1", "p2"), ATOL)),
                    atol_units=dict(x="m", v="m/s", p1="Pa", p2="Pa"),
                    friction="terminal events: v = 0 and end stops while sliding (end stop: "
                             "x = bound, v = 0), breakaway band edges while stuck; restart "
                             "in the new mode (hydroservo.friction.stick_band/mode_at_rest)",
                    rhs="hydroservo.plant.rhs", saturation="u clipped to +-u_max"),
        rig=_rig_label(setup["rig_source"]),
        rig_parameters="nominal rig, effects off (hydroservo.rig.nominal_rig())",
        columns=dict(zip(cols, ["s", "m", "m/s", "Pa", "Pa", "N", "1"])),
        input_file=p["inp"].name if case.has_input else None,
        scenario_spec=_jsonable(case.scenario.spec),
        fingerprint=case.fingerprint(setup),
        generated=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    )
    if extra:
        meta.update(extra)
    p["json"].write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return p


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def is_stale(ref, case=None) -> bool:
    """True when the stored reference was computed for other inputs than the
    current scenario/controller/rig give (its fingerprint differs).

    Parameters
    ----------
    ref : Reference
        A stored reference.
    case : Case, optional
        Its case (default: by name).
    """
    case = get_case(ref.name) if case is None else case
    return ref.meta.get("fingerprint") != case.fingerprint()


def _rig_label(source):
    """The rig source relative to the package (no machine-specific paths)."""
    p = Path(str(source))
    if p.name == "nominal.toml" and p.parent.name == "hydroservo":
        return "hydroservo/nominal.toml (hydroservo.rig.nominal_rig())"
    return str(source)


def _scipy_version():
    import scipy
    return scipy.__version__


def read_opt(path) -> dict:
    """The key, value pairs of a fmi-cross-check .opt file (values as float).

    Parameters
    ----------
    path : path
        The .opt file.
    """
    out = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        key, _, val = line.partition(",")
        out[key.strip()] = float(val)
    return out


def read_csv(path) -> dict:
    """A CSV trace with a quoted header: {column: array}.

    Parameters
    ----------
    path : path
        The CSV file.
    """
    path = Path(path)
    with path.open(encoding="utf-8") as fh:
        header = fh.readline()
    names = [h.strip().strip('"') for h in header.strip().split(",")]
    arr = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if arr.shape[1] != len(names):
        raise TraceError(f"{path}: {arr.shape[1]} columns but {len(names)} names in the header")
    return {n: arr[:, i] for i, n in enumerate(names)}


def load_reference(name, directory=REFERENCE_DIR) -> Reference:
    """The stored reference ``name``; TraceError if it is missing or inconsistent.

    Parameters
    ----------
    name : str
        Reference name.
    directory : path
        Reference directory.
    """
    p = _paths(name, directory)
    if not p["csv"].exists():
        raise TraceError(f"no stored reference '{name}' in {directory} "
                         f"(run: python -m bench reference --regenerate --only {name})")
    data = read_csv(p["csv"])
    opt = read_opt(p["opt"])
    meta = json.loads(p["json"].read_text(encoding="utf-8")) if p["json"].exists() else {}
    t = data.get("time")
    if t is None or len(t) < 2:
        raise TraceError(f"{p['csv']}: no time column or fewer than 2 rows")
    if abs(t[0] - opt["StartTime"]) > 1e-9 or abs(t[-1] - opt["StopTime"]) > 1e-9:
        raise TraceError(f"{p['csv']}: time {t[0]:g}..{t[-1]:g} s does not match "
                         f"{p['opt'].name} ({opt['StartTime']:g}..{opt['StopTime']:g} s)")
    return Reference(name, data, opt, meta, p["csv"])


def stored_references(directory=REFERENCE_DIR) -> list:
    """Names of the stored references (files ``*_ref.csv``), sorted.

    Parameters
    ----------
    directory : path
        Reference directory.
    """
    d = Path(directory)
    if not d.exists():
        return []
    return sorted(p.name[:-len("_ref.csv")] for p in d.glob("*_ref.csv"))


# ----------------------------------------------------------------------------- predictability
#: A loop is "predictable" up to the first sample where two converged-looking
#: numerical solutions differ by more than this share of the tube half-width.
HORIZON_FRACTION = 0.1
#: The looser reference used for the predictability test.
LOOSE_RTOL = 1e-8
LOOSE_ATOL = tuple(100.0 * a for a in ATOL)


def _stored(rec, columns):
    return {v: rec[:, columns.index(RECORD_COLUMN[v])] for v in STORED}


def first_divergence(ref_vars, a_vars, b_vars, time, fraction=HORIZON_FRACTION) -> tuple:
    """First time at which traces a and b differ by more than ``fraction`` of
    the tube half-width of the reference, in any stored variable (None: never).
    Returns (time, variable).

    Parameters
    ----------
    ref_vars : dict
        The reference's stored variables (for the tube widths).
    a_vars, b_vars : dict
        The two solutions compared.
    time : array
        Their common time base, s.
    fraction : float
        Share of the tube half-width that counts as parting.
    """
    best = (None, None)
    for v in STORED:
        dy = REL_TOL * float(np.ptp(ref_vars[v])) + FLOORS[v]
        bad = np.abs(a_vars[v] - b_vars[v]) > fraction * dy
        if bad.any():
            t = float(time[int(np.argmax(bad))])
            if best[0] is None or t < best[0]:
                best = (t, v)
    return best


def predictability(setup, rec, rk4=None) -> dict:
    """How long the loop is reproducible by numerical integration at all.

    Compares two pairs of independent solutions: the reference against a
    100x looser Radau solution, and RK4 at n_sub against RK4 at 2*n_sub.
    Where the closed loop is exponentially sensitive (stick-slip hunting of
    a position loop at rest) both pairs part after some time, however
    accurate; after that instant, the "horizon", only loose checks make sense.
    Returns a dict (horizon None when the whole run is predictable).

    Parameters
    ----------
    setup : dict
        The case's vectors.
    rec : array
        The reference record.
    rk4 : array, optional
        The RK4 record at n_sub (computed when missing).
    """
    loose = solve_reference(setup["P"], setup["Pc"], setup["Pt"], setup["y0"], setup["mode0"],
                            setup["n"], setup["Ts"], rtol=LOOSE_RTOL, atol=LOOSE_ATOL)
    rk4 = run_rk4(setup) if rk4 is None else rk4
    s2 = dict(setup, n_sub=2 * setup["n_sub"])
    rk4b = run_rk4(s2)
    ref_v = _stored(rec, COLUMNS)
    t = rec[:, 0]
    t1, v1 = first_divergence(ref_v, ref_v, _stored(loose, COLUMNS), t)
    t2, v2 = first_divergence(ref_v, _stored(rk4, closed_loop.COLUMNS),
                              _stored(rk4b, closed_loop.COLUMNS), t)
    times = [x for x in (t1, t2) if x is not None]
    horizon = min(times) if times else None
    return dict(horizon=horizon, fraction_of_tube=HORIZON_FRACTION,
                radau_vs_looser_radau=dict(t=t1, variable=v1, rtol=(RTOL, LOOSE_RTOL)),
                rk4_nsub_vs_2nsub=dict(t=t2, variable=v2))


def generate(name, directory=REFERENCE_DIR, rig=None, progress=None, compare=True) -> tuple:
    """Compute and store one reference; returns (paths, summary dict).

    Parameters
    ----------
    name : str
        Reference name.
    directory : path
        Where to store it.
    rig : Rig, optional
        The rig (default nominal).
    progress : callable, optional
        Called with k after every sample.
    compare : bool
        Also compare with RK4 and find the predictability horizon.
    """
    case = get_case(name)
    setup = case.setup(rig)
    stats = SolverStats()
    t0 = _time.perf_counter()
    rec = solve_reference(setup["P"], setup["Pc"], setup["Pt"], setup["y0"], setup["mode0"],
                          setup["n"], setup["Ts"], progress=progress, stats=stats)
    wall = _time.perf_counter() - t0
    summary = dict(wall_s=round(wall, 2), nfev=stats.nfev, njev=stats.njev, events=stats.events)
    extra = {}
    if compare:
        rk4 = run_rk4(setup)
        diff = compare_records(rec, rk4)
        summary["rk4_n_sub"] = setup["n_sub"]
        summary["rk4_max_abs_diff"] = {k: float(f"{v:.4g}") for k, v in diff.items()}
        pred = predictability(setup, rec, rk4)
        h = pred["horizon"]
        if h is not None:
            keep = rec[:, 0] <= h + 1e-12
            d = compare_records(rec[keep], rk4[keep])
            summary["rk4_max_abs_diff_until_horizon"] = {k: float(f"{v:.4g}") for k, v in d.items()}
        extra["predictability"] = pred
        extra["predictable_until"] = h
    extra["solver_stats"] = summary
    paths = write_reference(name, rec, setup, case, directory, extra=extra)
    return paths, summary
