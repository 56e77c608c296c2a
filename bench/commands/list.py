"""python -m bench list: the named scenarios with their descriptions."""
NAME = "list"
HELP = "list the scenarios (the paper's experiments) with their descriptions"


def add_arguments(p):
    p.add_argument("--verbose", "-v", action="store_true",
                   help="also show trajectory, controller and duration")


def run(args):
    from bench.experiment.scenarios import load_scenarios

    scenarios = load_scenarios()
    width = max(len(n) for n in scenarios)
    for name, sc in scenarios.items():
        print(f"{name:<{width}s}  {sc.description}")
        if args.verbose:
            print(f"{'':<{width}s}    {sc.trajectory}, controller {sc.controller}, "
                  f"friction {sc.friction}, {sc.duration:g} s")
    return 0
