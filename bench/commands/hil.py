"""python -m bench hil: the FMUs in a real-time 500 Hz loop across a UDP link (DCP 1.0).

    python -m bench hil plant|rig --bind HOST:PORT [--describe SD.xml] [--heartbeat S]
                                  [--effects SPEC (rig)]
    python -m bench hil controller --plant HOST:PORT [--scenario NAME] --duration S --out DIR

``plant`` serves HydraulicPlant.fmu (``rig``: HydraulicRig.fmu, or the plant
with a message while that FMU is not built) as a DCP slave stepping in real
time; ``controller`` runs the Trajectory and controller FMUs against it in
real time and writes the trace plus a timing report.  Both bind to loopback
unless told otherwise.  Timing convention and the DCP subset:
bench/hil/plant_slave.py, bench/hil/dcp/; with another DCP tool: docs/HIL.md.
"""
NAME = "hil"
HELP = "hardware in the loop: plant FMU and controller FMUs at 500 Hz over UDP (DCP 1.0)"

DEFAULT_ADDR = "127.0.0.1:48500"


def add_arguments(p):
    p.add_argument("role", choices=["plant", "rig", "controller"],
                   help="plant/rig: serve the plant FMU as a DCP slave; controller: run the "
                        "trajectory and controller FMUs against a served plant")
    p.add_argument("--bind", default=None,
                   help=f"HOST:PORT to bind (plant/rig default {DEFAULT_ADDR}; controller "
                        f"default 127.0.0.1:0, any free port)")
    p.add_argument("--plant", default=DEFAULT_ADDR, help="controller: HOST:PORT of the plant slave")
    p.add_argument("--timeout", type=float, default=2.0,
                   help="controller: seconds of the plant's silence after which it is taken as "
                        "gone (default 2); plant/rig: see --heartbeat")
    p.add_argument("--window", type=float, default=None,
                   help="fraction of Ts to wait for the peer's sample before holding the last "
                        "one (plant default 0.8, controller 0.5)")
    p.add_argument("--fmu-dir", default=None, help="directory of the FMUs (default build/fmus)")
    p.add_argument("--backend", choices=["fmu", "core"], default="fmu",
                   help="fmu (the bench); core = the in-process physics core behind the same "
                        "interface, for developing the link without FMUs")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="opt-in: run under SCHED_FIFO at this priority (1..99, needs root or "
                        "CAP_SYS_NICE); default 0 = normal scheduling")
    p.add_argument("--cpu", type=int, default=None,
                   help="opt-in: pin this process to that CPU (os.sched_setaffinity)")
    g = p.add_argument_group("plant/rig")
    g.add_argument("--heartbeat", type=float, default=None,
                   help="declare heartbeat monitoring: without an INF_state from the master for "
                        "this many seconds the slave goes to ERROR_HANDLING (fail-safe u = 0) "
                        "and ERROR_RESOLVED (default: not monitored, as DCPLib masters expect "
                        "unless the description declares it)")
    g.add_argument("--release", type=float, default=None,
                   help="seconds a session waits in ERROR_RESOLVED for STC_reset or "
                        "STC_deregister before the slave goes back to ALIVE (default 30)")
    g.add_argument("--master-timeout", type=float, default=None,
                   help="seconds without any datagram from the master (no command, no control "
                        "PDU, no INF_state), in any state, after which the master is taken as "
                        "gone: fail-safe u = 0 and the session released, so a crashed master "
                        "never locks the slave (default 30, with or without --heartbeat)")
    g.add_argument("--default-scope", action="store_true",
                   help="lenient (like DCPLib xslave's switch): a data id without CFG_scope gets "
                        "Initialization_Run_NonRealTime at STC_prepare instead of "
                        "INCOMPLETE_CONFIG_SCOPE; for masters that send CFG_clear without "
                        "CFG_scope after it")
    g.add_argument("--effects", default="",
                   help="rig: unmodelled effects of the emulator, as for `bench record --effects` "
                        "(e.g. valve_dynamics=fn=80,leakage; python -m bench record "
                        "--list-effects)")
    g.add_argument("--watchdog", type=float, default=0.05,
                   help="seconds without a fresh command before the fail-safe u = 0 (default 0.05)")
    g.add_argument("--sessions", type=int, default=1,
                   help="masters to serve one after the other, 0 = for ever (default 1)")
    g.add_argument("--idle", type=float, default=None,
                   help="exit when no master registers within this many seconds")
    g.add_argument("--report", default=None, help="write the session report(s) as JSON here")
    g.add_argument("--describe", default=None, help="write the DCP slave description XML here")
    g.add_argument("--record-steps", action="store_true",
                   help="put the index of the command applied at every step into the report "
                        "(for bench.hil.controller_master.replay_offline)")
    g = p.add_argument_group("controller")
    g.add_argument("--scenario", default="position_sine_2hz", help="scenario name (python -m bench list)")
    g.add_argument("--duration", type=float, default=None, help="seconds to run (default: the scenario's)")
    g.add_argument("--out", default="out/hil", metavar="DIR",
                   help="output directory (trace.csv, timing.txt, lateness.png; default out/hil)")
    g.add_argument("--controller", choices=["nonlinear", "force", "p", "pd"], default=None)
    g.add_argument("--controller-fmu", default=None, metavar="MY.fmu",
                   help="your controller FMU instead of the bench's (variable contract: "
                        "docs/INTERFACES.md)")
    g.add_argument("--map", action="append", default=[], metavar="OURS=THEIRS", dest="maps",
                   help="connect the contract variable OURS to your controller FMU's THEIRS; repeatable")
    g.add_argument("--friction", choices=["none", "coulomb", "table"], default=None)
    g.add_argument("--rig", default=None, help="nominal rig TOML (default: shipped nominal)")
    g.add_argument("--slave-description", default=None,
                   help="DCP slave description XML of the plant (default: from the plant FMUs "
                        "in --fmu-dir)")
    g.add_argument("--mute-after", type=float, default=None,
                   help="test aid: stop sending commands after this many seconds")
    g = p.add_argument_group("fault injection (on the DAT PDUs this side sends; seeded)")
    g.add_argument("--drop", type=float, default=0.0, help="probability a datagram is dropped")
    g.add_argument("--duplicate", type=float, default=0.0, help="probability it is sent twice")
    g.add_argument("--reorder", type=float, default=0.0,
                   help="probability it is held back and sent after the next one")
    g.add_argument("--garbage", type=float, default=0.0,
                   help="probability a malformed datagram is sent before it")
    g.add_argument("--fault-seed", type=int, default=0, help="seed of the fault injection")


