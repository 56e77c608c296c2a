"""python -m bench paper: the paper's qualitative claims on the emulated rig (reduced catalogue).

One reduced run (shorter sine and force runs, shorter identification
sweep; steps and the path in full) is shared by the claim tests; the
report test writes the figures and the page of a second one through the
command line.
"""
import math

import pytest

from bench.apps.paper import claims as paper_claims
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
    # the table respects the observer limit that makes it usable (hydroservo.controller)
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
    sections = {k for k, _ in paper_claims.SECTIONS}
    assert all(sec in sections and isinstance(s, str) and s for sec, s in res.differences)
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


FIGURES = ("fig03_04_simulated_friction.png", "fig07_10_force_tracking.png",
           "fig11_13_friction_estimates.png", "fig14_15_p_pd.png",
           "fig13_16_19_bandwidth.png", "fig20_23_steps.png", "fig24_26_path.png",
           "p_tuning_stroke.png")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The command run once (quick, quiet, no FMU check): (out dir, stdout, stderr)."""
    import contextlib
    import io
    out = tmp_path_factory.mktemp("paper") / "paper"
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        assert main(["paper", "--quick", "-q", "--no-fmu-check", "--out", str(out)]) == 0
    return out, buf.getvalue(), err.getvalue()


def test_command_writes_report(report):
    """paper --quick -q: stdout holds the result paths and nothing else; no progress at all."""
    out, text, err = report
    assert str((out / "index.html").resolve()) in text
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert [ln.split(":")[0] for ln in lines] == ["results.json", "metrics.csv", "report"], lines
    assert err == ""
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "Headline claims" in page
    pngs = sorted(p.name for p in out.glob("*.png"))
    for name in FIGURES:
        assert name in pngs
        assert f"src='{name}'" in page


def _png_size(path):
    import struct
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_figures_are_2x_with_readable_legends(res, tmp_path):
    """The report's PNGs at 2x resolution (160 dpi: an 8-inch figure is 1280 px
    wide; --quick writes 1x); legend text of 9 pt or more (it was 7 pt at
    80 dpi: 6 px)."""
    from bench.apps.paper import figures
    written = figures.write_figures(res, tmp_path, dpi=figures.DPI)
    assert {name for name, _, _ in written} >= set(FIGURES)
    for name in FIGURES:
        w, h = _png_size(tmp_path / name)
        assert w >= 1280, (name, w)
    plt = figures._plt()
    assert plt.rcParams["legend.fontsize"] >= 9 and figures.DPI >= 2 * figures.DPI_QUICK


def test_each_figure_sits_with_its_claims(report):
    """Each figure is inside the section of the page that holds its claims or sentences."""
    import re
    out, _, _ = report
    page = (out / "index.html").read_text(encoding="utf-8")
    sections = dict(re.findall(r"<section id='(\w+)'>(.*?)</section>", page, flags=re.S))
    for name in FIGURES:
        holder = [k for k, body in sections.items() if f"src='{name}'" in body]
        assert len(holder) == 1, name
        body = sections[holder[0]]
        assert "<table>" in body or "<li>" in body, (name, holder)


def test_no_zero_settling_and_units_in_all_runs(report):
    """No "settling 0.000 s": a run inside the band when the move ends says so;
    the "All runs" table names the unit of each metric."""
    out, text, _ = report
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "0.000 s" not in page and "0.000 s" not in text
    assert "inside the band when the move ends" in page
    runs = page[page.index("<section id='runs'>"):]
    for head in ("peak position error [mm]", "settling time [s]", "phase lag [deg]",
                 "rms force error [N]", "amplitude ratio [1]"):
        assert f"<th>{head}</th>" in runs


def test_results_json_and_metrics_csv(report):
    """results.json: the headline table with a unit for every quantity and a value
    per column; metrics.csv: one row per run, units in the header, readable by
    numpy and the csv module."""
    import csv
    import json
    out, _, _ = report
    data = json.loads((out / "results.json").read_text())
    keys = [c["key"] for c in data["claims"]]
    assert keys == [c.key for c in paper_claims.CLAIMS]
    for row in data["claims"]:
        assert row["quantities"] and all("unit" in q for q in row["quantities"])
        for col in ("nominal", "rig"):
            if row[col] is not None:
                assert set(row[col]) == {q["name"] for q in row["quantities"]}
    settling = next(c for c in data["claims"] if c["key"] == "settling_p")
    assert settling["quantities"] == [{"name": "settling", "unit": "s"}]
    assert 0.2 < settling["rig"]["settling"] < 1.0
    assert data["gains"]["P_matched_kP"]["value"] == 25.0
    assert data["gains"]["P_paper_procedure_kP_rig"]["unit"] == "1/m"
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * len(paper.catalogue()) + len(paper.sim_catalogue())
    assert "peak_position_error [mm]" in rows[0] and "settling_time [s]" in rows[0]
    step = next(r for r in rows if r["column"] == "rig" and r["run"] == "step_0.15s_p")
    assert 5.0 < float(step["peak_position_error [mm]"]) < 50.0      # mm, not m


def test_quick_gives_no_nan(report):
    """--quick: every headline value is a number (no NaN, no n/a): the force runs
    keep two periods after the fit's settle time."""
    import json
    import re
    out, _, _ = report
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "n/a" not in page and not re.search(r"\bnan\b", page.lower())
    data = json.loads((out / "results.json").read_text())
    for row in data["claims"]:
        for col in ("nominal", "rig"):
            for v in (row[col] or {}).values():
                assert v is not None, (row["key"], col)


