"""One experiment: a scenario on a rig with a controller, as the core's vectors.

:func:`experiment` resolves a scenario (a name, a :class:`Scenario`, or an
:class:`Experiment` already resolved) on a rig (default nominal) with a
controller choice into an :class:`Experiment`: the plant, controller and
trajectory vectors, the initial state, the sampling period and the number
of samples.  Every runner (the FMU loop, the in-process loop, the SSP
writer, the reference solver) starts from it, so they run the very same
numbers.  Overrides ``{NAME: value}`` (``bench run --set NAME=VALUE``)
change any parameter named as in the FMUs (:mod:`bench.experiment.slots`).

:class:`Record` is what a run returns: named columns over the samples.
"""
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from hydroservo import controller as ctl
from hydroservo.errors import BenchError, ParameterError, RigError, ScenarioError
from hydroservo.plant import check_plant_parameters, substeps
from hydroservo.rig import Rig, load_rig

from bench.experiment import slots as _slots
from bench.experiment import validation
from bench.experiment.sizes import check_samples

__all__ = ["Record", "Experiment", "experiment", "initial_mode", "compare", "tracking_errors",
           "CONTROLLER_FMU", "FMU_COLUMNS", "PLANT_OUTPUTS", "CONTROLLER_IO", "resolve_scenario",
           "parameter_names", "run_in_process", "check_rig", "check_run_size"]

#: Which FMU runs which controller choice.
CONTROLLER_FMU = {"nonlinear": "NonlinearController", "force": "NonlinearController",
                  "p": "LinearController", "pd": "LinearController"}

#: Outputs of the plant FMU, in order.
PLANT_OUTPUTS = ("x", "v", "p1", "p2", "F")
#: Inputs (plant-sourced first, then trajectory-sourced) and recorded outputs
#: (u first) of each controller FMU.
CONTROLLER_IO = {
    "NonlinearController": (("x", "p1", "p2", "x_ref", "v_ref", "a_ref", "j_ref", "F_ref", "F_ref_dot"),
                            ("u", "v_est", "F_d", "a_est")),
    "LinearController": (("x", "x_ref", "v_ref", "u_ref"), ("u", "v_est")),
}
#: Record columns, in order: the core's columns where the FMUs have them, then extras.
FMU_COLUMNS = ("time", "u", "x", "p1", "p2", "v", "F", "x_ref", "v_ref", "a_ref", "j_ref",
               "F_ref", "F_ref_dot", "u_ref", "v_est", "F_d", "a_est")


@dataclass
class Record:
    """A closed-loop record: ``data[k, j]`` is column ``columns[j]`` at sample k."""

    columns: tuple
    data: np.ndarray
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name):
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"record has no column '{name}' (has {', '.join(self.columns)})") from None

    def __contains__(self, name):
        return name in self.columns

    def __len__(self):
        return self.data.shape[0]

    def as_columns(self) -> dict:
        """{name: column array} (views)."""
        return {c: self.data[:, j] for j, c in enumerate(self.columns)}


@dataclass(frozen=True)
class Experiment:
    """Everything one run needs, as the core's vectors and the FMUs' parameters."""

    scenario: object
    rig: Rig
    controller: str
    friction: str
    Ts: float
    n: int
    n_sub: int
    P: np.ndarray
    Pc: np.ndarray
    Pt: np.ndarray
    y0: np.ndarray
    controller_fmu: str
    overrides: dict = field(default_factory=dict, compare=False)
    #: The rig of the controller's model copy when it differs from ``rig``.
    controller_rig: object = field(default=None, compare=False)

    def columns(self) -> tuple:
        """The record columns of a run of this experiment."""
        cols = list(FMU_COLUMNS)
        if self.controller_fmu == "LinearController":
            cols = [c for c in cols if c not in ("F_d", "a_est")]
        return tuple(cols)

    def describe(self) -> dict:
        """The experiment as JSON-able metadata."""
        out = {"scenario": self.scenario.name, "description": self.scenario.description,
               "controller": self.controller, "friction": self.friction,
               "rig": self.rig.source, "rate": 1.0 / self.Ts, "duration": (self.n - 1) * self.Ts,
               "samples": self.n, "n_sub": self.n_sub}
        if self.overrides:
            out["overrides"] = dict(self.overrides)
        return out