def _faults(args):
    from bench.hil.dcp import FaultInjector
    if not (args.drop or args.duplicate or args.reorder or args.garbage):
        return None
    try:
        return FaultInjector(args.drop, args.duplicate, args.reorder, args.garbage, args.fault_seed)
    except ValueError as exc:
        from hydroservo.errors import BenchError
        raise BenchError(f"hil: {exc}") from None


def _addr(text, what):
    from hydroservo.errors import BenchError

    from bench.hil.dcp import parse_hostport
    try:
        return parse_hostport(text)
    except ValueError as exc:
        raise BenchError(f"hil: {what}: {exc}") from None


def _scheduling(args):
    from hydroservo.errors import BenchError

    from bench.hil.realtime import set_realtime_priority
    try:
        text = set_realtime_priority(args.rt_priority)
    except PermissionError as exc:
        raise BenchError(f"hil: {exc}") from None
    if args.cpu is not None:
        import os
        try:
            os.sched_setaffinity(0, {args.cpu})
        except (AttributeError, OSError, ValueError) as exc:
            raise BenchError(f"hil: cannot pin to CPU {args.cpu} ({exc})") from None
        text += f", pinned to CPU {args.cpu}"
    return text


def _check_numbers(args):
    """Refuse NaN, infinite and negative settings before anything starts."""
    import math

    from hydroservo.errors import BenchError
    checks = [("--watchdog", args.watchdog, False), ("--timeout", args.timeout, False),
              ("--heartbeat", args.heartbeat, False), ("--release", args.release, False),
              ("--master-timeout", args.master_timeout, False),
              ("--window", args.window, False), ("--duration", args.duration, False),
              ("--mute-after", args.mute_after, True)]
    for flag, value, zero_ok in checks:
        if value is None:
            continue
        if not math.isfinite(value) or value < 0 or (value == 0 and not zero_ok):
            raise BenchError(f"hil: {flag} {value}: must be a finite number "
                             f"{'>= 0' if zero_ok else '> 0'}")
    if args.window is not None and args.window > 1:
        raise BenchError(f"hil: --window {args.window}: a fraction of Ts in (0, 1]")
    for flag in ("drop", "duplicate", "reorder", "garbage"):
        value = getattr(args, flag)
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise BenchError(f"hil: --{flag} {value}: a probability in [0, 1]")
    if args.role != "rig" and args.effects:
        raise BenchError("hil: --effects is for `hil rig` (the rig emulator FMU)")


