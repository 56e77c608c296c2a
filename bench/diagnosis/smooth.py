"""Savitzky-Golay smoothing and differentiation in numpy (no scipy.signal import).

Same numbers as ``scipy.signal.savgol_filter(..., mode="interp")``: interior
samples by the convolution of the least-squares polynomial fit, the first and
last half-window by the polynomial fitted to the first and last window.
(scipy.signal costs about 0.7 s of import time, a tenth of a diagnosis.)
"""
from functools import lru_cache
from math import factorial

import numpy as np

__all__ = ["savgol"]


@lru_cache(maxsize=32)
def _design(window, order):
    t = np.arange(window, dtype=float) - (window - 1) / 2.0
    A = t[:, None] ** np.arange(order + 1)[None, :]
    return t, A, np.linalg.pinv(A)          # (order+1, window): coefficients of the fit


def savgol(x, window, order, deriv=0, delta=1.0, axis=-1):
    """Savitzky-Golay filter of ``x`` along ``axis``.

    Parameters
    ----------
    x : array_like
        Samples.
    window : int
        Odd window length (samples).
    order : int
        Polynomial order.
    deriv : int
        Derivative order (0: smoothing).
    delta : float
        Sample spacing (for derivatives).
    axis : int
        Axis along which to filter.

    Returns
    -------
    numpy.ndarray
        Filtered samples, same shape as ``x``.
    """
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    n = x.shape[-1]
    if n < window:
        raise ValueError(f"savgol: {n} samples are fewer than the window of {window}")
    t, A, pinv = _design(window, order)
    scale = factorial(deriv) / delta ** deriv
    coef = pinv[deriv] * scale                       # value of the deriv-th term at the centre
    half = window // 2
    sw = np.lib.stride_tricks.sliding_window_view(x, window, axis=-1)  # (..., n-window+1, window)
    out = np.empty_like(x)
    out[..., half:n - half] = sw @ coef
    # edges: the polynomial of the first/last window evaluated off-centre
    powers = np.arange(order + 1)
    dpow = np.array([factorial(p) / factorial(p - deriv) if p >= deriv else 0.0 for p in powers])
    for idx, seg, pos in ((slice(0, half), x[..., :window], t[:half]),
                          (slice(n - half, n), x[..., n - window:], t[window - half:])):
        c = seg @ pinv.T                                    # (..., order+1)
        V = np.where(powers >= deriv, pos[:, None] ** np.maximum(powers - deriv, 0), 0.0) * dpow
        out[..., idx] = (c @ V.T) / delta ** deriv
    return np.moveaxis(out, -1, axis)
