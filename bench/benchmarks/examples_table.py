"""The diagnosis on the shared example rigs, as the markdown table of docs/blindtest/README.md.

    python -m bench.benchmarks.examples_table [--examples DIR] [--jobs 2] [--out DIR]

Runs ``diagnose`` on ``DIR/E/excite.csv`` (fitted) and ``DIR/E/check.csv``
(held out) for every folder E and prints, per example: the verdict, the
effects of the forward selection, the confidence (calibrated and raw), the
held-out shrink, the chosen candidate, the flagged recalibration parameters
and the CPU and wall time of the call, then the load average.  Exit status 1
when a verdict differs from the folder's name.
"""
import argparse
import os
import sys
import time
from pathlib import Path

__all__ = ["run_examples", "markdown", "main"]


def run_examples(folder, jobs=2, out=None):
    """[{example, verdict, ...}] for every example folder under ``folder``."""
    from bench.diagnosis.diagnose import diagnose
    from bench.diagnosis.report import write
    from bench.traces import read_trace
    rows = []
    for ex in sorted(p for p in Path(folder).iterdir() if (p / "excite.csv").is_file()):
        traces = [read_trace(ex / "excite.csv"), read_trace(ex / "check.csv")]
        res = diagnose(traces, jobs=jobs)
        if out is not None:
            write(res, Path(out) / ex.name)
        flagged = [f"{k} {100 * v['change']:+.0f} %" for k, v in res["parameters"].items()
                   if v["role"] == "recalibrated" and v["flags"] and v.get("change") is not None]
        rows.append({"example": ex.name, "verdict": res["effect"],
                     "effects": [s["effect"] for s in res["effects"]],
                     "confidence": res["confidence"], "raw": res["raw_confidence"],
                     "shrink": res["shrink"]["overall"], "model": res["model"]["name"],
                     "flagged": flagged, "cpu": res["cpu_seconds"], "wall": res["seconds"]})
    return rows


def markdown(rows):
    """The table (one line per example)."""
    lines = ["| example | verdict | effects (forward selection) | chosen model | confidence (raw) | "
             "held-out shrink | flagged parameters | CPU s | wall s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['example']} | {r['verdict']} | {' + '.join(r['effects']) or '-'} | {r['model']} | "
                     f"{r['confidence']:.2f} ({r['raw']:.2f}) | {r['shrink']:.2f} | "
                     f"{', '.join(r['flagged']) or '-'} | {r['cpu']:.1f} | {r['wall']:.1f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bench.benchmarks.examples_table", description=__doc__.split("\n")[0])
    here = Path(__file__).resolve().parents[2]
    ap.add_argument("--examples", default=str(here.parent / "shared" / "data" / "examples"),
                    help="folder of example rigs (default ../shared/data/examples)")
    ap.add_argument("--jobs", type=int, default=2, help="threads per diagnosis")
    ap.add_argument("--out", default=None, help="also write diagnosis.json and report.html per example here")
    a = ap.parse_args(argv)
    if not Path(a.examples).is_dir():
        print(f"examples_table: no folder {a.examples}", file=sys.stderr)
        return 2
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rows = run_examples(a.examples, a.jobs, a.out)
    print(markdown(rows))
    right = sum(r["verdict"] == r["example"] for r in rows)
    print(f"\n{right} of {len(rows)} named; {time.perf_counter() - t0:.0f} s wall in all; "
          f"load average {load0[0]:.1f} before, {os.getloadavg()[0]:.1f} after")
    return 0 if right == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