def test_quick_is_a_reduced_catalogue():
    """--quick runs less: no run longer than in full, several shorter, fewer noise seeds."""
    from bench.apps.paper import studies
    from bench.experiment.scenarios import load_scenarios
    scs = load_scenarios()
    full = [scs[it.scenario].duration for it in paper.catalogue()]
    quick = [paper.quick_durations(scs[it.scenario]) for it in paper.catalogue()]
    assert all(q <= f for q, f in zip(quick, full))
    assert sum(q < f for q, f in zip(quick, full)) >= 6
    assert len(studies.QUICK_SEEDS) < len(studies.SEEDS)


def test_claims_are_data_with_templates(res):
    """Every claim row and every sentence template renders from the result; each
    claim quantity has a unit from the report's unit table."""
    units = set(paper_claims.UNITS.values()) | {""}
    for c in paper_claims.CLAIMS:
        assert all(q.unit in units for q in c.quantities), c.key
        for col in ("nominal", "rig"):
            assert c.render(res, col)
    for s in paper_claims.SENTENCES:
        for facts in s.facts(res):
            key = s.choose(facts) if s.choose else "default"
            assert key in s.templates, (s.key, key)
            s.templates[key].format(**facts)


def test_paper_procedure_gain_and_matched_gain_both_reported(res):
    """The P baseline: the matched kP = 25 1/m (the headline) and the gain the paper's
    tuning procedure keeps (largest scanned kP below the first oscillation), with its
    settling time."""
    pc = res.p_context
    for col in ("nominal", "rig"):
        kp = pc["paper_kP"][col]
        assert kp is not None and kp < min(pc["ku"][col].values())
        assert math.isfinite(pc["paper_settling"][col])
    row = next(r for r in res.claims if r["key"] == "settling_p_paper_gain")
    assert "kP =" in row["rig"]
    assert any("headline uses the matched gain" in s for _, s in res.differences)


def test_fmu_check_agrees_with_in_process():
    from hydroservo.rig import nominal_rig

    from bench.experiment.scenarios import get_scenario
    from bench.fmi.freshness import stale_fmus
    if stale_fmus(names=paper.FMU_CHECK_NAMES):
        pytest.skip("FMUs not built or out of date (python build_fmus.py)")
    fc = paper.check_fmus(nominal_rig(), get_scenario("position_sine_2hz"), lambda *a, **k: None)
    assert "error" not in fc, fc
    assert max(fc["diff"].values()) < 1e-9, fc


def test_bad_effects_spec_is_one_line_error(tmp_path, capsys):
    assert main(["paper", "--quick", "--out", str(tmp_path), "--effects", "nonsense"]) == 2
    assert "unknown effect" in capsys.readouterr().err


def test_report_is_put_in_place_as_one_set(tmp_path):
    """The report folder is written beside and renamed into place: a failed (or
    killed) write leaves the previous report whole and no half-written folder."""
    from bench.apps.paper.run import _output_set
    out = tmp_path / "paper"
    out.mkdir()
    (out / "index.html").write_text("old")
    with pytest.raises(RuntimeError):
        with _output_set(out) as tmp:
            (tmp / "index.html").write_text("new, half")
            raise RuntimeError("killed")
    assert (out / "index.html").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paper"]
    with _output_set(out) as tmp:
        assert not (tmp / "index.html").exists()
        (tmp / "index.html").write_text("new")
    assert (out / "index.html").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paper"]


