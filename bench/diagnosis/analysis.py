"""Where the gap lies: per signal, per frequency band, per operating regime.

All on held-out windows, from the scaled residuals of :mod:`replay`
(x in units of SIGMA_X, pressures in units of SIGMA_P), so the three signals
add up to the overall gap.
"""
import numpy as np

from .smooth import savgol
from .windows import BURN_IN

SIGNALS = ("x", "p1", "p2")
#: frequency bands (Hz) for the residual spectra; the last one reaches Nyquist
BANDS = ((0.0, 2.0), (2.0, 10.0), (10.0, 40.0), (40.0, 120.0), (120.0, 250.0))
REGIMES = ("low_speed", "reversals", "near_stroke_ends", "low_pressure",
           "near_valve_null", "fast_command_changes")


def band_name(b):
    return f"{b[0]:g}-{b[1]:g} Hz"


def per_signal(r):
    """RMS of the scaled residual of each signal: {x, p1, p2}."""
    return {s: float(np.sqrt(np.mean(r[..., i] ** 2))) for i, s in enumerate(SIGNALS)}


def spectra(r, Ts):
    """(freqs, mean power spectrum per signal (F, 3)) of window residuals (Hann)."""
    n = r.shape[1]
    w = np.hanning(n)
    rr = r - r.mean(axis=1, keepdims=True)
    spec = np.abs(np.fft.rfft(rr * w[None, :, None], axis=1)) ** 2
    spec = spec.mean(axis=0) / np.sum(w ** 2)
    return np.fft.rfftfreq(n, Ts), spec


def per_band(r, Ts):
    """{band: {signal: rms}}: the residual's RMS content in each band (Parseval)."""
    f, spec = spectra(r, Ts)
    n = r.shape[1]
    total = {}
    for b in BANDS:
        m = (f >= b[0]) & (f < b[1] if b[1] < f[-1] else f <= b[1])
        # one-sided spectrum: double all but DC/Nyquist; mean square = sum / n
        power = 2.0 * spec[m].sum(axis=0) / n
        total[band_name(b)] = {s: float(np.sqrt(max(power[i], 0.0))) for i, s in enumerate(SIGNALS)}
    return total


def regime_masks(win, stroke, u_max):
    """Boolean masks (K, W') of the operating regimes at each residual sample."""
    K, W = win.K, win.W
    sl = slice(BURN_IN, W)
    x = win.meas[:, sl, 0]
    p1 = win.meas[:, sl, 1]
    p2 = win.meas[:, sl, 2]
    Ts = win.Ts
    v = savgol(win.meas[:, :, 0], 15, 2, deriv=1, delta=Ts, axis=1)[:, sl]
    u = win.commands(0)[:, sl]
    du = np.abs(np.diff(win.commands(0), axis=1, prepend=win.u_prev[:, None]))[:, sl]
    sgn = np.sign(np.where(np.abs(v) > 2e-3, v, 0.0))
    rev = np.zeros_like(x, dtype=bool)
    for k in range(K):
        nz = np.nonzero(sgn[k])[0]
        if nz.size > 1:
            flips = nz[1:][sgn[k][nz[1:]] != sgn[k][nz[:-1]]]
            for j in flips:
                rev[k, max(0, j - 15):j + 15] = True
    fast = np.zeros_like(x, dtype=bool)
    big = du > 0.05 * u_max
    for lag in range(4):
        fast[:, lag:] |= big[:, :big.shape[1] - lag]
    return {
        "low_speed": np.abs(v) < 0.01,
        "reversals": rev,
        "near_stroke_ends": (x < 0.1 * stroke) | (x > 0.9 * stroke),
        "low_pressure": np.minimum(p1, p2) < 1.5e6,
        "near_valve_null": np.abs(u) < 0.02 * u_max,
        "fast_command_changes": fast,
    }


def per_regime(r, masks):
    """{regime: {share_of_samples, share_of_gap, rms}} (gap share = residual energy share)."""
    e = np.sum(r ** 2, axis=-1)
    total = e.sum()
    out = {}
    for name, m in masks.items():
        n = int(m.sum())
        out[name] = {
            "share_of_samples": float(m.mean()),
            "share_of_gap": float(e[m].sum() / total) if total > 0 else 0.0,
            "rms": float(np.sqrt(e[m].mean() / 3.0)) if n else 0.0,
        }
    return out


def where(r, Ts, masks):
    """The signals, bands and regimes that hold the gap, with their shares."""
    e_sig = np.array([np.sum(r[..., i] ** 2) for i in range(3)])
    sig_share = e_sig / max(e_sig.sum(), 1e-300)
    bands = per_band(r, Ts)
    e_band = np.array([sum(v ** 2 for v in b.values()) for b in bands.values()])
    band_share = e_band / max(e_band.sum(), 1e-300)
    regimes = per_regime(r, masks)
    return {
        "signals": {s: float(sh) for s, sh in zip(SIGNALS, sig_share)},
        "bands": {b: float(sh) for b, sh in zip(bands, band_share)},
        "regimes": {k: v["share_of_gap"] for k, v in regimes.items()
                    if v["share_of_samples"] > 0 and v["share_of_gap"] >= 0.1
                    and v["share_of_gap"] > 1.5 * v["share_of_samples"]},
    }
