"""The blind test of the diagnosis: emulated rigs with withheld effects.

Each case draws a rig from the emulator: nothing, one effect, two effects at
once, a weak effect, or an effect *outside* the diagnosis' classes (its
truth is "unexplained"), with sizes drawn within the effects' soft ranges,
+-1..3 % nuisance tolerance on every nominal parameter, sensor noise and
16-bit quantisation.  It records a training trace (``excite``) and a held-out
trace with a different excitation (``check``) as trace files and runs the
diagnosis on those files alone; the settings are kept in ``withheld.json``,
which the diagnosis never reads.  Cases run in a process pool (one replay
thread each), each result is appended to ``cases.jsonl`` as it arrives, and
a campaign resumes from that file.

Groups (``groups=``):

- ``single``: each class at full size (strength 1);
- ``none``: tolerances, noise and quantisation only (false attribution);
- ``two``: two effects of different classes; right when both are named;
- ``outside``: viscous friction, return-line back pressure, a p2 transducer
  offset (:data:`bench.emulator.OUTSIDE_EFFECTS`); right when "unexplained";
- ``weak``: each class at strengths 0.25, 0.5, 0.75 (the detection table).

``emulator="independent"`` draws the cases on :mod:`bench.independent_emulator` instead (a second
emulator written from the literature, with its own groups: :mod:`bench.independent_emulator.cases`).

Strength s scales an effect towards "off" in its natural coordinate: a
leakage coefficient, overlap, air fraction, droop or parameter deviation
times s; a spool lag (1/fn) times s; a line's volume share times s; a
breakaway excess (ratio - 1) times s; a delay of round(s d) >= 1 samples.
"""
import csv
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from bench.diagnosis.candidates import ALL_EFFECTS
from bench.emulator import EFFECTS, OUTSIDE_EFFECTS

__all__ = ["CLASSES", "GROUPS", "EMULATORS", "emulator_module", "draw_effect", "make_case", "run_case", "plan",
           "summarise", "blindtest"]

CLASSES = ALL_EFFECTS
EFFECT_CLASSES = tuple(c for c in CLASSES if c != "none")
GROUPS = ("single", "none", "two", "outside", "weak")
#: rig emulators the cases can be drawn on: this module's plan/make_case, or the independent
#: emulator written from the literature (bench.independent_emulator.cases, its own groups)
EMULATORS = ("bench", "independent")
WEAK_STRENGTHS = (0.25, 0.5, 0.75)
#: effect parameters drawn log-uniformly (they span decades)
_LOG = {("leakage", "C")}
#: parameter_error: magnitudes drawn away from the tolerance band
#: stiction: bristle stiffness range of the LuGre rigs (N/m)
LUGRE_SIGMA0 = (1e6, 1e7)
_PARAM_ERROR = {"c_scale": (0.12, 0.35), "beta_scale": (0.12, 0.35), "c_skew": (0.0, 0.15)}
#: classes combined in two-effect cases (parameter_error is everywhere as tolerance already)
_PAIRABLE = ("valve_dynamics", "line_dynamics", "stiction", "leakage", "valve_deadband",
             "entrained_air", "supply_droop", "sensor_delay")


