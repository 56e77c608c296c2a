"""python -m bench identify: the paper's parameter identification from traces.

Sine-sweep traces (u varying through both signs) give beta and c1..c4 by the
least squares of eqs. (19)-(21); constant-command traces (one constant u
each, started at a stroke end) give the friction-velocity curve of Fig. 6,
the controller's 8-point table and the Coulomb levels.  Writes the
identified rig (layout of nominal.toml) and, when there are constant-command
traces, the table beside it as RIG.friction.csv (columns v, g), as one
output set (both or neither; bench.outputs.OutputSet), and prints identified
against starting values.  ``--out`` is a directory (default ``out/``, files
``identified.toml`` and ``identified.friction.csv``); a path ending in
``.toml`` names the rig file itself.  The destination is checked before the
traces are read.
"""
from pathlib import Path

NAME = "identify"
HELP = ("identify beta, c1..c4 (open-loop sine sweeps) and the friction table "
        "(constant-command runs) from traces; write the identified rig")


def add_arguments(p):
    p.add_argument("traces", nargs="+", metavar="TRACE.csv",
                   help="sine-sweep and/or constant-command traces, .csv or .csv.gz (docs/FORMAT.md)")
    p.add_argument("--rig", default=None, help="starting rig TOML (default: shipped nominal)")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="output directory (default: out/): identified.toml and, with "
                        "constant-command traces, identified.friction.csv; a path ending in "
                        ".toml names the rig file itself")
    p.add_argument("--filter-length", type=int, default=None,
                   help="Hann FIR taps applied to both sides of the regression (default 21)")
    p.add_argument("--dp-min", type=float, default=None,
                   help="smallest orifice pressure drop used, Pa (default 2e5: outside the laminar region)")


def friction_path(out):
    """RIG.friction.csv beside RIG.toml."""
    out = Path(out)
    return out.with_name(out.stem + ".friction.csv")


def rig_path(out):
    """The identified rig file of an ``--out`` value (a directory, or NAME.toml)."""
    out = Path(out)
    return out if out.suffix == ".toml" else out / "identified.toml"


def run(args):
    from hydroservo.errors import BenchError
    from hydroservo.rig import load_rig

    from bench import identification as ident
    from bench.outputs import OutputSet, check_file
    from bench.progress import Progress, note
    from bench.recording import file_sha256
    from bench.traces import atomic_write, read_trace

    out = check_file(rig_path(args.out))
    rig = load_rig(args.rig)
    sweeps, constants = [], []
    with Progress(total=len(args.traces), desc="identify: reading", unit="trace") as bar:
        for path in args.traces:
            note(f"identify: reading {path}", level=1)
            tr = read_trace(path, supply_pressure=rig["ps"])
            sig = ident.signals(tr, rig, name=str(path))
            (constants if ident.constant_command(sig) is not None else sweeps).append(sig)
            bar.update()
    kw = {}
    if args.filter_length is not None:
        if args.filter_length < 1:
            raise BenchError(f"identify: --filter-length {args.filter_length} must be >= 1")
        kw["filter_length"] = args.filter_length
    if args.dp_min is not None:
        if not args.dp_min > 0:
            raise BenchError(f"identify: --dp-min {args.dp_min} must be > 0 Pa")
        kw["dp_min"] = args.dp_min

    changes = {}
    notes = []
    res = table = None
    if sweeps:
        res = ident.identify_valve_and_beta(sweeps, rig, **kw)
        changes.update(res.values())
    else:
        notes.append("no sine-sweep trace (all have a constant u): beta and c1..c4 kept from the starting rig")
    if constants:
        table = ident.identify_friction(constants, rig)
        changes.update(coulomb_pos=table.coulomb_pos, coulomb_neg=table.coulomb_neg)
    else:
        notes.append("no constant-command trace: friction kept from the starting rig, no friction table written")
    new = rig.with_values(**changes)

    header = [f"# Rig identified by 'python -m bench identify' from {rig.source}",
              f"# traces: {', '.join(str(p) for p in args.traces)}"]
    if res is not None:
        header.append(f"# beta side 1 {res.beta_side1:.6g} Pa, side 2 {res.beta_side2:.6g} Pa, "
                      f"joint {res.beta:.6g} Pa (Hann {res.filter_length} taps, dp_min {res.dp_min:g} Pa)")
    fname = friction_path(out).name
    names = ([fname] if table is not None else []) + [out.name]   # the rig last: it commits
    with OutputSet(out.parent, names, stale=[fname]) as outset:
        if table is not None:
            atomic_write(outset.path(fname), table.to_csv([
                f"friction table g_hat(v) for the controller's G_TABLE (v m/s, g N), from "
                f"{len(constants)} constant-command run(s); constant beyond the end points"]))
            header.append(f"# friction table: {fname} (sha256 {file_sha256(outset.path(fname))})")
        atomic_write(outset.path(out.name), "\n".join(header) + "\n\n" + new.to_toml())
    fpath = friction_path(out) if table is not None else None

    print(f"starting rig: {rig.source}")
    print(f"traces: {len(sweeps)} sine sweep(s), {len(constants)} constant-command run(s)")
    for n in notes:
        print(f"note: {n}")
    if res is not None:
        print(f"valve/beta: {res.samples['side1']} + {res.samples['side2']} filtered rows "
              f"(Hann {res.filter_length} taps, dp_min {res.dp_min:g} Pa); relative residual "
              f"side 1 {res.residual['side1']:.2e}, side 2 {res.residual['side2']:.2e}")
        print(f"beta: side 1 {res.beta_side1:.6g} Pa, side 2 {res.beta_side2:.6g} Pa, "
              f"joint {res.beta:.6g} Pa (relative s.e. {100 * res.rel_stderr['beta']:.3f} %)")
    if table is not None:
        print("friction points (stick-slip runs are time averages; only the slowest one per "
              "direction is used):")
        print(f"  {'u':>8} {'v m/s':>10} {'g N':>9}  state")
        for p in sorted(table.points, key=lambda p: p.v):
            state = ("steady" if p.steady else "stick-slip") + ("" if p.used else " (not used)")
            print(f"  {p.u:>+8.4f} {p.v:>+10.5f} {p.g:>+9.1f}  {state}")
        print("friction table: " + ", ".join(f"({v:+.4f}, {g:+.0f})" for v, g in zip(table.v, table.g)))
    start = {k: rig[k] for k in changes}
    for line in ident.change_table(start, {k: new[k] for k in changes}):
        print(line)
    print(f"rig:            {out}")
    if fpath is not None:
        print(f"friction table: {fpath}")
    return 0
