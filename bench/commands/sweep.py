"""python -m bench sweep: a parameter study from a TOML spec (bench.sweep)."""

NAME = "sweep"
HELP = "run a parameter study (TOML spec) on a Dask cluster; results.csv, figures, report.md"


def add_arguments(p):
    p.add_argument("spec", help="sweep spec TOML (e.g. bench/sweep/specs/paper_sensitivity.toml); "
                                "layout and limits: bench/sweep/spec.py")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (results.csv, spec.toml, figures, report.md); "
                        "default: out/NAME/ with NAME the spec's [sweep] name")
    p.add_argument("--scheduler", default=None,
                   help="address of a running dask scheduler, e.g. tcp://HOST:8786 "
                        "(default: a LocalCluster of worker processes)")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    p.add_argument("--resume", action="store_true",
                   help="complete an interrupted sweep: run only the case ids missing in results.csv")
    p.add_argument("--chunk", type=int, default=None,
                   help="cases per task (one simulate_batch call); default: the spec's, or 16")
    p.add_argument("--in-process", action="store_true", help="run without Dask, in this process")
    p.add_argument("--no-progress", action="store_true", help="no progress line (also -q)")


def run(args):
    from pathlib import Path

    from hydroservo.errors import BenchError

    from bench.sweep import load_spec, run_sweep, summary_line
    from bench.sweep.run import check_out_dir
    from bench.sweep.spec import MAX_CHUNK

    if args.chunk is not None and not 1 <= args.chunk <= MAX_CHUNK:
        raise BenchError(f"sweep: --chunk {args.chunk} must be between 1 and {MAX_CHUNK}")
    if args.workers < 1:
        raise BenchError(f"sweep: --workers {args.workers} must be >= 1")
    spec = load_spec(args.spec)
    out = check_out_dir(Path(args.out) if args.out else Path("out") / spec.name)
    res = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers,
                    resume=args.resume, chunk=args.chunk, in_process=args.in_process,
                    progress=not args.no_progress)
    print(summary_line(res))
    if res.report is not None:
        print(f"report:   {res.report}")
    if res.interrupted:
        print(f"interrupted: complete it with --resume --out {res.out}", flush=True)
        return res.status or 130
    return 0
