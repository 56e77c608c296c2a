"""python -m bench diagnose: where the sim-to-real gap lies and which effect causes it."""

NAME = "diagnose"
HELP = ("diagnose recorded traces against the nominal rig: which unmodelled effect, "
        "where the gap lies, how far it shrinks (fit on all but the last trace, judge on the last)")


def add_arguments(p):
    p.add_argument("traces", nargs="+", help="recorded traces (shared/data/FORMAT.md), same rig")
    p.add_argument("--rig", default=None, help="nominal rig TOML (default: the shipped nominal)")
    p.add_argument("--out", required=True, help="output folder for diagnosis.json and report.html")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def summary(result):
    lines = [f"effect: {result['effect']} (confidence {result['confidence']:.2f})"]
    if result["ambiguous_with"]:
        lines.append("ambiguous with: " + ", ".join(a["effect"] for a in result["ambiguous_with"]))
    s = result["shrink"]
    lines.append(f"held-out gap above noise floor: {result['gap_before']['excess']:.3f} -> "
                 f"{result['gap_after']['excess']:.3f} (shrink {s['overall']:.2f})")
    w = result["where"]
    top_sig = max(w["signals"], key=w["signals"].get)
    top_band = max(w["bands"], key=w["bands"].get)
    lines.append(f"where: mostly {top_sig} ({100 * w['signals'][top_sig]:.0f} %), band {top_band} "
                 f"({100 * w['bands'][top_band]:.0f} %)"
                 + (", regimes " + ", ".join(w["regimes"]) if w["regimes"] else ""))
    lines.append(result["summary"])
    return "\n".join(lines)


def run(args):
    import sys

    from bench.diagnosis.diagnose import diagnose
    from bench.diagnosis.report import write
    from bench.traces import read_trace

    traces = [read_trace(p) for p in args.traces]
    say = None if args.quiet else (lambda m: print(f"  {m}", file=sys.stderr, flush=True))
    result = diagnose(traces, args.rig, progress=say)
    js, rep = write(result, args.out)
    print(summary(result))
    print(f"diagnosis: {js}\nreport:    {rep}\n({result['seconds']:.1f} s)")
    return 0
