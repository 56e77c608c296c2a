#!/usr/bin/env python3
"""kill -9 campaign of tests/test_faults.py, N tries per writing command (default 20).

    python tools/fault_injection.py                 # all commands, 20 tries each
    python tools/fault_injection.py -n 5 record sweep
    python tools/fault_injection.py --seed 3 --json counts.json

For each command: tries (half at a random point of the run, half just after the
command first touches its destination), how many runs were killed or had already
finished, how many left every output set complete and consistent or absent
(survived) and how many did not (lost), with the first problems.  Exit status 1
if any set was lost.
"""
import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import test_faults as tf  # noqa: E402  (the campaign and its invariants live with the tests)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("commands", nargs="*", metavar="COMMAND",
                    help=f"any of {', '.join(tf.TARGETS)} (default all)")
    ap.add_argument("-n", "--tries", type=int, default=20)
    ap.add_argument("--seed", type=int, default=tf.SEED)
    ap.add_argument("--json", default=None, help="also write the counts here")
    args = ap.parse_args(argv)
    unknown = [c for c in args.commands if c not in tf.TARGETS]
    if unknown:
        ap.error(f"unknown command(s) {', '.join(unknown)}; choose from {', '.join(tf.TARGETS)}")
    args.commands = args.commands or list(tf.TARGETS)
    results = {}
    with tempfile.TemporaryDirectory(prefix="faults-") as tmp:
        base = Path(tmp)
        print(f"{'command':10s} {'tries':>5s} {'killed':>6s} {'finished':>8s} {'survived':>8s} "
              f"{'lost':>4s} {'wall s':>7s}", flush=True)
        for name in args.commands:
            t0 = time.monotonic()
            res = tf.campaign(name, args.tries, base, seed=args.seed)
            res["wall_s"] = round(time.monotonic() - t0, 1)
            results[name] = res
            print(f"{name:10s} {res['tries']:5d} {res['killed']:6d} {res['finished']:8d} "
                  f"{res['survived']:8d} {res['lost']:4d} {res['wall_s']:7.1f}", flush=True)
            for p in res["problems"][:5]:
                print(f"    {p}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 1 if any(r["lost"] or r["problems"] for r in results.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
