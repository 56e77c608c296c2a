"""python -m bench run: one scenario through the FMUs (or in process), trace + figure.

Writes one output set into ``--out`` (default ``out/``): ``SCENARIO.png`` (the
figure, unless ``--no-plot``), ``SCENARIO.json`` (the sidecar) and
``SCENARIO.csv`` (the trace), all or none (:class:`bench.outputs.OutputSet`:
the CSV is renamed into place last; a full disk is one line naming the
destination, and an older set of that name stays whole).  The destination is
checked, and the set locked against a second writer, before the run.
"""
NAME = "run"
HELP = "run a scenario through the FMUs and write its trace (CSV + JSON) and a figure (PNG)"


def add_arguments(p):
    from bench.experiment.options import add_plugin_arguments, add_scenario_arguments
    from bench.experiment.scenarios import CONTROLLERS, FRICTION
    p.add_argument("scenario", help="scenario name (python -m bench list, or of --scenario-file)")
    p.add_argument("--controller", choices=list(CONTROLLERS), default=None,
                   help="controller (default: the scenario's)")
    p.add_argument("--friction", choices=list(FRICTION), default=None,
                   help="friction estimate of the nonlinear law (default: the scenario's)")
    p.add_argument("--rig", default=None, help="rig TOML (default: the shipped nominal rig)")
    p.add_argument("--out", default="out", help="output directory (default: out/)")
    p.add_argument("--duration", type=float, default=None,
                   help="override the scenario's duration, s")
    p.add_argument("--fmu-dir", default=None, help="directory of the FMUs (default: build/fmus, "
                                                  "built when missing or stale)")
    p.add_argument("--in-process", action="store_true",
                   help="run the core in process (closed_loop.simulate) instead of the FMUs")
    p.add_argument("--no-plot", action="store_true", help="do not write the PNG")
    add_scenario_arguments(p)
    add_plugin_arguments(p)


def run(args):
    from pathlib import Path

    from hydroservo.errors import BenchError
    from hydroservo.rig import load_rig

    from bench.experiment.experiment import CONTROLLER_FMU, experiment, resolve_scenario
    from bench.experiment.options import parse_sets, plugin_fmus, split_sets
    from bench.outputs import OutputSet, check_file

    scenario = resolve_scenario(args.scenario, args.scenario_file)
    rig = load_rig(args.rig)
    out = Path(args.out)
    csv = out / f"{scenario.name}.csv"
    check_file(csv)
    fmus, maps = plugin_fmus(args)
    if fmus and args.in_process:
        raise BenchError("--in-process runs the core; it cannot run --controller-fmu/--plant-fmu")
    controller = args.controller or scenario.controller
    if controller not in CONTROLLER_FMU:
        raise BenchError(f"scenario {scenario.name}: unknown controller '{controller}'")
    overrides, extra = split_sets(parse_sets(args.sets), CONTROLLER_FMU[controller], fmus, maps)
    exp = experiment(scenario, rig, args.controller, args.friction, args.duration, overrides)
    png = f"{scenario.name}.png"
    names = ([] if args.no_plot else [png]) + [f"{scenario.name}.json", csv.name]
    with OutputSet(out, names, stale=[png]) as outset:   # locked from here to the commit
        rec = _simulate(args, exp, fmus, maps, extra)
        summary = _write(args, outset, rec, exp, rig, scenario, csv.name, extra)
    print(f"trace:   {csv}")
    print(f"sidecar: {csv.with_suffix('.json')}")
    if not args.no_plot:
        print(f"figure:  {out / png}")
    force = exp.controller == "force"
    what = "force" if force else "position"
    scale, shown = (1.0, "N") if force else (1e3, "mm")
    wall = rec.meta.get("wall_time")
    speed = f", {rec.meta['duration'] / wall:.0f}x real time" if wall else ""
    steady = summary["steady_state_error"]
    steady_txt = (f", steady state {steady * scale:.4g} {shown} (from "
                  f"{summary['steady_state_from']:.3g} s)" if steady is not None
                  else ", no steady state")
    table = ("table set by --set g_v_i/g_f_i" if any(k.startswith(("g_v_", "g_f_")) for k in exp.overrides)
             else "the core's default Fig. 6-shaped table, hydroservo.controller.DEFAULT_TABLE_V/_F")
    fr = (f", friction estimate {exp.friction}" + (f" ({table})" if exp.friction == "table" else "")
          if exp.controller == "nonlinear" else "")
    print(f"{scenario.name}: {what} tracking error max {summary['max_error'] * scale:.4g} {shown}"
          f"{steady_txt}, rms {summary['rms_error'] * scale:.4g} {shown} over "
          f"{rec.meta['duration']:g} s ({exp.controller}{fr}, {rec.meta.get('runner')}{speed})")
    return 0


def _simulate(args, exp, fmus, maps, extra):
    """The record of the experiment, in process or through the FMUs."""
    from bench.experiment.experiment import run_in_process
    from bench.fmi.freshness import ensure_fmus
    from bench.fmi.loop import run_fmus
    if args.in_process:
        return run_in_process(exp)
    needed = [m for m in ("Trajectory", "HydraulicPlant", exp.controller_fmu)
              if not (m == "HydraulicPlant" and "plant" in fmus)
              and not (m == exp.controller_fmu and "controller" in fmus)]
    fmu_dir = ensure_fmus(args.fmu_dir, names=tuple(needed))
    return run_fmus(exp, fmu_dir=fmu_dir, fmus=fmus, maps=maps, extra=extra)


def _write(args, outset, rec, exp, rig, scenario, trace_name, extra):
    """Trace, sidecar and figure into the staging folder of ``outset``; the tracking summary."""
    from bench import metrics
    from bench.traces import write_trace
    force = exp.controller == "force"
    summary = metrics.tracking_summary(rec["time"], rec["F"] if force else rec["x"],
                                       rec["F_ref"] if force else rec["x_ref"], scenario,
                                       "N" if force else "m")
    sidecar = {"experiment": scenario.name, "rate": rig["rate"],
               "description": scenario.description, "controller": exp.controller,
               "friction": exp.friction, "rig": rig.source,
               "runner": rec.meta.get("runner"),
               "master": rec.meta.get("master", "in process: hydroservo.closed_loop.simulate "
                                                "(same sampled-data convention)"),
               "duration": rec.meta["duration"], "n_sub": exp.n_sub,
               "tracking": summary}
    for key in ("fmus", "plug_in_fmus", "overrides", "parameters_not_set", "columns_not_provided"):
        if key in rec.meta:
            sidecar[key] = rec.meta[key]
    if extra:
        sidecar["plug_in_parameters"] = extra
    if args.scenario_file:
        sidecar["scenario_file"] = str(args.scenario_file)
    write_trace(outset.path(trace_name), rec.as_columns(),
                comments=[f"scenario {scenario.name}: {scenario.description}",
                          f"controller {exp.controller}, friction estimate {exp.friction}, "
                          f"rig {rig.source}",
                          f"{rec.meta.get('runner')}"],
                sidecar=sidecar)
    if not args.no_plot:
        from bench.plots import plot_record
        plot_record(rec, outset.path(f"{scenario.name}.png"))
    return summary
