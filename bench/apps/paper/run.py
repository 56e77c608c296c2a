"""The paper's experiments reproduced: ``python -m bench paper``.

Runs the experiment catalogue of Sohl & Bobrow (1999) in two columns (the
nominal model and the emulated rig, :mod:`.catalogue`), measures each run
(:mod:`.measures`), the paper's P tuning, settling over sensor-noise seeds
and each effect alone (:mod:`.studies`), fills the headline table and the
sentences from the numbers (:mod:`.claims`, data with templates), and
writes DIR/index.html (:mod:`.page`) with the figures (:mod:`.figures`),
DIR/results.json and DIR/metrics.csv (:mod:`.results`).

Every run is the in-process closed loop (:mod:`hydroservo.closed_loop`, the
kernels the FMUs run).  The FMU agreement check runs one scenario of the
nominal column through the FMUs as well (``fmu_check``: by default only when
the FMUs are built and up to date, so the main job never waits for a build).
Gains are the core's defaults (:data:`hydroservo.controller.CONTROLLER_SETTINGS`:
kF 150 1/s, outer loop 8 Hz with zeta 1; P kP = 25 1/m, matched to the
paper's 0.4 s settling; PD kV = 0.6 s/m); the gain the paper's own tuning
procedure keeps is measured and reported beside it.

The P tuning along the stroke (:mod:`.tuning`, :mod:`.tuning_report`): the
paper's procedure at 15 positions on the nominal model, with the step's
size and direction, the Coulomb level, the sensors and each effect alone,
and the plant linearized at rest (:mod:`bench.linearization`); every claim
gets a verdict with its tolerance (:mod:`.verdicts`).

Reduced catalogue (``quick``, for the tests and a first look): the sine
runs above 2 Hz last 1.5 s and the force runs 0.5 s (1.1 s at 2 Hz: two
periods for the fit), the settling spread uses 3 sensor-noise seeds instead
of 10, the P-tuning variations run at the ends and mid-stroke only and the
effects alone not at all, the figures are written at 1x resolution; the 2 Hz
sines, the steps, the path, the identification and the P-tuning baseline
along the stroke stay in full (a shorter sweep biases beta by ~10 %, and the
2 Hz errors need several periods).  ``full`` adds each effect alone at every
position of the P tuning (the default: at the ends and mid-stroke).
"""
import contextlib
import math
import os
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from hydroservo.rig import nominal_rig

from bench.emulator import EFFECTS, RigEmulator, Sensors
from bench.experiment.scenarios import LINEAR_DEFAULTS, load_scenarios
from bench.progress import note

from . import claims as _claims
from .catalogue import (
    COLUMN_TITLES,
    FORCE_FREQS,
    FRICTION_LEVELS,
    POSITION_FREQS,
    RIG_EFFECTS,
    SIM_TABLE_V,
    TABLE_SLOPE_LIMIT,
    Identification,
    Item,
    PaperResult,
    Run,
    catalogue,
    curve_table,
    fmt_freq,
    identify_rig,
    quick_durations,
    rig_effects,
    sim_catalogue,
    table_slope_number,
)
from .claims import PAPER
from .measures import (
    FORCE_SETTLE,
    SETTLE_BAND,
    SINE_SETTLE,
    WAVE_BAND,
    WAVE_DETECT,
    band_rms,
    oscillates,
    path_ratio,
    pressure_spectrum,
    run_metrics,
    settling,
    spectrum_peak,
    vector_error,
    wave,
    waves,
)
from .studies import FMU_CHECK_NAMES, TUNE_GAINS, TUNE_POSITIONS, attribution, check_fmus, p_context, paper_gain, tune_p
from .tuning import STROKE_POSITIONS, p_tuning

