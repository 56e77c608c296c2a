"""Sweep analysis: sensitivity scores, the numerical floor, the paper's statement.

One-at-a-time designs score each parameter by the metric change (in % of the
nominal point) at its extreme levels; grid and Monte Carlo designs by the
first-order index eta^2 (:func:`correlation_ratio`) and the standardised
regression coefficient.  :func:`paper_comparison` sets the ranking against
section IV of Sohl & Bobrow (1999).
"""
from __future__ import annotations

import math

import numpy as np

from bench import metrics as mt
from bench.sweep import batch as bt
from bench.sweep.spec import Spec

__all__ = ["correlation_ratio", "sensitivity", "numerical_floor", "paper_comparison",
           "CATEGORIES", "PAPER_SENTENCE"]

#: Categories of targets for the comparison with the paper's section IV.
CATEGORIES = {"c": "valve", "c1": "valve", "c2": "valve", "c3": "valve", "c4": "valve",
              "coulomb": "friction", "coulomb_pos": "friction", "coulomb_neg": "friction",
              "viscous": "friction"}
PAPER_SENTENCE = ("The system is most sensitive to errors in the valve coefficients and "
                  "friction terms. Errors in the other parameters only become significant "
                  "at high speeds.")


def _float(s):
    try:
        return float(s)
    except (TypeError, ValueError):
        return math.nan


def correlation_ratio(x: np.ndarray, y: np.ndarray, bins: int | None = None) -> float:
    """eta^2 = Var(E[y | x]) / Var(y), with x cut into equal-count bins.

    Parameters
    ----------
    x, y : array_like
        Parameter values and metric values of the successful cases.
    bins : int, optional
        Number of bins of x; default n/5 between 2 and 10 (the distinct
        values of x when there are at most 10, as on a grid).

    Returns
    -------
    float
        The share of the variance of y explained by x alone (first-order
        sensitivity index), NaN with fewer than 4 points or constant y.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.size < 4 or not np.var(y) > 0:
        return math.nan
    distinct = np.unique(x)
    if distinct.size <= 10:
        labels = np.searchsorted(distinct, x)
    else:
        nb = bins or int(min(10, max(2, x.size // 5)))
        edges = np.quantile(x, np.linspace(0.0, 1.0, nb + 1)[1:-1])
        labels = np.searchsorted(edges, x, side="right")
    mean = y.mean()
    between = sum(np.sum(labels == g) * (y[labels == g].mean() - mean) ** 2
                  for g in np.unique(labels))
    return float(between / (y.size * np.var(y)))


def sensitivity(spec: Spec, rows: list[dict]) -> dict:
    """{(scenario, metric): {target: dict(score, low, high, base)}} from result rows.

    Parameters
    ----------
    spec : Spec
        The sweep.
    rows : list of dict
        Rows of results.csv (:func:`bench.sweep.run.read_results`).

    Returns
    -------
    dict
        Keyed by (scenario, metric), then by target.

    One-at-a-time designs: ``low``/``high`` are the metric changes in % of
    the nominal point at the most negative / most positive level, ``score``
    is the larger of the two magnitudes.  Grid and Monte Carlo: ``score`` is
    the first-order sensitivity index estimated as the correlation ratio
    (:func:`correlation_ratio`, also right for the V-shaped effect of an
    error on an error metric), ``src`` the standardised regression
    coefficient (signed, linear part only), over the successful cases;
    low/high are NaN.
    """
    ok = [r for r in rows if r["status"] == "ok"]
    out = {}
    for sname in spec.scenarios:
        srows = [r for r in ok if r["scenario"] == sname]
        for m in spec.metrics:
            res = {}
            if spec.design == "oat":
                base = [r for r in srows if r["label"] == "nominal"]
                b = _float(base[0][m]) if base else math.nan
                for p in spec.parameters:
                    levels = list(p.spec.get("levels", spec.levels))
                    lo_l, hi_l = min(levels), max(levels)
                    vals = {}
                    for r in srows:
                        if r["label"].startswith(p.target + " "):
                            vals[_float(r[p.target])] = _float(r[m])
                    low = 100.0 * (vals.get(float(lo_l), math.nan) - b) / b if b else math.nan
                    high = 100.0 * (vals.get(float(hi_l), math.nan) - b) / b if b else math.nan
                    score = np.nanmax(np.abs([low, high])) if np.isfinite([low, high]).any() else math.nan
                    res[p.target] = dict(score=float(score), low=low, high=high, base=b,
                                         low_abs=vals.get(float(lo_l), math.nan) - b,
                                         high_abs=vals.get(float(hi_l), math.nan) - b,
                                         levels=sorted(vals.items()))
            else:
                X = np.array([[_float(r[p.target]) for p in spec.parameters] for r in srows])
                y = np.array([_float(r[m]) for r in srows])
                good = np.all(np.isfinite(X), axis=1) & np.isfinite(y) if len(srows) else []
                coef = np.full(len(spec.parameters), math.nan)
                if len(srows) and good.sum() > len(spec.parameters) + 1 and np.std(y[good]) > 0:
                    Xg, yg = X[good], y[good]
                    sx = Xg.std(axis=0)
                    sx[sx == 0] = 1.0
                    Z = np.column_stack([np.ones(len(yg)), (Xg - Xg.mean(axis=0)) / sx])
                    c, *_ = np.linalg.lstsq(Z, (yg - yg.mean()) / yg.std(), rcond=None)
                    coef = c[1:]
                for j, (p, c) in enumerate(zip(spec.parameters, coef)):
                    eta2 = correlation_ratio(X[good, j], y[good]) if len(srows) else math.nan
                    res[p.target] = dict(score=eta2, low=math.nan, high=math.nan,
                                         base=math.nan, src=float(c))
            out[(sname, m)] = res
    return out


def numerical_floor(spec: Spec) -> dict:
    """{(scenario, metric): % change of the nominal metric when n_sub is doubled}.

    Parameters
    ----------
    spec : Spec
        The sweep; its nominal point of each scenario is run twice.

    Returns
    -------
    dict
        Keyed by (scenario, metric); NaN where the metric is 0 or not finite.

    The closed loop with stick-slip can amplify integration differences
    (tests/test_numerics.py: "hunting" on steps and paths); a sensitivity
    no larger than a few times this floor is not resolved.
    """
    out = {}
    for sname, sc in spec.scenarios.items():
        b = bt.make_batch(sc, [{}, {}], spec.rig, spec.controller, spec.friction, spec.duration)
        b.n_sub[1] *= 2
        rec = b.run()
        m1 = mt.evaluate(rec[0], sc, spec.metrics, settle=spec.settle)
        m2 = mt.evaluate(rec[1], sc, spec.metrics, settle=spec.settle)
        for m in spec.metrics:
            a, c = m1[m], m2[m]
            out[(sname, m)] = (100.0 * abs(c - a) / abs(a) if a not in (None, 0.0) and c is not None
                               and math.isfinite(a) and math.isfinite(c) else math.nan)
    return out


def _peaks(scenario):
    """(peak |v_ref| m/s, peak |a_ref| m/s^2) of a scenario's reference."""
    from hydroservo import trajectory as traj
    t = np.arange(0.0, scenario.duration, 0.002)
    ref = traj.sample(scenario.trajectory_vector(), t)
    return float(np.max(np.abs(ref[:, 1]))), float(np.max(np.abs(ref[:, 2])))


