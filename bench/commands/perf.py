"""python -m bench perf: speed of the FMI loop against the same loop in process."""
NAME = "perf"
HELP = ("time a 10 s position-tracking run: the 3-FMU loop through fmpy (real-time factor, "
        "us per doStep of each FMU) against the core's loops in process")


def add_arguments(p):
    p.add_argument("--repeats", type=int, default=5, help="repeats per figure (median; default 5)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated time, s (default 10)")
    p.add_argument("--rig", default=None, help="rig TOML (default: the shipped nominal rig)")
    p.add_argument("--fmu-dir", default=None, help="directory of the FMUs (default: build/fmus)")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    from bench.experiment.options import add_plugin_arguments
    add_plugin_arguments(p)


def run(args):
    import json

    from hydroservo.errors import BenchError
    from hydroservo.rig import load_rig

    from bench.benchmarks.perf import measure, report
    from bench.fmi.freshness import ensure_fmus

    if args.repeats < 1:
        raise BenchError(f"--repeats {args.repeats} must be >= 1")
    from bench.experiment.options import plugin_fmus
    fmus, maps = plugin_fmus(args)
    rig = load_rig(args.rig)
    fmu_dir = ensure_fmus(args.fmu_dir)
    res = measure(repeats=args.repeats, rig=rig, fmu_dir=fmu_dir, duration=args.duration,
                  fmus=fmus, maps=maps)
    for line in report(res):
        print(line)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(res, fh, indent=2)
            fh.write("\n")
    return 0
