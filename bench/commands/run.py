"""python -m bench run: one scenario through the FMUs (or in process), trace + figure."""
NAME = "run"
HELP = "run a scenario through the FMUs and write its trace (CSV + JSON) and a figure (PNG)"


def add_arguments(p):
    p.add_argument("scenario", help="scenario name (python -m bench list)")
    p.add_argument("--controller", choices=["nonlinear", "force", "p", "pd"], default=None,
                   help="controller (default: the scenario's)")
    p.add_argument("--friction", choices=["none", "coulomb", "table"], default=None,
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


def run(args):
    from pathlib import Path

    from bench.fmi import master
    from bench.experiment.scenarios import get_scenario
    from bench.traces import write_trace
    from hydroservo.rig import load_rig

    scenario = get_scenario(args.scenario)
    rig = load_rig(args.rig)
    exp = master.experiment(scenario, rig, args.controller, args.friction, args.duration)
    if args.in_process:
        rec = master.run_in_process(exp)
    else:
        fmu_dir = master.ensure_fmus(args.fmu_dir)
        rec = master.run_fmus(exp, fmu_dir=fmu_dir)
    out = Path(args.out)
    csv = out / f"{scenario.name}.csv"
    sidecar = {"experiment": scenario.name, "rate": rig["rate"],
               "description": scenario.description, "controller": exp.controller,
               "friction": exp.friction, "rig": rig.source,
               "runner": rec.meta.get("runner"),
               "master": rec.meta.get("master", "in process: hydroservo.closed_loop.simulate "
                                                "(same sampled-data convention)"),
               "duration": rec.meta["duration"], "n_sub": exp.n_sub}
    if "fmus" in rec.meta:
        sidecar["fmus"] = rec.meta["fmus"]
    write_trace(csv, rec.as_columns(),
                comments=[f"scenario {scenario.name}: {scenario.description}",
                          f"controller {exp.controller}, friction estimate {exp.friction}, "
                          f"rig {rig.source}",
                          f"{rec.meta.get('runner')}"],
                sidecar=sidecar)
    print(f"trace:   {csv}")
    print(f"sidecar: {csv.with_suffix('.json')}")
    if not args.no_plot:
        from bench.plots import plot_record
        png = plot_record(rec, out / f"{scenario.name}.png")
        print(f"figure:  {png}")
    emax, erms, unit = master.tracking_errors(rec)
    what = "force" if unit == "N" else "position"
    scale, shown = (1.0, "N") if unit == "N" else (1e3, "mm")
    wall = rec.meta.get("wall_time")
    speed = f", {rec.meta['duration'] / wall:.0f}x real time" if wall else ""
    print(f"{scenario.name}: {what} tracking error max {emax * scale:.4g} {shown}, "
          f"rms {erms * scale:.4g} {shown} over {rec.meta['duration']:g} s "
          f"({exp.controller}, {rec.meta.get('runner')}{speed})")
    return 0
