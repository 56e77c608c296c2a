"""Tube comparison of a trace against a reference, in the manner of csv-compare.

csv-compare (the Modelica Association's regression tool) puts a rectangle
around every reference point: +-dt in time and +-dy in value, with
``dt = tol_t * (time span)`` and ``dy = tol_v * (value span)``.  The tube is
the envelope of these rectangles; a candidate trace fails a variable when
one of its points lies outside.

Here the rectangles slide along the *piecewise-linear* reference (the
Minkowski sum of the reference polyline with the rectangle), so that gaps
between rectangles cannot open when the reference is sparse compared with
dt.  At a candidate sample (t, c) the bounds are

    upper(t) = max { r(s) : |s - t| <= dt } + dy
    lower(t) = min { r(s) : |s - t| <= dt } - dy

with r the linear interpolant of the reference (its extremes over the
window are at the window's ends or at reference nodes inside; found with a
sparse-table range query, O(log n) per point).  Every candidate point is
checked; interpolating the candidate onto the reference grid would miss
excursions between reference points.

The value half-width gets an absolute floor per variable, ``dy = tol_v *
span + floor``, so that a nearly constant reference (a stuck piston's x, a
resting v) does not get a zero-width tube.  Floors (:data:`FLOORS`):

    x  1e-6 m      v  1e-4 m/s     p1, p2  1 kPa     F  2 N      u  1e-4

They sit well above the fixed-step RK4 error of the FMUs against the Radau
reference (measured over all scenarios: max |dx| <= 6e-8 m and max |dp| <=
90 Pa, the larger figures where a chamber sits at the cavitation floor;
1e-10 m and 0.01 Pa elsewhere) and below the effect of a 1 % change of beta
or c1 (tests/test_tube.py).  With the relative part switched off
(``python -m bench check --rel-tol 0``) the FMU runs still pass on the floors
alone, up to the predictability horizon.

Runs that are not reproducible to the end (a position loop hunting in
stick-slip at rest is exponentially sensitive: a 1 mPa change of an initial
pressure grows to 0.1 MPa within a second) carry a horizon in their
reference (``predictable_until``, see :func:`bench.verify.reference.predictability`):
:func:`check_trace` applies the tube up to it, and after it only a loose
tube on x and v (+-LOOSE_WINDOW s, LOOSE_FACTOR x dy).
"""
from dataclasses import dataclass

import numpy as np

__all__ = ["REL_TOL", "FLOORS", "DEFAULT_FLOOR", "TubeResult", "envelope", "tube_bounds",
           "compare", "compare_traces", "LOOSE_VARIABLES", "LOOSE_WINDOW", "LOOSE_FACTOR",
           "CheckResult", "check_trace"]

#: Relative tolerance of csv-compare (time and value).
REL_TOL = 0.002

#: Absolute floor of the value half-width, per variable (SI units).
FLOORS = {"x": 1e-6, "x_true": 1e-6, "v": 1e-4, "p1": 1e3, "p2": 1e3,
          "p1_true": 1e3, "p2_true": 1e3, "F": 2.0, "u": 1e-4, "F_ref": 2.0,
          "x_ref": 1e-6, "v_est": 1e-4, "F_d": 2.0}
#: Floor of a variable not in FLOORS.
DEFAULT_FLOOR = 0.0


@dataclass
class TubeResult:
    """Outcome of one variable's tube check."""

    variable: str
    passed: bool
    max_excursion: float   #: max over candidate points of the distance outside the tube (< 0: worst margin inside)
    t_worst: float         #: time of that point, s
    half_width: float      #: dy, the value half-width of the tube
    dt: float              #: the time half-width, s
    span: float            #: value span of the reference
    share_outside: float   #: share of the candidate's points outside the tube
    n_points: int          #: candidate points checked
    coverage_ok: bool = True  #: the candidate covers the reference's time span
    note: str = ""

    @property
    def relative_excursion(self):
        """max_excursion / half_width (> 0 outside)."""
        return self.max_excursion / self.half_width if self.half_width > 0 else np.inf


class _RangeExtreme:
    """Sparse tables for range min/max queries over a fixed array."""

    def __init__(self, values):
        v = np.asarray(values, dtype=float)
        self.mins = [v]
        self.maxs = [v]
        k = 1
        while 2 * k <= len(v):
            lo, hi = self.mins[-1], self.maxs[-1]
            self.mins.append(np.minimum(lo[:-k], lo[k:]))
            self.maxs.append(np.maximum(hi[:-k], hi[k:]))
            k *= 2

    def query(self, i0, i1):
        """(min, max) of values[i0:i1] per row (i1 > i0 required; vectorised)."""
        length = i1 - i0
        lev = np.floor(np.log2(np.maximum(length, 1))).astype(int)
        mn = np.empty(len(i0))
        mx = np.empty(len(i0))
        for L in np.unique(lev):
            sel = lev == L
            a = i0[sel]
            b = i1[sel] - (1 << L)
            mn[sel] = np.minimum(self.mins[L][a], self.mins[L][b])
            mx[sel] = np.maximum(self.maxs[L][a], self.maxs[L][b])
        return mn, mx