def run(args):
    _check_numbers(args)
    args.scheduling = _scheduling(args)
    if args.role == "controller":
        return run_controller(args)
    return run_plant(args)


def run_plant(args):
    import sys

    from hydroservo.errors import BenchError

    from bench.hil.plant_slave import (
        DEFAULT_MASTER_TIMEOUT,
        DEFAULT_RELEASE,
        DEFAULT_WINDOW,
        DcpPlantSlave,
        open_plant_model,
    )
    bind = _addr(args.bind or DEFAULT_ADDR, "--bind")
    effects = None
    if args.effects:
        from bench.emulator import parse_effects
        effects = parse_effects(args.effects)  # ParameterError (a BenchError): one line
    model = open_plant_model(args.role, args.fmu_dir, args.backend, effects=effects)
    if effects:
        print(f"hil rig: effects {effects}", file=sys.stderr, flush=True)
    try:
        slave = DcpPlantSlave(model, bind, heartbeat=args.heartbeat,
                              release=args.release if args.release is not None else DEFAULT_RELEASE,
                              master_timeout=(args.master_timeout if args.master_timeout is not None
                                              else DEFAULT_MASTER_TIMEOUT),
                              watchdog=args.watchdog,
                           window=args.window if args.window is not None else DEFAULT_WINDOW,
                           faults=_faults(args), describe=args.describe, report_path=args.report,
                           record_steps=args.record_steps,
                           default_scope=args.default_scope)
    except OSError as exc:
        raise BenchError(f"hil: cannot bind {bind[0]}:{bind[1]} ({exc.strerror})") from None
    print(f"hil {args.role}: {args.scheduling}", file=sys.stderr, flush=True)
    reports = slave.serve(args.sessions, args.idle)
    gone = [r for r in reports if r["ended"] != "deregistered"]
    if gone:
        print(f"hil {args.role}: {gone[-1]['ended']}", file=sys.stderr)
        return 1
    return 0


def run_controller(args):
    from hydroservo.errors import BenchError

    from bench.experiment.scenarios import get_scenario
    from bench.hil.controller_master import DEFAULT_WINDOW, format_report, run_hil
    plant = _addr(args.plant, "--plant")
    bind = _addr(args.bind or "127.0.0.1:0", "--bind")
    scenario = get_scenario(args.scenario)
    from bench.experiment.options import plugin_fmus
    fmus, maps = plugin_fmus(args)
    try:
        rec, report = run_hil(scenario, plant, out=args.out, duration=args.duration,
                              fmus=fmus, maps=maps,
                              controller=args.controller, friction=args.friction, rig=args.rig,
                              fmu_dir=args.fmu_dir, backend=args.backend, bind=bind,
                              timeout=args.timeout,
                              window=args.window if args.window is not None else DEFAULT_WINDOW,
                              faults=_faults(args), slave_description=args.slave_description,
                              mute_after=args.mute_after)
    except OSError as exc:
        raise BenchError(f"hil controller: network error ({exc.strerror or exc})") from None
    print(format_report(report))
    print(f"trace:   {args.out}/trace.csv\ntiming:  {args.out}/timing.txt, {args.out}/lateness.png")
    return 0
