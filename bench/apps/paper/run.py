"""The paper's experiments reproduced: ``python -m bench paper`` (issue 4).

Runs the experiment catalogue of Sohl & Bobrow (1999) in two columns and
writes ``index.html`` with figures in the manner of the paper's Figs. 3-26,
a table of the paper's headline claims beside the two measured columns, the
parameter identification and, sentence by sentence from the measured
numbers, where the reproduction differs from the paper.

Columns
-------
``nominal``  the paper's simulation (section IV): the nominal rig, ideal
             sensors, the controller with perfect knowledge (its model copy
             is the rig; the "piecewise" table is the rig's own Coulomb curve).
``rig``      the paper's experiments (sections VII-VIII) on the rig emulator
             with the effects of a real rig on (:data:`RIG_EFFECTS`: the
             asymmetric Stribeck friction of Fig. 6, spool dynamics, line
             waves near 195 Hz) and the default sensors (noise, 16-bit
             quantisation).  The controller does not know the truth: beta and
             c1..c4 are identified (eqs. 19-21) on an emulated open-loop sweep
             of that rig, the Coulomb levels and the piecewise table (Fig. 6)
             on emulated constant-command runs, all through
             :mod:`bench.identification`.
``sim``      Figs. 3-4 only: the nominal rig given the Fig. 6 friction
             (``stiction`` effect), ideal sensors, the controller with
             g_hat = 0 versus a table at 75 % of the actual friction.

Every run is the in-process closed loop (:mod:`hydroservo.closed_loop`, the
kernels the FMUs run).  The FMU agreement check runs one scenario of the
nominal column through the FMUs as well (``fmu_check``: by default only when
the FMUs are built and up to date, so the main job never waits for a build).
Gains are the bench's defaults (``hydroservo.controller.DEFAULTS``: kF 150
1/s, outer loop 8 Hz with zeta 1; P kP = 25 1/m, PD kV = 0.6 s/m from
``bench.experiment.scenarios.LINEAR_DEFAULTS``).

Beside the catalogue the report measures: each effect alone on three runs
(attribution), the paper's P tuning (raise kP until a small step
oscillates, at three positions along the stroke), the P settling at the
Ziegler-Nichols gain, and the settling times over further sensor-noise
realisations, also with a 10 Hz outer loop.

Metrics written here, not in :mod:`bench.metrics`: :func:`vector_error`
(|Y/R - 1| of the fundamentals), :func:`pressure_spectrum` /
:func:`spectrum_peak` / :func:`band_rms` (the line-wave peak: Welch spectra
with the drive's harmonics and their aliases masked, prominence against the
median within +-30 Hz), :func:`oscillates` (the tuning scan's criterion)
and the share of saturated valve commands.

The friction runs of the identification
---------------------------------------
The controller's observer predicts with the model acceleration
a = (F - g_hat(v_hat))/m, so across its zero crossing a friction table acts
in the observer like a damper of slope S = dg_hat/dv.  Its discrete-time
prediction is well damped only while Ts*S/m stays below about 1 (it
oscillates above 1 and is unstable above 2).  Identified with constant
commands down to |u| = 0.0025 (the identification benchmark's levels), the
table's inner breakpoints are at +-0.9 mm/s where the stiction peak is
+871/-597 N: Ts*S/m = 3.6, the observer rings and the force loop chases it
(force spikes of +-3.5 kN at every reversal; the 2 Hz peak error was
0.46 mm with that table against 0.26 mm with Coulomb only).  The paper run
therefore starts its constant-command runs at |u| = 0.013
(:data:`FRICTION_LEVELS`; the slowest run near 4 mm/s), which gives
Ts*S/m = 0.6.  The report prints Ts*S/m of the table used.

Reduced catalogue (``quick``, for the tests): the sine runs above 2 Hz
last 1.5 s and the force runs 0.5 s; the 2 Hz sines, the steps, the path
and the identification stay in full (a shorter sweep biases beta by ~10 %,
and the 2 Hz errors need several periods: stick-slip differs from period
to period).
"""
import html
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hydroservo import parameters as prm
from hydroservo.friction import slip_force
from hydroservo.rig import nominal_rig

from bench import identification as ident
from bench import metrics
from bench.emulator import EFFECTS, RigEmulator, Sensors
from bench.metrics import COL
from bench.experiment.scenarios import load_scenarios

#: Default output directory.
DEFAULT_OUT = Path("out") / "paper"
#: The effects of a real rig switched on in the ``rig`` column (default sizes).
RIG_EFFECTS = ("stiction", "valve_dynamics", "line_dynamics")
#: Constant valve commands of the friction identification (each with both signs).
FRICTION_LEVELS = (0.013, 0.02, 0.04, 0.08, 0.15, 0.3, 0.5)
#: Observer-stability limit on a friction table's slope, Ts*S/m (module docstring).
TABLE_SLOPE_LIMIT = 1.0
POSITION_FREQS = (2.0, 4.0, 6.0, 8.5, 11.5)
FORCE_FREQS = (2.0, 6.0, 20.0, 30.0)
#: Settling band (fraction of the step) and sine-fit settle time.
SETTLE_BAND = 0.02
SINE_SETTLE = 0.5
FORCE_SETTLE = 0.1
#: Breakpoints of the 75 % table of Figs. 3-4 and of the nominal Coulomb table.
SIM_TABLE_V = (-0.10, -0.038, -0.012, -0.004, 0.004, 0.012, 0.038, 0.10)
#: The FMUs the agreement check runs.
FMU_CHECK_NAMES = ("Trajectory", "HydraulicPlant", "NonlinearController")
#: Search band of the line-wave peak in the pressure spectrum, Hz.
WAVE_BAND = (100.0, 249.0)
#: Prominence (peak over the median within +-30 Hz) of the combined (averaged,
#: normalised) pressure spectrum for a peak to count as found; the oscillation
#: must also reach one step of the 16-bit pressure converter (rms in the chambers).
WAVE_DETECT = 4.0

#: The paper's statements, as numbers where it gives numbers.
PAPER = {
    "settling_p": 0.4, "settling_proposed": 0.14, "path_ratio": 0.10, "wave_hz": 195.0,
    "degrade_above_hz": 8.0,
}

COLUMN_TITLES = {"nominal": "nominal model (simulation, sec. IV)",
                 "rig": "emulated rig (experiments, sec. VII-VIII)"}


def _fmt_freq(f):
    return f"{f:g}hz"


# --------------------------------------------------------------------------
# the catalogue
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Item:
    """One experiment of the catalogue: a scenario with a controller choice."""

    key: str
    scenario: str
    controller: str   # nonlinear, force, p, pd
    friction: str     # none, coulomb, table, table75 (Figs. 3-4 only)
    figures: str      # the paper's figures it stands for


def catalogue():
    """The experiments run in both columns (the ``sim`` column runs :func:`sim_catalogue`)."""
    items = []
    for f in FORCE_FREQS:
        # the force law needs a friction estimate only for its observer's stick detection
        items.append(Item(f"force_{_fmt_freq(f)}", f"force_sine_{_fmt_freq(f)}", "force", "coulomb",
                          {2.0: "Fig. 7", 6.0: "Fig. 8", 20.0: "Fig. 9", 30.0: "Fig. 10"}[f]))
    for fr, fig in (("none", "Fig. 11"), ("coulomb", "Fig. 12")):
        items.append(Item(f"sine_2hz_{fr}", "position_sine_2hz", "nonlinear", fr, fig))
    for f, fig in zip(POSITION_FREQS, ("Fig. 13", "Fig. 16", "Fig. 17", "Fig. 18", "Fig. 19")):
        items.append(Item(f"sine_{_fmt_freq(f)}_table", f"position_sine_{_fmt_freq(f)}",
                          "nonlinear", "table", fig))
    items.append(Item("sine_2hz_p", "position_sine_2hz", "p", "none", "Fig. 14"))
    items.append(Item("sine_2hz_pd", "position_sine_2hz", "pd", "none", "Fig. 15"))
    for rise, (fp, fn) in (("0.15s", ("Fig. 20", "Fig. 22")), ("0.11s", ("Fig. 21", "Fig. 23"))):
        items.append(Item(f"step_{rise}_p", f"step_rise_{rise}", "p", "none", fp))
        items.append(Item(f"step_{rise}_proposed", f"step_rise_{rise}", "nonlinear", "table", fn))
    items.append(Item("path_p", "path", "p", "none", "Figs. 24-25"))
    items.append(Item("path_proposed", "path", "nonlinear", "table", "Figs. 24, 26"))
    return items


def sim_catalogue():
    return [Item("sim_2hz_none", "position_sine_2hz", "nonlinear", "none", "Fig. 3"),
            Item("sim_2hz_table75", "position_sine_2hz", "nonlinear", "table75", "Fig. 4")]