def envelope(t_ref, y_ref, t_eval, dt) -> tuple:
    """(min, max) of the piecewise-linear reference over [t - dt, t + dt]
    for every t in t_eval (windows clipped to the reference's time range).

    Parameters
    ----------
    t_ref, y_ref : array
        The reference.
    t_eval : array
        Times to evaluate at, s.
    dt : float
        Time half-width of the window, s.
    """
    t_ref = np.asarray(t_ref, dtype=float)
    y_ref = np.asarray(y_ref, dtype=float)
    t_eval = np.asarray(t_eval, dtype=float)
    a = np.clip(t_eval - dt, t_ref[0], t_ref[-1])
    b = np.clip(t_eval + dt, t_ref[0], t_ref[-1])
    ya = np.interp(a, t_ref, y_ref)
    yb = np.interp(b, t_ref, y_ref)
    lo = np.minimum(ya, yb)
    hi = np.maximum(ya, yb)
    i0 = np.searchsorted(t_ref, a, side="left")
    i1 = np.searchsorted(t_ref, b, side="right")
    inner = i1 > i0
    if np.any(inner):
        mn, mx = _RangeExtreme(y_ref).query(i0[inner], i1[inner])
        lo[inner] = np.minimum(lo[inner], mn)
        hi[inner] = np.maximum(hi[inner], mx)
    return lo, hi


def tube_bounds(t_ref, y_ref, t_eval, rel_t=REL_TOL, rel_v=REL_TOL, floor=0.0) -> tuple:
    """(lower, upper, dt, dy) of the tube around the reference at times t_eval.

    Parameters
    ----------
    t_ref, y_ref : array
        The reference.
    t_eval : array
        Times to evaluate at, s.
    rel_t, rel_v : float
        Relative tolerances in time (of the time span) and value (of the value span).
    floor : float
        Absolute floor of the value half-width.
    """
    t_ref = np.asarray(t_ref, dtype=float)
    y_ref = np.asarray(y_ref, dtype=float)
    dt = rel_t * (t_ref[-1] - t_ref[0])
    span = float(np.max(y_ref) - np.min(y_ref))
    dy = rel_v * span + floor
    lo, hi = envelope(t_ref, y_ref, t_eval, dt)
    return lo - dy, hi + dy, dt, dy


def compare(variable, t_ref, y_ref, t_cand, y_cand, rel_t=REL_TOL, rel_v=REL_TOL, floor=None,
            t_min=None, t_max=None) -> TubeResult:
    """Tube check of one variable: a :class:`TubeResult`.

    ``floor`` defaults to FLOORS[variable].  Candidate points outside the
    reference's time range (beyond dt) are not checked, but the candidate
    must reach within dt of both ends of the reference.  ``t_min``/``t_max``
    restrict the check to the candidate's points in [t_min, t_max] (the
    tube's dt and dy still come from the whole reference).

    Parameters
    ----------
    variable : str
        Variable name (for the floor and the result).
    t_ref, y_ref : array
        The reference.
    t_cand, y_cand : array
        The candidate.
    rel_t, rel_v : float
        Relative tolerances in time and value.
    floor : float, optional
        Absolute floor (default FLOORS[variable]).
    t_min, t_max : float, optional
        Check only the candidate's points in [t_min, t_max].
    """
    t_ref = np.asarray(t_ref, dtype=float)
    y_ref = np.asarray(y_ref, dtype=float)
    t_cand = np.asarray(t_cand, dtype=float)
    y_cand = np.asarray(y_cand, dtype=float)
    if t_ref.ndim != 1 or t_ref.shape != y_ref.shape or len(t_ref) < 2:
        raise ValueError(f"{variable}: reference needs matching 1-d time and value arrays (>= 2 points)")
    if t_cand.shape != y_cand.shape:
        raise ValueError(f"{variable}: candidate time and value arrays differ in shape")
    if np.any(np.diff(t_ref) < 0):
        raise ValueError(f"{variable}: reference time is not sorted")
    if floor is None:
        floor = FLOORS.get(variable, DEFAULT_FLOOR)
    dt = rel_t * (t_ref[-1] - t_ref[0])
    lo_t = t_ref[0] if t_min is None else max(t_ref[0], t_min)
    hi_t = t_ref[-1] if t_max is None else min(t_ref[-1], t_max)
    keep = (t_cand >= lo_t - (dt if t_min is None else 0.0)) & \
           (t_cand <= hi_t + (dt if t_max is None else 0.0))
    tc, yc = t_cand[keep], y_cand[keep]
    span = float(np.max(y_ref) - np.min(y_ref))
    coverage = bool(len(tc) > 0 and tc.min() <= lo_t + dt and tc.max() >= hi_t - dt)
    if len(tc) == 0:
        return TubeResult(variable, False, np.inf, np.nan, rel_v * span + floor, dt, span, 1.0, 0,
                          False, "no candidate points in the reference's time range")
    lower, upper, dt, dy = tube_bounds(t_ref, y_ref, tc, rel_t, rel_v, floor)
    exc = np.maximum(yc - upper, lower - yc)
    exc = np.where(np.isfinite(yc), exc, np.inf)
    i = int(np.argmax(exc))
    outside = exc > 0.0
    note = "" if coverage else "candidate does not cover the reference's time span"
    return TubeResult(variable, bool(coverage and not outside.any()), float(exc[i]), float(tc[i]),
                      dy, dt, span, float(outside.mean()), int(len(tc)), coverage, note)


