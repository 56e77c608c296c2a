"""python -m bench plot: a figure of any trace (the bench's or a user's)."""
from pathlib import Path

NAME = "plot"
HELP = "plot columns of a trace CSV (.csv or .csv.gz, docs/FORMAT.md) as PNG or SVG"


def add_arguments(p):
    p.add_argument("trace", metavar="TRACE.csv", help="trace to plot (docs/FORMAT.md)")
    p.add_argument("--vars", default=None, metavar="x,x_ref,...",
                   help="comma-separated columns (default: those of x, x_ref, F, F_ref, p1, p2, u "
                        "the trace has); columns of one unit share a panel")
    p.add_argument("--out", default="out", metavar="DIR|FILE.png|FILE.svg",
                   help="output directory (default: out/, file TRACE.png), or the figure file "
                        "itself ending in .png or .svg")
    p.add_argument("--format", choices=["png", "svg"], default="png",
                   help="figure format when --out is a directory (default png)")


def figure_path(trace, out, fmt):
    """The figure file for ``--out`` (a directory or a .png/.svg file)."""
    out = Path(out)
    if out.suffix.lower() in (".png", ".svg"):
        return out
    stem = Path(trace).name
    for suffix in (".gz", ".csv"):
        if stem.endswith(suffix):
            stem = stem[:-len(suffix)]
    return out / f"{stem}.{fmt}"


def run(args):
    from hydroservo.errors import BenchError

    from bench.outputs import check_file
    from bench.plots import plot_trace
    from bench.traces import read_trace

    variables = None
    if args.vars is not None:
        variables = [v.strip() for v in args.vars.split(",") if v.strip()]
        if not variables:
            raise BenchError(f"plot: --vars {args.vars!r} names no column")
    path = check_file(figure_path(args.trace, args.out, args.format))
    tr = read_trace(args.trace)
    print(plot_trace(tr, path, variables))
    return 0