def quick_durations(scenario):
    """Shortened duration for a reduced catalogue (tests): enough for the metrics.

    The 2 Hz sines keep their length: their errors come from stick-slip at
    the reversals, which differs from period to period, so a peak error
    needs several periods."""
    if scenario.trajectory == "sine":
        if scenario.spec["freq"] <= 2.0:
            return scenario.duration
        return min(scenario.duration, 1.5)
    if scenario.trajectory == "force_sine":
        return min(scenario.duration, 0.5)
    return scenario.duration  # steps and the path need every move


# --------------------------------------------------------------------------
# the rigs and the controller's knowledge
# --------------------------------------------------------------------------
def rig_effects(names=RIG_EFFECTS, overrides=None):
    """{effect: parameters} at the default sizes, with optional overrides."""
    eff = {n: EFFECTS[n].defaults() for n in names}
    for n, params in (overrides or {}).items():
        eff[n] = dict(params)
    return eff


def table_slope_number(tv, tg, mass, Ts):
    """Ts*S/m of the steepest segment of a table (observer-stability number)."""
    tv, tg = np.asarray(tv, float), np.asarray(tg, float)
    S = np.max(np.abs(np.diff(tg) / np.diff(tv)))
    return float(Ts * S / mass)


def curve_table(P, tv, scale=1.0):
    """A controller table sampling the plant's slip friction at breakpoints tv."""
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

    def model(self):
        """Controller model overrides (identified), without the table."""
        return dict(self.identified)

    def table_model(self):
        return dict(self.identified, **self.table.controller_settings())


def identify_rig(emu, levels=FRICTION_LEVELS, sweep_duration=None, t_max=6.0):
    """Run the paper's identification on emulated open-loop data of ``emu``."""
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


# --------------------------------------------------------------------------
# metrics not in bench.metrics
# --------------------------------------------------------------------------
def vector_error(t, y, y_ref, freq, settle=0.0):
    """|Y/R - 1| of the fundamentals at ``freq``: amplitude and phase error in one number."""
    _, ay, py = metrics.fit_fundamental(t, y, freq, settle)
    _, ar, pr = metrics.fit_fundamental(t, y_ref, freq, settle)
    if not ar > 0:
        return math.nan
    return float(abs((ay / ar) * np.exp(1j * (py - pr)) - 1.0))


def pressure_spectrum(signals, rate, nper=256, band=WAVE_BAND):
    """Combined spectrum of several pressure signals, for the line-wave peak.

    ``signals``: [(array, drive frequency Hz)].  Each gets a Welch PSD (Hann,
    ``nper`` samples, linear detrend) normalised by its median inside
    ``band``; the bins near the harmonics of its drive frequency, and near
    their aliases folded about the Nyquist frequency, are masked (when the
    harmonics are resolved), then the normalised spectra are averaged.
    Returns (f, S) over ``band`` (NaN where every spectrum was masked).
    """
    from scipy.signal import welch
    acc, cnt, f_band = None, None, None
    for x, fd in signals:
        x = np.asarray(x, float)
        f, S = welch(x, fs=rate, nperseg=int(min(nper, len(x))), detrend="linear")
        m = (f >= band[0]) & (f <= band[1])
        f, S = f[m], S[m]
        keep = np.ones(f.shape, bool)
        df = f[1] - f[0] if len(f) > 1 else 1.0
        if fd and fd > 4 * df:
            for k in range(1, int(4 * rate / fd) + 1):
                fk = (k * fd) % rate
                fk = rate - fk if fk > rate / 2 else fk
                keep &= np.abs(f - fk) > 2.01 * df
        Sn = np.where(keep, S / max(np.median(S[keep]), 1e-300), 0.0)
        if acc is None:
            acc, cnt, f_band = Sn, keep.astype(float), f
        elif len(f) == len(f_band):
            acc, cnt = acc + Sn, cnt + keep
    with np.errstate(invalid="ignore", divide="ignore"):
        return f_band, np.where(cnt > 0, acc / cnt, np.nan)


def spectrum_peak(f, S, window=30.0):
    """(frequency Hz, prominence) of the most prominent local maximum of a combined
    spectrum: its value over the median within +-``window`` Hz (parabolic
    interpolation of the peak bin in log power).  A monotonic fall-off has no
    prominent interior maximum."""
    best_i, best_r = -1, 0.0
    for i in range(len(S)):
        if not (np.isfinite(S[i]) and S[i] > 0):
            continue
        nb = [S[j] for j in (i - 1, i + 1) if 0 <= j < len(S) and np.isfinite(S[j])]
        if not nb or any(S[i] < v for v in nb) or i in (0, len(S) - 1):
            continue  # a local maximum inside the band (masked neighbours allowed)
        m = np.abs(f - f[i]) <= window
        r = float(S[i] / np.nanmedian(S[m]))
        if r > best_r:
            best_i, best_r = i, r
    if best_i < 0:
        return math.nan, 0.0
    i = best_i
    fpk = float(f[i])
    if np.isfinite(S[i - 1]) and np.isfinite(S[i + 1]) and S[i - 1] > 0 and S[i + 1] > 0:
        a, b, c = np.log(S[i - 1]), np.log(S[i]), np.log(S[i + 1])
        den = a - 2 * b + c
        if den < 0:
            fpk += 0.5 * (a - c) / den * (f[1] - f[0])
    return fpk, best_r


def band_rms(x, rate, f0, half_width=15.0):
    """rms of x band-passed to f0 +- half_width (4th-order Butterworth, zero phase)."""
    from scipy.signal import butter, sosfiltfilt
    lo, hi = f0 - half_width, min(f0 + half_width, 0.49 * rate)
    if not (0 < lo < hi) or len(x) < 30:
        return math.nan
    sos = butter(4, [lo, hi], btype="band", fs=rate, output="sos")
    return float(np.std(sosfiltfilt(sos, np.asarray(x, float))[10:-10]))


def run_metrics(rec, scenario, rate):
    """Everything the report needs of one record: {name: value}."""
    t = rec[:, COL["time"]]
    out = {}
    if scenario.trajectory == "force_sine":
        f = scenario.spec["ffreq"]
        e = rec[:, COL["F"]] - rec[:, COL["F_ref"]]
        out["rms_error"] = metrics.rms_error(e, t, FORCE_SETTLE)
        out["peak_error"] = metrics.peak_error(e, t, FORCE_SETTLE)
        out["rel_rms_error"] = out["rms_error"] / (scenario.spec["famp"] / math.sqrt(2.0))
        out["amplitude_ratio"], out["phase_lag"] = metrics.amplitude_phase(
            t, rec[:, COL["F"]], rec[:, COL["F_ref"]], f, FORCE_SETTLE)
        out["x_travel"] = float(np.ptp(rec[:, COL["x_true"]]))
    elif scenario.trajectory == "sine":
        f = scenario.spec["freq"]
        names = ["peak_error", "rms_error", "amplitude_ratio", "phase_lag"]
        out.update(metrics.evaluate(rec, scenario, names, settle=SINE_SETTLE))
        out["vector_error"] = vector_error(t, rec[:, COL["x_true"]], rec[:, COL["x_ref"]], f,
                                           SINE_SETTLE)
        u = np.abs(rec[t >= SINE_SETTLE - 1e-9, COL["u"]])
        out["u_saturated"] = float(np.mean(u >= 0.999 * np.max(u))) if np.max(u) >= 0.99 else 0.0
    else:
        out.update(metrics.evaluate(rec, scenario, ["peak_error", "rms_error", "settling_time"],
                                    band_frac=SETTLE_BAND))
        u = np.abs(rec[:, COL["u"]])
        out["u_saturated"] = float(np.mean(u >= 0.999 * np.max(u))) if np.max(u) >= 0.99 else 0.0
    return {k: (float(v) if v is not None else None) for k, v in out.items()}


# --------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------
@dataclass
class Run:
    item: Item
    column: str
    record: np.ndarray
    metrics: dict
    seconds: float


@dataclass
class PaperResult:
    runs: dict                     # {column: {key: Run}}
    identification: Identification
    effects: dict
    claims: list = field(default_factory=list)
    differences: list = field(default_factory=list)
    fmu_check: dict = None
    seconds: float = 0.0
    index: Path = None
    figures: list = field(default_factory=list)
    quick: bool = False
    rate: float = 500.0
    waves: dict = None
    attribution: dict = None
    p_context: dict = None
    linear_gains: dict = field(default_factory=dict)

    def m(self, column, key, name):
        return self.runs[column][key].metrics.get(name)


def _run_item(emu, item, scenario, settings, duration):
    model = dict(settings)
    fr = item.friction
    if fr == "table75":
        fr = "table"
    if item.controller in ("p", "pd"):
        fr = None
        model = {}
    t0 = time.perf_counter()
    rec = emu.run(scenario, item.controller, fr, model, duration=duration)
    return rec, time.perf_counter() - t0


