"""Tracking metrics of closed-loop runs: pure functions of arrays.

The first group takes plain arrays (time, signal, reference) and knows
nothing of the bench; the second (:func:`evaluate`) picks the columns of a
closed-loop record (:data:`hydroservo.closed_loop.COLUMNS`) and the
windows of a scenario and applies the first.  SI units throughout.

Definitions
-----------
- Tracking error ``e = y - y_ref`` (position: the true piston position
  ``x_true`` against ``x_ref``; force: ``F`` against ``F_ref``).
- Peak error: ``max |e|``; RMS error: ``sqrt(mean(e**2))``, both over the
  samples with ``t >= t_start``.
- Settling time of a move that ends at ``t_end``: the time after ``t_end``
  from which on ``|e|`` stays within the band ``max(frac * |step|, abs_band)``
  up to the end of the window (default ``frac`` 2 %); 0 if it is inside the
  band at ``t_end`` already, ``inf`` if it leaves the band in the last
  sample of the window (never settles).
- Sine tracking: the fundamental at the known frequency ``f`` is fitted by
  least squares (``a + b sin + c cos``) to a whole number of periods that
  start after ``settle`` seconds and end at the last sample.  Amplitude
  ratio ``|Y| / |R|``; phase lag ``arg R - arg Y`` in degrees, wrapped to
  (-180, 180] (positive: the output lags the reference).
"""
import math

import numpy as np
from hydroservo import closed_loop

__all__ = ["COL", "METRICS", "peak_error", "rms_error", "settling_time", "steady_state_error",
           "fit_fundamental", "amplitude_phase", "applicable", "evaluate", "steady_state_start",
           "tracking_summary"]

#: Columns of a closed-loop record by name.
COL = {name: i for i, name in enumerate(closed_loop.COLUMNS)}

#: Metrics that :func:`evaluate` knows, with their unit.
METRICS = {
    "peak_error": "m or N (position, or force for force scenarios)",
    "rms_error": "m or N (position, or force for force scenarios)",
    "peak_force_error": "N",
    "rms_force_error": "N",
    "settling_time": "s (worst over the moves of a step scenario)",
    "amplitude_ratio": "1 (sine scenarios)",
    "phase_lag": "deg (sine scenarios)",
    "steady_peak_error": "m or N (sine scenarios: max |e| from the second period on)",
}


# --- array functions -----------------------------------------------------------------

def _window(t, t_start=None, t_stop=None):
    t = np.asarray(t, dtype=float)
    mask = np.ones(t.shape, dtype=bool)
    if t_start is not None:
        mask &= t >= t_start - 1e-12
    if t_stop is not None:
        mask &= t <= t_stop + 1e-12
    return mask


def _windowed(e, t, t_start):
    """``e`` as floats, restricted to t >= t_start when the times are given."""
    e = np.asarray(e, dtype=float)
    return e if t is None else e[_window(t, t_start)]


def peak_error(e, t=None, t_start=None) -> float:
    """max |e| over the samples with t >= t_start (all samples without t).

    Parameters
    ----------
    e : array
        Tracking error.
    t : array, optional
        Sample times, s.
    t_start : float, optional
        Leave out the samples before it, s.
    """
    e = _windowed(e, t, t_start)
    return float(np.max(np.abs(e))) if e.size else math.nan


