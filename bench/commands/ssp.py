"""python -m bench ssp: a scenario as an SSP 1.0 system (SystemStructure.ssd +
resources/*.fmu) for other FMI tools (OMSimulator, libcosim, Ecos, fmpy), and its
run in them (bench/interop/ssp.py, bench/interop/tools.py)."""
NAME = "ssp"
HELP = ("write a scenario's FMUs, connections and parameter values as an SSP 1.0 file that "
        "OMSimulator, libcosim, Ecos and fmpy run (by default for their Jacobi master); "
        "--run TOOL runs it there and compares the tracking with the bench's own run")


def add_arguments(p):
    from bench.experiment.options import add_plugin_arguments, add_scenario_arguments
    from bench.experiment.scenarios import CONTROLLERS, FRICTION
    from bench.interop.ssp import DEFAULT_TARGET, TARGETS
    from bench.interop.tools import TOOLS
    p.add_argument("scenario", help="scenario name (python -m bench list, or of --scenario-file)")
    p.add_argument("--out", required=True, metavar="SYSTEM.ssp", help="the SSP file to write")
    p.add_argument("--controller", choices=list(CONTROLLERS), default=None,
                   help="controller (default: the scenario's)")
    p.add_argument("--friction", choices=list(FRICTION), default=None,
                   help="friction estimate of the nonlinear law (default: the scenario's)")
    p.add_argument("--rig", default=None, help="rig TOML (default: the shipped nominal rig)")
    p.add_argument("--duration", type=float, default=None,
                   help="override the scenario's duration, s (the DefaultExperiment's stopTime)")
    p.add_argument("--fmu-dir", default=None, help="directory of the FMUs (default: build/fmus, "
                                                  "built when missing or stale)")
    p.add_argument("--target", choices=list(TARGETS), default=DEFAULT_TARGET,
                   help="the master that will run the SSP: jacobi (the default: OMSimulator, "
                        "libcosim, Ecos and fmpy.simulate_ssp step all FMUs on the inputs of the "
                        "step before) switches on the controller's one-sample loop-delay "
                        "compensation (delay_comp = 1); gauss-seidel writes it for the bench's "
                        "own master")
    p.add_argument("--run", action="append", choices=list(TOOLS), default=[], metavar="TOOL",
                   help=f"run the SSP in TOOL ({', '.join(TOOLS)}; repeatable) and print the "
                        f"tracking error there and in the bench's own run, their ratio and the "
                        f"step the tool took")
    add_scenario_arguments(p)
    add_plugin_arguments(p)


def run(args):
    from hydroservo.errors import BenchError

    from bench.experiment.experiment import CONTROLLER_FMU, resolve_scenario
    from bench.experiment.options import parse_sets, plugin_fmus, split_sets
    from bench.interop import ssp, tools

    scenario = resolve_scenario(args.scenario, args.scenario_file)
    fmus, maps = plugin_fmus(args)
    controller = args.controller or scenario.controller
    if controller not in CONTROLLER_FMU:
        raise BenchError(f"scenario {scenario.name}: unknown controller '{controller}'")
    overrides, extra = split_sets(parse_sets(args.sets), CONTROLLER_FMU[controller], fmus, maps)
    bench_exp = ssp.experiment_of(scenario, args.rig, args.controller, args.friction,
                                  args.duration, overrides)
    if fmus and args.run and any(t != "fmpy" for t in args.run):
        raise BenchError("--run compares the bench's own FMUs in OMSimulator, libcosim and Ecos; "
                         "with plug-in FMUs use --run fmpy")
    path, exp = ssp.write_ssp(bench_exp, args.out, fmu_dir=args.fmu_dir, target=args.target,
                              fmus=fmus, maps=maps, extra=extra)
    comps = ssp.components(exp, fmus, maps, extra)
    compensated = any(p.get("delay_comp") == 1 for _, m, p in comps if m == exp.controller_fmu)
    de = ssp.default_experiment(path)
    print(f"SSP: {path} ({', '.join(c for c, _, _ in comps)}; "
          f"{len(ssp.connections(exp, fmus, maps))} connections; stop {de['stop']:g} s, step "
          f"{de['step']:g} s (osp:FixedStepAlgorithm, oms:FixedStepMaster); written for a "
          f"{args.target} master" + ("; delay_comp = 1" if compensated else "") + ")")
    if args.target == "jacobi" and not compensated:
        print("note: the controller FMU has no delay_comp parameter: a Jacobi master adds one "
              "sample of loop delay that nothing compensates")
    if not args.run:
        return 0
    result = tools.compare_tools(path, exp, list(dict.fromkeys(args.run)), bench_exp=bench_exp,
                                 fmu_dir=args.fmu_dir, fmus=fmus, maps=maps, extra=extra)
    for line in tools.format_comparison(result, exp):
        print(line)
    worst = [r["jacobi_difference"] for r in result["tools"].values()
             if r["jacobi_difference"] is not None]
    return 0 if all(d <= tools.SAME_SCHEME_REL for d in worst) else 1
