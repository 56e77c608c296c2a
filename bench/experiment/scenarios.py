"""Named scenarios: the paper's experiments as data (``scenarios.toml``).

A :class:`Scenario` turns into the core's vectors (trajectory ``Pt``,
controller ``Pc``, initial state) for a given rig, so the in-process loop,
the FMU master and the reference solver all run the very same experiment.
"""
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hydroservo import controller as ctl
from hydroservo import trajectory as traj
from hydroservo.errors import ScenarioError
from hydroservo.parameters import STROKE
from hydroservo.plant import equilibrium_pressures

__all__ = ["SCENARIO_FILE", "CONTROLLERS", "FRICTION", "LINEAR_DEFAULTS", "Scenario",
           "load_scenarios", "get_scenario"]

#: The shipped scenario file.
SCENARIO_FILE = Path(__file__).with_name("scenarios.toml")

CONTROLLERS = {"nonlinear": ctl.POSITION, "force": ctl.FORCE, "p": ctl.P_LAW, "pd": ctl.PD_LAW}
FRICTION = {"none": ctl.G_NONE, "coulomb": ctl.G_COULOMB, "table": ctl.G_TABLE}
_KEYS = {"description", "trajectory", "x0", "amp", "freq", "f0", "famp", "ffreq", "moves",
         "u_off", "u_amp", "u_f0", "u_f1", "u_T", "u_prbs", "u_prbs_dt", "controller",
         "friction", "duration", "gains"}
_GAINS = {"kF", "kp", "kv", "kP", "kV", "obs_f"}
#: P and PD gains used when a scenario does not set them: the core's
#: baseline (hydroservo.controller.LINEAR_BASELINE, kP from CONTROLLER_SETTINGS).
LINEAR_DEFAULTS = getattr(ctl, "LINEAR_BASELINE",
                          {"p": {"kP": 25.0, "kV": 0.0}, "pd": {"kP": 25.0, "kV": 0.6}})


@dataclass(frozen=True)
class Scenario:
    """One experiment: trajectory, controller, duration and start position."""

    name: str
    description: str
    trajectory: str
    controller: str
    duration: float
    x0: float
    spec: dict = field(repr=False)

    @property
    def friction(self) -> str:
        """The friction estimate's name (default ``coulomb``)."""
        return self.spec.get("friction", "coulomb")

    def n_samples(self, Ts: float) -> int:
        """Number of samples (rows of a trace) at period Ts.

        Parameters
        ----------
        Ts : float
            Sample period, s.
        """
        return int(round(self.duration / Ts)) + 1

    def trajectory_vector(self) -> np.ndarray:
        """The trajectory parameter vector Pt."""
        s = self.spec
        if self.trajectory == "sine":
            Pt = traj.sine(self.x0, s["amp"], s["freq"])
        elif self.trajectory == "force_sine":
            Pt = traj.force_sine(self.x0, s.get("f0", 0.0), s["famp"], s["ffreq"])
        else:
            Pt = traj.moves(self.x0, [tuple(m) for m in s.get("moves", [])])
        return traj.with_command(Pt, s.get("u_off", 0.0), s.get("u_amp", 0.0),
                                 s.get("u_f0", 0.0), s.get("u_f1", 0.0), s.get("u_T", 0.0),
                                 s.get("u_prbs", 0.0), s.get("u_prbs_dt", 0.0))

    def controller_settings(self, controller=None, friction=None) -> dict:
        """Settings for hydroservo.controller.controller_vector.

        Parameters
        ----------
        controller : str, optional
            ``nonlinear``, ``force``, ``p`` or ``pd`` (default: the scenario's).
        friction : str, optional
            ``none``, ``coulomb`` or ``table`` (default: the scenario's).
        """
        name = controller or self.controller
        if name not in CONTROLLERS:
            raise ScenarioError(f"scenario {self.name}: unknown controller '{name}' "
                                f"(expected {', '.join(CONTROLLERS)})")
        if self.controller == "force" and name != "force":
            raise ScenarioError(f"scenario {self.name} is a force-tracking test; "
                                f"controller '{name}' cannot run it")
        fr = friction or self.friction
        if fr not in FRICTION:
            raise ScenarioError(f"scenario {self.name}: unknown friction estimate '{fr}' "
                                f"(expected {', '.join(FRICTION)})")
        settings = dict(law=CONTROLLERS[name], friction=FRICTION[fr])
        settings.update(LINEAR_DEFAULTS.get(name, {}))
        gains = dict(self.spec.get("gains", {}))
        if name != self.controller:  # gains were tuned for the scenario's own law
            gains = {k: v for k, v in gains.items() if k in ("kF", "kp", "kv", "obs_f")}
        settings.update(gains)
        return settings

    def controller_vector(self, rig, controller=None, friction=None, **model) -> np.ndarray:
        """Pc for this scenario on ``rig`` (model overrides: beta, c1..c4, mass, ...).

        Parameters
        ----------
        rig : Rig
            The rig (the controller's model copy).
        controller, friction : str, optional
            As :meth:`controller_settings`.
        model
            Overrides of the model copy and settings.
        """
        settings = self.controller_settings(controller, friction)
        settings.update(model)
        return ctl.controller_vector(rig, **settings)

    def initial_state(self, P) -> np.ndarray:
        """y0 = (x0, 0, p1_0, p2_0): at rest at x0 with the equilibrium pressures.

        Parameters
        ----------
        P : array
            Plant parameter vector.
        """
        if not 0.0 <= self.x0 <= P[STROKE]:
            raise ScenarioError(f"scenario {self.name}: x0 = {self.x0} m outside the stroke")
        p1, p2 = equilibrium_pressures(P)
        return np.array([self.x0, 0.0, p1, p2])