def rms_error(e, t=None, t_start=None) -> float:
    """sqrt(mean(e**2)) over the samples with t >= t_start.

    Parameters
    ----------
    e : array
        Tracking error.
    t : array, optional
        Sample times, s.
    t_start : float, optional
        Leave out the samples before it, s.
    """
    e = _windowed(e, t, t_start)
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def settling_time(t, e, t_end, step, frac=0.02, abs_band=0.0, t_stop=None) -> float:
    """Time after ``t_end`` from which |e| stays within max(frac*|step|, abs_band).

    ``e`` is the tracking error, ``t_end`` the end of the move, ``t_stop``
    the end of the window (default: last sample).  Returns 0.0 when |e| is
    in the band from ``t_end`` on, ``inf`` when it is outside at the last
    sample of the window, NaN when the window is empty.

    Parameters
    ----------
    t : array
        Sample times, s.
    e : array
        Tracking error.
    t_end : float
        End of the move, s.
    step : float
        Size of the move.
    frac : float
        Band as a share of |step|.
    abs_band : float
        Smallest band.
    t_stop : float, optional
        End of the window, s.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    band = max(frac * abs(step), abs_band)
    m = _window(t, t_end, t_stop)
    tw, ew = t[m], e[m]
    if tw.size == 0 or not np.all(np.isfinite(ew)):
        return math.nan
    outside = np.flatnonzero(np.abs(ew) > band)
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == tw.size - 1:
        return math.inf
    return float(tw[last + 1] - t_end)


def steady_state_error(t, e, freq, from_period=1) -> float:
    """Steady-state peak error of a periodic run: max |e| over the samples
    from ``from_period`` whole periods of ``freq`` on (default: from the
    second period, leaving out the start transient).  NaN if the run is
    shorter.

    Parameters
    ----------
    t : array
        Sample times, s.
    e : array
        Tracking error.
    freq : float
        Frequency of the periodic reference, Hz.
    from_period : int
        Whole periods left out at the start.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    m = _window(t, from_period / float(freq))
    return float(np.max(np.abs(e[m]))) if np.any(m) else math.nan


