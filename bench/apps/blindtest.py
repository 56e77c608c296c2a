"""The blind test of the diagnosis: emulated rigs with a withheld effect.

Each case draws a rig from the emulator: one effect (or none) with a size
drawn within its documented range, +-1..3 % nuisance tolerance on every
nominal parameter, sensor noise and 16-bit quantisation; it records a
training trace (``excite``) and a held-out trace with a different
excitation (``check``) as trace files, and runs the diagnosis on those files
alone.  The effect settings are kept in a separate file the diagnosis never
reads.  Cases run in parallel in a process pool.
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
from bench.emulator import EFFECTS

CLASSES = ALL_EFFECTS
#: effect parameters drawn log-uniformly (they span decades)
_LOG = {("leakage", "C")}
#: parameter_error: magnitudes drawn away from the tolerance band
_PARAM_ERROR = {"c_scale": (0.12, 0.35), "beta_scale": (0.12, 0.35), "c_skew": (0.0, 0.15)}


def draw_effect(name, rng):
    """Effect settings of one case: sizes uniform within the documented range."""
    if name == "none":
        return {}
    eff = EFFECTS[name]
    params = {}
    for p in eff.parameters:
        if name == "parameter_error":
            if p.name in _PARAM_ERROR:
                lo, hi = _PARAM_ERROR[p.name]
                mag = rng.uniform(lo, hi)
                params[p.name] = float(np.clip(1.0 + rng.choice([-1.0, 1.0]) * mag, p.lo, p.hi))
            else:
                params[p.name] = 1.0
        elif p.lo == p.hi or (name == "valve_dynamics" and p.name == "rate"):
            params[p.name] = p.default
        elif (name, p.name) in _LOG:
            params[p.name] = float(math.exp(rng.uniform(math.log(p.lo), math.log(p.hi))))
        elif name == "sensor_delay":
            params[p.name] = float(rng.integers(int(p.lo), int(p.hi) + 1))
        else:
            params[p.name] = float(rng.uniform(p.lo, p.hi))
    return {name: params}


def make_case(case_id, effect, seed, folder):
    """Record the two traces of one case into folder; returns the truth record."""
    from hydroservo.rig import nominal_rig

    from bench.emulator import RigEmulator, Sensors
    from bench.recording import write_record
    from bench.experiment.scenarios import get_scenario

    rng = np.random.default_rng(seed)
    rig = nominal_rig()
    effects = draw_effect(effect, rng)
    jitter = float(rng.uniform(0.01, 0.03))
    emu = RigEmulator(rig, effects, Sensors.for_rig(rig), seed=int(rng.integers(1 << 31)), jitter=jitter)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in ("excite", "check"):
        sc = get_scenario(name)
        rec = emu.run(sc)
        path = folder / f"{name}.csv"
        write_record(path, rec, rig, sc)
        paths.append(str(path))
    truth = {"case": case_id, "effect": effect, "settings": emu.describe()}
    (folder / "withheld.json").write_text(json.dumps(truth, indent=2, default=float) + "\n")
    return paths


def run_case(case_id, effect, seed, folder):
    """Make and diagnose one case (in a worker process)."""
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from bench.diagnosis.diagnose import diagnose
    from bench.traces import read_trace

    t0 = time.perf_counter()
    paths = make_case(case_id, effect, seed, Path(folder))
    try:
        res = diagnose([read_trace(p) for p in paths])
    except Exception as exc:  # recorded, not lost
        return {"case": case_id, "truth": effect, "predicted": "error", "error": repr(exc),
                "seconds": time.perf_counter() - t0}
    rank = {e["effect"]: e for e in res["ranking"]}
    true_shrink = None
    if effect in rank:
        true_shrink = rank[effect]["shrink"]
    elif effect == "none":
        true_shrink = None
    return {"case": case_id, "truth": effect, "predicted": res["effect"],
            "confidence": res["confidence"], "shrink": res["shrink"]["overall"],
            "true_effect_shrink": true_shrink,
            "ambiguous_with": [a["effect"] for a in res["ambiguous_with"]],
            "gap_before": res["gap_before"]["excess"], "gap_after": res["gap_after"]["excess"],
            "floor": res["noise_floor"]["gap"], "seconds": time.perf_counter() - t0}


def summarise(rows):
    """Confusion matrix, per-class accuracy, false attribution, shrinks."""
    labels = list(CLASSES) + ["unexplained", "error"]
    idx = {c: i for i, c in enumerate(labels)}
    M = np.zeros((len(CLASSES), len(labels)), dtype=int)
    for r in rows:
        M[idx[r["truth"]], idx[r["predicted"]]] += 1
    acc = {}
    for c in CLASSES:
        n = M[idx[c]].sum()
        acc[c] = float(M[idx[c], idx[c]] / n) if n else float("nan")
    valid = [a for a in acc.values() if not math.isnan(a)]
    none_rows = [r for r in rows if r["truth"] == "none"]
    false_attr = (float(np.mean([r["predicted"] not in ("none", "unexplained") for r in none_rows]))
                  if none_rows else float("nan"))
    shrink = {}
    for c in CLASSES:
        if c == "none":
            continue
        rs = [r for r in rows if r["truth"] == c]
        if rs:
            ts = [r["true_effect_shrink"] for r in rs if r["true_effect_shrink"] is not None]
            shrink[c] = {"median_shrink": float(np.median([r["shrink"] for r in rs])),
                         "median_true_effect_shrink": float(np.median(ts)) if ts else float("nan")}
    return {"labels": labels, "confusion": M.tolist(), "per_class_accuracy": acc,
            "macro_top1": float(np.mean(valid)) if valid else float("nan"),
            "false_attribution_none": false_attr, "shrink": shrink,
            "seconds_per_case": float(np.median([r["seconds"] for r in rows])) if rows else float("nan"),
            "cases": len(rows)}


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
        keys = ["case", "truth", "predicted", "confidence", "shrink", "true_effect_shrink",
                "gap_before", "gap_after", "floor", "seconds", "ambiguous_with", "error"]
        w = csv.DictWriter(fh, keys, extrasaction="ignore")
        w.writeheader()
        for r in sorted(rows, key=lambda r: r["case"]):
            w.writerow({**r, "ambiguous_with": " ".join(r.get("ambiguous_with", []))})
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    M = np.array(summary["confusion"], dtype=float)
    fig, ax = plt.subplots(figsize=(8, 6.5))
    ax.imshow(M / np.maximum(M.sum(axis=1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if M[i, j]:
                ax.text(j, i, int(M[i, j]), ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(CLASSES)), CLASSES, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("withheld effect")
    ax.set_title(f"Blind test: macro top-1 {summary['macro_top1']:.2f}, "
                 f"false attribution {summary['false_attribution_none']:.2f}")
    fig.tight_layout()
    fig.savefig(out / "confusion.png", dpi=110)
    plt.close(fig)


def blindtest(per_effect=10, seed=0, out="out/blindtest", workers=2, classes=CLASSES, progress=True):
    """Run the campaign; returns the summary dict (and writes it into out)."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    ss = np.random.SeedSequence(seed)
    seeds = ss.generate_state(per_effect * len(classes))
    k = 0
    for c in classes:
        for i in range(per_effect):
            case_id = f"{c}-{i:03d}"
            jobs.append((case_id, c, int(seeds[k]), str(out / "cases" / case_id)))
            k += 1
    rows = []
    stream = open(out / "cases.jsonl", "w", encoding="utf-8")  # each result as it arrives
    with stream, ProcessPoolExecutor(max_workers=workers) as pool:
        futs = [pool.submit(run_case, *j) for j in jobs]
        bar = tqdm(total=len(futs), desc="blind test", unit="case", disable=not progress)
        for f in as_completed(futs):
            r = f.result()
            rows.append(r)
            stream.write(json.dumps(r, default=float) + "\n")
            stream.flush()
            ok = sum(x["predicted"] == x["truth"] for x in rows)
            bar.set_postfix(correct=f"{ok}/{len(rows)}")
            bar.update(1)
        bar.close()
    summary = summarise(rows)
    write_outputs(rows, summary, out)
    return summary