__all__ = ["DEFAULT_OUT", "run_paper", "progress_note", "summary_lines",
           # re-exported from the package's modules (the names of the former single module)
           "COLUMN_TITLES", "FORCE_FREQS", "FRICTION_LEVELS", "POSITION_FREQS", "RIG_EFFECTS",
           "SIM_TABLE_V", "TABLE_SLOPE_LIMIT", "Identification", "Item", "PaperResult", "Run",
           "catalogue", "curve_table", "identify_rig", "quick_durations", "rig_effects",
           "sim_catalogue", "table_slope_number", "PAPER", "FORCE_SETTLE", "SETTLE_BAND",
           "SINE_SETTLE", "WAVE_BAND", "WAVE_DETECT", "band_rms", "oscillates", "path_ratio",
           "pressure_spectrum", "run_metrics", "settling", "spectrum_peak", "vector_error",
           "wave", "waves", "FMU_CHECK_NAMES", "TUNE_GAINS", "TUNE_POSITIONS", "attribution",
           "check_fmus", "p_context", "paper_gain", "tune_p", "fmt_freq"]

#: Default output directory.
DEFAULT_OUT = Path("out") / "paper"

_fmt_freq = fmt_freq  # the former module's name


def progress_note(*args, **_) -> None:
    """The default progress of :func:`run_paper`: a line on stderr (none with ``-q``),
    :func:`bench.progress.note`.

    Parameters
    ----------
    *args
        The line's parts, as for print.
    **_
        print's keywords (ignored).
    """
    note(" ".join(map(str, args)))


def run_paper(out=DEFAULT_OUT, quick=False, seed=1, effects=None, figures=True,
              fmu_check="auto", progress=progress_note, rig=None, full=False) -> PaperResult:
    """Run the catalogue in both columns (and Figs. 3-4), measure, write the report.

    Parameters
    ----------
    out : path
        Output directory (index.html, the PNGs, results.json, metrics.csv).
    quick : bool
        Reduced catalogue (shorter sine and force runs, 3 noise seeds).
    seed : int
        Sensor-noise seed of the emulated rig.
    effects : dict or None
        The rig column's effects (default :func:`rig_effects`).
    figures : bool
        Write the page, the figures and the machine-readable outputs.
    fmu_check : True, False or "auto"
        Run one scenario through the FMUs too ("auto": only when they are
        built and up to date).
    progress : callable or None
        A print-like function for progress lines (default: on stderr).
    rig : hydroservo.rig.Rig or None
        The rig (default: the nominal rig).
    full : bool
        The P-tuning study in full: each effect alone at every position along
        the stroke (default: at the ends and mid-stroke; :mod:`.tuning`).

    Returns
    -------
    PaperResult
    """
    say = progress or (lambda *a, **k: None)
    t_start = time.perf_counter()
    c_start = time.process_time()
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
    from .studies import run_item
    plan = [(c, it) for c in ("nominal", "rig") for it in catalogue()]
    plan += [("sim", it) for it in sim_catalogue()]
    runs = {"nominal": {}, "rig": {}, "sim": {}}
    n = len(plan)
    for i, (col, it) in enumerate(plan, 1):
        sc = scs[it.scenario]
        dur = quick_durations(sc) if quick else None
        rec, dt = run_item(emus[col], it, sc, settings[col].get(it.friction, {}), dur)
        if dur is not None:
            sc = replace(sc, duration=dur)
        m = run_metrics(rec, sc, rig["rate"])
        runs[col][it.key] = Run(it, col, rec, m, dt)
        summary = _summary(m, it.controller == "force")
        say(f"[{i:2d}/{n}] {col:<7} {it.key:<22} {it.figures:<12} {summary}  ({dt:.2f} s)",
            flush=True)
    res = PaperResult(runs, idn, effects, quick=quick, rate=float(rig["rate"]),
                      tables={"nominal": nominal_table, "rig": settings["rig"]["table"]})
    res.linear_gains = {"p": LINEAR_DEFAULTS["p"]["kP"], "pd": LINEAR_DEFAULTS["pd"]["kV"]}
    if effects:
        say("paper: each effect alone on force_30hz, sine_11.5hz, path (attribution) ...", flush=True)
        res.attribution = attribution(rig, effects, scs, settings["rig"], quick, seed)
    say(f"paper: P tuning along the stroke (nominal model, {len(STROKE_POSITIONS)} positions; "
        f"step, direction, Coulomb level, sensors) and its linear analysis ...", flush=True)
    res.tuning = p_tuning(rig, quick, full, say)
    say("paper: P tuning scan (both columns) and settling over sensor seeds ...", flush=True)
    res.p_context = p_context(res, emus, scs, quick,
                              known={"nominal": {x: res.tuning["baseline"][x] for x in TUNE_POSITIONS}})
    if fmu_check == "auto":
        from bench.fmi.freshness import stale_fmus
        fmu_check = not stale_fmus(names=FMU_CHECK_NAMES)
        if not fmu_check:
            say("paper: FMU check skipped (FMUs not built or out of date; --fmu-check builds them)")
    if fmu_check:
        res.fmu_check = check_fmus(rig, scs["position_sine_2hz"], say)
    res.waves = {c: waves(res, c) for c in ("nominal", "rig")}
    res.claims = _claims.claims(res)
    res.differences = _claims.differences(res)
    if figures:
        out = Path(out)
        with _output_set(out) as tmp:
            _write_outputs(res, tmp, say, t_start, c_start)
        res.index = out / "index.html"
        res.outputs = {k: out / v.name for k, v in res.outputs.items()}
    res.seconds = time.perf_counter() - t_start
    res.cpu_seconds = time.process_time() - c_start
    return res


