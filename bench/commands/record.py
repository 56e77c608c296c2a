"""python -m bench record: run a scenario on the emulated rig and write its trace."""
import json
from pathlib import Path

NAME = "record"
HELP = "run a scenario on the rig emulator and write what the sensors give (trace CSV)"


def add_arguments(p):
    p.add_argument("scenario", help="scenario name (python -m bench list)")
    p.add_argument("--effects", default="",
                   help="NAME[=k=v,...][,NAME...] e.g. valve_dynamics=fn=80,zeta=0.6,leakage "
                        "(python -m bench record --list-effects)")
    p.add_argument("--controller", choices=["nonlinear", "force", "p", "pd"], default=None)
    p.add_argument("--friction", choices=["none", "coulomb", "table"], default=None)
    p.add_argument("--rig", default=None, help="nominal rig TOML (default: shipped nominal)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--jitter", type=float, default=0.0,
                   help="nuisance tolerance on every nominal parameter (e.g. 0.02 = +-2%%)")
    p.add_argument("--ideal-sensors", action="store_true",
                   help="no noise, no quantisation (delay effects still apply)")
    p.add_argument("--out", required=False, default=None, help="trace CSV to write")
    p.add_argument("--list-effects", action="store_true", help="list the effects and exit")


def list_effects():
    from bench.emulator import EFFECTS
    for eff in EFFECTS.values():
        print(f"{eff.name}: {eff.description}")
        for par in eff.parameters:
            print(f"    {par.name} = {par.default:g} {par.unit}  [{par.lo:g}, {par.hi:g}]  {par.description}")


def run(args):
    from hydroservo.errors import BenchError
    from hydroservo.rig import load_rig

    from bench.emulator import RigEmulator, Sensors, parse_effects
    from bench.recording import write_record
    from bench.experiment.scenarios import get_scenario

    if args.list_effects:
        list_effects()
        return 0
    if not args.out:
        raise BenchError("record: --out TRACE.csv is required")
    rig = load_rig(args.rig)
    scenario = get_scenario(args.scenario)
    effects = parse_effects(args.effects)
    sensors = Sensors(noise_x=0.0, noise_p=0.0, adc_bits=0) if args.ideal_sensors else Sensors.for_rig(rig)
    emu = RigEmulator(rig, effects, sensors, seed=args.seed, jitter=args.jitter)
    rec = emu.run(scenario, args.controller, args.friction)
    out = Path(args.out)
    write_record(out, rec, rig, scenario, controller=args.controller or scenario.controller)
    settings = out.with_suffix(".effects.json")
    settings.write_text(json.dumps(emu.describe(), indent=2) + "\n", encoding="utf-8")
    print(f"trace:    {out}\nsidecar:  {out.with_suffix('.json')}\neffects:  {settings} (withheld from blind tests)")
    return 0
