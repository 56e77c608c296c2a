"""The paper's experiment catalogue, the rigs of the two columns and the identification.

Columns
-------
``nominal``  the paper's simulation (section IV): the nominal rig, ideal
             sensors, the controller with perfect knowledge (its model copy
             is the rig; the "piecewise" table is the rig's own Coulomb curve).
``rig``      the paper's experiments (sections VII-VIII) on the rig emulator
             with the effects of a real rig on (:data:`RIG_EFFECTS`) and the
             default sensors (noise, 16-bit quantisation).  The controller
             does not know the truth: beta and c1..c4 are identified
             (eqs. 19-21) on an emulated open-loop sweep of that rig, the
             Coulomb levels and the piecewise table (Fig. 6) on emulated
             constant-command runs (:mod:`bench.identification`).
``sim``      Figs. 3-4 only: the nominal rig given the Fig. 6 friction
             (``stiction`` effect), ideal sensors, the controller with
             g_hat = 0 versus a table at 75 % of the actual friction.

The friction runs of the identification
---------------------------------------
Across its zero crossing a friction table acts in the observer like a
damper of slope S = dg_hat/dv; its discrete-time prediction is well damped
only while Ts*S/m <= 1 (:data:`hydroservo.controller.TABLE_SLOPE_LIMIT`).
Identified with constant commands down to |u| = 0.0025 the table's inner
breakpoints sit at +-0.9 mm/s with Ts*S/m = 3.6 and the observer rings; the
paper run therefore starts its constant-command runs at |u| = 0.013
(:data:`FRICTION_LEVELS`, the slowest run near 4 mm/s): Ts*S/m = 0.6.
"""
import time
from dataclasses import dataclass, field

import numpy as np
from hydroservo import controller as ctl
from hydroservo import parameters as prm
from hydroservo.friction import slip_force

from bench import identification as ident
from bench.emulator import EFFECTS
from bench.experiment.scenarios import load_scenarios

__all__ = ["RIG_EFFECTS", "FRICTION_LEVELS", "TABLE_SLOPE_LIMIT", "POSITION_FREQS", "FORCE_FREQS",
           "SIM_TABLE_V", "COLUMN_TITLES", "Item", "Run", "PaperResult", "Identification",
           "catalogue", "sim_catalogue", "quick_durations", "rig_effects", "table_slope_number",
           "curve_table", "identify_rig", "fmt_freq"]

#: The effects of a real rig switched on in the ``rig`` column (default sizes).
RIG_EFFECTS = ("stiction", "valve_dynamics", "line_dynamics")
#: Constant valve commands of the friction identification (each with both signs).
FRICTION_LEVELS = (0.013, 0.02, 0.04, 0.08, 0.15, 0.3, 0.5)
#: Observer-stability limit on a friction table's slope, Ts*S/m (the core's).
TABLE_SLOPE_LIMIT = ctl.TABLE_SLOPE_LIMIT
POSITION_FREQS = (2.0, 4.0, 6.0, 8.5, 11.5)
FORCE_FREQS = (2.0, 6.0, 20.0, 30.0)
#: Breakpoints of the 75 % table of Figs. 3-4 and of the nominal Coulomb table.
SIM_TABLE_V = (-0.10, -0.038, -0.012, -0.004, 0.004, 0.012, 0.038, 0.10)

COLUMN_TITLES = {"nominal": "nominal model (simulation, sec. IV)",
                 "rig": "emulated rig (experiments, sec. VII-VIII)"}


def fmt_freq(f: float) -> str:
    """Frequency as in the run keys: 2.0 -> '2hz', 8.5 -> '8.5hz'.

    Parameters
    ----------
    f : float
        Frequency, Hz.
    """
    return f"{f:g}hz"


@dataclass(frozen=True)
class Item:
    """One experiment of the catalogue: a scenario with a controller choice."""

    key: str
    scenario: str
    controller: str   # nonlinear, force, p, pd
    friction: str     # none, coulomb, table, table75 (Figs. 3-4 only)
    figures: str      # the paper's figures it stands for
    settings: tuple = ()  # extra controller settings, (name, value) pairs


