"""python -m bench check: run the scenarios through the FMUs and tube-check
every stored variable against its reference (bench/verify/references)."""

NAME = "check"
HELP = ("run every scenario that has a reference through the FMUs (fmpy) and compare "
        "with the reference in csv-compare tubes; exit status 1 on any failure")

#: Cases of --fast: short runs covering the force law, the position law, the
#: P law and the open loop (a few seconds in all).
FAST = ("force_sine_20hz", "position_sine_8.5hz", "step_rise_0.15s_p")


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


def _fmt(v, unit=""):
    if v != v:  # nan
        return "-"
    if v in (float("inf"), float("-inf")):
        return "inf"
    return f"{v:.3g}{unit}"


def print_table(results, failures_only=False, out=None):
    """The check results as a table."""
    import sys
    out = out or sys.stdout
    head = (f"{'reference':24s} {'segment':22s} {'var':4s} {'max excursion':>14s} "
            f"{'tube +-dy':>10s} {'rel':>7s} {'outside':>8s}  result")
    print(head, file=out)
    print("-" * len(head), file=out)
    for r in results:
        if failures_only and r.passed:
            continue
        t = r.tube
        rel = t.relative_excursion
        print(f"{r.reference:24s} {r.segment:22s} {t.variable:4s} {_fmt(t.max_excursion):>14s} "
              f"{_fmt(t.half_width):>10s} {_fmt(rel):>7s} {100 * t.share_outside:7.2f}%  "
              f"{'pass' if t.passed else 'FAIL'}{('  ' + t.note) if t.note else ''}", file=out)


def run(args):
    from pathlib import Path

    from hydroservo.errors import BenchError

    from bench.verify import reference as R
    from bench.verify import tube

    directory = Path(args.dir) if args.dir else R.REFERENCE_DIR
    stored = R.stored_references(directory)
    if not stored:
        raise BenchError(f"no references in {directory} (python -m bench reference --regenerate)")
    if args.only:
        names = args.only
        missing = [n for n in names if n not in stored]
        if missing:
            raise BenchError(f"no stored reference for {', '.join(missing)} "
                             f"(stored: {', '.join(stored)})")
    elif args.fast:
        names = [n for n in FAST if n in stored]
    else:
        names = stored
    if args.in_process:
        runner = tube.in_process_runner
        label = "in-process RK4 (hydroservo.closed_loop.simulate)"
    else:
        try:
            from bench.fmi import master  # noqa: F401  (written alongside; import lazily)
        except ImportError as exc:
            raise BenchError(f"bench.fmi.master is not available ({exc}); use --in-process") from None
        fmu_dir = args.fmu_dir

        def runner(case):
            return tube.fmu_runner(case, fmu_dir)
        label = f"FMUs via fmpy (bench.fmi.master, {fmu_dir or 'build/fmus'})"
    print(f"checking {len(names)} reference(s) against {label}", flush=True)
    rel_tol = tube.REL_TOL if args.rel_tol is None else args.rel_tol
    if not rel_tol >= 0:
        raise BenchError(f"--rel-tol {args.rel_tol!r} must be >= 0")
    results = tube.check_scenarios(names, runner, directory,
                                   progress=lambda n: print(f"  ran {n}", flush=True),
                                   rel_tol=rel_tol)
    print()
    print_table(results, args.failures_only)
    failed = [r for r in results if not r.passed]
    n_ref_failed = len({r.reference for r in failed})
    print(f"\n{len(results) - len(failed)}/{len(results)} variable checks passed; "
          f"{n_ref_failed} of {len(names)} reference(s) failed")
    return 1 if failed else 0