def resolve_scenario(scenario, scenario_file=None) -> object:
    """A :class:`~bench.experiment.scenarios.Scenario` from a name or a Scenario.

    Parameters
    ----------
    scenario : str or Scenario
        A scenario name (of ``scenario_file``, else of the shipped
        ``scenarios.toml``) or a Scenario object (returned as it is).
    scenario_file : path, optional
        A scenario file of the user's own (the schema of scenarios.toml).
    """
    from bench.experiment.scenarios import Scenario, get_scenario, load_scenarios
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str):
        if scenario_file is not None:
            table = load_scenarios(scenario_file)
            if scenario not in table:
                from hydroservo.errors import ScenarioError
                raise ScenarioError(f"{scenario_file}: no scenario '{scenario}'; "
                                    f"it has: {', '.join(table) or 'none'}")
            return table[scenario]
        return get_scenario(scenario)
    raise BenchError(f"expected a scenario name or Scenario, got {type(scenario).__name__}")


def parameter_names(controller_fmu: str = "NonlinearController") -> dict:
    """``{name: [models]}``: every parameter ``--set`` accepts and its FMUs.

    Parameters
    ----------
    controller_fmu : str
        The controller FMU of the experiment.
    """
    out = {}
    for s in _slots.TRAJECTORY_SLOTS:
        out.setdefault(s.name, []).append("Trajectory")
    for s in _slots.CONTROLLER_SLOTS[controller_fmu]:
        out.setdefault(s.name, []).append(controller_fmu)
    for name in _slots.PLANT_RIG_KEYS + tuple(_slots.PLANT_INITIAL) + ("n_sub",):
        out.setdefault(name, []).append("HydraulicPlant")
    return out


def _number(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"--set {name}={value!r}: not a number") from None
    if not math.isfinite(v):
        raise ParameterError(f"--set {name}={value!r}: not a finite number")
    return v