def draw_effect(name, rng, strength=1.0):
    """Settings {name: {param: value}} of one effect: uniform in its soft range, then weakened."""
    if name == "none":
        return {}
    eff = EFFECTS[name]
    params = {}
    s = float(strength)
    for p in eff.parameters:
        if name == "parameter_error":
            if p.name in _PARAM_ERROR:
                lo, hi = _PARAM_ERROR[p.name]
                mag = s * rng.uniform(lo, hi)
                params[p.name] = float(np.clip(1.0 + rng.choice([-1.0, 1.0]) * mag, p.hard_lo, p.hard_hi))
            else:
                params[p.name] = 1.0
        elif p.lo == p.hi or (name == "valve_dynamics" and p.name == "rate"):
            params[p.name] = p.default
        elif name == "stiction" and p.name == "sigma0":
            # half the stiction rigs have LuGre pre-sliding (bristle stiffness 1e6..1e7 N/m), half stick
            params[p.name] = (0.0 if rng.random() < 0.5
                              else float(math.exp(rng.uniform(math.log(LUGRE_SIGMA0[0]), math.log(LUGRE_SIGMA0[1])))))
        elif (name, p.name) in _LOG:
            params[p.name] = float(math.exp(rng.uniform(math.log(p.lo), math.log(p.hi))))
        elif name == "sensor_delay":
            params[p.name] = float(rng.integers(int(p.lo), int(p.hi) + 1))
        elif name == "pressure_offset":
            params[p.name] = float(rng.choice([-1.0, 1.0]) * rng.uniform(p.lo, p.hi))
        else:
            params[p.name] = float(rng.uniform(p.lo, p.hi))
    if s != 1.0:
        weaken = {"leakage": ("C",), "valve_deadband": ("u_o",), "entrained_air": ("alpha",),
                  "supply_droop": ("droop",), "line_dynamics": ("frac",)}
        for k in weaken.get(name, ()):
            params[k] *= s
        if name == "valve_dynamics":
            params["fn"] = min(params["fn"] / s, eff.spec("fn").hard_hi)
        elif name == "stiction":
            for k in ("ratio_pos", "ratio_neg"):
                params[k] = 1.0 + s * (params[k] - 1.0)
        elif name == "sensor_delay":
            params["samples"] = float(max(1, round(s * params["samples"])))
        elif name in OUTSIDE_EFFECTS:
            k = eff.parameters[0].name
            params[k] *= s
    return {name: params}


def plan(per_effect=10, n_none=40, n_two=12, n_outside=12, per_weak=3, seed=0, groups=GROUPS,
         classes=EFFECT_CLASSES):
    """The campaign's cases: [(case_id, group, [effect names], strength, seed)]."""
    ss = np.random.SeedSequence(seed)
    jobs = []

    def seeds(n):
        return [int(v) for v in ss.spawn(1)[0].generate_state(max(n, 1))][:n]

    # seeds are spawned for every group whether it runs or not: a subset of groups draws the same cases
    for c in EFFECT_CLASSES:
        sd_c = seeds(per_effect)
        if "single" in groups and c in classes:
            for i, sd in enumerate(sd_c):
                jobs.append((f"single-{c}-{i:03d}", "single", [c], 1.0, sd))
    sd_n = seeds(n_none)
    if "none" in groups:
        for i, sd in enumerate(sd_n):
            jobs.append((f"none-{i:03d}", "none", [], 1.0, sd))
    rng = np.random.default_rng(seed + 17)
    for i, sd in enumerate(seeds(n_two)):
        a, b = rng.choice(_PAIRABLE, 2, replace=False)
        if "two" in groups:
            jobs.append((f"two-{a}+{b}-{i:03d}", "two", [str(a), str(b)], 1.0, sd))
    for i, sd in enumerate(seeds(n_outside)):
        e = OUTSIDE_EFFECTS[i % len(OUTSIDE_EFFECTS)]
        if "outside" in groups:
            jobs.append((f"outside-{e}-{i:03d}", "outside", [e], 1.0, sd))
    for c in EFFECT_CLASSES:
        for s in WEAK_STRENGTHS:
            sd_w = seeds(per_weak)
            if "weak" in groups and c in classes:
                for i, sd in enumerate(sd_w):
                    jobs.append((f"weak-{c}-{s:.2f}-{i:03d}", "weak", [c], s, sd))
    return jobs


def emulator_module(emulator="bench"):
    """The module whose ``plan``, ``make_case`` and ``GROUPS`` draw the cases of an emulator."""
    import sys
    if emulator == "independent":
        from bench.independent_emulator import cases
        return cases
    if emulator == "bench":
        return sys.modules[__name__]
    raise ValueError(f"unknown emulator '{emulator}'; known: {', '.join(EMULATORS)}")


