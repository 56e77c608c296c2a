"""The runs of the paper report beside the catalogue: one item on a rig, the
FMU agreement check, the paper's P tuning, the settling over sensor-noise
seeds and the attribution of each effect alone."""
import math
import time
from dataclasses import replace

import numpy as np
from hydroservo import closed_loop

from bench.emulator import RigEmulator, Sensors, sensor_offsets

from .catalogue import catalogue, quick_durations
from .measures import oscillates, run_metrics, settling

__all__ = ["FMU_CHECK_NAMES", "TUNE_GAINS", "TUNE_POSITIONS", "STIFF_OUTER_HZ", "SEEDS",
           "QUICK_SEEDS", "run_item", "check_fmus", "run_batch", "tune_scenario", "step_distance",
           "tune_p", "paper_gain", "step_settling",
           "p_context", "attribution"]

#: The FMUs the agreement check runs.
FMU_CHECK_NAMES = ("Trajectory", "HydraulicPlant", "NonlinearController")
#: P gains of the tuning scan (1/m) and where along the stroke it steps (m).
TUNE_GAINS = (20.0, 25.0, 32.0, 40.0, 50.0, 63.0, 80.0, 100.0, 126.0, 160.0, 200.0, 252.0, 320.0)
TUNE_POSITIONS = (0.05, 0.61, 1.17)
#: Outer-loop natural frequency (zeta 1) of the comparison with a stiffer loop, Hz.
STIFF_OUTER_HZ = 10.0
#: Sensor-noise seeds of the settling spread (full run, and --quick).
SEEDS = tuple(range(11, 21))
QUICK_SEEDS = tuple(range(11, 14))


def run_item(emu, item, scenario, settings, duration) -> tuple:
    """(record, seconds) of one catalogue item on the rig emulator ``emu``.

    Parameters
    ----------
    emu : RigEmulator
        The column's rig.
    item : Item
        The catalogue item.
    scenario : Scenario
        Its scenario.
    settings : dict
        Controller model and table overrides of the column.
    duration : float or None
        Run length, s (None: the scenario's).
    """
    model = dict(settings)
    model.update(dict(item.settings))
    fr = item.friction
    if fr == "table75":
        fr = "table"
    if item.controller in ("p", "pd"):
        fr = None
        model = {}
    t0 = time.perf_counter()
    rec = emu.run(scenario, item.controller, fr, model, duration=duration)
    return rec, time.perf_counter() - t0


def check_fmus(rig, scenario, say) -> dict:
    """One nominal scenario through the FMUs and in process: the largest difference.

    Parameters
    ----------
    rig : Rig
        The rig.
    scenario : Scenario
        The scenario run both ways.
    say : callable
        A print-like progress function.
    """
    from bench.experiment.experiment import compare, experiment, run_in_process
    from bench.fmi.freshness import ensure_fmus
    from bench.fmi.loop import run_fmus
    try:
        fmu_dir = ensure_fmus(None, names=FMU_CHECK_NAMES,
                                     log=lambda *a: say("  " + " ".join(map(str, a))))
        exp = experiment(scenario, rig, "nonlinear", scenario.friction)
        t0 = time.perf_counter()
        a = run_fmus(exp, fmu_dir=fmu_dir)
        t_fmu = time.perf_counter() - t0
        b = run_in_process(exp)
        diff = compare(a, b, ["x", "p1", "p2", "u"])
        say(f"paper: FMU check {scenario.name}: max relative difference "
            f"{max(diff.values()):.2e} ({t_fmu:.1f} s through the FMUs)")
        return {"scenario": scenario.name, "diff": diff, "seconds": t_fmu}
    except Exception as exc:  # the FMU check is optional: report, do not fail the run
        say(f"paper: FMU check skipped: {exc}")
        return {"scenario": scenario.name, "error": str(exc)}


