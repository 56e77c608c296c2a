"""Named scenarios: the paper's experiments as data (``scenarios.toml``).

A :class:`Scenario` turns into the core's vectors (trajectory ``Pt``,
controller ``Pc``, initial state) for a given rig, so the in-process loop,
the FMU master and the reference solver all run the very same experiment.
"""
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydroservo import controller as ctl
from hydroservo import trajectory as traj
from hydroservo.errors import ScenarioError
from hydroservo.plant import equilibrium_pressures
from hydroservo.parameters import STROKE

SCENARIO_FILE = Path(__file__).with_name("scenarios.toml")

CONTROLLERS = {"nonlinear": ctl.POSITION, "force": ctl.FORCE, "p": ctl.P_LAW, "pd": ctl.PD_LAW}
FRICTION = {"none": ctl.G_NONE, "coulomb": ctl.G_COULOMB, "table": ctl.G_TABLE}
_KEYS = {"description", "trajectory", "x0", "amp", "freq", "f0", "famp", "ffreq", "moves",
         "u_off", "u_amp", "u_f0", "u_f1", "u_T", "u_prbs", "u_prbs_dt", "controller",
         "friction", "duration", "gains"}
_GAINS = {"kF", "kp", "kv", "kP", "kV", "obs_f"}
#: P and PD gains used when a scenario does not set them (see README).
LINEAR_DEFAULTS = {"p": {"kP": 25.0, "kV": 0.0}, "pd": {"kP": 25.0, "kV": 0.6}}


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
    def friction(self):
        return self.spec.get("friction", "coulomb")

    def n_samples(self, Ts):
        """Number of samples (rows of a trace) at period Ts."""
        return int(round(self.duration / Ts)) + 1

    def trajectory_vector(self):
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

    def controller_settings(self, controller=None, friction=None):
        """Settings for hydroservo.controller.controller_vector."""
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

    def controller_vector(self, rig, controller=None, friction=None, **model):
        """Pc for this scenario on ``rig`` (model overrides: beta, c1..c4, mass, ...)."""
        settings = self.controller_settings(controller, friction)
        settings.update(model)
        return ctl.controller_vector(rig, **settings)

    def initial_state(self, P):
        """(y0 of length 4, p1_0, p2_0): at rest at x0 with F = 0 near null."""
        if not 0.0 <= self.x0 <= P[STROKE]:
            raise ScenarioError(f"scenario {self.name}: x0 = {self.x0} m outside the stroke")
        p1, p2 = equilibrium_pressures(P)
        return np.array([self.x0, 0.0, p1, p2])


def _parse(name, spec, source):
    unknown = set(spec) - _KEYS
    if unknown:
        raise ScenarioError(f"{source}: scenario {name}: unknown key(s) {sorted(unknown)}")
    for key in ("description", "trajectory", "controller", "duration", "x0"):
        if key not in spec:
            raise ScenarioError(f"{source}: scenario {name}: missing key '{key}'")
    if spec["trajectory"] not in ("sine", "moves", "force_sine"):
        raise ScenarioError(f"{source}: scenario {name}: unknown trajectory '{spec['trajectory']}'")
    if set(spec.get("gains", {})) - _GAINS:
        raise ScenarioError(f"{source}: scenario {name}: unknown gain(s) "
                            f"{sorted(set(spec['gains']) - _GAINS)}")
    if not spec["duration"] > 0:
        raise ScenarioError(f"{source}: scenario {name}: duration must be > 0")
    sc = Scenario(name, spec["description"], spec["trajectory"], spec["controller"],
                  float(spec["duration"]), float(spec["x0"]), dict(spec))
    sc.controller_settings()  # validates controller and friction names
    sc.trajectory_vector()    # validates the trajectory
    return sc


def load_scenarios(path=SCENARIO_FILE):
    """All scenarios of a scenario file, by name (in file order)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenarios ({exc})") from None
    table = data.get("scenario", {})
    return {name: _parse(name, spec, path) for name, spec in table.items()}


def get_scenario(name):
    """The named scenario; a ScenarioError lists the known names otherwise."""
    scenarios = load_scenarios()
    if name not in scenarios:
        raise ScenarioError(f"unknown scenario '{name}'; known: {', '.join(scenarios)}")
    return scenarios[name]
