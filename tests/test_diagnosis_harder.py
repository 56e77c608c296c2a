"""The diagnosis on harder rigs: pre-sliding friction, start-state directions at the model, two effects."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hydroservo.rig import load_rig, nominal_rig

from bench.apps.blindtest import make_case
from bench.diagnosis import candidates as C
from bench.diagnosis import fitting, replay
from bench.diagnosis.diagnose import Split, diagnose
from bench.emulator import EFFECTS
from bench.traces import read_trace

EXAMPLES = Path(__file__).resolve().parents[2] / "shared" / "data" / "examples"


def _case(tmp_path, effects):
    """Traces of an emulated rig with the given effects {name: {param: value}} (tolerances, noise)."""
    import bench.apps.blindtest as bt
    real = bt.draw_effect
    bt.draw_effect = lambda name, rng, strength=1.0: {name: {**EFFECTS[name].defaults(), **effects[name]}}
    try:
        paths, truth, emu = make_case("case", list(effects), 11, tmp_path / "case")
    finally:
        bt.draw_effect = real
    return [read_trace(p) for p in paths], emu


def _oracle(traces, emu, cands):
    """(Problem on the training windows, model, fit vector) of the rig's true model."""
    P0 = nominal_rig().plant_vector()
    split = Split(traces)
    recal = C.recalibration(P0)
    S = replay.state_sensitivities(split.train, P0, 0, C.NOMINAL.n_sub)
    prob = fitting.Problem(split.train, S, P0, recal, 0.0)
    model = C.Model(tuple(C.CANDIDATES[n] for n in cands))
    vals = [emu.P[C._INDEX[n]] for n in C.RECAL_NAMES]
    for c in model.candidates:
        vals += [emu.effects[c.effect_class][f.name] for f in c.free]
    return prob, model, fitting.z_of(model.free(recal), vals)


@pytest.mark.slow
def test_true_air_model_leaves_the_floor_with_its_own_start_state_directions(tmp_path):
    """Air changes how a start-state error moves the outputs: projected at the nominal plant the true
    model keeps a gap well above the noise floor; projected at the model itself it does not."""
    traces, emu = _case(tmp_path, {"entrained_air": {"alpha": 0.03, "kappa": 1.0}})
    prob, model, z = _oracle(traces, emu, ["entrained_air"])
    fit = fitting.Fit(model, model.free(prob.recal), z, 0.0)
    g_nominal_dirs = fitting.evaluate(prob, fit, relinearize=False)[1]
    g_own_dirs = fitting.evaluate(prob, fit)[1]
    assert g_own_dirs < 0.2                       # about the noise floor (0.11-0.15)
    assert g_nominal_dirs > 2.0 * g_own_dirs


@pytest.mark.slow
def test_lugre_rig_is_named_stiction_by_the_lugre_candidate(tmp_path):
    traces, emu = _case(tmp_path, {"stiction": {"ratio_pos": 2.0, "ratio_neg": 1.6, "v_s": 0.01,
                                                "sigma0": 4e6, "zeta_b": 0.5}})
    res = diagnose(traces, nominal_rig(), jobs=2)
    assert res["effect"] == "stiction"
    assert res["model"]["name"].startswith("stiction_lugre")
    p = res["parameters"]
    # the bristle stiffness within a factor 2, the breakaway ratio within 25 %
    assert 2e6 <= p["sigma0"]["value"] <= 8e6
    assert p["ratio_pos"]["value"] == pytest.approx(2.0, rel=0.25)
    assert res["shrink"]["overall"] > 0.6


@pytest.mark.slow
def test_two_effects_are_named_when_neither_alone_explains(tmp_path):
    """Strong sticking friction with entrained air: each alone leaves most of the gap; the pair is
    found from the best training fit and both are named, with the pair's shrink."""
    traces, emu = _case(tmp_path, {"stiction": {"ratio_pos": 2.4, "ratio_neg": 1.9, "v_s": 0.0094},
                                   "entrained_air": {"alpha": 0.0093, "kappa": 1.33}})
    res = diagnose(traces, nominal_rig(), jobs=2)
    named = [s["effect"] for s in res["effects"]]
    assert set(named) == {"stiction", "entrained_air"}, res["summary"]
    assert res["effect"] == named[0]
    assert res["shrink"]["overall"] > 0.8
    assert res["effects"][1]["held_out_excess"] < res["effects"][0]["held_out_excess"]


@pytest.mark.skipif(not (EXAMPLES / "stiction").exists(), reason="shared/data/examples not present")
def test_shared_stiction_example_is_named_by_a_stribeck_fit(tmp_path):
    """The independent emulator's stiction rig: named stiction by the LuGre-Stribeck candidate (a
    Stribeck curve with pre-sliding), breakaway above Coulomb in both directions, and exportable."""
    d = EXAMPLES / "stiction"
    res = diagnose([read_trace(d / "excite.csv"), read_trace(d / "check.csv")], nominal_rig(), jobs=2)
    assert res["effect"] == "stiction" and res["model"]["name"] == "stiction_lugre"
    p = res["parameters"]
    assert p["ratio_pos"]["value"] > 1.2 and p["ratio_neg"]["value"] > 1.05
    assert 1e-3 < p["v_s"]["value"] < 0.05
    assert res["shrink"]["overall"] > 0.6
    from bench.diagnosis.export import rig_toml
    f = tmp_path / "rig.toml"
    f.write_text(rig_toml(res))
    from bench.emulator import rig_effects
    eff = rig_effects(load_rig(f))["stiction"]
    assert eff["sigma0"] == pytest.approx(p["sigma0"]["value"]) and math.isfinite(eff["zeta_b"])
    json.dumps({k: v for k, v in res.items() if k != "_arrays"})
    assert np.isfinite(res["gap_after"]["excess"])