@pytest.mark.parametrize("name", [
    "bench.apps.paper.catalogue", "bench.apps.paper.measures", "bench.apps.paper.studies",
    "bench.apps.paper.tuning", "bench.apps.paper.tuning_report", "bench.apps.paper.verdicts",
    "bench.apps.paper.claims", "bench.apps.paper.figures", "bench.apps.paper.page",
    "bench.apps.paper.results", "bench.apps.paper.run", "bench.apps.paper.screenshot",
    "hydroservo.controller"])
def test_paper_package_and_controller_document_their_api(name):
    """__all__, docstrings with numpydoc Parameters, return hints (the checker of
    tests/test_api.py, applied to the paper package and the controller)."""
    from test_api import test_module_declares_all_and_documents_its_api as check
    check(name)


def test_run_batch_equals_runs_one_at_a_time():
    """The tuning scan's batch (one simulate_batch call) gives the records of the
    rig emulator's single runs, sensor noise drawn in the same order."""
    import numpy as np
    from hydroservo.rig import nominal_rig

    from bench.apps.paper import studies
    from bench.emulator import RigEmulator, Sensors
    rig = nominal_rig()
    scs = [studies.tune_scenario(x0, d, kP) for x0, d, kP in
           ((0.05, 0.01, 100.0), (0.61, -0.01, 252.0), (1.17, -0.02, 20.0))]
    a = RigEmulator(rig, {}, Sensors.for_rig(rig), seed=3)
    b = RigEmulator(rig, {}, Sensors.for_rig(rig), seed=3)
    batch = studies.run_batch(a, scs)
    for sc, rec in zip(scs, batch):
        assert np.array_equal(rec, b.run(sc))


def test_progress_goes_to_stderr(capsys):
    """run_paper's default progress: a line on stderr, none with -q; stdout stays clean."""
    import inspect

    from bench.progress import set_verbosity
    assert inspect.signature(paper.run_paper).parameters["progress"].default is paper.progress_note
    paper.progress_note("[ 1/42] nominal force_2hz", flush=True)
    set_verbosity(-1)
    try:
        paper.progress_note("hidden")
    finally:
        set_verbosity(0)
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == "[ 1/42] nominal force_2hz\n"


def test_every_claim_has_a_verdict_with_its_tolerance(report):
    """results.json: every claim carries a verdict, the tolerance that decided it and a note;
    a claim the paper gives a statement for is never n/a; the three that differ from the
    paper (P tuning, path peak error, line waves) say so."""
    import json

    from bench.apps.paper import verdicts
    out, _, _ = report
    data = json.loads((out / "results.json").read_text())
    assert set(verdicts.VERDICT_RULES) == {c.key for c in paper_claims.CLAIMS}
    rows = {c["key"]: c for c in data["claims"]}
    for key, row in rows.items():
        assert row["verdict"] in verdicts.LEVELS, key
        assert row["verdict_note"], key
        assert (row["verdict"] == "no paper value") == (row["paper"] == "-"), key
        if row["verdict"] != "no paper value":
            assert row["tolerance"] and row["tolerance"] != "-", key
    assert rows["p_tuning"]["verdict"] == "not reproduced"
    assert "mid-stroke" in rows["p_tuning"]["verdict_note"]
    assert rows["path_ratio"]["verdict"] in ("partly", "not reproduced")
    assert "not 10 %" in rows["path_ratio"]["verdict_note"]
    assert rows["waves"]["verdict"] in ("partly", "not reproduced")
    assert "sensor noise" in rows["waves"]["verdict_note"] or "no peak" in rows["waves"]["verdict_note"]
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "verdict (decided on the emulated rig)" in page and "not reproduced" in page