def fit_fundamental(t, y, freq, settle=0.0) -> tuple:
    """(offset, amplitude, phase rad) of y ~ offset + amp*sin(2 pi f t + phase).

    Least squares over the largest whole number of periods that starts at
    or after ``settle`` and ends at the last sample.  NaNs if less than one
    period is available.

    Parameters
    ----------
    t : array
        Sample times, s.
    y : array
        Signal.
    freq : float
        Known frequency, Hz.
    settle : float
        Leave out the samples before it, s.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    period = 1.0 / freq
    n_per = math.floor((t[-1] - settle) / period + 1e-9)
    if n_per < 1:
        return math.nan, math.nan, math.nan
    t0 = t[-1] - n_per * period
    m = t >= t0 - 1e-9
    # a whole number of periods: drop the duplicate end point of a sampled period
    tw, yw = t[m], y[m]
    if tw.size > 1 and abs((tw[-1] - tw[0]) - n_per * period) < 1e-9:
        tw, yw = tw[1:], yw[1:]
    w = 2.0 * math.pi * freq
    A = np.column_stack([np.ones_like(tw), np.sin(w * tw), np.cos(w * tw)])
    coef, *_ = np.linalg.lstsq(A, yw, rcond=None)
    a, b, c = coef
    return float(a), float(math.hypot(b, c)), float(math.atan2(c, b))


def amplitude_phase(t, y, y_ref, freq, settle=0.0) -> tuple:
    """(amplitude ratio, phase lag deg) of y against y_ref at the frequency freq.

    Parameters
    ----------
    t : array
        Sample times, s.
    y, y_ref : array
        Output and reference.
    freq : float
        Frequency, Hz.
    settle : float
        Leave out the samples before it, s.
    """
    _, ay, py = fit_fundamental(t, y, freq, settle)
    _, ar, pr = fit_fundamental(t, y_ref, freq, settle)
    if not (ar > 0):
        return math.nan, math.nan
    lag = math.degrees(pr - py)
    lag = (lag + 180.0) % 360.0 - 180.0
    if lag == -180.0:
        lag = 180.0
    return ay / ar, lag


# --- records and scenarios ----------------------------------------------------------

def _is_force(scenario):
    return scenario.trajectory == "force_sine"


def applicable(name, scenario) -> bool:
    """Whether metric ``name`` applies to ``scenario`` (else evaluate gives None).

    Parameters
    ----------
    name : str
        A metric of :data:`METRICS`.
    scenario : Scenario
        The scenario.
    """
    if name not in METRICS:
        raise KeyError(f"unknown metric '{name}' (known: {', '.join(METRICS)})")
    if name == "settling_time":
        return scenario.trajectory == "moves" and bool(scenario.spec.get("moves"))
    if name in ("amplitude_ratio", "phase_lag", "steady_peak_error"):
        return scenario.trajectory in ("sine", "force_sine")
    return True


def evaluate(rec, scenario, names, settle=None, band_frac=0.02, abs_band=0.0) -> dict:
    """Metrics ``names`` of one closed-loop record of ``scenario``: {name: value|None}.

    ``settle`` (s): samples before it are left out of peak/RMS errors and of
    the sine fit (default: 0 for errors; one period, at least 0.5 s, for
    the sine fit).  Settling: worst over the moves, each window running to
    the start of the next move (or the end), over the moves that end inside
    the record.  A metric that does not apply to the scenario (or to a
    record too short for it) is None.

    Parameters
    ----------
    rec : array
        A closed-loop record (hydroservo.closed_loop.COLUMNS).
    scenario : Scenario
        Its scenario.
    names : sequence of str
        Metrics of :data:`METRICS`.
    settle : float, optional
        See above, s.
    band_frac, abs_band : float
        Settling band (share of the step, smallest band).
    """
    rec = np.asarray(rec, dtype=float)
    t = rec[:, COL["time"]]
    if _is_force(scenario):
        y, yr = rec[:, COL["F"]], rec[:, COL["F_ref"]]
        freq = scenario.spec["ffreq"]
    else:
        y, yr = rec[:, COL["x_true"]], rec[:, COL["x_ref"]]
        freq = scenario.spec.get("freq")
    e = y - yr
    t0 = settle or 0.0
    out = {}
    for name in names:
        if not applicable(name, scenario):
            out[name] = None
        elif name == "peak_error":
            out[name] = peak_error(e, t, t0)
        elif name == "rms_error":
            out[name] = rms_error(e, t, t0)
        elif name == "steady_peak_error":
            out[name] = steady_state_error(t, e, freq)
        elif name in ("peak_force_error", "rms_force_error"):
            eF = rec[:, COL["F"]] - rec[:, COL["F_ref"]] if _is_force(scenario) \
                else rec[:, COL["F"]] - rec[:, COL["F_d"]]
            fn = peak_error if name == "peak_force_error" else rms_error
            out[name] = fn(eF, t, t0)
        elif name == "settling_time":
            moves = [tuple(m) for m in scenario.spec["moves"] if m[0] + m[2] < t[-1]]
            if not moves:  # no move ends inside the record
                out[name] = None
                continue
            worst = 0.0
            for i, (tm, d, T) in enumerate(moves):
                t_stop = moves[i + 1][0] if i + 1 < len(moves) else None
                st = settling_time(t, e, tm + T, d, band_frac, abs_band, t_stop)
                if math.isnan(st) or st > worst:
                    worst = st
                if math.isnan(worst):
                    break
            out[name] = worst
        else:
            s = settle if settle is not None else max(0.5, 1.0 / freq)
            ratio, lag = amplitude_phase(t, y, yr, freq, s)
            out[name] = ratio if name == "amplitude_ratio" else lag
    return out


def steady_state_start(scenario) -> float:
    """When the steady state of a scenario starts, s (None: it has none).

    Sine and force-sine scenarios: after the first period (from the second
    period on); step scenarios: when the last move ends; otherwise None.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    """
    spec = scenario.spec
    if scenario.trajectory == "sine" and spec.get("freq"):
        return 1.0 / float(spec["freq"])
    if scenario.trajectory == "force_sine" and spec.get("ffreq"):
        return 1.0 / float(spec["ffreq"])
    if scenario.trajectory == "moves" and spec.get("moves"):
        end = max(float(m[0]) + float(m[2]) for m in spec["moves"])
        return end if end < scenario.duration else None
    return None


def tracking_summary(time, y, y_ref, scenario, unit: str = "m") -> dict:
    """Max, RMS and steady-state tracking error of one run, for summaries and JSON.

    Parameters
    ----------
    time : array
        Sample times, s.
    y, y_ref : array
        Tracked output (x or F) and its reference.
    scenario : Scenario
        The scenario (for the steady-state window, :func:`steady_state_start`).
    unit : str
        Unit of y ("m" or "N").

    Returns
    -------
    dict
        ``max_error``, ``rms_error``, ``steady_state_error`` (max |e| from
        ``steady_state_from`` on; None without a steady state),
        ``steady_state_from`` (s), ``unit``.
    """
    t = np.asarray(time, dtype=float)
    e = np.asarray(y, dtype=float) - np.asarray(y_ref, dtype=float)
    t0 = steady_state_start(scenario)
    steady = peak_error(e, t, t0) if t0 is not None and t[-1] >= t0 else None
    if steady is not None and math.isnan(steady):
        steady = None
    return {"max_error": peak_error(e), "rms_error": rms_error(e), "steady_state_error": steady,
            "steady_state_from": t0 if steady is not None else None, "unit": unit}
