"""The blind-test campaign: what it draws and how it scores (no diagnosis run here; see the record)."""
import math

import numpy as np
import pytest

from bench.apps import blindtest as B
from bench.emulator import EFFECTS, OUTSIDE_EFFECTS, check_effect


def test_plan_has_every_group_and_enough_no_effect_rigs():
    jobs = B.plan(per_effect=2, n_none=40, n_two=6, n_outside=6, per_weak=1, seed=3)
    groups = [j[1] for j in jobs]
    assert groups.count("none") == 40 and groups.count("two") == 6 and groups.count("outside") == 6
    assert groups.count("single") == 2 * len(B.EFFECT_CLASSES)
    assert groups.count("weak") == len(B.EFFECT_CLASSES) * len(B.WEAK_STRENGTHS)
    assert len({j[0] for j in jobs}) == len(jobs)                       # case ids unique
    assert len({j[4] for j in jobs}) == len(jobs)                       # seeds distinct
    for j in jobs:
        if j[1] == "two":
            a, b = j[2]
            assert a != b and "parameter_error" not in (a, b)
        if j[1] == "outside":
            assert j[2][0] in OUTSIDE_EFFECTS
    assert B.plan(per_effect=2, seed=3)[:5] == B.plan(per_effect=2, seed=3)[:5]   # reproducible


@pytest.mark.parametrize("name", list(EFFECTS))
def test_drawn_effects_are_accepted_and_weaker_at_lower_strength(name):
    rng = np.random.default_rng(5)
    full = B.draw_effect(name, np.random.default_rng(11))
    weak = B.draw_effect(name, np.random.default_rng(11), strength=0.25)
    for eff in (full, weak):
        check_effect(name, eff[name], warn=False)                      # inside the hard limits
    f, w = full[name], weak[name]
    size = {"leakage": "C", "valve_deadband": "u_o", "entrained_air": "alpha", "supply_droop": "droop",
            "line_dynamics": "frac", "viscous_friction": "b", "return_pressure": "pr", "pressure_offset": "p2"}
    if name in size:
        assert abs(w[size[name]]) == pytest.approx(0.25 * abs(f[size[name]]))
    elif name == "valve_dynamics":
        assert w["fn"] == pytest.approx(min(4 * f["fn"], EFFECTS[name].spec("fn").hard_hi))
    elif name == "stiction":
        assert w["ratio_pos"] - 1 == pytest.approx(0.25 * (f["ratio_pos"] - 1))
    elif name == "sensor_delay":
        assert 1 <= w["samples"] <= f["samples"]
    elif name == "parameter_error":
        assert abs(w["c_scale"] - 1) == pytest.approx(0.25 * abs(f["c_scale"] - 1))
    del rng


def _row(case, group, truth, predicted, named=(), effects=(), conf=0.9, strength=1.0):
    return {"case": case, "group": group, "truth": truth, "truth_effects": list(effects) or [truth],
            "predicted": predicted, "named": list(named), "raw_confidence": conf, "confidence": conf,
            "strength": strength, "seconds": 1.0, "cpu_seconds": 1.0, "shrink": 0.9,
            "true_effect_shrink": 0.9}


def test_scoring_by_hand():
    rows = [_row("a", "single", "leakage", "leakage", ["leakage"]),
            _row("b", "single", "leakage", "none"),
            _row("c", "none", "none", "none", effects=["x"]),
            _row("d", "none", "none", "stiction", ["stiction"], effects=["x"]),
            _row("e", "none", "none", "unexplained", effects=["x"]),
            _row("f", "two", "leakage", "leakage", ["leakage", "stiction"], ["stiction", "leakage"]),
            _row("g", "two", "leakage", "leakage", ["leakage"], ["leakage", "stiction"]),
            _row("h", "outside", "unexplained", "unexplained", effects=["viscous_friction"]),
            _row("i", "outside", "unexplained", "stiction", ["stiction"], ["viscous_friction"]),
            _row("j", "weak", "leakage", "leakage", ["leakage"], strength=0.25),
            _row("k", "weak", "leakage", "none", strength=0.25)]
    for r in rows:
        if r["group"] == "none":
            r["truth_effects"] = []
    s = B.summarise(rows)
    assert s["per_class_accuracy"]["leakage"] == 0.5
    assert s["false_attribution_none"] == pytest.approx(1 / 3)          # 'unexplained' is not an attribution
    assert s["two_effect"]["both_named"] == 0.5 and s["two_effect"]["dominant_among_truth"] == 1.0
    assert s["outside"]["unexplained_rate"] == 0.5
    assert s["groups"]["weak"] == {"cases": 2, "right": 1, "rate": 0.5}
    assert s["detection"]["leakage"] == {"0.25": {"cases": 2, "rate": 0.5}, "1.00": {"cases": 2, "rate": 0.5}}
    assert s["smallest_strength_detected_90"]["leakage"] is None
    assert not math.isnan(s["calibration"]["ece"])