def run_batch(emu, scenarios, controller=None, friction=None, model=None) -> np.ndarray:
    """Records of many scenarios of one length on the rig ``emu`` in one call of the
    compiled batch loop (:func:`hydroservo.closed_loop.simulate_batch`, run over the
    cores): the runs :meth:`RigEmulator.run` gives one at a time, noise drawn in order.

    Parameters
    ----------
    emu : RigEmulator
        The rig.
    scenarios : sequence of Scenario
        The scenarios, all of the same duration.
    controller, friction : str or None
        Controller and friction estimate (default: each scenario's).
    model : dict or None
        Controller overrides.
    """
    Ts = emu.rig.Ts
    n = {sc.n_samples(Ts) for sc in scenarios}
    if len(n) != 1:
        raise ValueError(f"run_batch needs scenarios of one duration, got {sorted(n)} samples")
    n = n.pop()
    Pc = np.array([sc.controller_vector(emu.rig, controller, friction, **(model or {}))
                   for sc in scenarios])
    Pt = np.array([sc.trajectory_vector() for sc in scenarios])
    y0 = np.array([emu.initial_state(sc.initial_state(emu.P)) for sc in scenarios])
    off = sensor_offsets(emu.effects)[None, :]
    noise = np.array([emu.sensors.noise(n, emu.rng) + off for _ in scenarios])
    return closed_loop.simulate_batch(np.tile(emu.P, (len(scenarios), 1)), Pc, Pt, y0, 0, n, Ts, emu.n_sub,
                                      emu.sensors.vector(), noise)


def tune_scenario(x0, distance, kP) -> object:
    """The P tuning run: a smooth step of ``distance`` (m) in 0.15 s from rest at
    ``x0`` (m), starting at 0.1 s, 1.5 s long, P controller at gain ``kP`` (1/m).

    Parameters
    ----------
    x0 : float
        Start position, m.
    distance : float
        Step, m (signed).
    kP : float
        P gain, 1/m.
    """
    from bench.experiment.scenarios import Scenario
    return Scenario("tune_p", "P tuning step", "moves", "p", 1.5, float(x0),
                    {"moves": [[0.1, float(distance), 0.15]], "gains": {"kP": float(kP)}})


def step_distance(x0, stroke, step, direction=0) -> float:
    """The signed tuning step at x0: towards mid-stroke (``direction`` 0: extending
    below half the stroke, retracting from it on), or extending (+1) / retracting (-1).

    Parameters
    ----------
    x0 : float
        Start position, m.
    stroke : float
        Cylinder stroke, m.
    step : float
        Step size, m (> 0).
    direction : int
        0 towards mid-stroke, +1 extending, -1 retracting.
    """
    if direction == 0:
        return step if x0 < 0.5 * stroke else -step
    return step if direction > 0 else -step


def tune_p(emu, gains=TUNE_GAINS, positions=TUNE_POSITIONS, step=0.01, direction=0) -> dict:
    """The paper's tuning of the P gain (section VIII.B): raise kP until the
    response to a small smooth step oscillates; per position along the stroke
    the smallest oscillating gain (inf if none of ``gains`` does).

    With Coulomb friction this is a friction-limited threshold for that step
    (the linearized loop has no stable gain, :mod:`bench.linearization`), not
    a linear ultimate gain.  Each gain runs as one batch over the positions
    that have not oscillated yet (:func:`run_batch`); an oscillation is
    :func:`.measures.oscillates` after 0.9 s.

    Parameters
    ----------
    emu : RigEmulator
        The rig.
    gains : sequence of float
        Scanned gains, 1/m, rising.
    positions : sequence of float
        Step start positions, m.
    step : float
        Step size, m.
    direction : int
        0 towards mid-stroke, +1 extending, -1 retracting (:func:`step_distance`).
    """
    s = emu.rig["stroke"]
    ku = {float(x): math.inf for x in positions}
    left = list(ku)
    for kP in gains:
        if not left:
            break
        recs = run_batch(emu, [tune_scenario(x, step_distance(x, s, step, direction), kP)
                               for x in left])
        osc = [oscillates(rec, 0.9) for rec in recs]
        for x, o in zip(left, osc):
            if o:
                ku[x] = float(kP)
        left = [x for x, o in zip(left, osc) if not o]
    return ku


def paper_gain(ku, gains=TUNE_GAINS) -> float | None:
    """The gain the paper's procedure keeps: the largest scanned kP below the
    smallest oscillating one over the positions (the paper: "the value that
    works well at the cylinder ends was used for all cylinder positions").

    Parameters
    ----------
    ku : dict
        {position: smallest oscillating gain}.
    gains : sequence of float
        Scanned gains, 1/m.
    """
    ku_min = min(ku.values())
    below = [g for g in gains if g < ku_min]
    return max(below) if below else None


def step_settling(emu, scs, rate, controller="p", friction=None, model=None) -> float:
    """Worst settling time (s) of the two smooth-step scenarios on ``emu``.

    Parameters
    ----------
    emu : RigEmulator
        The rig.
    scs : dict
        The scenarios by name.
    rate : float
        Sampling rate, Hz.
    controller : str
        Controller name.
    friction : str or None
        Friction estimate.
    model : dict or None
        Controller overrides.
    """
    worst = 0.0
    for rise in ("0.15s", "0.11s"):
        sc = scs[f"step_rise_{rise}"]
        rec = emu.run(sc, controller, friction, model)
        worst = max(worst, run_metrics(rec, sc, rate)["settling_time"])
    return worst


