"""The noise floor of the gap: what a perfect model would leave on these data.

Measurement noise, 16-bit quantisation and the estimated initial states of
the windows leave a residual even when the model is exact.  It is measured,
not assumed, by a parametric bootstrap: the chosen model is replayed over
every held-out window ("truth"); noise of the level and the quantisation
step measured in the data are added; the state 6 samples into the window is
estimated from that synthetic data exactly as for the real data; the model
is replayed again from there and compared with the synthetic data (with the
same projection of the start-state directions).  Gaps
are reported both raw and as their excess over this floor.
"""
import numpy as np

from .replay import gap, predict, project, residuals, state_sensitivities
from .smooth import savgol
from .windows import MAX_DELAY, Windows

#: synthetic sample at which the second replay starts (the SG filter needs 5 either side)
LEAD = 6


def quantisation_step(values):
    """Converter step of a recorded signal (smallest common nonzero increment), or 0."""
    d = np.abs(np.diff(values))
    d = d[d > 1e-12 * max(np.max(np.abs(values)), 1e-300)]
    if d.size < 10:
        return 0.0
    q = np.percentile(d, 2)
    q = float(np.median(d[d < 1.5 * q]))
    frac = np.abs(d / q - np.round(d / q))
    return q if np.mean(frac < 0.05) > 0.9 else 0.0


def noise_levels(traces):
    """[(sigma, step)] for x, p1, p2, measured from the traces."""
    out = []
    for name in ("x", "p1", "p2"):
        s = np.concatenate([getattr(t, name) for t in traces])
        q = quantisation_step(s)
        hf = np.concatenate([getattr(t, name) - savgol(getattr(t, name), 9, 3) for t in traces])
        # a 9-sample cubic smoother leaves 1 - 0.42 of white noise power in the difference
        sigma2 = np.var(hf) / 0.58 - q * q / 12.0
        out.append((float(np.sqrt(max(sigma2, 0.0))), q))
    return out


def floor_gap(win, P, delay, n_sub, levels, seed=0):
    """Gap that a perfect model ``P`` would leave on windows like ``win``."""
    rng = np.random.default_rng(seed)
    W = win.W
    truth = predict(win, P[None, :], [delay], n_sub)[0]     # samples start+1 .. start+W
    synth = truth[:, :, [0, 2, 3]].copy()
    for i, (sigma, q) in enumerate(levels):
        if sigma > 0:
            synth[..., i] += rng.normal(0.0, sigma, synth.shape[:2])
        if q > 0:
            synth[..., i] = np.round(synth[..., i] / q) * q
    c = LEAD - 1                                             # sample start + LEAD
    y0 = np.stack([savgol(synth[:, :, 0], 11, 2, axis=1)[:, c],
                   savgol(synth[:, :, 0], 11, 2, deriv=1, delta=win.Ts, axis=1)[:, c],
                   synth[:, c, 1], synth[:, c, 2]], axis=1)
    u = win.u[:, LEAD:LEAD + MAX_DELAY + W - LEAD]
    syn = Windows(win.starts + LEAD, win.trace, y0, u, synth[:, LEAD:],
                  win.u[:, MAX_DELAY + LEAD - 1], win.Ts)
    S = state_sensitivities(syn, P, delay, n_sub)
    r = project(residuals(syn, predict(syn, P[None, :], [delay], n_sub)), S)
    return float(gap(r)[0])


def excess(g, g_floor):
    """The part of a gap above the noise floor (in quadrature)."""
    return float(np.sqrt(max(g * g - g_floor * g_floor, 0.0)))