def make_case(case_id, effect, seed, folder, strength=1.0):
    """Record the two traces of one case into folder; returns (paths, truth record, emulator).

    ``effect``: a class name, "none", or a list of effect names.
    """
    from hydroservo.rig import nominal_rig

    from bench.emulator import RigEmulator, Sensors
    from bench.experiment.scenarios import get_scenario
    from bench.recording import write_record

    rng = np.random.default_rng(seed)
    rig = nominal_rig()
    names = [effect] if isinstance(effect, str) else list(effect)
    effects = {}
    for n in names:
        effects.update(draw_effect(n, rng, strength))
    jitter = float(rng.uniform(0.01, 0.03))
    emu = RigEmulator(rig, effects, Sensors.for_rig(rig), seed=int(rng.integers(1 << 31)), jitter=jitter)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in ("excite", "check"):
        sc = get_scenario(name)
        rec = emu.run(sc)
        path = folder / f"{name}.csv"
        write_record(path, rec, rig, sc)
        paths.append(str(path))
    truth = {"case": case_id, "effects": names, "strength": strength, "settings": emu.describe()}
    (folder / "withheld.json").write_text(json.dumps(truth, indent=2, default=float) + "\n")
    return paths, truth, emu


def _parameter_check(res, emu):
    """Chosen model's recalibrated parameters against the rig's truth: within 5 % or flagged."""
    from bench.diagnosis.candidates import _INDEX
    out = {}
    for k, v in res["parameters"].items():
        if v["role"] != "recalibrated":
            continue
        truth = float(emu.P[_INDEX[k]])
        err = v["value"] / truth - 1.0 if truth else 0.0
        out[k] = {"error": float(err), "flagged": bool(v["flags"]), "ok": bool(abs(err) <= 0.05 or v["flags"])}
    return out


def run_case(case_id, group, effects, strength, seed, folder, keep=False, emulator="bench"):
    """Make and diagnose one case (in a worker process); returns its result row."""
    from bench.diagnosis.diagnose import diagnose
    from bench.traces import read_trace

    t0, c0 = time.perf_counter(), time.process_time()
    paths, truth, emu = emulator_module(emulator).make_case(case_id, effects, seed, Path(folder), strength)
    if group == "none" or not effects:
        label = "none"
    elif group == "outside":
        label = "unexplained"
    else:
        label = effects[0]
    row = {"case": case_id, "group": group, "truth": label, "truth_effects": list(effects),
           "strength": strength}
    try:
        res = diagnose([read_trace(p) for p in paths], jobs=1)
    except Exception as exc:  # recorded, not lost
        row.update(predicted="error", error=repr(exc), seconds=time.perf_counter() - t0,
                   cpu_seconds=time.process_time() - c0)
        return row
    named = [s["effect"] for s in res["effects"]] or ([res["effect"]] if res["effect"] not in
                                                      ("none", "unexplained") else [])
    rank = {e["effect"]: e for e in res["ranking"]}
    row.update({
        "predicted": res["effect"], "named": named,
        "confidence": res["confidence"], "raw_confidence": res["raw_confidence"],
        "shrink": res["shrink"]["overall"],
        "true_effect_shrink": rank[label]["shrink"] if label in rank else None,
        "ambiguous_with": [a["effect"] for a in res["ambiguous_with"]],
        "gap_before": res["gap_before"]["excess"], "gap_after": res["gap_after"]["excess"],
        "floor": res["noise_floor"]["gap"],
        "remaining_share": res["remaining"]["share_of_recalibrated"],
        "parameters": _parameter_check(res, emu),
        "seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
    })
    if not keep:
        for p in paths:
            for f in (Path(p), Path(p).with_suffix(".json")):
                try:
                    f.unlink()
                except OSError:
                    pass
    return row


def correct(r):
    """Whether a case's verdict is right (two-effect cases: both effects named)."""
    if r["predicted"] == "error":
        return False
    if r["group"] == "two":
        return set(r["truth_effects"]) <= set(r.get("named", []))
    return r["predicted"] == r["truth"]


