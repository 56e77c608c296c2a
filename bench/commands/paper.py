"""python -m bench paper: the paper's experiments reproduced, with figures (issue 4).

Runs the experiment catalogue of Sohl & Bobrow (1999) on the nominal model
(the paper's simulation) and on the rig emulator with a real rig's effects
and identified controller parameters (the paper's experiments), and writes
DIR/index.html with the figures, the headline claims beside both measured
columns, the identification and the differences from the paper, and
DIR/results.json (the headline table with units, each claim with its
verdict) and DIR/metrics.csv (every run; units in the header).

Progress goes to stderr (none with -q); stdout has the headline claims
and the paths of what was written (only the paths with -q).
"""
NAME = "paper"
HELP = ("reproduce the paper's experiments (nominal model and emulated rig) and write "
        "an HTML report with figures (default out/paper/index.html)")


def add_arguments(p):
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default: out/paper)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true",
                      help="reduced catalogue: shorter sine and force runs, 3 noise seeds, the "
                           "P-tuning variations at the ends and mid-stroke only, no effect alone "
                           "(a quick look, not the report)")
    size.add_argument("--full", action="store_true",
                      help="the P-tuning study in full: each effect of the emulator alone at all "
                           "15 positions along the stroke (default: at the ends and mid-stroke; "
                           "about 8 s of CPU more)")
    p.add_argument("--seed", type=int, default=1, help="sensor-noise seed of the emulated rig (default 1)")
    p.add_argument("--effects", default=None, metavar="SPEC",
                   help="effects of the emulated rig, as for 'record --effects' "
                        "(NAME[=k=v,...][,NAME...]; default: stiction, valve_dynamics, line_dynamics)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--fmu-check", dest="fmu_check", action="store_const", const=True, default="auto",
                   help="run one scenario through the FMUs too and compare (builds them if needed; "
                        "default: only when they are built and up to date)")
    g.add_argument("--no-fmu-check", dest="fmu_check", action="store_const", const=False,
                   help="do not run the FMU agreement check")


def run(args):
    from pathlib import Path

    from bench.apps.paper import run as paper
    from bench.emulator import parse_effects
    from bench.progress import verbosity

    out = Path(args.out) if args.out else paper.DEFAULT_OUT
    effects = parse_effects(args.effects) if args.effects is not None else None
    res = paper.run_paper(out, quick=args.quick, seed=args.seed, effects=effects,
                          fmu_check=args.fmu_check, full=args.full)
    if verbosity() >= 0:  # -q: the result paths only
        print("")
        for line in paper.summary_lines(res):
            print(line)
        print(f"paper: {len(res.figures)} figures, {sum(len(v) for v in res.runs.values())} catalogue "
              f"runs in {res.seconds:.1f} s (CPU {res.cpu_seconds:.1f} s)")
    for name, path in res.outputs.items():
        print(f"{name}: {path.resolve()}")
    print(f"report: {res.index.resolve()}")
    return 0