def catalogue() -> list:
    """The experiments run in both columns (the ``sim`` column runs :func:`sim_catalogue`)."""
    items = []
    for f in FORCE_FREQS:
        # the force law needs a friction estimate only for its observer's stick detection
        items.append(Item(f"force_{fmt_freq(f)}", f"force_sine_{fmt_freq(f)}", "force", "coulomb",
                          {2.0: "Fig. 7", 6.0: "Fig. 8", 20.0: "Fig. 9", 30.0: "Fig. 10"}[f]))
    for fr, fig in (("none", "Fig. 11"), ("coulomb", "Fig. 12")):
        items.append(Item(f"sine_2hz_{fr}", "position_sine_2hz", "nonlinear", fr, fig))
    for f, fig in zip(POSITION_FREQS, ("Fig. 13", "Fig. 16", "Fig. 17", "Fig. 18", "Fig. 19")):
        items.append(Item(f"sine_{fmt_freq(f)}_table", f"position_sine_{fmt_freq(f)}",
                          "nonlinear", "table", fig))
    items.append(Item("sine_2hz_p", "position_sine_2hz", "p", "none", "Fig. 14"))
    items.append(Item("sine_2hz_pd", "position_sine_2hz", "pd", "none", "Fig. 15"))
    for rise, (fp, fn) in (("0.15s", ("Fig. 20", "Fig. 22")), ("0.11s", ("Fig. 21", "Fig. 23"))):
        items.append(Item(f"step_{rise}_p", f"step_rise_{rise}", "p", "none", fp))
        items.append(Item(f"step_{rise}_proposed", f"step_rise_{rise}", "nonlinear", "table", fn))
    items.append(Item("path_p", "path", "p", "none", "Figs. 24-25"))
    items.append(Item("path_proposed", "path", "nonlinear", "table", "Figs. 24, 26"))
    # the continuous law of eq. (10) at 30 Hz: how much of the force error is sampling
    # (last, so that the runs above draw the same sensor noise as without it)
    items.append(Item("force_30hz_continuous", "force_sine_30hz", "force", "coulomb", "Fig. 10",
                      (("sampling", ctl.CONTINUOUS),)))
    return items


def sim_catalogue() -> list:
    """The ``sim`` column: Figs. 3-4."""
    return [Item("sim_2hz_none", "position_sine_2hz", "nonlinear", "none", "Fig. 3"),
            Item("sim_2hz_table75", "position_sine_2hz", "nonlinear", "table75", "Fig. 4")]


def quick_durations(scenario) -> float:
    """Shortened duration for a reduced catalogue (tests): enough for the metrics.

    The 2 Hz sines keep their length: their errors come from stick-slip at
    the reversals, which differs from period to period, so a peak error
    needs several periods.  Force runs keep 0.5 s, and two periods after the
    fit's 0.1 s settle at least (1.1 s at 2 Hz: no NaN amplitude ratio).

    Parameters
    ----------
    scenario : bench.experiment.scenarios.Scenario
        The scenario.
    """
    if scenario.trajectory == "sine":
        if scenario.spec["freq"] <= 2.0:
            return scenario.duration
        return min(scenario.duration, 1.5)
    if scenario.trajectory == "force_sine":
        # two whole periods after the 0.1 s settle (the fit needs one at least)
        return min(scenario.duration, max(0.5, 0.1 + 2.0 / scenario.spec["ffreq"]))
    return scenario.duration  # steps and the path need every move


def rig_effects(names=RIG_EFFECTS, overrides=None) -> dict:
    """{effect: parameters} at the default sizes, with optional overrides.

    Parameters
    ----------
    names : tuple of str
        Effect names (default RIG_EFFECTS).
    overrides : dict or None
        {effect: parameters} replacing the defaults.
    """
    eff = {n: EFFECTS[n].defaults() for n in names}
    for n, params in (overrides or {}).items():
        eff[n] = dict(params)
    return eff


def table_slope_number(tv, tg, mass: float, Ts: float) -> float:
    """Ts*S/m of the steepest segment of a table (observer-stability number).

    Parameters
    ----------
    tv : sequence of float
        Table velocities, m/s.
    tg : sequence of float
        Table friction forces, N.
    mass : float
        Moving mass, kg.
    Ts : float
        Sampling period, s.
    """
    return float(max(ctl.table_slope_numbers(tv, tg, mass, Ts)))