def verdict_right(r):
    """Whether the verdict itself is right (what the confidence is about)."""
    if r["predicted"] == "error":
        return False
    if r["group"] == "two":
        return r["predicted"] in r["truth_effects"]
    return r["predicted"] == r["truth"]


def _calibration(rows, folds=2):
    """Cross-fitted isotonic calibration: (reliability rows, ECE, final maps fitted on all)."""
    from bench.diagnosis.calibration import fit_isotonic, kind, reliability
    rows = [r for r in rows if r["predicted"] != "error"]
    kinds = sorted({kind(r["predicted"]) for r in rows})
    cal = np.zeros(len(rows))
    idx = np.arange(len(rows))
    for f in range(folds):
        test = idx % folds == f
        for k in kinds:
            tr = [i for i in idx[~test] if kind(rows[i]["predicted"]) == k]
            te = [i for i in idx[test] if kind(rows[i]["predicted"]) == k]
            if not te:
                continue
            if len(tr) < 3:
                for i in te:
                    cal[i] = rows[i]["raw_confidence"]
                continue
            xs, ps = fit_isotonic([rows[i]["raw_confidence"] for i in tr], [verdict_right(rows[i]) for i in tr])
            for i in te:
                cal[i] = float(np.interp(rows[i]["raw_confidence"], xs, ps))
    right = [verdict_right(r) for r in rows]
    table, ece = reliability(cal, right)
    raw_table, raw_ece = reliability([r["raw_confidence"] for r in rows], right)
    maps = {}
    for k in kinds:
        sel = [r for r in rows if kind(r["predicted"]) == k]
        if len(sel) >= 3:
            xs, ps = fit_isotonic([r["raw_confidence"] for r in sel], [verdict_right(r) for r in sel])
            maps[k] = {"raw": xs, "p": ps, "n": len(sel)}
    return {"table": table, "ece": ece, "raw_table": raw_table, "raw_ece": raw_ece,
            "folds": folds, "cases": len(rows)}, maps