def _peak_speed(scenario):
    return _peaks(scenario)[0]


def _category(target):
    return CATEGORIES.get(target.split(".", 1)[1], "other")


def paper_comparison(spec: Spec, sens: dict, metric: str | None = None) -> list[str]:
    """Sentences comparing the ranking with the paper's section IV statement.

    Parameters
    ----------
    spec : Spec
        The sweep.
    sens : dict
        :func:`sensitivity` of its rows.
    metric : str, optional
        The metric compared (default the first rms one, else the first).

    Returns
    -------
    list of str
        Markdown lines.
    """
    if metric is None:
        metric = next((m for m in spec.metrics if m.startswith("rms")), spec.metrics[0])
    speeds = {s: _peak_speed(sc) for s, sc in spec.scenarios.items()}
    slow = min(speeds, key=speeds.get)
    lines = [f"Paper (section IV): \"{PAPER_SENTENCE}\"", "",
             f"Measured on `{metric}` (score: largest |change| in % of nominal for the "
             f"-/+ levels{'' if spec.design == 'oat' else '; here the correlation ratio eta^2'}):", ""]
    for s in sorted(speeds, key=speeds.get):
        res = sens[(s, metric)]
        rank = sorted((t for t in res if not math.isnan(res[t]["score"])), key=lambda t: -res[t]["score"])
        lines.append(f"- `{s}` (peak reference speed {speeds[s]:.3f} m/s, acceleration "
                     f"{_peaks(spec.scenarios[s])[1]:.3g} m/s^2): "
                     + ", ".join(f"{t} {res[t]['score']:.3g}" for t in rank))
    lines.append("")
    cats = {p.target: _category(p.target) for p in spec.parameters}
    key = [t for t in cats if cats[t] in ("valve", "friction")]
    other = [t for t in cats if cats[t] == "other"]

    def ranking(s):
        res = sens[(s, metric)]
        return sorted((t for t in res if not math.isnan(res[t]["score"])), key=lambda t: -res[t]["score"])

    if not (key and other and ranking(slow)):
        lines.append("- (the spec does not sweep both valve/friction and other parameters: no comparison)")
        return lines
    top = ranking(slow)[:len(key)]
    first = set(top) == set(key)
    lines.append(f"- First sentence: at the slowest scenario (`{slow}`) the {len(key)} largest "
                 f"effects are {', '.join(top)}: "
                 + ("**agrees** (the valve coefficients and friction terms lead)." if first else
                    f"**does not fully agree** ({', '.join(t for t in top if t not in key)} "
                    f"ranks among them)."))
    overtakes = []
    for s in sorted(speeds, key=speeds.get):
        if s == slow or speeds[s] <= speeds[slow]:
            continue
        res = sens[(s, metric)]
        weakest_key = min(res[k]["score"] for k in key)
        for t in other:
            if res[t]["score"] > weakest_key:
                overtakes.append(f"{t} at `{s}` ({res[t]['score']:.3g} > {weakest_key:.3g})")
    small_slow = all(sens[(slow, metric)][t]["score"] < min(sens[(slow, metric)][k]["score"] for k in key)
                     for t in other)
    if small_slow and overtakes:
        verdict = "**agrees**"
    elif small_slow or overtakes:
        verdict = "**partly agrees**"
    else:
        verdict = "**does not agree**"
    lines.append(f"- Second sentence: at `{slow}` the other parameters' effects are "
                 f"{'all smaller' if small_slow else 'not all smaller'} than those of the valve "
                 f"coefficients and friction terms; at higher speeds "
                 + (f"they overtake one of those: {'; '.join(overtakes)}" if overtakes else
                    "none of them overtakes those")
                 + f": {verdict}.")
    return lines