def p_context(res, emus, scs, quick=False, known=None) -> dict:
    """Context of the settling claims: per column the P tuning scan, the gain
    the paper's procedure keeps and the P settling at it; on the rig the
    settling times over sensor-noise seeds (same identified controller),
    also with a stiffer outer loop.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    emus : dict
        {column: RigEmulator}.
    scs : dict
        The scenarios by name.
    quick : bool
        Fewer noise seeds.
    known : dict or None
        {column: {position: threshold}} already scanned at :data:`TUNE_POSITIONS`
        (a column not in it is scanned here).
    """
    seeds = QUICK_SEEDS if quick else SEEDS
    out = {"ku": {}, "paper_kP": {}, "paper_settling": {}, "seeds": {}}
    for col in ("nominal", "rig"):
        ku = (known or {}).get(col) or tune_p(emus[col])
        out["ku"][col] = ku
        # the largest scanned gain below the first oscillation that also settles the
        # catalogue's 2 cm and 1.5 cm steps (a gain that keeps a 1 cm step calm can still
        # limit-cycle after a 2 cm one: the loop is nonlinear)
        kp = paper_gain(ku)
        st = None
        while kp is not None:
            st = step_settling(emus[col], scs, res.rate, "p", None, {"kP": kp})
            if math.isfinite(st):
                break
            lower = [g for g in TUNE_GAINS if g < kp]
            kp = max(lower) if lower else None
        out["paper_kP"][col] = kp
        out["paper_settling"][col] = st if kp is not None else None
    emu = emus["rig"]
    table = res.identification.table_model()
    for ctrl in ("p", "proposed"):
        vals = []
        for seed in seeds:
            e = RigEmulator(emu.rig, res.effects, Sensors.for_rig(emu.rig), seed=seed)
            vals.append(step_settling(e, scs, res.rate, *(("p",) if ctrl == "p" else
                                                         ("nonlinear", "table", table))))
        # the catalogue's own run (seed given to run_paper, noise drawn after earlier runs) too
        vals.insert(0, settling(res, "rig", ctrl))
        out["seeds"][ctrl] = vals
    # the same realisations with a stiffer outer loop: a smaller stuck error |delta|/kp
    w = 2 * math.pi * STIFF_OUTER_HZ
    stiff = dict(table, kp=emu.rig["mass"] * w * w, kv=2 * emu.rig["mass"] * w)
    vals = [step_settling(RigEmulator(emu.rig, res.effects, Sensors.for_rig(emu.rig), seed=seed),
                          scs, res.rate, "nonlinear", "table", stiff) for seed in seeds]
    out["stiff"] = {"hz": STIFF_OUTER_HZ, "kp": stiff["kp"], "kv": stiff["kv"], "seeds": vals}
    return out


def attribution(rig, effects, scs, settings, quick, seed) -> dict:
    """Each effect alone (with the sensors) on a few runs: {run key: {effect: metric}}.

    force_30hz: rms force error, N; sine_11.5hz_table: amplitude ratio;
    path_proposed: peak position error, m.  The controller's model is the
    rig column's (identified).

    Parameters
    ----------
    rig : Rig
        The rig.
    effects : dict
        The rig column's effects.
    scs : dict
        The scenarios by name.
    settings : dict
        The rig column's controller settings by friction estimate.
    quick : bool
        Reduced durations.
    seed : int
        Sensor-noise seed.
    """
    out = {"force_30hz": {}, "sine_11.5hz_table": {}, "path_proposed": {}}
    items = {it.key: it for it in catalogue()}
    for name in effects:
        emu = RigEmulator(rig, {name: effects[name]}, Sensors.for_rig(rig), seed=seed)
        for key, metric in (("force_30hz", "rms_error"), ("sine_11.5hz_table", "amplitude_ratio"),
                            ("path_proposed", "peak_error")):
            it = items[key]
            sc = scs[it.scenario]
            dur = quick_durations(sc) if quick else None
            rec, _ = run_item(emu, it, sc, settings.get(it.friction, {}), dur)
            if dur is not None:
                sc = replace(sc, duration=dur)
            out[key][name] = run_metrics(rec, sc, rig["rate"])[metric]
    return out
