"""HIL timing benchmark: plant and controller FMUs at 500 Hz in two processes over loopback.

    python -m bench.benchmarks.hil_bench [--duration 60] [--scenario position_sine_2hz]
        [--rt-priority N] [--out DIR] [--json FILE]

Starts ``python -m bench hil plant`` (HydraulicPlant.fmu, a DCP slave) and
``python -m bench hil controller`` (Trajectory + NonlinearController FMUs,
the DCP master) as two processes on 127.0.0.1, both paced at 500 Hz on
their own absolute schedules, and reports for each side: start lateness
p50/p99/max, compute time, overruns (a step ending after the next
deadline) and their share, the real-time factor, and the samples that
missed their window (held).  Targets: start lateness p99 <= 200 us and
<= 0.1 % overruns.  The machine's load average (os.getloadavg) is reported
before, during (as each side saw it) and after: on a shared machine the
figures are what the machine gave at that time.

``--rt-priority N`` runs both sides under SCHED_FIFO (needs root or
CAP_SYS_NICE), ``--pin`` pins the plant to CPU 0 and the controller to
CPU 1; the default is normal scheduling, unpinned.  First, ``--baseline``
seconds of the pacer alone (no FMU, no network) under the same scheduling
give the machine's own floor: on a shared VM, millisecond stalls that no
priority removes show up there too.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TARGET_P99_US = 200.0
TARGET_OVERRUN_SHARE = 0.001


def _load():
    return tuple(round(x, 2) for x in os.getloadavg())


def _env():
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), str(ROOT / "fmu_src"), os.environ.get("PYTHONPATH", "")]))


def measure(duration=60.0, scenario="position_sine_2hz", rt_priority=0, out=None, fmu_dir=None,
            pin=False):
    """Run the loop; returns {'plant': summary, 'controller': summary, ...}."""
    out = Path(out or tempfile.mkdtemp(prefix="hil_bench_"))
    out.mkdir(parents=True, exist_ok=True)
    report = out / "plant_report.json"
    common = ["--rt-priority", str(rt_priority)] + (["--fmu-dir", str(fmu_dir)] if fmu_dir else [])
    load_before = _load()
    plant = subprocess.Popen([sys.executable, "-m", "bench", "hil", "plant", "--bind",
                              "127.0.0.1:0", "--report", str(report), "--idle", "120",
                              "--heartbeat", "5", *common,
                              *(["--cpu", "0"] if pin else [])], cwd=ROOT, env=_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines, addr, ready = [], [], threading.Event()

    def drain():
        for line in plant.stderr:
            lines.append(line)
            m = re.search(r"listening on ([\d.]+):(\d+)", line)
            if m:
                addr.append(f"{m.group(1)}:{m.group(2)}")
                ready.set()
        ready.set()
    t = threading.Thread(target=drain, daemon=True)
    t.start()
    ready.wait(120)
    if not addr:
        plant.kill()
        raise SystemExit("plant did not start:\n" + "".join(lines))
    try:
        ctl = subprocess.run([sys.executable, "-m", "bench", "hil", "controller", "--plant",
                              addr[0], "--scenario", scenario, "--duration", str(duration),
                              "--out", str(out), *common,
                              *(["--cpu", "1"] if pin else [])], cwd=ROOT, env=_env(),
                             capture_output=True, text=True, timeout=duration + 180)
        if ctl.returncode == 0:
            plant.wait(60)
    finally:
        if plant.poll() is None:
            plant.kill()
        t.join(5)
    if ctl.returncode != 0:
        raise SystemExit(f"controller failed ({ctl.returncode}):\n{ctl.stderr}\n"
                         f"plant:\n{''.join(lines)}")
    prep = json.loads(report.read_text())[-1]
    crep = json.loads((out / "timing.json").read_text())
    res = {"duration_s": duration, "scenario": scenario,
           "scheduling": (f"SCHED_FIFO {rt_priority}" if rt_priority else "normal (SCHED_OTHER)")
           + (", plant on CPU 0, controller on CPU 1" if pin else ""),
           "loadavg_before": load_before, "loadavg_after": _load(),
           "cpus": os.cpu_count(), "out": str(out),
           "plant": prep["timing"], "controller": crep["timing"],
           "plant_commands": prep["commands"], "controller_sensors": crep["sensors"]}
    from bench.hil.realtime import lateness_histogram_from_summaries
    lateness_histogram_from_summaries(out / "bench_lateness.png",
                                      {"plant": res["plant"], "controller": res["controller"]},
                                      title=f"HIL start lateness, {duration:g} s at 500 Hz, "
                                            f"{res['scheduling']}")
    return res


def baseline(seconds=10.0, rt_priority=0, cpu=None):
    """The machine's floor: the same pacer with no work, no FMU, no network,
    in this process under the same scheduling (start lateness summary)."""
    from bench.hil.realtime import Pacer, Timing, quiet_gc, realtime_priority
    old_aff = os.sched_getaffinity(0)
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    try:
        with realtime_priority(rt_priority), quiet_gc():
            pacer = Pacer(0.002)
            tm = Timing(0.002, int(seconds * 500) + 1)
            tm.wall_start_ns = pacer.start()
            for k in range(int(seconds * 500)):
                now, late = pacer.wait(k)
                tm.add(late, 0, 0, False)
            tm.wall_end_ns = time.perf_counter_ns()
    finally:
        os.sched_setaffinity(0, old_aff)
    s = tm.summary()
    lat = tm.lateness
    s["over_200us"] = int((lat > 200_000).sum())
    s["over_1ms"] = int((lat > 1_000_000).sum())
    return s


def format_result(res):
    lines = [f"HIL loopback benchmark: {res['duration_s']:g} s at 500 Hz, two processes, "
             f"{res['scheduling']}, scenario {res['scenario']}",
             f"load average {res['loadavg_before']} before, {res['loadavg_after']} after "
             f"({res['cpus']} CPUs, shared with other jobs)",
             f"{'side':<11}{'late p50':>10}{'p99':>9}{'max':>10}{'compute p50':>13}"
             f"{'p99':>8}{'overruns':>10}{'share':>9}{'RT factor':>11}{'held':>7}"]
    for side, chan in (("plant", "plant_commands"), ("controller", "controller_sensors")):
        s = res[side]
        la, co = s["lateness"], s["compute"]
        lines.append(f"{side:<11}{la['p50_us']:>8.1f}us{la['p99_us']:>7.1f}us{la['max_us']:>8.0f}us"
                     f"{co['p50_us']:>11.1f}us{co['p99_us']:>6.0f}us{s['overruns']:>10d}"
                     f"{100 * s['overrun_share']:>8.3f}%{s['rt_factor']:>11.4f}"
                     f"{res[chan]['held']:>7d}")
    ok = all(res[s]["lateness"]["p99_us"] <= TARGET_P99_US and
             res[s]["overrun_share"] <= TARGET_OVERRUN_SHARE for s in ("plant", "controller"))
    b = res.get("baseline")
    if b:
        la = b["lateness"]
        lines.append(f"{'floor':<11}{la['p50_us']:>8.1f}us{la['p99_us']:>7.1f}us{la['max_us']:>8.0f}us"
                     f"   (the pacer alone, {b['sim_s']:.0f} s, same scheduling: "
                     f"{b['over_200us']} starts > 200 us, {b['over_1ms']} > 1 ms = "
                     f"{100 * b['over_1ms'] / max(1, b['steps']):.3f} %)")
    lines.append(f"target p99 <= {TARGET_P99_US:.0f} us and overruns <= "
                 f"{100 * TARGET_OVERRUN_SHARE:.1f} %: {'met' if ok else 'NOT met'}")
    lines.append(f"held = samples whose peer value missed its window (kept the last one); "
                 f"outputs in {res['out']} (bench_lateness.png, trace.csv, timing.txt)")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m bench.benchmarks.hil_bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--scenario", default="position_sine_2hz")
    p.add_argument("--rt-priority", type=int, default=0)
    p.add_argument("--pin", action="store_true",
                   help="pin the plant to CPU 0 and the controller to CPU 1")
    p.add_argument("--baseline", type=float, default=10.0,
                   help="seconds of the pacer alone (no FMU, no network) first, as the "
                        "machine's floor; 0 = skip (default 10)")
    p.add_argument("--fmu-dir", default=None)
    p.add_argument("--out", default=None, help="directory for the run's outputs")
    p.add_argument("--json", default=None, help="write the figures as JSON here")
    args = p.parse_args(argv)
    base = baseline(args.baseline, args.rt_priority, 0 if args.pin else None) \
        if args.baseline > 0 else None
    res = measure(args.duration, args.scenario, args.rt_priority, args.out, args.fmu_dir,
                  args.pin)
    res["baseline"] = base
    print(format_result(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