def _line_of(text, name, key=None):
    """1-based line of ``[scenario.NAME]`` (or of ``key = ...`` inside it) in a
    TOML text; None when it cannot be found (e.g. an inline table)."""
    if text is None:
        return None
    head = re.compile(r"^\s*\[\s*scenario\s*\.\s*(\"?)" + re.escape(name) + r"\1\s*\]")
    lines = text.splitlines()
    start = None
    for i, line in enumerate(lines):
        if head.match(line):
            start = i
            break
    if start is None:
        return None
    if key is None:
        return start + 1
    pat = re.compile(r"^\s*(\"?)" + re.escape(key) + r"\1\s*[=.]")
    for j in range(start + 1, len(lines)):
        if lines[j].lstrip().startswith("["):
            if lines[j].lstrip().startswith(f"[scenario.{name}."):
                if key in lines[j]:
                    return j + 1
                continue
            break
        if pat.match(lines[j]):
            return j + 1
    return start + 1


def _parse(name, spec, source, text=None):
    def fail(msg, key=None):
        line = _line_of(text, name, key)
        where = f"{source}:{line}" if line else f"{source}"
        raise ScenarioError(f"{where}: scenario {name}: {msg}")

    if not isinstance(spec, dict):
        fail("expected a table of keys")
    unknown = sorted(set(spec) - _KEYS)
    if unknown:
        fail(f"unknown key '{unknown[0]}'" + (f" (and {unknown[1:]})" if unknown[1:] else "")
             + f"; known keys: {', '.join(sorted(_KEYS))}", unknown[0])
    for key in ("description", "trajectory", "controller", "duration", "x0"):
        if key not in spec:
            fail(f"missing key '{key}'")
    if spec["trajectory"] not in ("sine", "moves", "force_sine"):
        fail(f"key 'trajectory': unknown trajectory '{spec['trajectory']}' "
             f"(expected sine, moves or force_sine)", "trajectory")
    for key in ("duration", "x0", "amp", "freq", "f0", "famp", "ffreq", "u_off", "u_amp", "u_f0",
                "u_f1", "u_T", "u_prbs", "u_prbs_dt"):
        if key in spec and (isinstance(spec[key], bool) or not isinstance(spec[key], (int, float))):
            fail(f"key '{key}' = {spec[key]!r} must be a number", key)
    gains = spec.get("gains", {})
    if not isinstance(gains, dict):
        fail("key 'gains' must be a table", "gains")
    if set(gains) - _GAINS:
        fail(f"unknown gain(s) {sorted(set(gains) - _GAINS)} (known: {', '.join(sorted(_GAINS))})",
             "gains")
    if not spec["duration"] > 0:
        fail(f"key 'duration' = {spec['duration']!r} must be > 0", "duration")
    sc = Scenario(name, spec["description"], spec["trajectory"], spec["controller"],
                  float(spec["duration"]), float(spec["x0"]), dict(spec))
    try:
        sc.controller_settings()  # validates controller and friction names
        Pt = sc.trajectory_vector()    # validates the trajectory
    except (ScenarioError, ValueError, KeyError, TypeError) as exc:
        msg = str(exc).removeprefix(f"scenario {name}: ")
        key = next((k for k in ("controller", "friction", "moves", "trajectory") if k in msg),
                   None)
        fail(msg, key)
    # the values every runner refuses (bench.experiment.validation); the ranges that
    # need a rig (stroke, Nyquist, forces) are checked when the experiment is resolved
    from bench.experiment.validation import trajectory_problem
    problem = trajectory_problem(Pt)
    if problem is not None:
        key = "moves" if problem[0].startswith("move_") else problem[0]
        fail(problem[1], key)
    for gain, value in gains.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value):
            fail(f"gain '{gain}' = {value!r} must be a finite number", "gains")
    return sc


def load_scenarios(path=SCENARIO_FILE) -> dict:
    """All scenarios of a scenario file, by name (in file order).

    Parameters
    ----------
    path : path
        A scenario file in the schema of ``scenarios.toml`` (tables
        ``[scenario.NAME]``).  Errors name the file, the line and the key.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenarios ({exc})") from None
    table = data.get("scenario", {})
    unknown = sorted(set(data) - {"scenario"})
    if unknown or not isinstance(table, dict):
        raise ScenarioError(f"{path}: expected only [scenario.NAME] tables, found "
                            f"{', '.join(unknown) or 'scenario = ...'}")
    if not table:
        raise ScenarioError(f"{path}: no [scenario.NAME] table")
    return {name: _parse(name, spec, path, text) for name, spec in table.items()}


def get_scenario(name: str, path=None) -> Scenario:
    """The named scenario; a ScenarioError lists the known names otherwise.

    Parameters
    ----------
    name : str
        Scenario name.
    path : path, optional
        A scenario file of the user's own (default: the shipped scenarios.toml).
    """
    scenarios = load_scenarios(path or SCENARIO_FILE)
    if name not in scenarios:
        where = f" in {path}" if path else ""
        raise ScenarioError(f"unknown scenario '{name}'{where}; known: {', '.join(scenarios)}")
    return scenarios[name]
