"""python -m bench blindtest: the diagnosis checked on emulated rigs with a withheld effect."""

NAME = "blindtest"
HELP = "draw emulated rigs with one withheld effect each, diagnose them blind, score the diagnosis"


def add_arguments(p):
    p.add_argument("--per-effect", type=int, default=10, help="cases per class (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/blindtest")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes")
    p.add_argument("--classes", default=None, help="comma-separated subset of the classes")


def run(args):
    from hydroservo.errors import BenchError

    from bench.apps.blindtest import CLASSES, blindtest

    classes = CLASSES
    if args.classes:
        classes = tuple(c.strip() for c in args.classes.split(","))
        bad = [c for c in classes if c not in CLASSES]
        if bad:
            raise BenchError(f"unknown class(es) {bad}; known: {', '.join(CLASSES)}")
    if args.per_effect < 1:
        raise BenchError("--per-effect must be >= 1")
    s = blindtest(args.per_effect, args.seed, args.out, args.workers, classes)
    print(f"{'class':18s} {'top-1':>6s} {'median shrink':>14s} {'true effect':>12s}")
    for c in classes:
        acc = s["per_class_accuracy"][c]
        sh = s["shrink"].get(c, {})
        print(f"{c:18s} {acc:6.2f} {sh.get('median_shrink', float('nan')):14.2f} "
              f"{sh.get('median_true_effect_shrink', float('nan')):12.2f}")
    print(f"macro top-1 {s['macro_top1']:.2f}; false attribution on no-effect rigs "
          f"{s['false_attribution_none']:.2f}; {s['seconds_per_case']:.1f} s per case (median); "
          f"{s['cases']} cases")
    print(f"outputs: {args.out}/confusion.csv, confusion.png, cases.csv, summary.json")
    return 0
