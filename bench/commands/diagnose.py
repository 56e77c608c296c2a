"""python -m bench diagnose: where the sim-to-real gap lies and which effect causes it."""

NAME = "diagnose"
HELP = ("diagnose recorded traces against the nominal rig: which unmodelled effect, "
        "where the gap lies, how far it shrinks (fit on all but the last trace, judge on the last)")

#: traces larger than this are refused before reading (the windows are capped anyway)
MAX_TRACE_BYTES = 400 * 1024 * 1024


def add_arguments(p):
    p.add_argument("traces", nargs="+", help="recorded traces (docs/FORMAT.md), same rig")
    p.add_argument("--rig", default=None, help="nominal rig TOML (default: the shipped nominal)")
    p.add_argument("--out", default="out/diagnosis", metavar="DIR",
                   help="output folder for diagnosis.json and report.html (default out/diagnosis)")
    p.add_argument("--jobs", type=int, default=None,
                   help="threads for the parallel replays (default: all cores)")
    p.add_argument("--export", default=None, metavar="RIG.toml",
                   help="also write the diagnosed model (recalibrated parameters and the named "
                        "effects with their fitted values) as a rig TOML for run/record --rig")
    p.add_argument("--no-second", action="store_true", help="no forward selection of a second effect")


def summary(result):
    eff = result["effect"]
    if result.get("effects") and len(result["effects"]) > 1:
        eff = " + ".join(s["effect"] for s in result["effects"])
    lines = [f"effect: {eff} (confidence {result['confidence']:.2f})"]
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
    for f in result.get("findings", []):
        lines.append("finding: " + f)
    lines.append(result["summary"])
    return "\n".join(lines)


def _check_inputs(args):
    import os

    from hydroservo.errors import BenchError
    for p in args.traces:
        try:
            size = os.path.getsize(p)
        except OSError:
            continue  # read_trace names the problem
        if size > MAX_TRACE_BYTES:
            raise BenchError(f"{p}: {size / 2**20:.0f} MB is more than the {MAX_TRACE_BYTES / 2**20:.0f} MB "
                             f"the diagnosis reads; cut it first (e.g. `head -n 600001 {p} > part.csv` "
                             f"keeps the first 20 min at 500 Hz)")
    if args.jobs is not None and args.jobs < 1:
        raise BenchError(f"--jobs {args.jobs}: must be >= 1")
    if args.export is not None:
        from pathlib import Path
        e = Path(args.export)
        if e.is_dir():
            raise BenchError(f"--export {e}: is a directory (give a file name such as rig.toml)")
        if not e.parent.exists() or not os.access(e.parent if str(e.parent) else ".", os.W_OK):
            raise BenchError(f"--export {e}: cannot write into {e.parent or '.'}")


def run(args):
    import shutil
    import sys

    from bench.diagnosis.diagnose import diagnose
    from bench.diagnosis.report import prepare_output, write
    from bench.progress import Progress, note
    from bench.traces import read_trace

    _check_inputs(args)
    tmp = prepare_output(args.out)          # before any computation: a bad --out fails at once
    try:
        traces = [read_trace(p) for p in args.traces]
        with Progress(total=24, desc="diagnose", unit="stage") as bar:
            def say(msg):
                note("  " + msg, 1)
                bar.update(1)
            result = diagnose(traces, args.rig, progress=say, jobs=args.jobs, second=not args.no_second)
            js, rep = write(result, args.out, tmp=tmp, export=args.export)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(summary(result))
    print(f"diagnosis: {js}\nreport:    {rep}" + (f"\nrig:       {args.export}" if args.export else "")
          + f"\n({result['seconds']:.1f} s)")
    sys.stdout.flush()
    return 0
