"""python -m bench blindtest: the diagnosis checked on emulated rigs with withheld effects."""

NAME = "blindtest"
HELP = ("draw emulated rigs with withheld effects (none, one, two, weak, outside the classes), "
        "diagnose them blind, score the diagnosis")


def add_arguments(p):
    p.add_argument("--per-effect", type=int, default=10, help="single-effect cases per class (default 10)")
    p.add_argument("--none", type=int, default=40, dest="n_none", help="no-effect rigs (default 40)")
    p.add_argument("--two", type=int, default=12, dest="n_two", help="two-effect cases (default 12)")
    p.add_argument("--outside", type=int, default=12, dest="n_outside",
                   help="cases with an effect outside the classes (default 12)")
    p.add_argument("--per-weak", type=int, default=3,
                   help="weak cases per class and strength 0.25/0.5/0.75 (default 3)")
    p.add_argument("--groups", default=None,
                   help="comma-separated subset of: single, none, two, outside, weak (default all); with "
                        "--emulator independent: single, weak, droop, dominant, outside, none, two, "
                        "transducers, transducers_none, or the sets set1, set2, set3")
    p.add_argument("--emulator", default="bench", choices=("bench", "independent"),
                   help="rig emulator the cases are drawn on: the bench's own (default) or the one "
                        "written independently from the literature (bench.independent_emulator)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="output folder (default out/blindtest, or "
                   "out/blindtest-independent with --emulator independent); a campaign resumes from its cases.jsonl")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes")
    p.add_argument("--classes", default=None, help="comma-separated subset of the classes")
    p.add_argument("--calibrate", action="store_true",
                   help="write the confidence calibration table fitted on this campaign")
    p.add_argument("--keep", action="store_true", help="keep the cases' trace files")


def run(args):
    from hydroservo.errors import BenchError

    from bench.apps.blindtest import EFFECT_CLASSES, blindtest, emulator_module

    classes = EFFECT_CLASSES
    if args.classes:
        classes = tuple(c.strip() for c in args.classes.split(","))
        bad = [c for c in classes if c not in EFFECT_CLASSES]
        if bad:
            raise BenchError(f"--classes: unknown class(es) {', '.join(bad)}; known: {', '.join(EFFECT_CLASSES)}")
    module = emulator_module(args.emulator)
    groups = module.GROUPS
    if args.groups:
        groups = tuple(g.strip() for g in args.groups.split(","))
        known = tuple(module.GROUPS) + tuple(getattr(module, "GROUP_SETS", ()))
        bad = [g for g in groups if g not in known]
        if bad:
            raise BenchError(f"--groups: unknown group(s) {', '.join(bad)}; known: {', '.join(known)}")
        if hasattr(module, "expand_groups"):
            groups = module.expand_groups(groups)
    if args.out is None:
        args.out = "out/blindtest" if args.emulator == "bench" else "out/blindtest-independent"
    for name in ("per_effect", "n_none", "n_two", "n_outside", "per_weak", "workers"):
        v = getattr(args, name)
        if v < (1 if name == "workers" else 0) or v > 10000:
            raise BenchError(f"--{name.replace('n_', '').replace('_', '-')} {v}: must be between "
                             f"{1 if name == 'workers' else 0} and 10000")
    s = blindtest(args.per_effect, args.seed, args.out, args.workers, classes, groups=groups,
                  n_none=args.n_none, n_two=args.n_two, n_outside=args.n_outside, per_weak=args.per_weak,
                  calibrate=args.calibrate, keep=args.keep, emulator=args.emulator)
    print(report_text(s))
    print(f"outputs: {args.out}/summary.json, cases.csv, confusion.csv, detection.csv, reliability.csv, "
          f"confusion.svg, cases.jsonl")
    return 0


def report_text(s):
    lines = [f"{'class':18s} {'top-1':>6s}"]
    for c, acc in s["per_class_accuracy"].items():
        lines.append(f"{c:18s} {acc:6.2f}")
    lines.append(f"macro top-1 (single effects) {s['macro_top1_single']:.2f}; false attribution on "
                 f"{s['none_cases']} no-effect rigs {s['false_attribution_none']:.2f}")
    for g, v in s["groups"].items():
        lines.append(f"group {g:8s}: {v['right']}/{v['cases']} right ({v['rate']:.2f})")
    if "two_effect" in s:
        lines.append(f"two effects: both named {s['two_effect']['both_named']:.2f}, dominant among the truth "
                     f"{s['two_effect']['dominant_among_truth']:.2f}")
    if "outside" in s:
        lines.append(f"outside the classes: 'unexplained' {s['outside']['unexplained_rate']:.2f}")
    if "parameters" in s:
        lines.append(f"chosen-model parameters within 5 % of the truth or flagged: "
                     f"{s['parameters']['all_ok']:.2f} of {s['parameters']['cases']} one-effect/no-effect cases")
    c = s["calibration"]
    lines.append(f"calibration: ECE {c['ece']:.3f} (cross-fitted, {c['folds']} folds; "
                 f"raw score ECE {c['raw_ece']:.3f})")
    lines.append(f"{s['cpu_seconds_per_case']:.1f} s CPU per case (median), {s['cases']} cases")
    return "\n".join(lines)