def test_p_tuning_claim_carries_the_study(report):
    """The p_tuning claim: explanation, ku_simulated and linear_analysis at >= 10 positions,
    in SI with units; the figures the analysis stands on (omega_h 17 Hz mid-stroke, 33 Hz at
    x = 0.05 m, 27 Hz at 1.17 m; Kv within 0.25-0.45 m/s; a growing linear loop everywhere)."""
    import json
    out, _, _ = report
    row = next(c for c in json.loads((out / "results.json").read_text())["claims"]
               if c["key"] == "p_tuning")
    assert "friction-limited threshold" in row["explanation"]
    assert "not a linear ultimate gain" in row["explanation"]
    ku = {float(x): k for x, k in row["ku_simulated"].items()}
    lin = {float(x): r for x, r in row["linear_analysis"].items()}
    assert len(ku) >= 10 and len(lin) >= 10
    assert row["ku_simulated_units"] == {"position": "m", "kP": "1/m"}
    assert row["linear_analysis_units"]["omega_h"] == "rad/s"
    assert min(ku, key=lambda x: ku[x] or 1e9) not in (min(ku), max(ku))   # not at an end
    assert ku[0.61] < ku[0.05] and ku[0.61] < ku[1.17]
    assert abs(lin[0.61]["f_h"] - 17.1) < 0.3 and abs(lin[0.05]["f_h"] - 33.2) < 0.3
    assert abs(lin[1.17]["f_h"] - 27.4) < 0.3
    for r in lin.values():
        assert r["omega_h"] == pytest.approx(2 * math.pi * r["f_h"])
        assert 0.25 < r["Kv"] < 0.45 and r["growth_rate"] > 0.0
        assert r["Kc1"] == 0.0 and r["Kc2"] == 0.0
    assert row["linear_analysis_kP"] < min(k for k in ku.values() if k)


def test_tuning_study_invariants(res):
    """More Coulomb friction never lowers the threshold; without it the scan's lowest gains
    oscillate (the linear loop grows at every gain); the 1 cm step rings the stiff ends less
    than mid-stroke while the velocity that outgrows friction hardly changes."""
    tu = res.tuning
    assert len(tu["baseline"]) >= 12
    cou = tu["coulomb"]
    for x in tu["variation_positions"]:
        assert cou[0.0][x] <= cou[0.5][x] <= cou[1.0][x] <= cou[2.0][x], x
        assert cou[0.0][x] <= 40.0, x
    ring, lin = tu["ring"], tu["linear"]
    xs = sorted(ring)
    mid = max(ring[x] for x in xs if 0.3 < x < 0.9)
    assert ring[xs[0]] < 0.5 * mid and ring[xs[-1]] < 0.5 * mid
    vf = [lin[x]["v_friction"] for x in xs]
    assert max(vf) < 1.5 * min(vf)
    assert all(ring[x] < lin[x]["v_friction"] for x in xs)  # at the kept gain nothing outgrows it


def test_sentence_counts_come_from_the_data(res):
    """The seed sentences count what ran: the catalogue's run plus the seeded reruns, and
    the stiffer loop's seeded reruns (no '11 realisations' beside 'all 10')."""
    import re
    pc = res.p_context
    text = " ".join(s for _, s in res.differences)
    n = int(re.search(r"Over (\d+) sensor-noise realisations", text).group(1))
    m = int(re.search(r"and (\d+) seeded reruns\)", text).group(1))
    assert n == len(pc["seeds"]["p"]) and m == n - 1
    k = re.search(r"the (\d+) seeded reruns|all (\d+) seeded reruns", text)
    assert int(k.group(1) or k.group(2)) == len(pc["stiff"]["seeds"]) == m


def test_friction_tables_are_named(report, tmp_path, capsys):
    """The report's table row and results.json name each column's friction table, and the
    run command's summary names the one it used (the core's default Fig. 6-shaped table)."""
    import json
    out, _, _ = report
    data = json.loads((out / "results.json").read_text())
    tables = data["friction_tables"]
    assert set(tables) == {"nominal", "rig", "bench run", "units"}
    for k in ("nominal", "rig", "bench run"):
        assert len(tables[k]["v"]) == len(tables[k]["g"]) == 8 and tables[k]["what"]
    assert max(abs(g) for g in tables["nominal"]["g"]) == pytest.approx(400.0)
    row = next(c for c in data["claims"] if c["key"] == "friction_table")
    assert "DEFAULT_TABLE" in row["claim"] and "identified" in row["claim"]
    assert main(["run", "position_sine_2hz", "--in-process", "--no-plot", "--out", str(tmp_path)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert "friction estimate table (the core's default Fig. 6-shaped table" in last
