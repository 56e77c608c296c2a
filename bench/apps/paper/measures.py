"""Measurements of the paper report that are not in :mod:`bench.metrics`.

:func:`vector_error` (|Y/R - 1| of the fundamentals), :func:`pressure_spectrum`
/ :func:`spectrum_peak` / :func:`band_rms` (the line-wave peak: Welch spectra
with the drive's harmonics and their aliases masked, prominence against the
median within +-30 Hz), :func:`oscillates` (the P tuning scan's criterion),
the share of saturated valve commands (in :func:`run_metrics`) and the
claim quantities read from a :class:`~bench.apps.paper.catalogue.PaperResult`
(:func:`settling`, :func:`path_ratio`, :func:`rest_error`, :func:`waves`).
"""
import math

import numpy as np
from hydroservo.rig import nominal_rig

from bench import metrics
from bench.experiment.scenarios import load_scenarios
from bench.metrics import COL

from .catalogue import FORCE_FREQS, fmt_freq

__all__ = ["SETTLE_BAND", "SINE_SETTLE", "FORCE_SETTLE", "WAVE_BAND", "WAVE_DETECT",
           "vector_error", "pressure_spectrum", "spectrum_peak", "band_rms", "run_metrics",
           "oscillates", "settling", "path_ratio", "rest_error", "step_size", "waves", "wave",
           "drive_frequency"]

#: Settling band (fraction of the step) and sine-fit settle time.
SETTLE_BAND = 0.02
SINE_SETTLE = 0.5
FORCE_SETTLE = 0.1
#: Search band of the line-wave peak in the pressure spectrum, Hz.
WAVE_BAND = (100.0, 249.0)
#: Prominence (peak over the median within +-30 Hz) of the combined (averaged,
#: normalised) pressure spectrum for a peak to count as found; the oscillation
#: must also reach one step of the 16-bit pressure converter (rms in the chambers).
WAVE_DETECT = 4.0


def vector_error(t, y, y_ref, freq, settle=0.0) -> float:
    """|Y/R - 1| of the fundamentals at ``freq``: amplitude and phase error in one number.

    Parameters
    ----------
    t : array
        Time, s.
    y : array
        Output.
    y_ref : array
        Reference.
    freq : float
        Frequency of the fundamental, Hz.
    settle : float
        Samples before this time are left out, s.
    """
    _, ay, py = metrics.fit_fundamental(t, y, freq, settle)
    _, ar, pr = metrics.fit_fundamental(t, y_ref, freq, settle)
    if not ar > 0:
        return math.nan
    return float(abs((ay / ar) * np.exp(1j * (py - pr)) - 1.0))


