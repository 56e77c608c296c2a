"""python -m bench reference: list or regenerate the stored reference solutions."""

NAME = "reference"
HELP = ("list the stored reference traces (Radau, independent of RK4), or rebuild them "
        "with --regenerate")


def add_arguments(p):
    p.add_argument("--regenerate", action="store_true",
                   help="recompute and store the references (all, or those of --only)")
    p.add_argument("--only", action="append", default=None, metavar="NAME",
                   help="only this reference (repeatable); names as listed")
    p.add_argument("--dir", default=None, help="reference directory (default: bench/verify/references)")


def _age(seconds):
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} d"


def _list(directory, only):
    import json
    import time

    from bench.verify import reference as refmod
    known = refmod.cases()
    stored = refmod.stored_references(directory)
    names = only or list(dict.fromkeys(list(known) + stored))
    print(f"references in {directory}:")
    print(f"{'name':26s} {'age':>8s} {'size':>9s} {'rows':>6s} {'predictable':>12s}  max|dx| vs RK4 / max|dp|")
    now = time.time()
    for name in names:
        p = refmod.paths(name, directory)
        if not p["csv"].exists():
            print(f"{name:26s} {'missing':>8s}" + ("" if name in known else "  (not a known case)"))
            continue
        size = sum(f.stat().st_size for f in p.values() if f.exists())
        with p["csv"].open(encoding="utf-8") as fh:
            rows = sum(1 for _ in fh) - 1
        meta = json.loads(p["json"].read_text(encoding="utf-8")) if p["json"].exists() else {}
        h = meta.get("predictable_until")
        pred = "all" if h is None else f"{h:.3f} s"
        d = meta.get("solver_stats", {}).get("rk4_max_abs_diff", {})
        dd = (f"{d['x']:.2g} m / {max(d['p1'], d['p2']):.2g} Pa" if d else "-")
        if name not in known:
            note = "  (stale: not a known case)"
        elif meta.get("fingerprint") != known[name].fingerprint():
            note = "  STALE: inputs changed, regenerate"
        else:
            note = ""
        print(f"{name:26s} {_age(now - p['csv'].stat().st_mtime):>8s} {size / 1024:7.0f} kB "
              f"{rows:6d} {pred:>12s}  {dd}{note}")
    return 0


def run(args):
    import json
    from pathlib import Path

    from bench.verify import reference as refmod

    directory = Path(args.dir) if args.dir else refmod.REFERENCE_DIR
    if not args.regenerate:
        return _list(directory, args.only)
    names = args.only or list(refmod.cases())
    for n in names:
        refmod.get_case(n)  # unknown names fail before any work
    from tqdm import tqdm
    for i, name in enumerate(names, 1):
        case = refmod.get_case(name)
        n = case.scenario.n_samples(1.0 / 500.0)
        bar = tqdm(total=n, desc=f"[{i}/{len(names)}] {name}", unit="sample", leave=False)
        paths, summary = refmod.generate(name, directory, progress=lambda k, bar=bar: bar.update(1))
        bar.close()
        msg = f"[{i}/{len(names)}] {name}: {summary['wall_s']:.1f} s, {summary['nfev']} rhs calls"
        d = summary.get("rk4_max_abs_diff")
        if d:
            msg += (f"; vs RK4 (n_sub {summary['rk4_n_sub']}): max|dx| {d['x']:.2g} m, "
                    f"max|dp| {max(d['p1'], d['p2']):.2g} Pa")
        meta_h = json.loads(paths["json"].read_text(encoding="utf-8")).get("predictable_until")
        if meta_h is not None:
            dh = summary["rk4_max_abs_diff_until_horizon"]
            msg += (f"; predictable until {meta_h:.3f} s (there max|dx| {dh['x']:.2g} m, "
                    f"max|dp| {max(dh['p1'], dh['p2']):.2g} Pa)")
        print(msg, flush=True)
    return 0