def run_paper(out=DEFAULT_OUT, quick=False, seed=1, effects=None, figures=True,
              fmu_check="auto", progress=print, rig=None):
    """Run the catalogue in both columns (and Figs. 3-4), measure, write the report.

    ``quick``: shortened sine runs (tests); ``effects``: the rig column's
    effects (default :func:`rig_effects`); ``figures``: write index.html
    and the PNGs into ``out``; ``progress``: a print-like function or None;
    ``fmu_check``: True (build the FMUs if needed), False, or "auto" (only when
    the FMUs are built and up to date: the main job never waits for a build).
    """
    say = progress or (lambda *a, **k: None)
    t_start = time.perf_counter()
    rig = rig or nominal_rig()
    scs = load_scenarios()
    effects = rig_effects() if effects is None else effects
    emus = {
        "nominal": RigEmulator(rig, {}, Sensors.ideal(), seed=seed),
        "rig": RigEmulator(rig, effects, Sensors.for_rig(rig), seed=seed),
        "sim": RigEmulator(rig, {"stiction": EFFECTS["stiction"].defaults()}, Sensors.ideal(),
                           seed=seed),
    }
    say(f"paper: identification on the emulated rig ({', '.join(effects) or 'no effects'}; "
        f"sensors: noise, {int(rig['adc_bits'])}-bit; a first run also compiles the kernels) ...",
        flush=True)
    idn = identify_rig(emus["rig"])  # in full also when quick: a shorter sweep biases beta
    say(f"paper: identification done: {idn.runs} open-loop runs in {idn.seconds:.1f} s; "
        + ", ".join(f"{k} {100 * (idn.identified[k] / idn.true[k] - 1):+.2f}%"
                    for k in ("beta", "c1", "c2", "c3", "c4")), flush=True)
    nominal_table = curve_table(emus["nominal"].P, SIM_TABLE_V)
    settings = {
        "nominal": {"none": {}, "coulomb": {}, "table": nominal_table},
        "rig": {"none": idn.model(), "coulomb": idn.model(), "table": idn.table_model()},
        "sim": {"none": {}, "table75": curve_table(emus["sim"].P, SIM_TABLE_V, 0.75)},
    }
    plan = [(c, it) for c in ("nominal", "rig") for it in catalogue()]
    plan += [("sim", it) for it in sim_catalogue()]
    runs = {"nominal": {}, "rig": {}, "sim": {}}
    n = len(plan)
    for i, (col, it) in enumerate(plan, 1):
        sc = scs[it.scenario]
        dur = quick_durations(sc) if quick else None
        fr_settings = settings[col].get(it.friction, {})
        rec, dt = _run_item(emus[col], it, sc, fr_settings, dur)
        if dur is not None:
            sc = replace(sc, duration=dur)
        m = run_metrics(rec, sc, rig["rate"])
        runs[col][it.key] = Run(it, col, rec, m, dt)
        say(f"[{i:2d}/{n}] {col:<7} {it.key:<22} {it.figures:<12} {_summary(m)}  ({dt:.2f} s)",
            flush=True)
    res = PaperResult(runs, idn, effects, quick=quick, rate=float(rig["rate"]))
    from bench.experiment.scenarios import LINEAR_DEFAULTS
    res.linear_gains = {"p": LINEAR_DEFAULTS["p"]["kP"], "pd": LINEAR_DEFAULTS["pd"]["kV"]}
    if effects:
        say("paper: each effect alone on force_30hz, sine_11.5hz, path (attribution) ...", flush=True)
        res.attribution = attribution(rig, effects, scs, settings["rig"], quick, seed)
    say("paper: P tuning scan and settling over sensor seeds on the emulated rig ...", flush=True)
    res.p_context = p_context(res, emus["rig"], scs)
    res.p_context["ku_nominal"] = tune_p(emus["nominal"])
    if fmu_check == "auto":
        from bench.fmi import master
        fmu_check = not master.stale_fmus(names=FMU_CHECK_NAMES)
        if not fmu_check:
            say("paper: FMU check skipped (FMUs not built or out of date; --fmu-check builds them)")
    if fmu_check:
        res.fmu_check = check_fmus(rig, scs["position_sine_2hz"], say)
    res.waves = {c: waves(res, c) for c in ("nominal", "rig")}
    res.claims = claims(res)
    res.differences = differences(res)
    if figures:
        out = Path(out)
        res.figures = write_figures(res, out, say)
        res.seconds = time.perf_counter() - t_start
        res.index = write_index(res, out)
    res.seconds = time.perf_counter() - t_start
    return res


def _summary(m):
    parts = []
    for k, fmt, scale, unit in (("settling_time", "{:.3f}", 1, " s"), ("amplitude_ratio", "{:.3f}", 1, ""),
                                ("peak_error", "{:.3g}", 1, "")):
        v = m.get(k)
        if v is not None and not (isinstance(v, float) and math.isnan(v)):
            parts.append(f"{k} {fmt.format(v * scale)}{unit}")
    return ", ".join(parts)


def check_fmus(rig, scenario, say):
    """One nominal scenario through the FMUs and in process: the largest difference."""
    from bench.fmi import master
    try:
        fmu_dir = master.ensure_fmus(None, names=FMU_CHECK_NAMES,
                                     log=lambda *a: say("  " + " ".join(map(str, a))))
        exp = master.experiment(scenario, rig, "nonlinear", "coulomb")
        t0 = time.perf_counter()
        a = master.run_fmus(exp, fmu_dir=fmu_dir)
        t_fmu = time.perf_counter() - t0
        b = master.run_in_process(exp)
        diff = master.compare(a, b, ["x", "p1", "p2", "u"])
        say(f"paper: FMU check {scenario.name}: max relative difference "
            f"{max(diff.values()):.2e} ({t_fmu:.1f} s through the FMUs)")
        return {"scenario": scenario.name, "diff": diff, "seconds": t_fmu}
    except Exception as exc:  # the FMU check is optional: report, do not fail the run
        say(f"paper: FMU check skipped: {exc}")
        return {"scenario": scenario.name, "error": str(exc)}


# --------------------------------------------------------------------------
# claims and differences
# --------------------------------------------------------------------------
def _f(v, fmt="{:.3g}", unit=""):
    if v is None:
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "never (within the run)"
    if isinstance(v, float) and math.isnan(v):
        return "n/a"
    return fmt.format(v) + unit


def settling(res, col, ctrl):
    """Worst settling time of the two smooth-step scenarios."""
    return max(res.m(col, f"step_{r}_{ctrl}", "settling_time") for r in ("0.15s", "0.11s"))


def path_ratio(res, col):
    return res.m(col, "path_proposed", "peak_error") / res.m(col, "path_p", "peak_error")


def waves(res, col):
    """Line-wave peak of the force tests of a column, in the measured pressures
    (what the transducers give, with noise and quantisation) and in the true
    chamber pressures: {"measured"|"true": {"hz", "ratio", "found"}, "rms_true": Pa}."""
    out = {}
    runs = [res.runs[col][f"force_{_fmt_freq(f)}"] for f in FORCE_FREQS]
    lsb = nominal_rig()["pressure_range"] / 2 ** int(nominal_rig()["adc_bits"])
    for kind, cols in (("measured", ("p1", "p2")), ("true", ("p1_true", "p2_true"))):
        sig = [(r.record[:, COL[c]], res_scenario_freq(r)) for r in runs for c in cols]
        f, S = pressure_spectrum(sig, res.rate)
        hz, ratio = spectrum_peak(f, S)
        # the oscillation's size in the chambers: band-passed around the peak
        rms = (float(np.median([band_rms(r.record[:, COL[c]], res.rate, hz)
                                for r in runs for c in ("p1_true", "p2_true")]))
               if math.isfinite(hz) else math.nan)
        out[kind] = {"hz": hz, "ratio": ratio, "rms": rms, "f": f, "S": S,
                     "found": bool(ratio >= WAVE_DETECT and rms >= lsb)}
    out["rms_true"] = out["true"]["rms"]
    out["lsb"] = lsb
    return out


def res_scenario_freq(run):
    """Drive frequency of a force run (from its key)."""
    return float(run.item.key.split("_")[1][:-2])


def wave(res, col):
    """(peak frequency Hz or NaN, where: 'measured', 'true' or '') of a column."""
    w = res.waves[col]
    for kind in ("measured", "true"):
        if w[kind]["found"]:
            return w[kind]["hz"], kind
    return math.nan, ""