def summarise(rows):
    """Per-group top-1, confusion of single effects, false attribution, two-effect, outside,
    weak-effect detection, parameter check and calibration."""
    labels = list(CLASSES) + ["unexplained", "error"]
    li = {c: i for i, c in enumerate(labels)}
    single = [r for r in rows if r["group"] in ("single", "none")]
    M = np.zeros((len(CLASSES), len(labels)), dtype=int)
    for r in single:
        M[li[r["truth"]], li[r["predicted"]]] += 1
    acc = {}
    for c in CLASSES:
        n = M[li[c]].sum()
        if n:
            acc[c] = float(M[li[c], li[c]] / n)
    sing_eff = [acc[c] for c in EFFECT_CLASSES if c in acc]
    none_rows = [r for r in rows if r["group"] == "none"]
    out = {"labels": labels, "confusion": M.tolist(), "per_class_accuracy": acc,
           "macro_top1_single": float(np.mean(sing_eff)) if sing_eff else float("nan"),
           "macro_top1": float(np.mean(list(acc.values()))) if acc else float("nan"),
           "none_cases": len(none_rows),
           "false_attribution_none": (float(np.mean([r["predicted"] not in ("none", "unexplained")
                                                     for r in none_rows])) if none_rows else float("nan")),
           "cases": len(rows), "groups": {}}
    for g in dict.fromkeys(list(GROUPS) + [r["group"] for r in rows]):
        rs = [r for r in rows if r["group"] == g]
        if rs:
            out["groups"][g] = {"cases": len(rs), "right": int(sum(correct(r) for r in rs)),
                                "rate": float(np.mean([correct(r) for r in rs]))}
    two = [r for r in rows if r["group"] == "two"]
    if two:
        out["two_effect"] = {"both_named": float(np.mean([correct(r) for r in two])),
                             "dominant_among_truth": float(np.mean([r["predicted"] in r["truth_effects"]
                                                                    for r in two])),
                             "cases": [{"case": r["case"], "truth": r["truth_effects"], "named": r.get("named", []),
                                        "predicted": r["predicted"]} for r in two]}
    outside = [r for r in rows if r["group"] == "outside"]
    if outside:
        per = {}
        for r in outside:
            e = r["truth_effects"][0]
            per.setdefault(e, {})
            per[e][r["predicted"]] = per[e].get(r["predicted"], 0) + 1
        out["outside"] = {"unexplained_rate": float(np.mean([r["predicted"] == "unexplained" for r in outside])),
                          "by_effect": per}
    # weak-effect detection: class x strength -> rate named right (strength 1 from the single group)
    det = {}
    for r in rows:
        if r["group"] in ("single", "weak") and r["truth"] in EFFECT_CLASSES:
            d = det.setdefault(r["truth"], {})
            key = f"{r['strength']:.2f}"
            n, k = d.get(key, (0, 0))
            d[key] = (n + 1, k + int(r["predicted"] == r["truth"]))
    out["detection"] = {c: {s: {"cases": n, "rate": k / n} for s, (n, k) in sorted(v.items())}
                        for c, v in det.items()}
    out["smallest_strength_detected_90"] = {
        c: next((float(s) for s, v in sorted(d.items(), key=lambda kv: float(kv[0])) if v["rate"] >= 0.9
                 and all(w["rate"] >= 0.9 for s2, w in d.items() if float(s2) >= float(s))), None)
        for c, d in out["detection"].items()}
    # chosen-model parameters on one-effect (and no-effect) rigs: within 5 % of the truth or flagged
    pc = [r for r in rows if r["group"] in ("single", "none") and r.get("parameters")]
    if pc:
        names = list(pc[0]["parameters"])
        out["parameters"] = {
            "cases": len(pc),
            "all_ok": float(np.mean([all(v["ok"] for v in r["parameters"].values()) for r in pc])),
            "per_parameter": {k: {"ok": float(np.mean([r["parameters"][k]["ok"] for r in pc if k in r["parameters"]])),
                                  "within_5pct": float(np.mean([abs(r["parameters"][k]["error"]) <= 0.05
                                                                for r in pc if k in r["parameters"]])),
                                  "flagged": float(np.mean([r["parameters"][k]["flagged"]
                                                            for r in pc if k in r["parameters"]]))}
                              for k in names}}
    cal, maps = _calibration(rows)
    out["calibration"] = cal
    out["_maps"] = maps
    out["seconds_per_case"] = float(np.median([r["seconds"] for r in rows])) if rows else float("nan")
    out["cpu_seconds_per_case"] = (float(np.median([r.get("cpu_seconds", float("nan")) for r in rows]))
                                   if rows else float("nan"))
    return out


