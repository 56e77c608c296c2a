"""python -m bench paper: the paper's qualitative claims on the emulated rig (reduced catalogue).

One reduced run (shorter sine and force runs, shorter identification
sweep; steps and the path in full) is shared by the claim tests; the
report test writes the figures and the page of a second one through the
command line.
"""
import math

import pytest

from bench.apps.paper import run as paper
from bench.cli import main


@pytest.fixture(scope="module")
def res():
    return paper.run_paper(quick=True, figures=False, progress=None, fmu_check=False)


def m(res, col, key, name):
    return res.runs[col][key].metrics[name]


def test_proposed_beats_p_on_settling(res):
    p = paper.settling(res, "rig", "p")
    prop = paper.settling(res, "rig", "proposed")
    assert math.isfinite(p) and p > 0.2  # the P controller creeps in (paper: about 0.4 s)
    assert prop < 0.5 * p, (prop, p)
    # and typically, over sensor-noise realisations (the single run could be a lucky draw)
    import numpy as np
    seeds = res.p_context["seeds"]
    assert np.median(seeds["proposed"]) < 0.5 * np.median(seeds["p"]), seeds
    assert max(seeds["proposed"]) < min(seeds["p"]), seeds


def test_proposed_beats_p_on_path_error(res):
    ratio = paper.path_ratio(res, "rig")
    assert ratio < 0.25, ratio  # paper: 10 %


def test_amplitude_degrades_at_high_frequency(res):
    a4 = m(res, "rig", "sine_4hz_table", "amplitude_ratio")
    a115 = m(res, "rig", "sine_11.5hz_table", "amplitude_ratio")
    assert a115 < a4 - 0.05, (a4, a115)


def test_piecewise_friction_estimate_lowers_2hz_error(res):
    pk = {fr: m(res, "rig", f"sine_2hz_{fr}", "peak_error") for fr in ("none", "coulomb", "table")}
    rms = {fr: m(res, "rig", f"sine_2hz_{fr}", "rms_error") for fr in ("none", "coulomb", "table")}
    assert pk["table"] < 0.9 * pk["coulomb"] < 0.9 * pk["none"], pk
    assert rms["table"] < rms["coulomb"] < rms["none"], rms
    # the table respects the observer limit that makes it usable (bench/apps/paper/run.py)
    assert res.identification.slope_number < paper.TABLE_SLOPE_LIMIT


def test_nominal_model_tracks_within_a_few_percent_up_to_8_5_hz(res):
    for f in paper.POSITION_FREQS:
        if f > 8.5:
            continue
        key = f"sine_{paper._fmt_freq(f)}_table"
        assert abs(m(res, "nominal", key, "amplitude_ratio") - 1.0) < 0.03, f
        assert m(res, "nominal", key, "vector_error") < 0.05, f


def test_identification_close_to_truth_but_not_equal(res):
    idn = res.identification
    for k in ("beta", "c1", "c2", "c3", "c4", "coulomb_pos", "coulomb_neg"):
        err = idn.identified[k] / idn.true[k] - 1.0
        assert abs(err) < 0.05, (k, err)
    # the controller gets identified values, not the truth
    assert any(idn.identified[k] != idn.true[k] for k in ("beta", "c1"))


def test_claims_and_differences_are_filled(res):
    claims = {r["claim"]: r for r in res.claims}
    assert any("settling time, P" in c for c in claims)
    assert any("pressure oscillation" in c for c in claims)
    for r in res.claims:
        assert r["nominal"] and r["rig"]
    assert len(res.differences) >= 5
    assert all(isinstance(s, str) and s for s in res.differences)
    # the force tests keep the piston stuck (350 N below breakaway)
    assert all(m(res, "rig", f"force_{paper._fmt_freq(f)}", "x_travel") < 1e-4
               for f in paper.FORCE_FREQS)


def test_pressure_spectrum_finds_a_synthetic_line_wave():
    import numpy as np
    rng = np.random.default_rng(0)
    t = np.arange(1000) / 500.0
    x = 1e5 * np.sin(2 * np.pi * 20 * t) + 800 * np.sin(2 * np.pi * 195 * t) + rng.normal(0, 300, t.size)
    f, S = paper.pressure_spectrum([(x, 20.0)], 500.0)
    hz, prom = paper.spectrum_peak(f, S)
    assert abs(hz - 195) < 2 and prom > paper.WAVE_DETECT
    # noise alone: nothing prominent
    f, S = paper.pressure_spectrum([(rng.normal(0, 300, 1000), 20.0)] * 1, 500.0)
    assert paper.spectrum_peak(f, S)[1] < paper.WAVE_DETECT


def test_command_writes_report(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["paper", "--quick", "--no-fmu-check", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "report:" in text and str((out / "index.html").resolve()) in text
    assert "[" in text and "/" in text  # progress lines
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "Headline claims" in page and "Where the reproduction differs" in page
    pngs = sorted(p.name for p in out.glob("*.png"))
    for name in ("fig03_04_simulated_friction.png", "fig07_10_force_tracking.png",
                 "fig11_13_friction_estimates.png", "fig14_15_p_pd.png",
                 "fig13_16_19_bandwidth.png", "fig20_23_steps.png", "fig24_26_path.png"):
        assert name in pngs
        assert f"src='{name}'" in page


def test_fmu_check_agrees_with_in_process():
    from bench.fmi import master
    from hydroservo.rig import nominal_rig
    from bench.experiment.scenarios import get_scenario
    if master.stale_fmus(names=paper.FMU_CHECK_NAMES):
        pytest.skip("FMUs not built or out of date (python build_fmus.py)")
    fc = paper.check_fmus(nominal_rig(), get_scenario("position_sine_2hz"), lambda *a, **k: None)
    assert "error" not in fc, fc
    assert max(fc["diff"].values()) < 1e-9, fc


def test_bad_effects_spec_is_one_line_error(tmp_path, capsys):
    assert main(["paper", "--quick", "--out", str(tmp_path), "--effects", "nonsense"]) == 2
    assert "unknown effect" in capsys.readouterr().err