def claims(res):
    """Rows {claim, paper, nominal, rig} of the headline claims (strings) + raw numbers."""
    rows = []

    def row(claim, paper, fmt, get, unit="", raw=None):
        vals = {c: get(c) for c in ("nominal", "rig")}
        rows.append({"claim": claim, "paper": paper,
                     "nominal": _f(vals["nominal"], fmt, unit), "rig": _f(vals["rig"], fmt, unit),
                     "values": vals})

    row("settling time, P controller (worst of the 0.15 s and 0.11 s smooth steps, 2 % band)",
        "about 0.4 s", "{:.3f}", lambda c: settling(res, c, "p"), " s")
    row("settling time, proposed controller (same steps and band)", "about 0.14 s", "{:.3f}",
        lambda c: settling(res, c, "proposed"), " s")
    pc = res.p_context or {}
    if "ku" in pc:
        def kutxt(ku):
            return ", ".join(f"{_f(ku[x], '{:g}')} at {x:g} m" for x in sorted(ku))
        rows.append({"claim": "P tuning: smallest kP (1/m) at which a 1 cm step oscillates, along the stroke",
                     "paper": "oscillates first near the cylinder ends",
                     "nominal": kutxt(pc["ku_nominal"]), "rig": kutxt(pc["ku"]),
                     "values": {"nominal": pc["ku_nominal"], "rig": pc["ku"]}})
        rows.append({"claim": "settling time, P at the Ziegler-Nichols gain 0.5*Ku (rig's Ku)",
                     "paper": "-", "nominal": "-",
                     "rig": f"{_f(pc['zn_settling'], '{:.3f}', ' s')} (kP = {_f(pc['zn_kP'], '{:g}')})",
                     "values": {"rig": pc["zn_settling"]}})
        rows.append({"claim": f"settling time over {len(pc['seeds']['p'])} sensor-noise realisations "
                              "(P / proposed)", "paper": "-",
                     "nominal": "-",
                     "rig": " / ".join(f"median {np.median(pc['seeds'][c]):.3f} s, max "
                                       f"{max(pc['seeds'][c]):.3f} s" for c in ("p", "proposed")),
                     "values": {"rig": pc["seeds"]}})
    row("peak path error, proposed / P", "10 %", "{:.1%}", lambda c: path_ratio(res, c))
    row("peak path error P / proposed", "-", "{:.3g} mm / {:.3g} mm".format,
        lambda c: None, "")
    rows[-1]["nominal"] = (f"{1e3 * res.m('nominal', 'path_p', 'peak_error'):.3g} mm / "
                           f"{1e3 * res.m('nominal', 'path_proposed', 'peak_error'):.3g} mm")
    rows[-1]["rig"] = (f"{1e3 * res.m('rig', 'path_p', 'peak_error'):.3g} mm / "
                       f"{1e3 * res.m('rig', 'path_proposed', 'peak_error'):.3g} mm")
    for f in POSITION_FREQS:
        k = f"sine_{_fmt_freq(f)}_table"
        paper = ("small phase shift; fails to reach the peak amplitude above 8 Hz" if f > 8
                 else "tracks with a small phase shift")
        rows.append({"claim": f"0.51 cm sine at {f:g} Hz: amplitude ratio / phase lag / |Y/R - 1|",
                     "paper": paper,
                     **{c: (f"{res.m(c, k, 'amplitude_ratio'):.3f} / {res.m(c, k, 'phase_lag'):.1f} deg"
                            f" / {res.m(c, k, 'vector_error'):.1%}") for c in ("nominal", "rig")},
                     "values": {c: (res.m(c, k, "amplitude_ratio"), res.m(c, k, "phase_lag"),
                                    res.m(c, k, "vector_error")) for c in ("nominal", "rig")}})
    for fr, paper in (("none", "poor (Fig. 11)"), ("coulomb", "greatly improved (Fig. 12)"),
                      ("table", "improved at low speed (Fig. 13)")):
        k = f"sine_2hz_{fr}"
        rows.append({"claim": f"2 Hz sine, friction estimate {fr}: peak / rms position error",
                     "paper": paper,
                     **{c: f"{1e3 * res.m(c, k, 'peak_error'):.3f} mm / {1e3 * res.m(c, k, 'rms_error'):.3f} mm"
                        for c in ("nominal", "rig")},
                     "values": {c: (res.m(c, k, "peak_error"), res.m(c, k, "rms_error"))
                                for c in ("nominal", "rig")}})
    for ctrl, paper in (("p", "large lag (Fig. 14)"), ("pd", "little better than P (Fig. 15)")):
        k = f"sine_2hz_{ctrl}"
        rows.append({"claim": f"2 Hz sine, {ctrl.upper()} controller: amplitude ratio / phase lag",
                     "paper": paper,
                     **{c: f"{res.m(c, k, 'amplitude_ratio'):.3f} / {res.m(c, k, 'phase_lag'):.1f} deg"
                        for c in ("nominal", "rig")},
                     "values": {c: (res.m(c, k, "amplitude_ratio"), res.m(c, k, "phase_lag"))
                                for c in ("nominal", "rig")}})
    for f in FORCE_FREQS:
        k = f"force_{_fmt_freq(f)}"
        paper = "error grows with frequency (valve dynamics)" if f > 6 else "tracks"
        rows.append({"claim": f"force sine at {f:g} Hz: rms error (of the amplitude's rms) / amplitude ratio",
                     "paper": paper,
                     **{c: (f"{res.m(c, k, 'rms_error'):.3g} N ({res.m(c, k, 'rel_rms_error'):.1%})"
                            f" / {res.m(c, k, 'amplitude_ratio'):.3f}") for c in ("nominal", "rig")},
                     "values": {c: (res.m(c, k, "rms_error"), res.m(c, k, "amplitude_ratio"))
                                for c in ("nominal", "rig")}})
    def wtxt(col):
        w = res.waves[col]
        parts = []
        for kind, lab in (("measured", "measured"), ("true", "true chambers")):
            k = w[kind]
            if k["found"]:
                parts.append(f"{lab}: {k['hz']:.0f} Hz (prominence {k['ratio']:.1f})")
            else:
                parts.append(f"{lab}: no peak (largest {k['hz']:.0f} Hz, prominence {k['ratio']:.1f})"
                             if math.isfinite(k["hz"]) else f"{lab}: no peak")
        return "; ".join(parts)
    rows.append({"claim": "pressure oscillation in force tracking (peak of the pressure spectra, "
                          f"{WAVE_BAND[0]:g}-{WAVE_BAND[1]:g} Hz, drive harmonics masked; found if "
                          f"prominence >= {WAVE_DETECT:g} and >= 1 converter step rms)",
                 "paper": "about 195 Hz", "nominal": wtxt("nominal"), "rig": wtxt("rig"),
                 "values": {c: wave(res, c) for c in ("nominal", "rig")}})
    return rows


def _where(col):
    return "on the nominal model" if col == "nominal" else "on the emulated rig"


