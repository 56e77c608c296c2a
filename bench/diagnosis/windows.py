"""Replay windows: short stretches of a trace re-initialised from measured states.

The position integrates every model error, so long open-loop replays drift;
windows of 0.3 s keep the replay close to the data while leaving room for
the fast effects to show.  At each window start the state is estimated from
the measurements alone: x and v from a quadratic Savitzky-Golay fit of the
position over 11 samples (20 ms), p1 and p2 as measured (their noise is
small beside the gap's scale; smoothing them would bias the start of every
window where the command steps).  The residual error of x0 and v0 is
projected out of the residuals (:func:`replay.project`).
"""
from dataclasses import dataclass

import numpy as np

from .smooth import savgol

#: samples per window (0.3 s at 500 Hz)
WINDOW = 150
#: samples kept ahead of each window for delayed-command candidates
MAX_DELAY = 6
#: first samples of each window left out of the cost (initial-state transients)
BURN_IN = 5
#: |v| below this (m/s) at a window start counts as "at rest"
V_REST = 3e-4
#: at most this many training / held-out windows: longer data are subsampled
#: by evenly spaced windows, so the cost of a diagnosis is bounded whatever
#: the trace length (a 10-minute trace costs what 60 s cost)
MAX_TRAIN_WINDOWS = 200
MAX_HELD_WINDOWS = 120


@dataclass
class Windows:
    """Windows of one or more traces, stacked."""

    starts: np.ndarray     # (K,) sample index of each window start in its trace
    trace: np.ndarray      # (K,) index of the trace each window comes from
    y0: np.ndarray         # (K, 4) estimated x, v, p1, p2 at the window start
    u: np.ndarray          # (K, MAX_DELAY + W) commands from start - MAX_DELAY
    meas: np.ndarray       # (K, W, 3) measured x, p1, p2 at start+1 .. start+W
    u_prev: np.ndarray     # (K,) command held just before the window
    Ts: float

    @property
    def K(self):
        return self.starts.shape[0]

    @property
    def W(self):
        return self.meas.shape[1]

    def commands(self, delay=0):
        """(K, W) commands applied in each window, delayed by ``delay`` samples."""
        return np.ascontiguousarray(self.u[:, MAX_DELAY - delay:MAX_DELAY - delay + self.W])

    def subset(self, mask):
        return Windows(self.starts[mask], self.trace[mask], self.y0[mask], self.u[mask],
                       self.meas[mask], self.u_prev[mask], self.Ts)


def state_estimates(trace):
    """Smoothed x, v, p1, p2 of a whole trace (arrays of its length)."""
    Ts = 1.0 / trace.rate
    x = savgol(trace.x, 11, 2)
    v = savgol(trace.x, 11, 2, deriv=1, delta=Ts)
    return x, v, trace.p1.copy(), trace.p2.copy()


def make_windows(traces, start=0.0, stop=None, window=WINDOW, step=None, max_windows=None):
    """Windows over [start, stop) seconds of each trace (stop None: to the end).

    ``max_windows``: keep at most this many, evenly spaced over all windows.
    """
    step = window if step is None else step
    parts = []
    for ti, tr in enumerate(traces):
        n = tr.time.shape[0]
        Ts = 1.0 / tr.rate
        lo = max(int(round(start / Ts)), 8, MAX_DELAY + 1)
        hi = n - window - 1 if stop is None else min(int(round(stop / Ts)), n) - window - 1
        if hi <= lo:
            continue
        starts = np.arange(lo, hi + 1, step)
        x, v, p1, p2 = state_estimates(tr)
        y0 = np.stack([x[starts], v[starts], p1[starts], p2[starts]], axis=1)
        idx = starts[:, None] + np.arange(-MAX_DELAY, window)[None, :]
        u = tr.u[idx]
        midx = starts[:, None] + np.arange(1, window + 1)[None, :]
        meas = np.stack([tr.x[midx], tr.p1[midx], tr.p2[midx]], axis=2)
        parts.append((starts, np.full(starts.shape, ti), y0, u, meas, tr.u[starts - 1], Ts))
    if not parts:
        raise ValueError("no replay window fits in the data")
    Ts = parts[0][6]
    w = Windows(*(np.concatenate([p[i] for p in parts]) for i in range(6)), Ts)
    if max_windows is not None and w.K > max_windows:
        keep = np.unique(np.round(np.linspace(0, w.K - 1, max_windows)).astype(int))
        w = w.subset(keep)
    return w