def pressure_spectrum(signals, rate, nper=256, band=WAVE_BAND) -> tuple:
    """Combined spectrum of several pressure signals, for the line-wave peak.

    ``signals``: [(array, drive frequency Hz)].  Each gets a Welch PSD (Hann,
    ``nper`` samples, linear detrend) normalised by its median inside
    ``band``; the bins near the harmonics of its drive frequency, and near
    their aliases folded about the Nyquist frequency, are masked (when the
    harmonics are resolved), then the normalised spectra are averaged.
    Returns (f, S) over ``band`` (NaN where every spectrum was masked).

    Parameters
    ----------
    signals : list of (array, float)
        Pressure signals with their drive frequency, Hz.
    rate : float
        Sampling rate, Hz.
    nper : int
        Welch segment length, samples.
    band : (float, float)
        Frequency band, Hz.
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


def spectrum_peak(f, S, window=30.0) -> tuple:
    """(frequency Hz, prominence) of the most prominent local maximum of a combined
    spectrum: its value over the median within +-``window`` Hz (parabolic
    interpolation of the peak bin in log power).  A monotonic fall-off has no
    prominent interior maximum.

    Parameters
    ----------
    f : array
        Frequencies, Hz.
    S : array
        Combined spectrum (NaN where masked).
    window : float
        Half-width of the median window, Hz.
    """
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


def band_rms(x, rate, f0, half_width=15.0) -> float:
    """rms of x band-passed to f0 +- half_width (4th-order Butterworth, zero phase).

    Parameters
    ----------
    x : array
        Signal.
    rate : float
        Sampling rate, Hz.
    f0 : float
        Band centre, Hz.
    half_width : float
        Half-width of the band, Hz.
    """
    from scipy.signal import butter, sosfiltfilt
    lo, hi = f0 - half_width, min(f0 + half_width, 0.49 * rate)
    if not (0 < lo < hi) or len(x) < 30:
        return math.nan
    sos = butter(4, [lo, hi], btype="band", fs=rate, output="sos")
    return float(np.std(sosfiltfilt(sos, np.asarray(x, float))[10:-10]))


def run_metrics(rec, scenario, rate) -> dict:
    """Everything the report needs of one record: {name: value}.

    Parameters
    ----------
    rec : numpy.ndarray
        Closed-loop record (hydroservo.closed_loop.COLUMNS).
    scenario : Scenario
        The scenario it ran (with the duration it ran).
    rate : float
        Sampling rate, Hz.
    """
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
        # steady state: from the second period on (bench.metrics.steady_state_error)
        e = rec[:, COL["x_true"]] - rec[:, COL["x_ref"]]
        out["steady_peak_error"] = float(np.max(np.abs(e[t >= 1.0 / f - 1e-12])))
        u = np.abs(rec[t >= SINE_SETTLE - 1e-9, COL["u"]])
        out["u_saturated"] = float(np.mean(u >= 0.999 * np.max(u))) if np.max(u) >= 0.99 else 0.0
    else:
        out.update(metrics.evaluate(rec, scenario, ["peak_error", "rms_error", "settling_time"],
                                    band_frac=SETTLE_BAND))
        u = np.abs(rec[:, COL["u"]])
        out["u_saturated"] = float(np.mean(u >= 0.999 * np.max(u))) if np.max(u) >= 0.99 else 0.0
    return {k: (float(v) if v is not None else None) for k, v in out.items()}


def oscillates(rec, t_from, pp_min=2e-4, crossings=6) -> bool:
    """Sustained oscillation of the position error after t_from: peak-to-peak
    above ``pp_min`` and at least ``crossings`` zero crossings about its mean.

    Parameters
    ----------
    rec : numpy.ndarray
        Closed-loop record.
    t_from : float
        Start of the window, s.
    pp_min : float
        Smallest peak-to-peak error, m.
    crossings : int
        Fewest zero crossings about the mean.
    """
    t = rec[:, COL["time"]]
    e = rec[:, COL["x_true"]] - rec[:, COL["x_ref"]]
    w = e[t >= t_from]
    if w.size < 10:
        return False
    d = w - w.mean()
    return bool(np.ptp(w) > pp_min and np.sum(np.diff(np.sign(d)) != 0) >= crossings)


def settling(res, col, ctrl) -> float:
    """Worst settling time of the two smooth-step scenarios.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    col : str
        Column: 'nominal' or 'rig'.
    ctrl : str
        'p' or 'proposed'.
    """
    return max(res.m(col, f"step_{r}_{ctrl}", "settling_time") for r in ("0.15s", "0.11s"))


def path_ratio(res, col) -> float:
    """Peak path error of the proposed controller over the P controller's.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    col : str
        Column: 'nominal' or 'rig'.
    """
    return res.m(col, "path_proposed", "peak_error") / res.m(col, "path_p", "peak_error")


def waves(res, col) -> dict:
    """Line-wave peak of the force tests of a column, in the measured pressures
    (what the transducers give, with noise and quantisation) and in the true
    chamber pressures: {"measured"|"true": {"hz", "ratio", "found"}, "rms_true": Pa}.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    col : str
        Column: 'nominal' or 'rig'.
    """
    out = {}
    runs = [res.runs[col][f"force_{fmt_freq(f)}"] for f in FORCE_FREQS]
    lsb = nominal_rig()["pressure_range"] / 2 ** int(nominal_rig()["adc_bits"])
    for kind, cols in (("measured", ("p1", "p2")), ("true", ("p1_true", "p2_true"))):
        sig = [(r.record[:, COL[c]], drive_frequency(r)) for r in runs for c in cols]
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


def drive_frequency(run) -> float:
    """Drive frequency of a force run (from its key).

    Parameters
    ----------
    run : Run
        A force run of the catalogue.
    """
    return float(run.item.key.split("_")[1][:-2])


def wave(res, col) -> tuple:
    """(peak frequency Hz or NaN, where: 'measured', 'true' or '') of a column.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    col : str
        Column: 'nominal' or 'rig'.
    """
    w = res.waves[col]
    for kind in ("measured", "true"):
        if w[kind]["found"]:
            return w[kind]["hz"], kind
    return math.nan, ""


def step_size(res, rise) -> float:
    """The smallest |move| of a step scenario, m.

    Parameters
    ----------
    res : PaperResult
        The measured result (unused: the size is the scenario's).
    rise : str
        '0.15s' or '0.11s'.
    """
    sc = load_scenarios()[f"step_rise_{rise}"]
    return min(abs(m[1]) for m in sc.spec["moves"])


def rest_error(res, col, rise) -> float:
    """Position error at the end of the hold after the first move of a step run (proposed).

    Parameters
    ----------
    res : PaperResult
        The measured result.
    col : str
        Column: 'nominal' or 'rig'.
    rise : str
        '0.15s' or '0.11s'.
    """
    sc = load_scenarios()[f"step_rise_{rise}"]
    rec = res.runs[col][f"step_{rise}_proposed"].record
    t = rec[:, COL["time"]]
    t_hold = sc.spec["moves"][1][0] if len(sc.spec["moves"]) > 1 else t[-1]
    i = int(np.searchsorted(t, t_hold - 0.01))
    return float(rec[i, COL["x_true"]] - rec[i, COL["x_ref"]])