def differences(res):
    """Sentences, from the measured numbers, on where the reproduction differs and why."""
    out = []
    P = PAPER
    att = res.attribution or {}
    for col in ("nominal", "rig"):
        where = _where(col)
        sp, sn = settling(res, col, "p"), settling(res, col, "proposed")
        if abs(sp - P["settling_p"]) <= 0.2 * P["settling_p"]:
            out.append(f"P settling {where} is {_f(sp, '{:.2f}', ' s')}, matching the paper's about 0.4 s "
                       f"(kP = {res.linear_gains['p']:g} 1/m).")
        else:
            out.append(f"P settling {where} is {_f(sp, '{:.2f}', ' s')} against the paper's about "
                       f"0.4 s: the P gain is the bench's default kP = "
                       f"{res.linear_gains['p']:g} 1/m, not the paper's (unprinted) gain found by "
                       f"raising kP until the rig oscillated.")
        rest = max(abs(_rest_error(res, col, r)) for r in ("0.15s", "0.11s"))
        band = SETTLE_BAND * min(_step_size(res, r) for r in ("0.15s", "0.11s"))
        if sn == 0.0:
            out.append(f"The proposed controller {where} is inside the 2 % band already when the "
                       f"move ends (settling 0 s; the paper: about 0.14 s). The bench counts from "
                       f"the end of the move on a 2 % band; the paper states neither. Its error "
                       f"at rest is {1e3 * rest:.3f} mm against a band of {1e3 * band:.2f} mm.")
        elif sn < P["settling_proposed"] * 0.5:
            out.append(f"The proposed controller settles {where} {_f(sn, '{:.3f}', ' s')} after the "
                       f"end of the move (2 % band), faster than the paper's about 0.14 s; the paper "
                       f"states neither its band nor where it starts counting. Its error at rest is "
                       f"{1e3 * rest:.3f} mm against a band of {1e3 * band:.2f} mm.")
        elif sn > P["settling_proposed"] * 1.5:
            out.append(f"The proposed controller settles {where} in {_f(sn, '{:.3f}', ' s')}, slower "
                       f"than the paper's about 0.14 s: its error at rest is {1e3 * rest:.3f} mm "
                       f"against a band of {1e3 * band:.2f} mm; a stuck piston keeps an error up to "
                       f"|delta|/kp (eq. 18).")
        r = path_ratio(res, col)
        if abs(r - P["path_ratio"]) > 0.5 * P["path_ratio"]:
            ep = res.m(col, "path_p", "peak_error")
            en = res.m(col, "path_proposed", "peak_error")
            if col == "nominal":
                why = ("the nominal model has none of a real rig's effects, so what is left of the "
                       "proposed controller's error is sampling and observer lag")
            else:
                e0 = res.m("nominal", "path_proposed", "peak_error")
                sat = res.m(col, "path_proposed", "u_saturated")
                if r < P["path_ratio"]:
                    why = (f"the emulated rig's effects add only {1e3 * (en - e0):.2f} mm to the "
                           f"proposed controller's {1e3 * e0:.2f} mm on the nominal model, while the "
                           f"P controller's error ({1e3 * ep:.1f} mm) is set by its gain; a paper-like "
                           f"10 % would need about {1e3 * 0.1 * ep:.1f} mm, i.e. effects the emulator "
                           f"does not have or has smaller (friction varying along the stroke, supply "
                           f"droop, valve overlap; the default run leaves those off)")
                else:
                    why = (f"the emulated rig's effects add {1e3 * (en - e0):.2f} mm to the proposed "
                           f"controller's {1e3 * e0:.2f} mm on the nominal model")
                if sat > 0.01:
                    why += (f"; the valve command is saturated in {sat:.0%} of the path: the rig's "
                            f"valve cannot give the path's speed")
                if "path_proposed" in att:
                    worst = max(att["path_proposed"].items(), key=lambda kv: kv[1])
                    why += (f"; of the effects on, {worst[0]} alone gives the largest peak error "
                            f"({1e3 * worst[1]:.2f} mm)")
            out.append(f"Peak path error of the proposed controller {where} is {r:.1%} of the P "
                       f"controller's ({1e3 * en:.2f} mm against {1e3 * ep:.1f} mm), against the "
                       f"paper's 10 %: {why}.")
    pc = res.p_context
    if pc:
        ku = pc["ku"]
        pos = sorted(ku)
        where_first = min(pos, key=lambda x: ku[x])
        mid = pos[len(pos) // 2]
        txt = ("The paper's P tuning (raise kP until the response oscillates) on the emulated rig: "
               "a 1 cm smooth step oscillates from kP = "
               + ", ".join(f"{_f(ku[x], '{:g}')} 1/m at x = {x:g} m" for x in pos))
        if ku[where_first] < min(ku[x] for x in pos if x != where_first):
            txt += (f"; the loop goes unstable first {'at mid-stroke' if where_first == mid else 'near an end'}"
                    + (", unlike the paper, which saw it first near the ends (where z of eq. 7 is "
                       "largest): here the hydraulic mode is lowest and least damped at mid-stroke"
                       if where_first == mid else ", as in the paper"))
        if pc["zn_kP"]:
            txt += (f". The bench's P uses kP = {res.linear_gains['p']:g} 1/m; at the "
                    f"Ziegler-Nichols gain 0.5*Ku = {pc['zn_kP']:g} 1/m it settles in "
                    f"{_f(pc['zn_settling'], '{:.3f}', ' s')}")
        out.append(txt + ".")
        sp_, sn_ = pc["seeds"]["p"], pc["seeds"]["proposed"]
        frac = float(np.mean(np.asarray(sn_) >= 0.5 * np.median(sp_)))
        out.append(f"Over {len(sp_)} sensor-noise realisations on the emulated rig the settling time is "
                   f"{min(sp_):.3f}-{max(sp_):.3f} s for P and {min(sn_):.3f}-{max(sn_):.3f} s "
                   f"(median {np.median(sn_):.3f} s) for the proposed controller; {frac:.0%} of the "
                   f"proposed runs take half the P time or more. The proposed controller sticks at "
                   f"rest with an error of up to (breakaway - g_hat(0))/kp (eq. 18), here several "
                   f"tenths of a millimetre against the 0.30 mm band of the 1.5 cm step, so its "
                   f"settling time depends on where it sticks.")
        st = pc.get("stiff")
        if st:
            k0 = ctl_defaults()
            out.append(f"With the outer loop at {st['hz']:g} Hz instead of the default "
                       f"{math.sqrt(k0['kp'] / nominal_rig()['mass']) / (2 * math.pi):.0f} Hz (kp = "
                       f"{st['kp']:.3g} N/m, kv = {st['kv']:.3g} N s/m) the same "
                       f"{len(st['seeds'])} realisations settle in {min(st['seeds']):.3f}-"
                       f"{max(st['seeds']):.3f} s (median {np.median(st['seeds']):.3f} s); the "
                       f"catalogue keeps the bench's default gains.")
    # bandwidth
    for col in ("nominal", "rig"):
        where = _where(col)
        ar = {f: res.m(col, f"sine_{_fmt_freq(f)}_table", "amplitude_ratio") for f in POSITION_FREQS}
        lag = {f: res.m(col, f"sine_{_fmt_freq(f)}_table", "phase_lag") for f in POSITION_FREQS}
        sat = {f: res.m(col, f"sine_{_fmt_freq(f)}_table", "u_saturated") for f in POSITION_FREQS}
        if ar[11.5] < 0.95 and ar[4.0] >= 0.97:
            out.append(f"As in the paper, the amplitude falls short above 8 Hz {where}: ratio "
                       f"{ar[8.5]:.3f} at 8.5 Hz and {ar[11.5]:.3f} at 11.5 Hz against {ar[4.0]:.3f} "
                       f"at 4 Hz; the valve command is saturated in {sat[11.5]:.0%} of the samples "
                       f"at 11.5 Hz ({sat[8.5]:.0%} at 8.5 Hz, {sat[4.0]:.0%} at 4 Hz).")
        elif ar[11.5] >= 0.95:
            out.append(f"Unlike the paper, the amplitude {where} holds up at 11.5 Hz "
                       f"(ratio {ar[11.5]:.3f}).")
        else:
            out.append(f"Unlike the paper, the amplitude {where} is already short at 4 Hz "
                       f"(ratio {ar[4.0]:.3f}; {ar[11.5]:.3f} at 11.5 Hz).")
        txt = (f"Phase lag {where} stays between {min(lag.values()):.1f} and "
               f"{max(lag.values()):.1f} deg from 2 to 11.5 Hz (the paper: only a small phase shift)")
        if col == "rig":
            lag0 = {f: res.m("nominal", f"sine_{_fmt_freq(f)}_table", "phase_lag") for f in POSITION_FREQS}
            txt += (f"; {max(lag[f] - lag0[f] for f in POSITION_FREQS):.1f} deg more than the nominal "
                    f"model at most")
            if "sine_11.5hz_table" in att:
                a = att["sine_11.5hz_table"]
                txt += ("; at 11.5 Hz each effect alone gives amplitude ratios "
                        + ", ".join(f"{k} {v:.3f}" for k, v in a.items()))
        out.append(txt + ".")
    # friction estimates
    for col in ("rig",):
        pk = {fr: res.m(col, f"sine_2hz_{fr}", "peak_error") for fr in ("none", "coulomb", "table")}
        order = pk["table"] < pk["coulomb"] < pk["none"]
        out.append(f"On the emulated rig the 2 Hz peak error is {1e3 * pk['none']:.2f} mm without a "
                   f"friction estimate, {1e3 * pk['coulomb']:.2f} mm with Coulomb only and "
                   f"{1e3 * pk['table']:.2f} mm with the identified table "
                   f"({'the order of the paper' if order else 'not the order of the paper'}'s Figs. "
                   f"11-13). The table was identified from constant-command runs down to |u| = "
                   f"{min(FRICTION_LEVELS):g} (slowest run "
                   f"{min(abs(p.v) for p in res.identification.table.points) * 1e3:.1f} mm/s); its "
                   f"observer number Ts*S/m is {res.identification.slope_number:.2f} (limit "
                   f"{TABLE_SLOPE_LIMIT:g}, see bench/apps/paper/run.py): slower runs resolve more of the "
                   f"stiction peak but make the controller's observer ring.")
    # P and PD
    for col in ("rig",):
        a_p, a_pd = res.m(col, "sine_2hz_p", "amplitude_ratio"), res.m(col, "sine_2hz_pd", "amplitude_ratio")
        l_p, l_pd = res.m(col, "sine_2hz_p", "phase_lag"), res.m(col, "sine_2hz_pd", "phase_lag")
        out.append(f"P and PD at 2 Hz {_where(col)}: amplitude ratio {a_p:.3f} / {a_pd:.3f}, phase lag "
                   f"{l_p:.0f} / {l_pd:.0f} deg: "
                   + ("the derivative term cuts the lag but not the amplitude loss, in line with the "
                      "paper's 'does little to increase the performance'." if a_pd <= a_p + 0.05 else
                      "the derivative term helps more than in the paper.")
                   + f" (kP = {res.linear_gains['p']:g} 1/m, kV = {res.linear_gains['pd']:g} s/m.)")
    # force tracking
    rel = {f: res.m("rig", f"force_{_fmt_freq(f)}", "rel_rms_error") for f in FORCE_FREQS}
    reln = {f: res.m("nominal", f"force_{_fmt_freq(f)}", "rel_rms_error") for f in FORCE_FREQS}
    arf = {f: res.m("rig", f"force_{_fmt_freq(f)}", "amplitude_ratio") for f in FORCE_FREQS}
    txt = (f"Force tracking error on the emulated rig grows from {rel[2.0]:.1%} at 2 Hz to "
           f"{rel[30.0]:.1%} at 30 Hz (rms error over the reference's rms), against {reln[2.0]:.1%} "
           f"to {reln[30.0]:.1%} on the nominal model; on the rig the force overshoots (amplitude "
           f"ratio {arf[20.0]:.2f} at 20 Hz, {arf[30.0]:.2f} at 30 Hz)")
    if "force_30hz" in att:
        a = dict(att["force_30hz"])
        worst = max(a.items(), key=lambda kv: kv[1])
        txt += ("; at 30 Hz each effect alone gives rms errors "
                + ", ".join(f"{k} {v:.0f} N" for k, v in a.items())
                + f", so {worst[0]} is the main cause"
                + (" - the paper's own explanation (valve dynamics)." if worst[0] == "valve_dynamics"
                   else " (the paper blames the valve dynamics)."))
    out.append(txt if txt.endswith(".") else txt + ".")
    # waves
    wv = res.waves["rig"]
    line_f = res.effects.get("line_dynamics", {}).get("f", math.nan)
    noise_p = Sensors.for_rig(nominal_rig()).noise_p
    if wv["measured"]["found"]:
        w = wv["measured"]["hz"]
        out.append(f"The pressure oscillation in force tracking on the emulated rig peaks at "
                   f"{w:.0f} Hz in the measured pressures ({w - P['wave_hz']:+.0f} Hz from the "
                   f"paper's 195 Hz; the emulator's line mode is set to {line_f:g} Hz at "
                   f"mid-stroke, where the force tests hold the piston).")
    elif wv["true"]["found"]:
        w = wv["true"]["hz"]
        out.append(f"Unlike the paper, the line waves do not stand out in the measured pressures of "
                   f"the force tests (prominence {wv['measured']['ratio']:.1f}, threshold "
                   f"{WAVE_DETECT:g}): in the chambers they oscillate at {w:.0f} Hz "
                   f"({w - P['wave_hz']:+.0f} Hz from the paper's 195 Hz; the emulator's line mode "
                   f"is {line_f:g} Hz) with only {wv['rms_true'] / 1e3:.2f} kPa rms, below the "
                   f"{noise_p / 1e3:g} kPa sensor noise: the emulated lines are excited much less "
                   f"than the paper's were.")
    else:
        out.append(f"No pressure oscillation between 100 and 250 Hz stands out in the force tests on "
                   f"the emulated rig, neither in the measured nor in the true chamber pressures "
                   f"(largest chamber peak {wv['true']['hz']:.0f} Hz, prominence "
                   f"{wv['true']['ratio']:.1f}, {wv['true']['rms'] / 1e3:.2f} kPa rms), unlike the "
                   f"paper's 195 Hz standing waves"
                   + (" (the line_dynamics effect is off)." if "line_dynamics" not in res.effects
                      else f"; the emulated line mode ({line_f:g} Hz) is excited far below the "
                           f"{noise_p / 1e3:g} kPa sensor noise."))
    travel = max(res.m("rig", f"force_{_fmt_freq(f)}", "x_travel") for f in FORCE_FREQS)
    out.append(f"In the force tests the piston moves at most {1e6 * travel:.1f} um on the emulated "
               f"rig: 350 N is below the breakaway force, as in the paper.")
    # identification
    idn = res.identification
    worst = max(abs(idn.identified[k] / idn.true[k] - 1) for k in ("beta", "c1", "c2", "c3", "c4"))
    kw = max(("beta", "c1", "c2", "c3", "c4"), key=lambda k: abs(idn.identified[k] / idn.true[k] - 1))
    out.append(f"The identified beta and c1..c4 are within {worst:.1%} of the emulator's true "
               f"values (largest: {kw}); eqs. (19)-(21) assume an ideal valve and no lines, and the "
               f"identification benchmark finds < 0.05 % with noise alone, so this bias comes "
               f"from the spool and line dynamics. The controller uses these identified values.")
    # Figs 3-4
    s0 = res.m("sim", "sim_2hz_none", "peak_error")
    s75 = res.m("sim", "sim_2hz_table75", "peak_error")
    out.append(f"Figs. 3-4 (simulation with the Fig. 6 friction): peak error {1e3 * s0:.2f} mm with "
               f"g_hat = 0 and {1e3 * s75:.2f} mm with 75 % of the actual friction "
               f"({'lower, as in the paper' if s75 < s0 else 'not lower, unlike the paper'}).")
    return out


def ctl_defaults():
    from hydroservo.controller import DEFAULTS
    return DEFAULTS


def _step_size(res, rise):
    sc = load_scenarios()[f"step_rise_{rise}"]
    return min(abs(m[1]) for m in sc.spec["moves"])


def _rest_error(res, col, rise):
    """Position error at the end of the hold after the first move of a step run (proposed)."""
    sc = load_scenarios()[f"step_rise_{rise}"]
    rec = res.runs[col][f"step_{rise}_proposed"].record
    t = rec[:, COL["time"]]
    t_hold = sc.spec["moves"][1][0] if len(sc.spec["moves"]) > 1 else t[-1]
    i = int(np.searchsorted(t, t_hold - 0.01))
    return float(rec[i, COL["x_true"]] - rec[i, COL["x_ref"]])


#: P gains of the tuning scan (1/m) and where along the stroke it steps (m).
TUNE_GAINS = (20.0, 25.0, 32.0, 40.0, 50.0, 63.0, 80.0, 100.0, 126.0, 160.0, 200.0, 252.0, 320.0)
TUNE_POSITIONS = (0.05, 0.61, 1.17)


def oscillates(rec, t_from, pp_min=2e-4, crossings=6):
    """Sustained oscillation of the position error after t_from: peak-to-peak
    above ``pp_min`` and at least ``crossings`` zero crossings about its mean."""
    t = rec[:, COL["time"]]
    e = rec[:, COL["x_true"]] - rec[:, COL["x_ref"]]
    w = e[t >= t_from]
    if w.size < 10:
        return False
    d = w - w.mean()
    return bool(np.ptp(w) > pp_min and np.sum(np.diff(np.sign(d)) != 0) >= crossings)


def tune_p(emu, gains=TUNE_GAINS, positions=TUNE_POSITIONS, step=0.01):
    """The paper's tuning of the P gain (section VIII.B): raise kP until the
    response to a small smooth step oscillates; per position along the stroke
    the smallest oscillating gain (inf if none of ``gains`` does)."""
    from bench.experiment.scenarios import Scenario
    s = emu.rig["stroke"]
    out = {}
    for x0 in positions:
        d = step if x0 < 0.5 * s else -step
        ku = math.inf
        for kP in gains:
            sc = Scenario("tune_p", "P tuning step", "moves", "p", 1.5, float(x0),
                          {"moves": [[0.1, d, 0.15]], "gains": {"kP": float(kP)}})
            if oscillates(emu.run(sc), 0.9):
                ku = kP
                break
        out[float(x0)] = ku
    return out


#: Outer-loop natural frequency (zeta 1) of the comparison with a stiffer loop, Hz.
STIFF_OUTER_HZ = 10.0


def p_context(res, emu, scs, seeds=tuple(range(11, 21))):
    """Context of the settling claim on the rig: the P tuning scan, the P
    settling at the Ziegler-Nichols gain 0.5*Ku, and the settling times over
    sensor-noise seeds (same identified controller)."""
    ku = tune_p(emu)
    ku_min = min(ku.values())
    out = {"ku": ku, "ku_min": ku_min, "zn_kP": None, "zn_settling": None, "seeds": {}}
    if math.isfinite(ku_min):
        kzn = 0.5 * ku_min
        out["zn_kP"] = kzn
        worst = 0.0
        for rise in ("0.15s", "0.11s"):
            sc = scs[f"step_rise_{rise}"]
            rec = emu.run(sc, "p", None, {"kP": kzn})
            worst = max(worst, run_metrics(rec, sc, res.rate)["settling_time"])
        out["zn_settling"] = worst
    table = res.identification.table_model()
    for ctrl in ("p", "proposed"):
        vals = []
        for seed in seeds:
            e = RigEmulator(emu.rig, res.effects, Sensors.for_rig(emu.rig), seed=seed)
            worst = 0.0
            for rise in ("0.15s", "0.11s"):
                sc = scs[f"step_rise_{rise}"]
                rec = (e.run(sc, "p") if ctrl == "p" else e.run(sc, "nonlinear", "table", table))
                worst = max(worst, run_metrics(rec, sc, res.rate)["settling_time"])
            vals.append(worst)
        # the catalogue's own run (seed given to run_paper, noise drawn after earlier runs) too
        vals.insert(0, settling(res, "rig", ctrl))
        out["seeds"][ctrl] = vals
    # the same realisations with a stiffer outer loop: a smaller stuck error |delta|/kp
    w = 2 * math.pi * STIFF_OUTER_HZ
    stiff = dict(table, kp=emu.rig["mass"] * w * w, kv=2 * emu.rig["mass"] * w)
    vals = []
    for seed in seeds:
        e = RigEmulator(emu.rig, res.effects, Sensors.for_rig(emu.rig), seed=seed)
        vals.append(max(run_metrics(e.run(scs[f"step_rise_{r}"], "nonlinear", "table", stiff),
                                    scs[f"step_rise_{r}"], res.rate)["settling_time"]
                        for r in ("0.15s", "0.11s")))
    out["stiff"] = {"hz": STIFF_OUTER_HZ, "kp": stiff["kp"], "kv": stiff["kv"], "seeds": vals}
    return out


def attribution(rig, effects, scs, settings, quick, seed):
    """Each effect alone (with the sensors) on a few runs: {run key: {effect: metric}}.

    force_30hz: rms force error, N; sine_11.5hz_table: amplitude ratio;
    path_proposed: peak position error, m.  The controller's model is the
    rig column's (identified).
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
            rec, _ = _run_item(emu, it, sc, settings.get(it.friction, {}), dur)
            if dur is not None:
                sc = replace(sc, duration=dur)
            out[key][name] = run_metrics(rec, sc, rig["rate"])[metric]
    return out


# --------------------------------------------------------------------------
# figures and the page
# --------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    plt = _plt()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _col(rec, name):
    return rec[:, COL[name]]


def _pos_panel(ax, run, ref=True, nominal=None, title=None):
    r = run.record
    t = _col(r, "time")
    if ref:
        ax.plot(t, 1e2 * _col(r, "x_ref"), "k--", lw=0.9, label="x_d")
    if nominal is not None:
        ax.plot(_col(nominal.record, "time"), 1e2 * _col(nominal.record, "x_true"), color="0.6",
                lw=0.8, label="x (nominal model)")
    ax.plot(t, 1e2 * _col(r, "x_true"), lw=1.0, color="C0", label="x")
    ax.set_ylabel("position, cm")
    ax.set_title(title or "", fontsize=9)
    ax.grid(True, lw=0.3)


def write_figures(res, out, say=None):
    """The PNGs of the report; returns [(file name, caption)]."""
    plt = _plt()
    figs = []
    R, N, S = res.runs["rig"], res.runs["nominal"], res.runs["sim"]

    def add(name, fig, caption):
        _save(fig, out / name)
        figs.append((name, caption))
        if say:
            say(f"paper: figure {out / name}", flush=True)

    # Figs. 3-4
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True, constrained_layout=True)
    for j, (key, lab) in enumerate((("sim_2hz_none", "g_hat = 0 (Fig. 3)"),
                                    ("sim_2hz_table75", "g_hat = 75 % of actual friction (Fig. 4)"))):
        run = S[key]
        _pos_panel(axes[0, j], run, title=f"simulation with the Fig. 6 friction: {lab}")
        r = run.record
        axes[1, j].plot(_col(r, "time"), 1e3 * (_col(r, "x_true") - _col(r, "x_ref")), color="C3", lw=1)
        axes[1, j].set_ylabel("error, mm")
        axes[1, j].set_xlabel("time, s")
        axes[1, j].grid(True, lw=0.3)
    axes[0, 0].legend(fontsize=7)
    add("fig03_04_simulated_friction.png", fig,
        "Figs. 3-4: simulated 2 Hz position tracking on a plant with the Fig. 6 friction, "
        "friction estimate g_hat = 0 versus 75 % of the actual friction.")

    # Figs. 7-10
    fig, axes = plt.subplots(len(FORCE_FREQS), 2, figsize=(12, 10), constrained_layout=True)
    for i, f in enumerate(FORCE_FREQS):
        k = f"force_{_fmt_freq(f)}"
        r, rn = R[k].record, N[k].record
        t = _col(r, "time")
        ax = axes[i, 0]
        ax.plot(t, _col(r, "F_ref"), "k--", lw=0.9, label="F_d")
        ax.plot(_col(rn, "time"), _col(rn, "F"), color="0.6", lw=0.8, label="F (nominal model)")
        ax.plot(t, _col(r, "F"), lw=0.9, color="C0", label="F (emulated rig)")
        ax.set_ylabel("force, N")
        ax.set_title(f"{R[k].item.figures}: force tracking {f:g} Hz", fontsize=9)
        ax.grid(True, lw=0.3)
        ax = axes[i, 1]
        p1 = _col(r, "p1")
        ax.plot(t, (p1 - np.mean(p1)) / 1e3, lw=0.7, color="C1", label="p1 - mean (emulated, measured)")
        p1n = _col(rn, "p1")
        ax.plot(_col(rn, "time"), (p1n - np.mean(p1n)) / 1e3, lw=0.7, color="0.5", label="nominal")
        ax.set_ylabel("kPa")
        ax.set_title("cap-end pressure (mean removed)", fontsize=9)
        ax.grid(True, lw=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[0, 1].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time, s")
    add("fig07_10_force_tracking.png", fig,
        "Figs. 7-10: force tracking at 2, 6, 20 and 30 Hz (left) and the cap-end pressure "
        "with the line waves of the emulated rig (right).")

    # pressure spectrum
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    for col, kind, style in (("rig", "measured", "C0-"), ("rig", "true", "C3-"),
                             ("nominal", "true", "0.5")):
        w = res.waves[col][kind]
        hz = f"peak {w['hz']:.0f} Hz, x{w['ratio']:.1f}"
        if style.startswith("C"):
            ax.semilogy(w["f"], w["S"], style, lw=1, label=f"{col}, {kind} pressures ({hz})")
        else:
            ax.semilogy(w["f"], w["S"], color=style, lw=1, label=f"{col}, {kind} pressures ({hz})")
    ax.axvline(PAPER["wave_hz"], color="k", ls=":", lw=0.8, label="paper: 195 Hz")
    ax.axhline(WAVE_DETECT, color="k", ls="--", lw=0.6, label="detection threshold")
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel("PSD / median (averaged)")
    ax.set_title("pressure spectra of the four force tests (p1 and p2, drive harmonics masked)",
                 fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(True, lw=0.3)
    add("pressure_spectrum.png", fig, "Combined spectra of the chamber pressures in the force "
        "tests: measured (noise, 16 bits) and true on the emulated rig, and the nominal model; "
        "the line mode of the emulated rig is the peak near 195 Hz.")

    # Figs. 11-13
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True, constrained_layout=True)
    for j, (key, lab) in enumerate((("sine_2hz_none", "Fig. 11: no friction estimate"),
                                    ("sine_2hz_coulomb", "Fig. 12: Coulomb only"),
                                    ("sine_2hz_table", "Fig. 13: piecewise table (identified)"))):
        _pos_panel(axes[0, j], R[key], title=lab)
        for col, c, lw in (("nominal", "0.6", 0.8), ("rig", "C3", 1.0)):
            r = res.runs[col][key].record
            axes[1, j].plot(_col(r, "time"), 1e3 * (_col(r, "x_true") - _col(r, "x_ref")), color=c, lw=lw,
                            label=COLUMN_TITLES[col].split(" (")[0])
        axes[1, j].set_ylabel("error, mm")
        axes[1, j].set_xlabel("time, s")
        axes[1, j].grid(True, lw=0.3)
    axes[1, 0].legend(fontsize=7)
    add("fig11_13_friction_estimates.png", fig,
        "Figs. 11-13: proposed controller at 2 Hz on the emulated rig with no friction estimate, "
        "Coulomb only and the identified piecewise table; errors on both columns.")

    # Figs. 14-15
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5), constrained_layout=True)
    for j, key in enumerate(("sine_2hz_p", "sine_2hz_pd")):
        _pos_panel(axes[j], R[key], nominal=N[key],
                   title=f"{R[key].item.figures}: {key.split('_')[-1].upper()} controller, 2 Hz")
        axes[j].set_xlabel("time, s")
    axes[0].legend(fontsize=7)
    add("fig14_15_p_pd.png", fig, "Figs. 14-15: P and PD controllers tracking the 0.51 cm sine at 2 Hz.")

    # Figs. 13, 16-19 and a frequency response
    fig, axes = plt.subplots(3, 2, figsize=(12, 9), constrained_layout=True)
    for i, f in enumerate(POSITION_FREQS):
        ax = axes.flat[i]
        k = f"sine_{_fmt_freq(f)}_table"
        _pos_panel(ax, R[k], nominal=N[k], title=f"{R[k].item.figures}: proposed controller {f:g} Hz")
        t = _col(R[k].record, "time")
        ax.set_xlim(max(t[-1] - 3.0 / f, 0.0), t[-1])
    axes.flat[0].legend(fontsize=7)
    ax = axes.flat[5]
    for col, mk in (("nominal", "o--"), ("rig", "s-")):
        ar = [res.m(col, f"sine_{_fmt_freq(f)}_table", "amplitude_ratio") for f in POSITION_FREQS]
        ax.plot(POSITION_FREQS, ar, mk, label=f"amplitude ratio, {col}")
    ax2 = ax.twinx()
    for col, mk in (("nominal", "o:"), ("rig", "s:")):
        lag = [res.m(col, f"sine_{_fmt_freq(f)}_table", "phase_lag") for f in POSITION_FREQS]
        ax2.plot(POSITION_FREQS, lag, mk, color="C3", alpha=0.7, label=f"phase lag, {col}")
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel("amplitude ratio")
    ax2.set_ylabel("phase lag, deg", color="C3")
    ax.axvline(PAPER["degrade_above_hz"], color="k", ls=":", lw=0.8)
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(True, lw=0.3)
    ax.set_title("amplitude ratio and phase lag (fundamental)", fontsize=9)
    add("fig13_16_19_bandwidth.png", fig,
        "Figs. 13, 16-19: proposed controller at 2, 4, 6, 8.5 and 11.5 Hz (last periods), and "
        "the amplitude ratio and phase lag per frequency in both columns.")

    # Figs. 20-23
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), constrained_layout=True)
    for i, rise in enumerate(("0.15s", "0.11s")):
        for j, ctrl in enumerate(("p", "proposed")):
            k = f"step_{rise}_{ctrl}"
            ax = axes[i, j]
            _pos_panel(ax, R[k], nominal=N[k],
                       title=f"{R[k].item.figures}: {'P' if ctrl == 'p' else 'proposed'} controller, "
                             f"smooth step, rise {rise[:-1]} s; settling "
                             f"{_f(R[k].metrics['settling_time'], '{:.3f}', ' s')} (rig)")
            ax.set_xlim(0.0, 1.2)
            ax.set_xlabel("time, s")
    axes[0, 0].legend(fontsize=7)
    add("fig20_23_steps.png", fig, "Figs. 20-23: smooth steps (7th-order polynomial) with rise "
        "times 0.15 s and 0.11 s, P controller versus proposed controller (first move shown).")

    # Figs. 24-26
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True, constrained_layout=True)
    r = R["path_p"].record
    axes[0].plot(_col(r, "time"), _col(r, "x_ref"), "k", lw=1)
    axes[0].set_ylabel("x_d, m")
    axes[0].set_title("Fig. 24: desired path", fontsize=9)
    for ax, key, lab in ((axes[1], "path_p", "Fig. 25: P controller"),
                         (axes[2], "path_proposed", "Fig. 26: proposed controller")):
        for col, c, lw in (("nominal", "0.6", 0.8), ("rig", "C3", 1.0)):
            rr = res.runs[col][key].record
            ax.plot(_col(rr, "time"), 1e3 * (_col(rr, "x_true") - _col(rr, "x_ref")), color=c, lw=lw,
                    label=f"{col}: peak {1e3 * res.m(col, key, 'peak_error'):.2f} mm")
        ax.set_ylabel("position error, mm")
        ax.set_title(lab, fontsize=9)
        ax.legend(fontsize=7)
    for ax in axes:
        ax.grid(True, lw=0.3)
    axes[-1].set_xlabel("time, s")
    add("fig24_26_path.png", fig, "Figs. 24-26: the path and the position error of the P and "
        "the proposed controller.")

    # identification: friction curve
    idn = res.identification
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    Ptrue = _true_plant(res)
    vv = np.concatenate([-np.geomspace(0.2, 1e-4, 200), np.geomspace(1e-4, 0.2, 200)])
    ax.plot(vv, [slip_force(float(v), 1 if v > 0 else -1, Ptrue) for v in vv], color="0.5",
            lw=1, label="true slip friction (emulator)")
    pts = idn.table.points
    ax.plot([p.v for p in pts if p.used], [p.g for p in pts if p.used], "o", color="C0",
            label="constant-command runs (used)")
    ax.plot([p.v for p in pts if not p.used], [p.g for p in pts if not p.used], "x", color="C0",
            label="stick-slip runs (time averages, not used)")
    ax.plot(idn.table.v, idn.table.g, "-", color="C3", lw=1.2, label="identified table g_hat")
    ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlabel("piston velocity, m/s")
    ax.set_ylabel("friction force, N")
    ax.set_title("Fig. 6 on the emulated rig: friction versus velocity", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(True, lw=0.3)
    add("fig06_friction_identified.png", fig, "Fig. 6: friction force versus piston velocity on "
        "the emulated rig: constant-command runs, the identified table and the true curve.")
    return figs


def _true_plant(res):
    """The rig column's plant vector (for the true friction curve)."""
    from bench.emulator import apply_effects
    P, _ = apply_effects(nominal_rig().plant_vector(), res.effects)
    return P


def _table(headers, rows):
    h = "".join(f"<th>{html.escape(x)}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def write_index(res, out):
    """DIR/index.html: claims, differences, identification, figures."""
    out = Path(out)
    idn = res.identification
    eff = "; ".join(f"{n} ({', '.join(f'{k}={v:g}' for k, v in p.items())})"
                    for n, p in res.effects.items()) or "none"
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        "<title>Sohl &amp; Bobrow (1999) reproduced</title>",
        "<style>body{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 6px;"
        "font-size:90%;vertical-align:top}th{background:#eee}img{max-width:100%}"
        "figure{margin:1.5em 0}</style></head><body>",
        "<h1>Experiments and Simulations on the Nonlinear Control of a Hydraulic Servosystem "
        "(Sohl &amp; Bobrow, IEEE TCST 1999): reproduced on the bench</h1>",
        f"<p>Generated by <code>python -m bench paper</code> in {res.seconds:.0f} s"
        f"{' (reduced catalogue)' if res.quick else ''}. Every run is the in-process closed loop "
        f"(the kernels the FMUs run), sampled at 500 Hz.</p>",
        "<ul><li><b>nominal model</b> (the paper's simulation, section IV): nominal rig, ideal "
        "sensors, controller with perfect knowledge.</li>"
        f"<li><b>emulated rig</b> (the paper's experiments, sections VII-VIII): effects {html.escape(eff)}; "
        "sensors with noise and 16-bit quantisation; the controller uses the identified beta, "
        "c1..c4, Coulomb levels and (piecewise runs) the identified friction table.</li>"
        "<li>Figs. 3-4: nominal rig with the Fig. 6 friction (stiction effect), ideal sensors.</li></ul>",
        "<h2>Headline claims</h2>",
        _table(["claim", "paper", COLUMN_TITLES["nominal"], COLUMN_TITLES["rig"]],
               [(r["claim"], r["paper"], r["nominal"], r["rig"]) for r in res.claims]),
        "<h2>Where the reproduction differs from the paper, and why</h2><ul>",
        "".join(f"<li>{html.escape(s)}</li>" for s in res.differences),
        "</ul>",
        "<h2>Parameter identification (sections V.A and VI) on the emulated rig</h2>",
        f"<p>{idn.runs} emulated open-loop runs: the <code>open_loop_sweep</code> scenario (chirp on "
        f"the valve command) for beta and c1..c4 by the least squares of eqs. (19)-(21), and "
        f"constant-command runs at |u| = {', '.join(f'{u:g}' for u in FRICTION_LEVELS)} for the "
        f"friction curve (bench/identification.py). Table observer number Ts*S/m = "
        f"{idn.slope_number:.2f}.</p>",
        _table(["parameter", "true (emulator)", "identified", "error"],
               [(k, f"{idn.true[k]:.5g}", f"{idn.identified[k]:.5g}",
                 f"{100 * (idn.identified[k] / idn.true[k] - 1):+.2f} %") for k in idn.identified]),
        _table(["table breakpoint v, m/s", "identified g_hat, N", "true slip friction, N"],
               [(f"{v:+.4f}", f"{g:+.1f}",
                 f"{slip_force(float(v), 1 if v > 0 else -1, _true_plant(res)):+.1f}")
                for v, g in zip(idn.table.v, idn.table.g)]),
    ]
    if res.fmu_check:
        fc = res.fmu_check
        if "error" in fc:
            parts.append(f"<p>FMU check ({html.escape(fc['scenario'])}): skipped: "
                         f"{html.escape(fc['error'])}</p>")
        else:
            parts.append(f"<p>FMU check: {html.escape(fc['scenario'])} on the nominal model through the "
                         f"FMUs and in process, largest relative difference "
                         + ", ".join(f"{k} {v:.1e}" for k, v in fc["diff"].items()) + "</p>")
    parts.append("<h2>Figures</h2>")
    for name, cap in res.figures:
        parts.append(f"<figure><img src='{html.escape(name)}' alt='{html.escape(cap)}'>"
                     f"<figcaption>{html.escape(cap)}</figcaption></figure>")
    parts.append("<h2>All runs</h2>")
    rows = []
    for col in ("nominal", "rig", "sim"):
        for key, run in res.runs[col].items():
            rows.append((col, key, run.item.scenario, run.item.controller, run.item.friction,
                         run.item.figures, _summary_all(run.metrics)))
    parts.append(_table(["column", "run", "scenario", "controller", "friction", "paper", "metrics"], rows))
    parts.append("</body></html>")
    path = out / "index.html"
    out.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(".index.html.tmp")
    tmp.write_text("\n".join(parts), encoding="utf-8")
    tmp.replace(path)
    return path


def _summary_all(m):
    return ", ".join(f"{k} {_f(v, '{:.4g}')}" for k, v in m.items())
