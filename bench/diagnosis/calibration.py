"""Calibrated confidence: raw scores mapped to the frequency of being right.

The decision rule gives a raw score in [0, 1] per verdict kind (an effect
named, ``parameter_error``, ``none``, ``unexplained``).  The blind test
(``python -m bench blindtest --calibrate``) records, for every case, the raw
score and whether the verdict was right; an isotonic (monotone) regression of
correctness on the raw score, per kind, gives the map stored in
``calibration.json`` beside this module.  Reported confidence c then means:
among blind-test verdicts of that kind with confidence near c, a fraction c
was right.  Without a table the raw score is reported as it is.
"""
import json
from pathlib import Path

import numpy as np

__all__ = ["calibrate", "fit_isotonic", "reliability", "TABLE_FILE"]

TABLE_FILE = Path(__file__).with_name("calibration.json")


def kind(effect):
    return effect if effect in ("none", "unexplained", "parameter_error") else "effect"


def _load():
    try:
        return json.loads(TABLE_FILE.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


_TABLE = None


def calibrate(effect, raw):
    """Calibrated confidence of a verdict from its raw score."""
    global _TABLE
    if _TABLE is None:
        _TABLE = _load()
    t = _TABLE.get("maps", {}).get(kind(effect))
    if not t:
        return float(raw)
    xs, ys = np.array(t["raw"]), np.array(t["p"])
    return float(np.interp(raw, xs, ys))


def fit_isotonic(raw, correct, shrink=1.0):
    """Pool-adjacent-violators fit of P(correct | raw): (knots raw, p), monotone non-decreasing.

    ``shrink`` pseudo-counts pull each block towards the overall rate (small samples).
    """
    raw = np.asarray(raw, float)
    y = np.asarray(correct, float)
    order = np.argsort(raw)
    x, y = raw[order], y[order]
    prior = y.mean() if y.size else 0.5
    blocks = [[xi, xi, yi, 1.0] for xi, yi in zip(x, y)]   # lo, hi, sum, count
    i = 0
    while i < len(blocks) - 1:
        a, b = blocks[i], blocks[i + 1]
        if a[2] / a[3] > b[2] / b[3]:
            blocks[i] = [a[0], b[1], a[2] + b[2], a[3] + b[3]]
            del blocks[i + 1]
            i = max(i - 1, 0)
        else:
            i += 1
    xs, ps = [], []
    for lo, hi, s, n in blocks:
        p = (s + shrink * prior) / (n + shrink)
        xs += [lo, hi]
        ps += [p, p]
    return [float(v) for v in xs], [float(v) for v in ps]


def reliability(conf, correct, bins=(0.0, 0.5, 0.7, 0.8, 0.9, 0.95, 1.0001)):
    """Reliability table rows (lo, hi, n, mean confidence, fraction correct) and the ECE."""
    conf = np.asarray(conf, float)
    correct = np.asarray(correct, float)
    rows = []
    ece = 0.0
    for lo, hi in zip(bins[:-1], bins[1:]):
        m = (conf >= lo) & (conf < hi)
        n = int(m.sum())
        if n:
            mc, fc = float(conf[m].mean()), float(correct[m].mean())
            ece += n / conf.size * abs(mc - fc)
            rows.append({"bin": f"{lo:.2f}-{min(hi, 1.0):.2f}", "n": n, "mean_confidence": mc,
                         "fraction_correct": fc})
    return rows, float(ece)