def write_outputs(rows, summary, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    labels = summary["labels"]
    with open(out / "confusion.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["truth \\ predicted"] + labels)
        for c, row in zip(CLASSES, summary["confusion"]):
            w.writerow([c] + row)
    with open(out / "cases.csv", "w", newline="") as fh:
        keys = ["case", "group", "truth", "truth_effects", "strength", "predicted", "named", "confidence",
                "raw_confidence", "shrink", "true_effect_shrink", "remaining_share", "gap_before", "gap_after",
                "floor", "params_ok", "seconds", "cpu_seconds", "ambiguous_with", "error"]
        w = csv.DictWriter(fh, keys, extrasaction="ignore")
        w.writeheader()
        for r in sorted(rows, key=lambda r: r["case"]):
            w.writerow({**r, "ambiguous_with": " ".join(r.get("ambiguous_with", [])),
                        "truth_effects": "+".join(r["truth_effects"]), "named": "+".join(r.get("named", [])),
                        "params_ok": (all(v["ok"] for v in r["parameters"].values())
                                      if r.get("parameters") else "")})
    with open(out / "detection.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        strengths = sorted({s for d in summary["detection"].values() for s in d}, key=float)
        w.writerow(["class"] + [f"strength {s}" for s in strengths] + ["smallest strength detected at 90 %"])
        for c, d in summary["detection"].items():
            w.writerow([c] + [f"{d[s]['rate']:.2f} ({d[s]['cases']})" if s in d else "" for s in strengths]
                       + [summary["smallest_strength_detected_90"].get(c)])
    with open(out / "reliability.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["confidence bin", "cases", "mean confidence", "fraction right"])
        for t in summary["calibration"]["table"]:
            w.writerow([t["bin"], t["n"], f"{t['mean_confidence']:.3f}", f"{t['fraction_correct']:.3f}"])
    pub = {k: v for k, v in summary.items() if not k.startswith("_")}
    (out / "summary.json").write_text(json.dumps(pub, indent=2) + "\n")
    M = np.array(summary["confusion"], dtype=float)
    fig, ax = plt.subplots(figsize=(8, 6.5))
    ax.imshow(M / np.maximum(M.sum(axis=1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if M[i, j]:
                ax.text(j, i, int(M[i, j]), ha="center", va="center", fontsize=9)
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=9)
    ax.set_yticks(range(len(CLASSES)), CLASSES, fontsize=9)
    ax.set_xlabel("predicted")
    ax.set_ylabel("withheld effect")
    ax.set_title(f"Blind test, one effect or none: macro top-1 {summary['macro_top1']:.2f}, "
                 f"false attribution {summary['false_attribution_none']:.2f}", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "confusion.svg")
    plt.close(fig)


def write_markdown(summary, out, title="Blind test of the diagnosis", preface=""):
    """RECORD.md: the campaign's tables as Markdown (groups, confusion, detection, calibration, parameters)."""
    s = summary
    L = [f"# {title}", "", preface, "",
         f"{s['cases']} cases; {s['cpu_seconds_per_case']:.1f} s CPU per case (median), "
         f"{s['seconds_per_case']:.1f} s wall per case in its worker (2 workers on a shared 2-core machine).", "",
         "## Per group", "", "| group | cases | right | rate | what counts as right |", "|---|---|---|---|---|"]
    what = {"single": "the withheld class named", "none": "`none`",
            "two": "both withheld effects named (`effects`)", "outside": "`unexplained`",
            "weak": "the withheld class named (strength 0.25-0.75)"}
    for g, v in s["groups"].items():
        L.append(f"| {g} | {v['cases']} | {v['right']} | {v['rate']:.2f} | "
                 f"{what.get(g, 'both named' if g == 'two' else 'the first withheld effect named')} |")
    L += ["", f"- macro top-1 over the nine single-effect classes: **{s['macro_top1_single']:.2f}**",
          f"- false attribution on {s['none_cases']} no-effect rigs (a class named): "
          f"**{s['false_attribution_none']:.3f}**"]
    if "two_effect" in s:
        L.append(f"- two effects: both named **{s['two_effect']['both_named']:.2f}**; the dominant one among the "
                 f"withheld pair {s['two_effect']['dominant_among_truth']:.2f}")
    if "outside" in s:
        L.append(f"- effects outside the classes called `unexplained`: **{s['outside']['unexplained_rate']:.2f}** "
                 f"({', '.join(f'{k}: {v}' for k, v in s['outside']['by_effect'].items())})")
    if "parameters" in s:
        L.append(f"- chosen model's recalibrated parameters within 5 % of the truth or flagged, on one-effect and "
                 f"no-effect rigs: **{s['parameters']['all_ok']:.2f}** of {s['parameters']['cases']} cases (all "
                 f"eleven parameters of a case)")
    L += ["", "## Single effects and no-effect rigs: confusion", "",
          "| withheld \\ named | " + " | ".join(s["labels"]) + " |", "|---" * (len(s["labels"]) + 1) + "|"]
    for c, row in zip(CLASSES, s["confusion"]):
        L.append(f"| {c} | " + " | ".join(str(v) if v else "." for v in row) + " |")
    strengths = sorted({k for d in s["detection"].values() for k in d}, key=float)
    L += ["", "## Weak effects: detection rate by strength", "",
          "Strength scales each effect towards off (see bench/apps/blindtest.py); 1.00 is the single group.", "",
          "| class | " + " | ".join(strengths) + " | smallest strength detected at >= 90 % |",
          "|---" * (len(strengths) + 2) + "|"]
    for c, d in s["detection"].items():
        L.append(f"| {c} | " + " | ".join(f"{d[k]['rate']:.2f} ({d[k]['cases']})" if k in d else "-" for k in strengths)
                 + f" | {s['smallest_strength_detected_90'].get(c) or 'not reached'} |")
    cal = s["calibration"]
    L += ["", "## Calibrated confidence: reliability", "",
          f"Confidence is the raw score mapped by an isotonic regression per verdict kind (effect named, "
          f"parameter_error, none, unexplained), fitted on this campaign; the table is cross-fitted "
          f"({cal['folds']} folds: each case scored by the map fitted on the other fold). "
          f"Expected calibration error **{cal['ece']:.3f}** (raw score: {cal['raw_ece']:.3f}).", "",
          "| confidence | verdicts | mean confidence | fraction right |", "|---|---|---|---|"]
    for t in cal["table"]:
        L.append(f"| {t['bin']} | {t['n']} | {t['mean_confidence']:.2f} | {t['fraction_correct']:.2f} |")
    if "parameters" in s:
        L += ["", "## Chosen model's parameters against the truth (one-effect and no-effect rigs)", "",
              "| parameter | within 5 % | flagged | within 5 % or flagged |", "|---|---|---|---|"]
        for k, v in s["parameters"]["per_parameter"].items():
            L.append(f"| {k} | {v['within_5pct']:.2f} | {v['flagged']:.2f} | {v['ok']:.2f} |")
    if "two_effect" in s:
        L += ["", "## Two-effect cases", "", "| case | withheld | named | verdict |", "|---|---|---|---|"]
        for c in s["two_effect"]["cases"]:
            L.append(f"| {c['case']} | {' + '.join(c['truth'])} | {' + '.join(c['named']) or '-'} | {c['predicted']} |")
    (Path(out) / "RECORD.md").write_text("\n".join(L) + "\n", encoding="utf-8")


def blindtest(per_effect=10, seed=0, out="out/blindtest", workers=2, classes=EFFECT_CLASSES, progress=True,
              groups=GROUPS, n_none=40, n_two=12, n_outside=12, per_weak=3, calibrate=False, keep=False,
              emulator="bench"):
    """Run (or resume) the campaign; returns the summary dict (and writes it into out).

    ``emulator``: "bench" (this module's cases) or "independent" (the cases and
    groups of bench.independent_emulator.cases).
    """
    from bench.progress import Progress

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = emulator_module(emulator).plan(per_effect, n_none, n_two, n_outside, per_weak, seed, groups, classes)
    stream_path = out / "cases.jsonl"
    rows = []
    if stream_path.exists():
        ids = {j[0] for j in jobs}
        for line in stream_path.read_text().splitlines():
            try:
                r = json.loads(line)
            except ValueError:
                continue
            if r.get("case") in ids:
                rows.append(r)
    done = {r["case"] for r in rows}
    todo = [j for j in jobs if j[0] not in done]
    os.environ["NUMBA_NUM_THREADS"] = "1"
    with open(stream_path, "a", encoding="utf-8") as stream, \
            ProcessPoolExecutor(max_workers=workers) as pool, \
            Progress(total=len(jobs), desc="blind test", unit="case", enabled=progress) as bar:
        bar.update(len(rows))
        futs = [pool.submit(run_case, *j, str(out / "cases" / j[0]), keep, emulator) for j in todo]
        for f in as_completed(futs):
            r = f.result()
            rows.append(r)
            stream.write(json.dumps(r, default=float) + "\n")
            stream.flush()
            bar.set_postfix(right=f"{sum(correct(x) for x in rows)}/{len(rows)}")
            bar.update(1)
    summary = summarise(rows)
    write_outputs(rows, summary, out)
    write_markdown(summary, out)
    if calibrate:
        from bench.diagnosis.calibration import TABLE_FILE
        TABLE_FILE.write_text(json.dumps({"source": str(stream_path), "cases": len(rows),
                                          "maps": summary["_maps"]}, indent=1) + "\n")
    return summary
