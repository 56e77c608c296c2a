"""python -m bench check: run the scenarios through the FMUs and tube-check
every stored variable against its reference (bench/verify/references)."""

NAME = "check"
HELP = ("run every scenario that has a reference through the FMUs (fmpy) and compare "
        "with the reference in csv-compare tubes; exit status 1 on any failure")

from bench.verify.fast import FAST  # noqa: E402  (no numerics: the help names the cases)


def add_arguments(p):
    p.add_argument("--only", nargs="+", default=None, metavar="NAME",
                   help="only these references (names as in python -m bench reference)")
    p.add_argument("--fast", action="store_true", help=f"only the fast subset: {', '.join(FAST)}")
    p.add_argument("--in-process", action="store_true",
                   help="run hydroservo.closed_loop.simulate instead of the FMUs")
    p.add_argument("--fmu-dir", default=None, help="directory of the FMUs (default build/fmus)")
    p.add_argument("--dir", default=None, help="reference directory (default bench/verify/references)")
    p.add_argument("--failures-only", action="store_true", help="print only the failing rows")
    p.add_argument("--rel-tol", type=float, default=None,
                   help="relative tube tolerance in time and value (default 0.002, csv-compare); "
                        "the absolute floors stay")
    from bench.experiment.options import add_plugin_arguments
    add_plugin_arguments(p)


def run(args):
    from pathlib import Path

    from hydroservo.errors import BenchError

    from bench.verify import check, tube
    from bench.verify import reference as refmod

    directory = Path(args.dir) if args.dir else refmod.REFERENCE_DIR
    names = check.select(directory, args.only, args.fast)
    from bench.experiment.options import plugin_fmus
    fmus, maps = plugin_fmus(args)
    if args.in_process:
        if fmus:
            raise BenchError("--in-process runs the core; it cannot run --controller-fmu/--plant-fmu")
        runner = check.in_process_runner
        label = "in-process RK4 (hydroservo.closed_loop.simulate)"
    else:
        fmu_dir = args.fmu_dir

        def runner(case):
            return check.fmu_runner(case, fmu_dir, fmus=fmus, maps=maps)
        label = f"FMUs via fmpy (bench.fmi.loop, {fmu_dir or 'build/fmus'})"
        if fmus:
            label += "; plug-in " + ", ".join(f"{r} {p}" for r, p in fmus.items())
    print(f"checking {len(names)} reference(s) against {label}", flush=True)
    rel_tol = tube.REL_TOL if args.rel_tol is None else args.rel_tol
    if not rel_tol >= 0:
        raise BenchError(f"--rel-tol {args.rel_tol!r} must be >= 0")
    results = check.check_scenarios(names, runner, directory,
                                    progress=lambda n: print(f"  ran {n}", flush=True),
                                    rel_tol=rel_tol)
    print()
    check.print_table(results, args.failures_only)
    print("\n" + check.summary(results, names))
    return 1 if any(not r.passed for r in results) else 0
