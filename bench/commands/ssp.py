"""python -m bench ssp: a scenario as an SSP 1.0 system (SystemStructure.ssd +
resources/*.fmu) for other FMI tools (libcosim, Ecos, fmpy); see bench/interop/ssp.py."""
NAME = "ssp"
HELP = ("write a scenario's FMUs, connections and parameter values as an SSP 1.0 file "
        "(the subset libcosim, Ecos and fmpy read); --run runs it in libcosim, --fmpy in "
        "fmpy.simulate_ssp (parameters applied), and compares with the bench")


def add_arguments(p):
    from bench.experiment.options import add_plugin_arguments, add_scenario_arguments
    from bench.experiment.scenarios import CONTROLLERS, FRICTION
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
    p.add_argument("--target", choices=["gauss-seidel", "jacobi"], default="gauss-seidel",
                   help="the master that will run the SSP: jacobi (libcosim, Ecos and "
                        "fmpy.simulate_ssp step all FMUs with the inputs of the step before) "
                        "switches on the controller's one-sample loop-delay compensation "
                        "(delay_comp = 1); default gauss-seidel (the bench's own scheme)")
    p.add_argument("--run", action="store_true",
                   help="run the SSP in libcosim (libcosimpy) and compare with the bench's fmpy "
                        "run in the same (Jacobi) scheme and with the Gauss-Seidel run")
    p.add_argument("--fmpy", action="store_true",
                   help="run the SSP with fmpy.simulate_ssp, its parameters applied through "
                        "bench.interop.ssp.fmpy_parameter_set, and report the tracking")
    add_scenario_arguments(p)
    add_plugin_arguments(p)


def _tracking(rec_or_arrays, scenario, force):
    from bench import metrics
    y, yr = ("F", "F_ref") if force else ("x", "x_ref")
    return metrics.tracking_summary(rec_or_arrays["time"], rec_or_arrays[y], rec_or_arrays[yr],
                                    scenario, "N" if force else "m")


def _fmt(s):
    scale, unit = (1.0, "N") if s["unit"] == "N" else (1e3, "mm")
    steady = (f"{s['steady_state_error'] * scale:.4g} {unit} from {s['steady_state_from']:.3g} s"
              if s["steady_state_error"] is not None else "-")
    return f"max {s['max_error'] * scale:.4g} {unit}, steady state {steady}"


def run(args):
    from hydroservo.errors import BenchError

    from bench.experiment.experiment import CONTROLLER_FMU, resolve_scenario
    from bench.experiment.options import parse_sets, plugin_fmus, split_sets
    from bench.fmi.loop import run_fmus
    from bench.interop import cosim, ssp

    scenario = resolve_scenario(args.scenario, args.scenario_file)
    fmus, maps = plugin_fmus(args)
    controller = args.controller or scenario.controller
    if controller not in CONTROLLER_FMU:
        raise BenchError(f"scenario {scenario.name}: unknown controller '{controller}'")
    overrides, extra = split_sets(parse_sets(args.sets), CONTROLLER_FMU[controller], fmus, maps)
    path, exp = ssp.write_ssp(scenario, args.out, rig=args.rig, controller=args.controller,
                              friction=args.friction, duration=args.duration,
                              fmu_dir=args.fmu_dir, target=args.target, fmus=fmus, maps=maps,
                              overrides=overrides, extra=extra)
    comps = ", ".join(c for c, _, _ in ssp.components(exp, fmus, maps))
    print(f"SSP: {path} ({comps}; {len(ssp.connections(exp, fmus, maps))} connections; "
          f"stop {(exp.n - 1) * exp.Ts:g} s, step {exp.Ts:g} s; written for a {args.target} master"
          + ("; delay_comp = 1" if args.target == "jacobi" else "") + ")")
    if not (args.run or args.fmpy):
        return 0
    force = exp.controller == "force"
    base_exp = exp
    if args.target == "jacobi":  # the bench's own run, without the compensation
        from bench.experiment.experiment import experiment
        ov = {k: v for k, v in exp.overrides.items() if not k.endswith("delay_comp")}
        base_exp = experiment(exp.scenario, exp.rig, exp.controller, exp.friction,
                              (exp.n - 1) * exp.Ts, ov)
    gs = run_fmus(base_exp, fmu_dir=args.fmu_dir, fmus=fmus, maps=maps, extra=extra)
    base = _tracking(gs, scenario, force)
    print(f"bench (Gauss-Seidel, fmpy): {_fmt(base)}")
    status = 0
    if args.run:
        try:
            import libcosimpy  # noqa: F401  (checked before the run)
        except ImportError:
            raise BenchError("--run needs libcosimpy (pip install '.[tools]')") from None
        if fmus:
            raise BenchError("--run compares with the bench's FMUs in fmpy; it cannot take "
                             "plug-in FMUs yet (--fmpy can)")
        lc = cosim.libcosim_record(path, exp)
        jac = cosim.run_jacobi(exp, fmu_dir=args.fmu_dir)
        cols = ("x", "v", "p1", "p2", "F", "u")
        d_j = cosim.relative_difference(lc, jac, cols)
        d_g = cosim.relative_difference(lc, gs, cols)
        print(f"libcosim vs fmpy, Jacobi (the same scheme): max relative difference "
              f"{max(d_j.values()):.3g}")
        print("libcosim vs fmpy, Gauss-Seidel (the bench's scheme): "
              + ", ".join(f"{c} {d_g[c]:.3g}" for c in cols))
        t = _tracking(lc, scenario, force)
        print(f"libcosim tracking: {_fmt(t)} ({t['max_error'] / base['max_error']:.2f}x the bench's max)")
        status = 0 if max(d_j.values()) <= 1e-9 else 1
    if args.fmpy:
        res = cosim.run_fmpy_ssp(path, exp, fmus)
        t = _tracking(res, scenario, force)
        print(f"fmpy.simulate_ssp tracking (parameters applied; connectors start at 0): {_fmt(t)}")
    return status
