"""python -m bench record: run a scenario on the emulated rig and write its trace.

Writes one output set into the ``--out`` directory (default ``out/``):
``SCENARIO.csv`` (the trace, docs/FORMAT.md), ``SCENARIO.json`` (its blind
sidecar) and ``SCENARIO.effects.json`` (the withheld effect settings).  The
three appear together or not at all (:class:`bench.outputs.OutputSet`: the
CSV is renamed into place last), and the sidecar and the effects file both
carry ``trace_sha256``, the SHA-256 of the CSV they belong to.  The set is
locked from before the run to its commit: a second ``record`` into the same
set is refused with one line instead of mixing its files with the first's.  ``--out
NAME.csv`` (the older form) names the trace file itself.
"""
import json
import math
from pathlib import Path

NAME = "record"
HELP = "run a scenario on the rig emulator and write what the sensors give (trace CSV)"
#: Largest seed (numpy's SeedSequence takes any non-negative integer; this keeps it readable).
MAX_SEED = 2**63 - 1


def add_arguments(p):
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario name (python -m bench list); not needed with --list-effects")
    p.add_argument("--effects", default="",
                   help="NAME[=k=v,...][,NAME...] e.g. valve_dynamics=fn=80,zeta=0.6,leakage "
                        "(python -m bench record --list-effects)")
    p.add_argument("--controller", choices=["nonlinear", "force", "p", "pd"], default=None)
    p.add_argument("--friction", choices=["none", "coulomb", "table"], default=None)
    p.add_argument("--rig", default=None, help="nominal rig TOML (default: shipped nominal)")
    p.add_argument("--seed", type=int, default=0, help=f"seed of the sensor noise, 0..{MAX_SEED}")
    p.add_argument("--jitter", type=float, default=0.0,
                   help="nuisance tolerance on every nominal parameter, in [0, 0.5) "
                        "(e.g. 0.02 = +-2%%)")
    p.add_argument("--ideal-sensors", action="store_true",
                   help="no noise, no quantisation (delay effects still apply)")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="output directory (default: out/): SCENARIO.csv, SCENARIO.json, "
                        "SCENARIO.effects.json; a path ending in .csv names the trace itself")
    p.add_argument("--list-effects", action="store_true", help="list the effects and exit")


def list_effects():
    from bench.emulator import EFFECTS
    for eff in EFFECTS.values():
        print(f"{eff.name}: {eff.description}")
        for par in eff.parameters:
            print(f"    {par.name} = {par.default:g} {par.unit}  [{par.lo:g}, {par.hi:g}]  {par.description}")


def output_names(args):
    """(directory, trace file name) of the output set."""
    out = Path(args.out)
    if out.suffix == ".csv":
        return out.parent, out.name
    return out, f"{args.scenario}.csv"


def run(args):
    from hydroservo.errors import BenchError
    from hydroservo.rig import load_rig

    from bench.emulator import RigEmulator, Sensors, parse_effects
    from bench.experiment.experiment import check_rig, check_run_size
    from bench.experiment.isolated import CHILD_SAMPLES, call_in_child
    from bench.experiment.scenarios import get_scenario
    from bench.outputs import OutputSet, check_file
    from bench.progress import note
    from bench.recording import file_sha256, write_record
    from bench.traces import atomic_write, sidecar_path

    if args.list_effects:
        list_effects()
        return 0
    if not args.scenario:
        raise BenchError("record: a SCENARIO is required (python -m bench list), "
                         "or --list-effects")
    if not 0 <= args.seed <= MAX_SEED:
        raise BenchError(f"record: --seed {args.seed} must be between 0 and {MAX_SEED}")
    if not (math.isfinite(args.jitter) and 0.0 <= args.jitter < 0.5):
        raise BenchError(f"record: --jitter {args.jitter} must be a number in [0, 0.5)")
    # everything the user gave is checked, and the destination too, before the run
    rig = load_rig(args.rig)
    check_rig(rig)
    scenario = get_scenario(args.scenario)
    n_samples = check_run_size(scenario, rig)
    effects = parse_effects(args.effects)
    directory, trace_name = output_names(args)
    check_file(directory / trace_name)
    stem = trace_name[:-len(".csv")]
    names = [f"{stem}.effects.json", f"{stem}.json", trace_name]   # the trace last: it commits

    sensors = Sensors(noise_x=0.0, noise_p=0.0, adc_bits=0) if args.ideal_sensors else Sensors.for_rig(rig)
    emu = RigEmulator(rig, effects, sensors, seed=args.seed, jitter=args.jitter)
    note(f"record: {scenario.name}, {scenario.duration:g} s on the emulated rig", level=1)
    with OutputSet(directory, names) as out:   # locked from here: a second writer is refused
        if n_samples > CHILD_SAMPLES:   # a long compiled run: in a child, so Ctrl-C stops it
            rec = call_in_child(emu.run, scenario, args.controller, args.friction)
        else:
            rec = emu.run(scenario, args.controller, args.friction)
        trace = out.path(trace_name)
        write_record(trace, rec, rig, scenario, controller=args.controller or scenario.controller)
        digest = file_sha256(trace)
        side = sidecar_path(trace)
        meta = json.loads(side.read_text(encoding="utf-8"))
        meta["trace_sha256"] = digest
        atomic_write(side, json.dumps(meta, indent=2) + "\n")
        settings = dict(emu.describe(), trace_sha256=digest)
        atomic_write(out.path(names[0]), json.dumps(settings, indent=2) + "\n")
    final = [out.final(n) for n in names]
    print(f"trace:    {final[2]}\nsidecar:  {final[1]}\neffects:  {final[0]} (withheld from blind tests)")
    return 0