def compare_traces(ref, cand, variables=None, rel_t=REL_TOL, rel_v=REL_TOL, floors=None) -> list:
    """Tube checks of several variables: ``ref`` and ``cand`` map names to
    arrays and both have ``time``.  Returns a list of TubeResult.

    Parameters
    ----------
    ref, cand : dict
        ``{name: array}`` with ``time``.
    variables : sequence of str, optional
        Variables to check (default: all of ref).
    rel_t, rel_v : float
        Relative tolerances.
    floors : dict, optional
        Floors that replace FLOORS.
    """
    variables = [v for v in ref if v != "time"] if variables is None else list(variables)
    floors = dict(FLOORS, **(floors or {}))
    out = []
    for var in variables:
        if var not in cand:
            out.append(TubeResult(var, False, np.inf, np.nan, np.nan, np.nan, np.nan, 1.0, 0,
                                  False, "variable missing from the candidate"))
            continue
        out.append(compare(var, ref["time"], ref[var], cand["time"], cand[var], rel_t, rel_v,
                           floors.get(var, DEFAULT_FLOOR)))
    return out


# ----------------------------------------------------------------------------- scenarios
#: After a reference's predictability horizon (see bench.verify.reference.predictability)
#: the loop is not reproducible point by point: only these variables are
#: checked there, with a loose tube of +-LOOSE_WINDOW s and LOOSE_FACTOR x dy.
LOOSE_VARIABLES = ("x", "v")
LOOSE_WINDOW = 0.2
LOOSE_FACTOR = 2.0


@dataclass
class CheckResult:
    """One row of a scenario check: a reference, a time segment, a variable's tube result."""

    reference: str
    segment: str
    tube: TubeResult

    @property
    def passed(self):
        return self.tube.passed


def check_trace(ref, trace, rel_tol=REL_TOL) -> list:
    """Tube checks of a candidate trace (``{name: array}`` with ``time``)
    against a stored :class:`bench.verify.reference.Reference`: list of CheckResult.

    Up to the reference's ``predictable_until`` (all of it when that is
    null) every stored variable gets the csv-compare tube; after it x and v
    get the loose tube and the other variables are not compared.

    Parameters
    ----------
    ref : Reference
        The stored reference.
    trace : dict
        The candidate ``{name: array}`` with ``time``.
    rel_tol : float
        Relative tolerance in time and value.
    """
    horizon = ref.meta.get("predictable_until")
    t = ref.time
    out = []
    seg = "all" if horizon is None else f"t <= {horizon:.3f} s"
    for var in ref.variables:
        if var not in trace:
            res = TubeResult(var, False, np.inf, np.nan, np.nan, np.nan, np.nan, 1.0, 0, False,
                             "variable missing from the candidate")
        else:
            res = compare(var, t, ref.data[var], trace["time"], trace[var], rel_tol, rel_tol,
                          t_max=horizon)
        out.append(CheckResult(ref.name, seg, res))
    if horizon is not None:
        span_t = t[-1] - t[0]
        seg = f"t > {horizon:.3f} s (loose)"
        for var in LOOSE_VARIABLES:
            if var not in ref.data or var not in trace:
                continue
            fl = LOOSE_FACTOR * FLOORS.get(var, DEFAULT_FLOOR)
            res = compare(var, t, ref.data[var], trace["time"], trace[var],
                          rel_t=LOOSE_WINDOW / span_t, rel_v=LOOSE_FACTOR * rel_tol, floor=fl,
                          t_min=horizon + 1e-12)
            out.append(CheckResult(ref.name, seg, res))
    return out


_MOVED = ("in_process_runner", "fmu_runner", "check_scenarios", "trace_from_record")


def __getattr__(name):
    """The scenario checks moved to :mod:`bench.verify.check` (importable here too)."""
    if name in _MOVED or name == "_trace_from_record":
        from bench.verify import check
        return getattr(check, name.lstrip("_"))
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