def curve_table(P, tv, scale: float = 1.0) -> dict:
    """A controller table sampling the plant's slip friction at breakpoints tv.

    Parameters
    ----------
    P : numpy.ndarray
        Plant parameter vector whose slip friction is sampled.
    tv : sequence of float
        Breakpoint velocities, m/s.
    scale : float
        Factor on the sampled forces (0.75 for Fig. 4).
    """
    tg = [scale * slip_force(float(v), 1 if v > 0 else -1, P) for v in tv]
    return {"table_v": [float(v) for v in tv], "table_f": [float(g) for g in tg]}


@dataclass
class Identification:
    """The identification of the rig column: identified vs true, and the controller model."""

    valve: object                 # ident.ValveBetaResult
    table: object                 # ident.FrictionTable
    identified: dict              # {key: value}
    true: dict                    # {key: value}
    slope_number: float           # Ts*S/m of the table
    runs: int
    seconds: float

    def model(self) -> dict:
        """Controller model overrides (identified), without the table."""
        return dict(self.identified)

    def table_model(self) -> dict:
        """Controller model overrides with the identified table."""
        return dict(self.identified, **self.table.controller_settings())


def identify_rig(emu, levels=FRICTION_LEVELS, sweep_duration=None, t_max=6.0) -> Identification:
    """Run the paper's identification on emulated open-loop data of ``emu``.

    Parameters
    ----------
    emu : bench.emulator.RigEmulator
        The emulated rig.
    levels : sequence of float
        Constant valve commands (each with both signs).
    sweep_duration : float or None
        Length of the chirp run, s (None: the scenario's).
    t_max : float
        Longest constant-command run, s.
    """
    from bench.benchmarks.identification_bench import constant_command_scenario, run_duration
    t0 = time.perf_counter()
    scs = load_scenarios()
    sweep = emu.run(scs["open_loop_sweep"], duration=sweep_duration)
    valve = ident.identify_valve_and_beta(ident.signals(sweep, emu.rig, name="open_loop_sweep"),
                                          emu.rig)
    sigs = []
    for sign in (1.0, -1.0):
        for lev in levels:
            u = sign * lev
            sc = constant_command_scenario(emu.rig, u, run_duration(emu.rig, u, t_max))
            sigs.append(ident.signals(emu.run(sc), emu.rig, name=f"constant u = {u:+g}"))
    table = ident.identify_friction(sigs, emu.rig)
    P = emu.P
    identified = dict(valve.values(), coulomb_pos=table.coulomb_pos, coulomb_neg=table.coulomb_neg)
    identified = {k: float(v) for k, v in identified.items()}
    true = {"beta": P[prm.BETA], "c1": P[prm.C1], "c2": P[prm.C2], "c3": P[prm.C3],
            "c4": P[prm.C4], "coulomb_pos": P[prm.FC_POS], "coulomb_neg": P[prm.FC_NEG]}
    true = {k: float(v) for k, v in true.items()}
    slope = table_slope_number(table.v, table.g, emu.rig["mass"], emu.rig.Ts)
    return Identification(valve, table, identified, true, slope, 1 + len(sigs),
                          time.perf_counter() - t0)


@dataclass
class Run:
    """One catalogue run: the item, its column, the record and its metrics."""

    item: Item
    column: str
    record: np.ndarray
    metrics: dict
    seconds: float


@dataclass
class PaperResult:
    """Everything ``bench paper`` measured, and where it wrote the report."""

    runs: dict                     # {column: {key: Run}}
    identification: Identification
    effects: dict
    claims: list = field(default_factory=list)
    differences: list = field(default_factory=list)
    fmu_check: dict = None
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    index: object = None
    figures: list = field(default_factory=list)
    quick: bool = False
    rate: float = 500.0
    waves: dict = None
    attribution: dict = None
    p_context: dict = None
    tuning: dict = None
    tables: dict = field(default_factory=dict)
    linear_gains: dict = field(default_factory=dict)
    outputs: dict = field(default_factory=dict)

    def m(self, column: str, key: str, name: str):
        """Metric ``name`` of run ``key`` in ``column`` (None if absent)."""
        return self.runs[column][key].metrics.get(name)