def _write_outputs(res, out, say, t_start, c_start):
    from .figures import write_figures
    from .page import write_index
    from .results import write_metrics_csv, write_results_json
    res.figures = write_figures(res, out, say)
    res.seconds = time.perf_counter() - t_start
    res.cpu_seconds = time.process_time() - c_start
    res.outputs["results.json"] = write_results_json(res, out / "results.json")
    res.outputs["metrics.csv"] = write_metrics_csv(res, out / "metrics.csv")
    write_index(res, out)


@contextlib.contextmanager
def _output_set(out):
    """Write the report into a fresh sibling folder and put it in place as one set:
    a killed run leaves the previous report (or none), never half of one.  The
    sibling folders carry the process id; those of runs that are gone are removed."""
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_siblings_of_dead_runs(out)
    prefix = f".{out.name}.{os.getpid()}-"
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=".tmp", dir=out.parent))
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o777 & ~mask)       # mkdtemp makes it 0700; the report is an ordinary folder
    try:
        yield tmp
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=prefix, suffix=".old", dir=out.parent))
            old.rmdir()
            out.rename(old)
        tmp.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _remove_siblings_of_dead_runs(out):
    """The ``.OUT.PID-*.tmp`` / ``.old`` folders of killed runs (pid gone, or no pid)."""
    for d in out.parent.glob(f".{out.name}.*"):
        if not (d.is_dir() and d.suffix in (".tmp", ".old")):
            continue
        pid = d.name[len(out.name) + 2:].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid():
            try:
                os.kill(int(pid), 0)
                continue             # a run that is still writing
            except ProcessLookupError:
                pass
            except PermissionError:
                continue
        elif pid.isdigit():
            continue
        shutil.rmtree(d, ignore_errors=True)


def _summary(m, force=False):
    """A progress line's metrics, in the report's units."""
    from .claims import Quantity, fmt_value
    parts = []
    if m.get("settling_time") is not None:
        parts.append("settling " + fmt_value(m["settling_time"], Quantity("settling", "s", "{:.3f}")))
    if m.get("amplitude_ratio") is not None and math.isfinite(m["amplitude_ratio"]):
        parts.append(f"amplitude ratio {m['amplitude_ratio']:.3f}")
    if m.get("peak_error") is not None:
        parts.append(f"peak error {m['peak_error']:.3g} N" if force
                     else f"peak error {1e3 * m['peak_error']:.3f} mm")
    return ", ".join(parts)


def summary_lines(res) -> list:
    """The command's stdout summary: the headline claims (paper | nominal | rig | verdict).

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    lines = ["headline claims (paper | nominal model | emulated rig | verdict):"]
    for r in res.claims:
        lines.append(f"  {r['claim']}\n      {r['paper']} | {r['nominal']} | {r['rig']} | "
                     f"{r['verdict']}")
    return lines