def _split_overrides(overrides, controller_fmu):
    """{model: {name: value}} of ``NAME`` / ``MODEL.NAME`` overrides.  A bare
    name of a plant parameter that the controller's model copy also has
    changes the rig (both); any other bare name must belong to one FMU."""
    names = parameter_names(controller_fmu)
    models = ("Trajectory", controller_fmu, "HydraulicPlant")
    out = {m: {} for m in models + ("rig",)}
    for key, value in overrides.items():
        model, sep, name = str(key).rpartition(".")
        v = _number(key, value)
        if name not in names:
            import difflib
            close = difflib.get_close_matches(name, list(names), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ParameterError(f"--set {key}: no parameter '{name}' in the FMUs of this "
                                 f"experiment (Trajectory, {controller_fmu}, HydraulicPlant){hint}")
        owners = names[name]
        if sep:
            if model not in models:
                raise ParameterError(f"--set {key}: unknown FMU '{model}' (expected one of "
                                     f"{', '.join(models)})")
            if model not in owners:
                raise ParameterError(f"--set {key}: {model} has no parameter '{name}' "
                                     f"(it is a parameter of {', '.join(owners)})")
            out[model][name] = v
        elif owners == ["HydraulicPlant"] or (
                "HydraulicPlant" in owners and name in _slots.PLANT_RIG_KEYS):
            out["rig" if name in _slots.PLANT_RIG_KEYS else "HydraulicPlant"][name] = v
        elif len(owners) == 1:
            out[owners[0]][name] = v
        else:
            raise ParameterError(f"--set {key}: '{name}' is a parameter of {' and '.join(owners)}; "
                                 f"name one, e.g. {owners[0]}.{name}")
    return out


def _set_slots(vec, slots, values, model):
    by_name = {s.name: s for s in slots}
    for name, v in values.items():
        s = by_name[name]
        if s.integer and v != int(v):
            raise ParameterError(f"--set {model}.{name}={v!r}: must be an integer")
        vec[s.index] = v


def experiment(scenario, rig=None, controller=None, friction=None, duration=None,
               overrides=None, scenario_file=None) -> Experiment:
    """Resolve a scenario on a rig (default nominal) with a controller choice.

    Parameters
    ----------
    scenario : str, Scenario or Experiment
        The scenario (a name, e.g. ``"position_sine_6hz"``, or an object);
        an Experiment is returned unchanged when no other argument is given.
    rig : Rig or path, optional
        The rig (default: the shipped nominal rig).
    controller : str, optional
        ``nonlinear``, ``force``, ``p`` or ``pd`` (default: the scenario's).
    friction : str, optional
        ``none``, ``coulomb`` or ``table`` (default: the scenario's).
    duration : float, optional
        Override the scenario's duration, s.
    overrides : dict, optional
        ``{NAME or MODEL.NAME: value}``: parameters named as in the FMUs
        (``kF``, ``kp``, ``amp``, ``beta``, ``HydraulicPlant.beta``,
        ``NonlinearController.mass`` ...).  A bare plant parameter name
        changes the rig (plant and the controller's model copy).
    scenario_file : path, optional
        Look ``scenario`` up in this scenario file instead of the shipped one.
    """
    if isinstance(scenario, Experiment):
        if rig is None and controller is None and friction is None and duration is None \
                and not overrides:
            return scenario
        scenario = scenario.scenario
    scenario = resolve_scenario(scenario, scenario_file)
    if rig is None or isinstance(rig, (str, Path)):
        rig = load_rig(rig)
    if duration is not None:
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise BenchError(f"duration = {duration!r} s must be a finite number > 0")
        scenario = replace(scenario, duration=float(duration))
    controller = controller or scenario.controller
    friction = friction or scenario.friction
    if controller not in CONTROLLER_FMU:
        raise BenchError(f"unknown controller '{controller}' (expected {', '.join(CONTROLLER_FMU)})")
    cfmu = CONTROLLER_FMU[controller]
    ov = _split_overrides(overrides or {}, cfmu)
    if ov["rig"]:
        rig = rig.with_values(**ov["rig"])
    check_rig(rig)
    check_run_size(scenario, rig, "--duration" if duration is not None else None)
    Pc = scenario.controller_vector(rig, controller, friction)
    plant_rig = rig
    plant_only = {k: v for k, v in ov["HydraulicPlant"].items() if k in _slots.PLANT_RIG_KEYS}
    if plant_only:
        plant_rig = rig.with_values(**plant_only)
    P = plant_rig.plant_vector()
    check_plant_parameters(P.tolist())  # Python floats: plain reprs in the message
    Ts = rig.Ts
    model_rig = rig if plant_only else None
    if ov[cfmu]:
        ctrl = dict(ov[cfmu])
        if cfmu == "NonlinearController" and ("bore" in ctrl or "rod" in ctrl):
            model_rig = rig.with_values(**{k: ctrl.pop(k) for k in ("bore", "rod") if k in ctrl})
            Pc[ctl.C_A1], Pc[ctl.C_A2] = model_rig.A1, model_rig.A2
        if cfmu == "LinearController" and "kV" in ctrl and int(Pc[ctl.LAW]) == ctl.P_LAW \
                and ctrl["kV"] != 0:
            Pc[ctl.LAW] = ctl.PD_LAW  # a velocity gain makes the P law a PD law
        _set_slots(Pc, _slots.CONTROLLER_SLOTS[cfmu], ctrl, cfmu)
    Pt = scenario.trajectory_vector()
    if ov["Trajectory"]:
        _set_slots(Pt, _slots.TRAJECTORY_SLOTS, ov["Trajectory"], "Trajectory")
    _check_values(scenario, Pt, Pc, P, rig["rate"], cfmu, overrides or {})
    y0 = scenario.initial_state(P)
    n_sub = substeps(P, Ts)
    for i, name in enumerate(_slots.PLANT_INITIAL):
        if name in ov["HydraulicPlant"]:
            y0[i] = ov["HydraulicPlant"][name]
    if "n_sub" in ov["HydraulicPlant"]:
        v = ov["HydraulicPlant"]["n_sub"]
        if v != int(v) or v < 0:
            raise ParameterError(f"--set n_sub={v!r}: must be an integer >= 0 (0: automatic)")
        n_sub = int(v) or n_sub
    return Experiment(scenario, rig if not plant_only else plant_rig, controller, friction, Ts,
                      scenario.n_samples(Ts), n_sub, P, Pc, Pt, y0, cfmu,
                      dict(overrides or {}), model_rig)


def check_rig(rig) -> None:
    """Raise RigError for a rig no runner can sample with (:func:`validation.rig_problem`).

    Parameters
    ----------
    rig : Rig
        The rig.
    """
    problem = validation.rig_problem(rig)
    if problem is not None:
        raise RigError(f"{rig.source}: {problem[1]}")


def check_run_size(scenario, rig, flag=None) -> int:
    """Raise SizeError unless a run of ``scenario`` on ``rig`` fits in memory
    (:func:`bench.experiment.sizes.check_samples`); returns its samples.

    Parameters
    ----------
    scenario : Scenario
        The scenario (its duration).
    rig : Rig
        The rig (its rate).
    flag : str, optional
        The option that set the duration (``--duration``), for the message.
    """
    n = scenario.n_samples(rig.Ts)
    what = (f"{flag} {scenario.duration:g} s" if flag else
            f"scenario {scenario.name}: duration {scenario.duration:g} s")
    check_samples(n, f"{what} at {rig['rate']:g} Hz (rig {rig.source})")
    return n


def _check_values(scenario, Pt, Pc, P, rate, cfmu, overrides):
    """The one validation of the values every runner gets (bench.experiment.validation)."""
    for problem, error, model in ((validation.trajectory_problem(Pt, P, rate), ScenarioError,
                                   "Trajectory"),
                                  (validation.controller_problem(Pc, cfmu), ParameterError, cfmu)):
        if problem is None:
            continue
        name = problem[0]
        given = [k for k in overrides if k in (name, f"{model}.{name}")]
        where = f"--set {given[0]}" if given else f"scenario {scenario.name}"
        raise error(f"{where}: {problem[1]}")


def initial_mode(exp: Experiment) -> int:
    """Mechanical mode at the start: moving with v0, else stuck or sliding at rest.

    Parameters
    ----------
    exp : Experiment
        The experiment (its P and y0).
    """
    from hydroservo.friction import mode_at_rest
    from hydroservo.plant import fluid_force
    y = np.asarray(exp.y0, float)
    if y[1] > 0:
        return 1
    if y[1] < 0:
        return -1
    return int(mode_at_rest(fluid_force(y, exp.P), y[0], exp.P))


def compare(a: Record, b: Record, columns=None) -> dict:
    """{column: max relative difference} of two records over their common columns,
    relative to each column's largest magnitude (0 where both are zero).

    Parameters
    ----------
    a, b : Record
        The records.
    columns : sequence of str, optional
        Columns to compare (default: the common ones).
    """
    cols = columns or [c for c in a.columns if c in b.columns]
    out = {}
    for c in cols:
        x, y = a[c], b[c]
        scale = max(float(np.max(np.abs(x))), float(np.max(np.abs(y))))
        d = float(np.max(np.abs(x - y)))
        out[c] = d / scale if scale > 0 else d
    return out


def tracking_errors(record: Record) -> tuple:
    """(max |e|, rms e, unit) of the tracking error: x - x_ref, or F - F_ref for force tracking.

    Parameters
    ----------
    record : Record
        A run's record (``meta["controller"]`` says whether it tracks force).
    """
    force = record.meta.get("controller") == "force"
    e = record["F"] - record["F_ref"] if force else record["x"] - record["x_ref"]
    return float(np.max(np.abs(e))), float(math.sqrt(np.mean(e * e))), ("N" if force else "m")


def run_in_process(scenario, rig=None, controller=None, friction=None, duration=None,
                   overrides=None) -> Record:
    """The experiment through :func:`hydroservo.closed_loop.simulate` (compiled).

    Returns a Record with the columns an FMU run has (the ``*_true``
    columns dropped: no sensors), so the two compare sample by sample.  A
    run of more than :data:`bench.experiment.isolated.CHILD_SAMPLES` samples
    is computed in a child process, so that Ctrl-C stops it at once.

    Parameters
    ----------
    scenario : str, Scenario or Experiment
        What to run; ``run_in_process("position_sine_6hz")`` works.
    rig, controller, friction, duration, overrides
        As :func:`experiment`.
    """
    from hydroservo.closed_loop import COLUMNS as CORE_COLUMNS
    from hydroservo.closed_loop import simulate

    from bench.experiment.isolated import CHILD_SAMPLES, call_in_child
    exp = experiment(scenario, rig, controller, friction, duration, overrides)
    args = (exp.P, exp.Pc, exp.Pt, exp.y0, initial_mode(exp), exp.n, exp.Ts, exp.n_sub)
    # a long compiled run in a child process: SIGINT/SIGTERM stop it at once
    rec = call_in_child(simulate, *args) if exp.n > CHILD_SAMPLES else simulate(*args)
    cols = [c for c in exp.columns() if c in CORE_COLUMNS]
    data = rec[:, [CORE_COLUMNS.index(c) for c in cols]]
    meta = dict(exp.describe(), runner="in-process (hydroservo.closed_loop.simulate)")
    return Record(tuple(cols), np.ascontiguousarray(data), meta)
