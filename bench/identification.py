"""Parameter identification of the paper's section V.A and VI.

Valve coefficients and bulk modulus (eqs. (19)-(21))
----------------------------------------------------
The chamber equations (3)-(4) with the flows (1)-(2) are linear in 1/beta and
the orifice coefficients:

    side 1:  -(1/beta) V1 dp1 + c1 w1 + c2 w2 = A1 dx
    side 2:  -(1/beta) V2 dp2 + c3 w3 + c4 w4 = -A2 dx

with w1 = u r(ps - p1) dt (u >= 0), w2 = u r(p1 - pr) dt (u < 0),
w3 = -u r(p2 - pr) dt (u >= 0), w4 = -u r(ps - p2) dt (u < 0) and r the
signed square root.  The paper writes them with finite-difference
derivatives; here they are written in *integral* form over each sampling
interval [t_k, t_k+1], where the command u_k is held (zero-order hold), so
the valve branch and the factor u are constant inside the interval:

    dp  -> p(k+1) - p(k)                       (exact)
    dx  -> x(k+1) - x(k)                       (exact)
    V   -> (V(k) + V(k+1)) / 2                 (V is linear in x)
    w   -> u_k Ts (r(k) + r(k+1)) / 2          (trapezoid of the smooth root)

Nothing is differentiated and no sample mixes two commands, so the
discontinuity of u*sqrt(dp) at the samples costs nothing; the only
approximation is the trapezoid of the root inside one 2 ms interval.  To
beat noise and 16-bit quantisation, every column *and* the right-hand side
are then filtered with the same linear low-pass (a Hann FIR of
``filter_length`` taps, default 21 = 42 ms at 500 Hz): a linear filter
applied to both sides of a linear equation leaves the equation (and the
parameters) unchanged, and its lag cancels.  Without it the noise of the
per-interval pressure difference would sit in the 1/beta regressor
(errors-in-variables bias); filtered, it is negligible.

A filtered row is used only if every interval under the filter window is
valid: both orifice pressure drops of the active branch at least ``dp_min``
(default 2 bar, outside the laminar region and with no flow reversal inside
the interval), chamber pressures at least ``dp_min`` above the return
(cavitation floor), and the piston at least ``stroke_margin`` from both
stops.  Side 1 gives (1/beta, c1, c2), side 2 (1/beta, c3, c4); the joint fit
stacks both with one 1/beta (both sides' rows are volumes, m^3).

Friction (Fig. 6)
-----------------
Each constant-command run gives one point (v, g): in the second half of the
travel (after the start transient, before the far stop) a quadratic fit of
x(t) gives the mean velocity v and acceleration a, and g = mean(p1 A1 - p2 A2)
- m a.  Where the Stribeck slope is steeper than the damping the valve gives
(which grows with |u|), the piston cannot slide steadily: it sticks and slips
at the hydraulic natural frequency, with a velocity swing far below one
16-bit position step, so no instantaneous (v, g) is measurable there.  Such
runs are recognised by the force oscillation (detrended std of F above
``STICK_SLIP_SPREAD`` of |g|); their mean force is a time average over
sticking and slipping, not a point of the slip curve, and they are not used
-- except the slowest run per direction, which stands for the low-speed
limit (the Stribeck curve is flat as v -> 0 and the piston stays near
breakaway; make that run as slow as the valve allows).

The 8 breakpoints of the controller's table (4 per direction) are measured
speeds of used runs: the slowest, the fastest, and the two in between whose
piecewise-linear interpolant misses the other points least (the corners of
the curve, such as the end of the Stribeck drop), the most evenly spread in
log speed among equally good choices.  The values are a least-squares fit of
the controller's interpolation (constant beyond the ends) to the points.
Between the slowest run and the first steady one the table is a straight
line through a band no open-loop constant-command run measures.

Measured on the emulator (bench.benchmarks.identification_bench): valve and
beta errors < 0.01 % noise-free and < 0.05 % with noise and quantisation
(the paper's per-sample central differences: about 1.5 % bias on beta even
noise-free); friction within 1 % at the breakpoints, but up to about 30 %
between them inside the stick-slip band.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from hydroservo.controller import N_TABLE
from hydroservo.errors import BenchError, TraceError

if TYPE_CHECKING:
    from hydroservo.rig import Rig

__all__ = ["IdentificationError", "Signals", "signals", "identify_valve_and_beta", "ValveBetaResult",
           "constant_command", "FrictionPoint", "friction_point", "FrictionTable",
           "identify_friction", "table_eval", "change_table", "chamber_rows", "hat_matrix",
           "signed_root", "hann"]

#: Hann FIR length (taps) applied to both sides of the integral equations.
FILTER_LENGTH = 21
#: Smallest orifice pressure drop / pressure above return that is used, Pa.
DP_MIN = 2.0e5
#: Distance from the stops inside which samples are not used, m.
STROKE_MARGIN = 1.0e-3
#: Fewest valid sampling intervals of one valve branch (u > 0 or u < 0).
MIN_BRANCH_SAMPLES = 100
#: Commands with |u| below this carry no information on c (and are not counted).
U_EPS = 1.0e-3
#: Smallest piston travel over the valid samples for beta to be observable, m.
MIN_TRAVEL = 1.0e-3
#: Largest relative standard error accepted for an identified parameter.
MAX_REL_STDERR = 0.05
#: Detrended force std / |g| above which a constant-command run is stick-slip.
STICK_SLIP_SPREAD = 0.05
#: Constant-command runs: shortest usable steady window, s; smallest travel, m.
MIN_WINDOW = 0.2
MIN_RUN_TRAVEL = 1.0e-3
#: Margin from the far stop at which a constant-command run's window ends, m.
FAR_STOP_MARGIN = 5.0e-3


class IdentificationError(BenchError):
    """Data that cannot identify a parameter: names the parameter and why."""


# --------------------------------------------------------------------------
# input
# --------------------------------------------------------------------------
@dataclass
class Signals:
    """The measured signals of one run (SI), whatever they came from."""

    name: str
    u: np.ndarray
    x: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    rate: float

    @property
    def Ts(self):
        return 1.0 / self.rate

    def __len__(self):
        return len(self.u)


def signals(trace: Any, rig: Rig | None = None, name: str | None = None) -> Signals:
    """The u, x, p1, p2 signals and rate of one run.

    Parameters
    ----------
    trace : Trace, dict, numpy.ndarray or Signals
        A :class:`bench.traces.Trace`, a mapping of columns, or a closed-loop
        record (``hydroservo.closed_loop.COLUMNS``; rate from ``rig``).
    rig : hydroservo.rig.Rig, optional
        Needed for the rate of a record; a trace's rate (from its time
        column) must be the rig's, else TraceError.
    name : str, optional
        Label in messages.

    Returns
    -------
    Signals
    """
    if isinstance(trace, Signals):
        return trace
    if isinstance(trace, np.ndarray):
        from hydroservo.closed_loop import COLUMNS
        if trace.ndim != 2 or trace.shape[1] != len(COLUMNS):
            raise IdentificationError(f"{name or 'record'}: not a closed-loop record "
                                      f"(shape {trace.shape})")
        if rig is None:
            raise IdentificationError(f"{name or 'record'}: a record needs the rig for its rate")
        col = {c: trace[:, i] for i, c in enumerate(COLUMNS)}
        return Signals(name or "record", col["u"], col["x"], col["p1"], col["p2"], float(rig["rate"]))
    if isinstance(trace, dict):
        get = trace.__getitem__
        label = name or trace.get("name", "trace")
        t = np.asarray(get("time"), float)
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else float(rig["rate"])
    else:
        get = lambda k: getattr(trace, k)  # noqa: E731
        label = name or str(getattr(trace, "path", "trace"))
        rate = float(getattr(trace, "rate", 0.0) or (rig["rate"] if rig is not None else 0.0))
    sig = Signals(label, *(np.asarray(get(k), dtype=float) for k in ("u", "x", "p1", "p2")), rate)
    if not sig.rate > 0:
        raise IdentificationError(f"{label}: unknown sampling rate")
    if rig is not None and abs(sig.rate - rig["rate"]) > 1e-6 * rig["rate"]:
        # the regression's filters and derivatives assume the rig's sampling
        raise TraceError(f"{label}: column 'time': sampled at {sig.rate:g} Hz but the rig "
                         f"{rig.source} samples at {rig['rate']:g} Hz")
    return sig


def _list(traces):
    if isinstance(traces, (np.ndarray, dict, Signals)) or hasattr(traces, "u"):
        return [traces]
    return list(traces)


def signed_root(d: Any) -> np.ndarray:
    """sign(d) sqrt(|d|), the orifice law's root of a pressure drop.

    Parameters
    ----------
    d : array_like
        Pressure drops, Pa.

    Returns
    -------
    numpy.ndarray
    """
    return np.sign(d) * np.sqrt(np.abs(d))


def hann(n: int) -> np.ndarray:
    """Hann window of n taps (all positive), normalised to unit sum.

    Parameters
    ----------
    n : int
        Taps.

    Returns
    -------
    numpy.ndarray
    """
    h = np.hanning(n + 2)[1:-1] if n > 1 else np.ones(1)
    return h / h.sum()


def _fir(a, h):
    return np.convolve(a, h, mode="valid")


# --------------------------------------------------------------------------
# valve coefficients and bulk modulus
# --------------------------------------------------------------------------
#: unknowns of each side's regression
SIDE_UNKNOWNS = {1: ("inv_beta", "c1", "c2"), 2: ("inv_beta", "c3", "c4")}
_ORIFICE = {"c1": "supply -> side 1, u > 0", "c2": "side 1 -> return, u < 0",
            "c3": "side 2 -> return, u > 0", "c4": "supply -> side 2, u < 0"}


def chamber_rows(sig: Signals, rig: Rig, side: int, dp_min: float = DP_MIN,
                 stroke_margin: float = STROKE_MARGIN) -> tuple:
    """Per-interval integral equations of one chamber.

    Parameters
    ----------
    sig : Signals
        The run.
    rig : hydroservo.rig.Rig
        Supply, return, areas and volumes.
    side : int
        1 (cap end) or 2 (rod end).
    dp_min : float
        Smallest orifice pressure drop used, Pa.
    stroke_margin : float
        Rows closer than this to a stroke end are not valid, m.

    Returns
    -------
    tuple
        (M (n-1, 3), b, valid, u_k); columns of M: 1/beta, the u >= 0
        coefficient, the u < 0 coefficient.
    """
    Ts = sig.Ts
    ps, pr, s = rig["ps"], rig["pr"], rig["stroke"]
    x, u = sig.x, sig.u
    uk = u[:-1]
    pos = uk >= 0.0
    dx = np.diff(x)
    if side == 1:
        p = sig.p1
        V = rig["V10"] + rig.A1 * x
        d_pos, d_neg = ps - p, p - pr
        sign_w, sign_b, area = 1.0, 1.0, rig.A1
    else:
        p = sig.p2
        V = rig["V20"] + rig.A2 * (s - x)
        d_pos, d_neg = p - pr, ps - p
        sign_w, sign_b, area = -1.0, -1.0, rig.A2
    d = np.where(pos[:, None], np.c_[d_pos[:-1], d_pos[1:]], np.c_[d_neg[:-1], d_neg[1:]])
    root = 0.5 * (signed_root(d[:, 0]) + signed_root(d[:, 1]))
    w = sign_w * Ts * uk * root
    M = np.empty((len(uk), 3))
    M[:, 0] = -0.5 * (V[:-1] + V[1:]) * np.diff(p)
    M[:, 1] = np.where(pos, w, 0.0)
    M[:, 2] = np.where(pos, 0.0, w)
    b = sign_b * area * dx
    valid = (np.abs(d[:, 0]) >= dp_min) & (np.abs(d[:, 1]) >= dp_min) & \
        (np.sign(d[:, 0]) == np.sign(d[:, 1]))
    valid &= (np.minimum(p[:-1], p[1:]) >= pr + dp_min)
    valid &= (np.minimum(x[:-1], x[1:]) >= stroke_margin) & \
        (np.maximum(x[:-1], x[1:]) <= s - stroke_margin)
    valid &= np.all(np.isfinite(M), axis=1) & np.isfinite(b)
    return M, b, valid, uk


@dataclass
class ValveBetaResult:
    """Identified bulk modulus and valve coefficients, with their diagnostics."""

    beta: float
    c1: float
    c2: float
    c3: float
    c4: float
    #: beta from each side's own regression
    beta_side1: float
    beta_side2: float
    #: the c of each side's own regression (the joint fit's c are the fields above)
    side_fits: dict
    #: relative standard error of each joint estimate (rows counted as n/filter_length)
    rel_stderr: dict
    #: filtered rows used {"side1": n, "side2": n} and valid intervals per branch {"side1_pos": n, ...}
    samples: dict
    #: rms of the joint residual relative to the rms of the right-hand side, per side
    residual: dict
    filter_length: int = FILTER_LENGTH
    dp_min: float = DP_MIN
    traces: list = field(default_factory=list)

    def values(self):
        """{rig key: value} of the identified parameters."""
        return {"beta": self.beta, "c1": self.c1, "c2": self.c2, "c3": self.c3, "c4": self.c4}


def _solve(D, y):
    """Least squares with column scaling: (theta, scaled D, column scales, residual)."""
    scale = np.linalg.norm(D, axis=0)
    scale[scale == 0] = 1.0
    Ds = D / scale
    theta_s, *_ = np.linalg.lstsq(Ds, y, rcond=None)
    theta = theta_s / scale
    res = y - D @ theta
    return theta, Ds, scale, res


def _stderr(Ds, scale, res, inflate):
    """Standard errors of the unscaled parameters; ``inflate`` accounts for the
    correlation the FIR filter puts between neighbouring rows (its length)."""
    n, p = Ds.shape
    s2 = float(res @ res) / max(n - p, 1)
    try:
        cov = np.linalg.inv(Ds.T @ Ds) * s2 * inflate
    except np.linalg.LinAlgError:
        return np.full(p, np.inf)
    return np.sqrt(np.abs(np.diag(cov))) / scale


def identify_valve_and_beta(traces: Any, rig: Rig, filter_length: int = FILTER_LENGTH,
                            dp_min: float = DP_MIN,
                            stroke_margin: float = STROKE_MARGIN) -> ValveBetaResult:
    """Least squares of eqs. (19)-(21) on open-loop sweeps.

    Parameters
    ----------
    traces : Trace, mapping, record, Signals, or a list of them
        Runs with a command of both signs and piston motion.
    rig : hydroservo.rig.Rig
        Supplies ps, pr, stroke, areas, V10, V20 (and the rate of records).
    filter_length : int
        Hann FIR taps applied to both sides of the regression.
    dp_min : float
        Smallest orifice pressure drop used, Pa.
    stroke_margin : float
        Rows closer than this to a stroke end are left out, m.

    Returns
    -------
    ValveBetaResult
        Raises :class:`IdentificationError` naming the parameter that the
        data cannot identify.
    """
    sigs = [signals(t, rig) for t in _list(traces)]
    if not sigs:
        raise IdentificationError("valve/beta identification: no trace given")
    h = hann(filter_length)
    L = len(h)
    names = ", ".join(s.name for s in sigs)
    rows = {1: [], 2: []}
    counts = {}
    x_valid = []
    for side in (1, 2):
        n_pos = n_neg = n_any_pos = n_any_neg = 0
        for sig in sigs:
            uk = sig.u[:-1]
            n_any_pos += int(np.sum(uk > U_EPS))
            n_any_neg += int(np.sum(uk < -U_EPS))
            if len(sig) < L + 2:
                continue  # too short for one filtered row: contributes no valid sample
            M, b, valid, uk = chamber_rows(sig, rig, side, dp_min, stroke_margin)
            ok = _fir(valid.astype(float), np.ones(L)) > L - 0.5
            # intervals that lie under at least one used (all-valid) filter window
            used = np.convolve(ok.astype(float), np.ones(L), mode="full") > 0.5
            n_pos += int(np.sum(used & (uk > U_EPS)))
            n_neg += int(np.sum(used & (uk < -U_EPS)))
            Mf = np.column_stack([_fir(M[:, j], h) for j in range(3)])[ok]
            bf = _fir(b, h)[ok]
            rows[side].append((Mf, bf))
            if side == 1:
                x_valid.append(sig.x[:-1][used])
        counts[side] = (n_pos, n_neg, n_any_pos, n_any_neg)
    # --- excitation checks, before any number is produced -------------------
    for side in (1, 2):
        n_pos, n_neg, any_pos, any_neg = counts[side]
        c_pos, c_neg = SIDE_UNKNOWNS[side][1:]
        for c, n, n_any, sign in ((c_pos, n_pos, any_pos, "positive"),
                                  (c_neg, n_neg, any_neg, "negative")):
            if n_any == 0:
                raise IdentificationError(
                    f"{c} ({_ORIFICE[c]}) cannot be identified from {names}: the valve command u "
                    f"is never {sign} (|u| > {U_EPS:g}), so that orifice never opens; "
                    f"use a sine sweep of u through both signs")
            if n < MIN_BRANCH_SAMPLES:
                raise IdentificationError(
                    f"{c} ({_ORIFICE[c]}) cannot be identified from {names}: only {n} valid "
                    f"sample(s) with u {sign} (of {n_any}; need {MIN_BRANCH_SAMPLES}); the others "
                    f"are in the laminar region (orifice drop < {dp_min:g} Pa), near the "
                    f"cavitation floor or within {stroke_margin:g} m of a stop")
    xs = np.concatenate(x_valid) if x_valid else np.zeros(0)
    travel = float(np.ptp(xs)) if xs.size else 0.0
    if travel < MIN_TRAVEL:
        raise IdentificationError(
            f"beta cannot be identified from {names}: the piston does not move in the valid "
            f"samples (travel {travel:.3g} m < {MIN_TRAVEL:g} m); with no motion only the "
            f"products c_i*beta are observable, not beta and c_i separately")
    # --- per-side and joint least squares ----------------------------------
    side_fits = {}
    stacked = {}
    for side in (1, 2):
        D = np.concatenate([m for m, _ in rows[side]])
        y = np.concatenate([b for _, b in rows[side]])
        stacked[side] = (D, y)
        theta, Ds_side, scale_side, res_side = _solve(D, y)
        se_side = _stderr(Ds_side, scale_side, res_side, L)
        if not theta[0] > 0:
            raise IdentificationError(
                f"beta cannot be identified from side {side} of {names}: the fit gives "
                f"1/beta = {theta[0]:.3g} 1/Pa (not positive); the pressure dynamics are not excited")
        side_fits[side] = dict(zip(("beta",) + SIDE_UNKNOWNS[side][1:], (1.0 / theta[0], *theta[1:])))
        side_fits[side]["rel_stderr_beta"] = float(se_side[0] / theta[0])
    D1, y1 = stacked[1]
    D2, y2 = stacked[2]
    D = np.zeros((len(y1) + len(y2), 5))
    D[:len(y1), 0] = D1[:, 0]
    D[:len(y1), 1:3] = D1[:, 1:]
    D[len(y1):, 0] = D2[:, 0]
    D[len(y1):, 3:5] = D2[:, 1:]
    y = np.concatenate([y1, y2])
    theta, Ds, scale, res = _solve(D, y)
    se = _stderr(Ds, scale, res, L)
    keys = ("beta", "c1", "c2", "c3", "c4")
    rel = {"beta": float(se[0] / abs(theta[0])),
           "beta_side1": side_fits[1]["rel_stderr_beta"], "beta_side2": side_fits[2]["rel_stderr_beta"]}
    for i, k in enumerate(keys[1:], start=1):
        rel[k] = float(se[i] / abs(theta[i])) if theta[i] != 0 else math.inf
    for k in keys:
        if not rel[k] <= MAX_REL_STDERR:
            why = ("the pressure and motion data do not separate it from the other parameters"
                   if k == "beta" else f"orifice {_ORIFICE[k]} is too weakly excited")
            raise IdentificationError(
                f"{k} cannot be identified from {names}: relative standard error "
                f"{rel[k]:.2g} > {MAX_REL_STDERR:g}; {why}")
        if k != "beta" and not theta[keys.index(k)] > 0:
            raise IdentificationError(f"{k} cannot be identified from {names}: the fit gives "
                                      f"{theta[keys.index(k)]:.3g} (not positive)")
    if not theta[0] > 0:
        raise IdentificationError(f"beta cannot be identified from {names}: 1/beta fit "
                                  f"{theta[0]:.3g} is not positive")
    r1 = res[:len(y1)]
    r2 = res[len(y1):]
    residual = {"side1": float(np.sqrt(np.mean(r1 ** 2)) / np.sqrt(np.mean(y1 ** 2))),
                "side2": float(np.sqrt(np.mean(r2 ** 2)) / np.sqrt(np.mean(y2 ** 2)))}
    samples = {"side1": len(y1), "side2": len(y2),
               "side1_pos": counts[1][0], "side1_neg": counts[1][1],
               "side2_pos": counts[2][0], "side2_neg": counts[2][1]}
    return ValveBetaResult(1.0 / theta[0], *map(float, theta[1:]),
                           side_fits[1]["beta"], side_fits[2]["beta"], side_fits,
                           rel, samples, residual, L, dp_min, [s.name for s in sigs])


# --------------------------------------------------------------------------
# friction-velocity curve
# --------------------------------------------------------------------------
def constant_command(sig: Signals, rtol: float = 1e-3) -> float | None:
    """The constant command of a run, or None if u varies (or is zero).

    Parameters
    ----------
    sig : Signals
        The run.
    rtol : float
        Relative spread of u still taken as constant.

    Returns
    -------
    float or None
    """
    u = sig.u
    med = float(np.median(u))
    if abs(med) < U_EPS:
        return None
    if np.max(np.abs(u - med)) > 1e-6 + rtol * abs(med):
        return None
    return med


@dataclass
class FrictionPoint:
    """One constant-command run reduced to a point of the friction curve."""

    name: str
    u: float
    v: float        # mean velocity in the window, m/s
    g: float        # friction force F - m a, N
    spread: float   # detrended std of F / |g|
    steady: bool    # False: stick-slip (g is a time average)
    window: tuple   # (t_start, t_end) s
    used: bool = True


def friction_point(trace: Any, rig: Rig, mass: float | None = None,
                   stick_slip_spread: float = STICK_SLIP_SPREAD) -> FrictionPoint:
    """Reduce one constant-command run to a :class:`FrictionPoint`.

    Parameters
    ----------
    trace : Trace, mapping, record or Signals
        An open-loop run at one constant u.
    rig : hydroservo.rig.Rig
        Areas, stroke and mass.
    mass : float, optional
        Moving mass, kg (default the rig's).
    stick_slip_spread : float
        Relative velocity spread above which the run counts as stick-slip.

    Returns
    -------
    FrictionPoint
    """
    sig = signals(trace, rig)
    u0 = constant_command(sig)
    if u0 is None:
        raise IdentificationError(
            f"{sig.name}: not a constant-command run (u varies or is zero); the friction curve "
            f"needs open-loop runs at one constant valve command each")
    m = rig["mass"] if mass is None else mass
    s = rig["stroke"]
    x = sig.x
    t = np.arange(len(x)) * sig.Ts
    direction = 1.0 if u0 > 0 else -1.0
    moved = np.flatnonzero(direction * (x - x[0]) > MIN_RUN_TRAVEL / 2)
    if moved.size == 0:
        raise IdentificationError(
            f"{sig.name}: friction at u = {u0:+.4g} cannot be identified: the piston does not move "
            f"(travel {np.ptp(x):.3g} m); the command is below breakaway or the piston is at a stop")
    i0 = int(moved[0])
    far = np.flatnonzero((x >= s - FAR_STOP_MARGIN) if direction > 0 else (x <= FAR_STOP_MARGIN))
    far = far[far > i0]
    i1 = int(far[0]) if far.size else len(x)
    i_mid = (i0 + i1) // 2
    w = slice(i_mid, i1)
    n = i1 - i_mid
    travel = abs(x[i1 - 1] - x[i_mid]) if n > 0 else 0.0
    if n * sig.Ts < MIN_WINDOW or travel < MIN_RUN_TRAVEL:
        raise IdentificationError(
            f"{sig.name}: friction at u = {u0:+.4g} cannot be identified: the steady part of the "
            f"run is too short ({n * sig.Ts:.3g} s, {travel:.3g} m; need {MIN_WINDOW:g} s and "
            f"{MIN_RUN_TRAVEL:g} m); run longer or start at the stroke end")
    tw = t[w] - t[w].mean()
    c2, c1, _ = np.polyfit(tw, x[w], 2)
    v = float(c1)
    a = float(2.0 * c2)
    F = rig.A1 * sig.p1[w] - rig.A2 * sig.p2[w]
    g = float(F.mean() - m * a)
    trend = np.polyval(np.polyfit(tw, F, 1), tw)
    spread = float(np.std(F - trend) / max(abs(g), 1.0))
    if direction * v <= 0:
        raise IdentificationError(f"{sig.name}: the piston moves against the command "
                                  f"u = {u0:+.4g} (v = {v:.3g} m/s); not an open-loop run")
    return FrictionPoint(sig.name, u0, v, g, spread, spread <= stick_slip_spread,
                         (float(t[i_mid]), float(t[i1 - 1])))


def hat_matrix(vq: Any, bp: Any) -> np.ndarray:
    """The controller's piecewise-linear interpolation weights at vq (constant beyond the ends).

    Parameters
    ----------
    vq : array_like
        Query velocities, m/s.
    bp : array_like
        Breakpoints, m/s.

    Returns
    -------
    numpy.ndarray
        (len(vq), len(bp)), so that g_hat(vq) = hat_matrix(vq, bp) @ g.
    """
    vq = np.asarray(vq, float)
    H = np.zeros((len(vq), len(bp)))
    for i, v in enumerate(vq):
        if v <= bp[0]:
            H[i, 0] = 1.0
        elif v >= bp[-1]:
            H[i, -1] = 1.0
        else:
            j = int(np.searchsorted(bp, v) - 1)
            f = (v - bp[j]) / (bp[j + 1] - bp[j])
            H[i, j] = 1.0 - f
            H[i, j + 1] = f
    return H


def table_eval(v: Any, tv: Any, tg: Any) -> np.ndarray:
    """g_hat(v) of a table (as hydroservo.controller.friction_estimate).

    Parameters
    ----------
    v : float or array_like
        Velocities, m/s.
    tv, tg : array_like
        Breakpoints (m/s) and values (N) of the table.

    Returns
    -------
    numpy.ndarray
    """
    return hat_matrix(np.atleast_1d(v), np.asarray(tv)) @ np.asarray(tg)


@dataclass
class FrictionTable:
    """The identified friction table g_hat (controller G_TABLE) and its data."""

    v: np.ndarray
    g: np.ndarray
    points: list
    coulomb_pos: float
    coulomb_neg: float

    def controller_settings(self):
        """Settings for hydroservo.controller.controller_vector (table_v, table_f)."""
        return {"table_v": [float(a) for a in self.v], "table_f": [float(a) for a in self.g]}

    def __call__(self, v):
        return table_eval(v, self.v, self.g)

    def to_csv(self, comments=()):
        lines = [f"# {c}" for c in comments]
        lines.append("v,g")
        lines += [f"{a:.9g},{b:.9g}" for a, b in zip(self.v, self.g)]
        return "\n".join(lines) + "\n"


def _side_breakpoints(pts, n):
    """n increasing |v| breakpoints for the (used) points of one direction.

    The breakpoints are measured speeds: the slowest and the fastest, and in
    between the subset whose piecewise-linear interpolant through the points'
    values misses the other points least (the curve's corners, e.g. the end
    of the Stribeck drop); among subsets equally good to within the noise
    the one with the most even spacing in log speed.  With fewer points than
    breakpoints the widest log gaps are split.
    """
    order = sorted(pts, key=lambda p: abs(p.v))
    speeds = np.array([abs(p.v) for p in order])
    gs = np.array([abs(p.g) for p in order])
    # merge runs at (nearly) the same speed
    keep = np.concatenate([[True], np.diff(np.log(speeds)) > 0.01])
    speeds, gs = speeds[keep], gs[keep]
    m = len(speeds)
    if m >= n:
        from itertools import combinations
        tol = max(5.0, 0.01 * float(np.max(gs)))
        best = None
        for inner in combinations(range(1, m - 1), n - 2):
            idx = [0, *inner, m - 1]
            miss = float(np.max(np.abs(np.interp(speeds, speeds[idx], gs[idx]) - gs)))
            gap = float(np.min(np.diff(np.log(speeds[idx]))))
            key = (round(miss / tol), -gap)
            if best is None or key < best[0]:
                best = (key, idx)
        return speeds[best[1]]
    bp = list(speeds)
    while len(bp) < n:
        lg = np.diff(np.log(bp))
        j = int(np.argmax(lg))
        bp.insert(j + 1, math.sqrt(bp[j] * bp[j + 1]))
    return np.array(bp)


def identify_friction(traces: Any, rig: Rig, mass: float | None = None,
                      n_table: int = N_TABLE) -> FrictionTable:
    """Friction-velocity curve (Fig. 6) from constant-command runs.

    Parameters
    ----------
    traces : list of Trace, mapping, record or Signals
        Open-loop runs at constant u, both signs, small to large |u|, each
        started at the stroke end behind it.
    rig : hydroservo.rig.Rig
        Areas, stroke and mass.
    mass : float, optional
        Moving mass, kg (default the rig's).
    n_table : int
        Breakpoints of the table; half go to each direction (see the module
        docstring).

    Returns
    -------
    FrictionTable
    """
    sigs = [signals(t, rig) for t in _list(traces)]
    points = [friction_point(s, rig, mass) for s in sigs]
    half = n_table // 2
    side_pts = {}
    for sign, word in ((1, "+x (u > 0)"), (-1, "-x (u < 0)")):
        pts = [p for p in points if np.sign(p.v) == sign]
        distinct = np.unique(np.round(np.log([abs(p.v) for p in pts]), 2)) if pts else []
        if len(distinct) < 2:
            raise IdentificationError(
                f"friction table: the curve moving in {word} cannot be identified: "
                f"{len(pts)} constant-command run(s) with {len(distinct)} distinct speed(s); need "
                f"at least 2 speeds (a slow and a fast |u|) in each direction")
        slowest = min(pts, key=lambda p: abs(p.v))
        for p in pts:
            # a stick-slip time average is not a point of the slip curve; the
            # slowest run stands for the low-speed limit whatever its state
            p.used = p.steady or p is slowest
        side_pts[sign] = [p for p in pts if p.used]
    tv = []
    tg = []
    for sign in (-1, 1):
        pts = side_pts[sign]
        bp = _side_breakpoints(pts, half)
        speeds = np.array([abs(p.v) for p in pts])
        gs = np.array([sign * p.g for p in pts])
        H = hat_matrix(speeds, bp)
        # breakpoints with no point under their hat are not fitted but lie on the
        # straight line through their fitted neighbours
        fit = H.sum(axis=0) > 1e-9
        g_fit = np.zeros(half)
        g_fit[fit], *_ = np.linalg.lstsq(H[:, fit], gs, rcond=None)
        g_fit[~fit] = np.interp(bp[~fit], bp[fit], g_fit[fit])
        if sign < 0:
            tv += list(-bp[::-1])
            tg += list(-g_fit[::-1])
        else:
            tv += list(bp)
            tg += list(g_fit)
    coulomb = {}
    for sign in (1, -1):
        pts = [p for p in side_pts[sign] if p.steady] or side_pts[sign]
        vmax = max(abs(p.v) for p in pts)
        plateau = [p for p in pts if abs(p.v) >= 0.5 * vmax]
        coulomb[sign] = float(np.mean([sign * p.g - rig["viscous"] * abs(p.v) for p in plateau]))
        if not coulomb[sign] >= 0:
            raise IdentificationError(
                f"coulomb_{'pos' if sign > 0 else 'neg'} cannot be identified: the high-speed "
                f"friction comes out {coulomb[sign]:.4g} N (negative); check the traces' pressures")
    return FrictionTable(np.array(tv), np.array(tg), points, coulomb[1], coulomb[-1])


# --------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------
def change_table(start: dict, identified: dict) -> list[str]:
    """Lines 'parameter  start  identified  change %' for two {key: value} maps.

    Parameters
    ----------
    start, identified : dict
        Values before and after, by parameter name.

    Returns
    -------
    list of str
    """
    lines = [f"{'parameter':<12} {'start':>12} {'identified':>12} {'change':>9}"]
    for k, new in identified.items():
        old = start[k]
        pct = 100.0 * (new / old - 1.0) if old != 0 else math.nan
        lines.append(f"{k:<12} {old:>12.5g} {new:>12.5g} {pct:>+8.2f}%")
    return lines
