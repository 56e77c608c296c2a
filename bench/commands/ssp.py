"""python -m bench ssp: a scenario as an SSP 1.0 system (SystemStructure.ssd +
resources/*.fmu) for other FMI tools (libcosim, Ecos, fmpy); see bench/interop/ssp.py."""
NAME = "ssp"
HELP = ("write a scenario's FMUs, connections and parameter values as an SSP 1.0 file "
        "(libcosim/Ecos/fmpy subset); --run also runs it in libcosim and compares")


def add_arguments(p):
    p.add_argument("scenario", help="scenario name (python -m bench list)")
    p.add_argument("--out", required=True, metavar="SYSTEM.ssp", help="the SSP file to write")
    p.add_argument("--controller", choices=["nonlinear", "force", "p", "pd"], default=None,
                   help="controller (default: the scenario's)")
    p.add_argument("--friction", choices=["none", "coulomb", "table"], default=None,
                   help="friction estimate of the nonlinear law (default: the scenario's)")
    p.add_argument("--rig", default=None, help="rig TOML (default: the shipped nominal rig)")
    p.add_argument("--duration", type=float, default=None,
                   help="override the scenario's duration, s (the DefaultExperiment's stopTime)")
    p.add_argument("--fmu-dir", default=None, help="directory of the FMUs (default: build/fmus, "
                                                  "built when missing or stale)")
    p.add_argument("--run", action="store_true",
                   help="run the SSP in libcosim (libcosimpy) and compare with the bench's fmpy "
                        "run in the same (Jacobi) scheme and with the Gauss-Seidel run")


def run(args):
    from hydroservo.errors import BenchError

    from bench.fmi import master

    from bench.interop import ssp

    path, exp = ssp.write_ssp(args.scenario, args.out, rig=args.rig, controller=args.controller,
                              friction=args.friction, duration=args.duration,
                              fmu_dir=args.fmu_dir)
    comps = ", ".join(c for c, _, _ in ssp.components(exp))
    print(f"SSP: {path} ({comps}; {len(ssp.connections(exp))} connections; "
          f"stop {(exp.n - 1) * exp.Ts:g} s, step {exp.Ts:g} s)")
    if not args.run:
        return 0
    try:
        import libcosimpy  # noqa: F401  (checked before the run)
    except ImportError:
        raise BenchError("--run needs libcosimpy (pip install '.[tools]')") from None
    lc = ssp.libcosim_record(path, exp)
    jac = ssp.run_jacobi(exp, fmu_dir=args.fmu_dir)
    gs = master.run_fmus(exp, fmu_dir=args.fmu_dir)
    cols = ("x", "v", "p1", "p2", "F", "u")
    d_j = ssp.relative_difference(lc, jac, cols)
    d_g = ssp.relative_difference(lc, gs, cols)
    print(f"libcosim vs fmpy, Jacobi (the same scheme): max relative difference "
          f"{max(d_j.values()):.3g}")
    print("libcosim vs fmpy, Gauss-Seidel (the bench's scheme): "
          + ", ".join(f"{c} {d_g[c]:.3g}" for c in cols))
    return 0 if max(d_j.values()) <= 1e-9 else 1
