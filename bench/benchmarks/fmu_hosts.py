"""Steady-state µs per doStep of the HydraulicPlant FMU, numba and pure-Python paths,
in fmpy and in fmusim (issue 12), and the cost of the first doStep.

    nice -n 5 python -m bench.benchmarks.fmu_hosts [--fmu-dir DIR] [--repeat 3] [--steps 2000]

- fmpy: a fresh process that has not imported hydroservo (the FMU's bundled core
  runs), FMU2Slave setReal(u) + doStep + getReal(x, v, p1, p2) per step; the
  first doStep is timed on its own, the steady state over ``--steps`` steps.
- fmusim: CS runs of two lengths; (wall(T2) - wall(T1)) / steps, so process
  start, Python start-up and the first step cancel.  Pure: Debian's
  /usr/bin/python3 found by the shim (no numpy, no numba, env -i); numba: the
  running Python's libpython (HYDROSERVO_LIBPYTHON), kernels from the warm
  per-user cache.

Prints medians over ``--repeat`` runs, CPU time (process_time of the child for
fmpy, user+sys of the child for fmusim) beside wall time, and the load average.
"""
import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[2]
FMUSIM = Path(os.environ.get("HYDROSERVO_INTEROP", Path.home() / ".cache" / "hydroservo-interop")) \
    / "importers" / "fmusim"

_FMPY = r"""
import json, math, sys, time
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu, n = sys.argv[1], int(sys.argv[2])
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
d = extract(fmu)
s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="bench")
s.instantiate()
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
s.exitInitializationMode()
out = [vr["x"], vr["v"], vr["p1"], vr["p2"]]
h = 0.002
c0, w0 = time.process_time(), time.perf_counter()
s.setReal([vr["u"]], [0.0])
s.doStep(0.0, h)
first = time.perf_counter() - w0
c1, w1 = time.process_time(), time.perf_counter()
for k in range(1, n + 1):
    s.setReal([vr["u"]], [0.3 * math.sin(2 * math.pi * 2 * k * h)])
    s.doStep(k * h, h)
    s.getReal(out)
w2, c2 = time.perf_counter(), time.process_time()
import hydroservo.jit as j
print(json.dumps({"first_s": first, "us": 1e6 * (w2 - w1) / n, "cpu_us": 1e6 * (c2 - c1) / n,
                  "compiled": j.COMPILED}))
s.terminate()
s.freeInstance()
"""


def _fmpy(fmu, steps, env):
    p = subprocess.run([sys.executable, "-c", _FMPY, str(fmu), str(steps)], capture_output=True,
                       text=True, env=env)
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-2000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def _fmusim_once(fmu, stop, env, inp, out):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([str(FMUSIM), "--interface-type", "cs", "--stop-time", repr(stop),
                        "--output-interval", "0.002", "--input-file", str(inp), "--output-file",
                        str(out), str(fmu)], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(p.stdout[-1000:] + p.stderr[-1000:])
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _fmusim(fmu, steps, env, tmp):
    import math
    inp = Path(tmp) / "u.csv"
    with open(inp, "w") as f:
        f.write("time,u\n")
        for k in range(2 * steps + 2):
            f.write(f"{k * 0.002!r},{0.3 * math.sin(2 * math.pi * 2 * k * 0.002)!r}\n")
    short, long_ = 0.002 * 10, 0.002 * (steps + 10)
    w1, c1 = _fmusim_once(fmu, short, env, inp, Path(tmp) / "o1.csv")
    w2, c2 = _fmusim_once(fmu, long_, env, inp, Path(tmp) / "o2.csv")
    return {"us": 1e6 * (w2 - w1) / steps, "cpu_us": 1e6 * (c2 - c1) / steps}


def _libpython():
    d = sysconfig.get_config_var("LIBDIR") or ""
    for k in ("INSTSONAME", "LDLIBRARY"):
        p = Path(d) / (sysconfig.get_config_var(k) or "")
        if p.is_file() and ".so" in p.name:
            return p
    return None


def main(argv=None) -> int:
    """Run the benchmark and print a table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fmu-dir", default=str(ROOT / "build" / "fmus"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args(argv)
    fmu = Path(args.fmu_dir) / "HydraulicPlant.fmu"
    subprocess.run([sys.executable, "-c", "import hydroservo.jit as j; j.warm()"],
                   env=dict(os.environ, HYDROSERVO_JIT="on"), check=True)
    base = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LD_PRELOAD")}
    rows = []
    for label, env in (("numba", dict(base, HYDROSERVO_JIT="on")),
                       ("pure", dict(base, HYDROSERVO_JIT="off"))):
        runs = [_fmpy(fmu, args.steps, env) for _ in range(args.repeat)]
        rows.append((f"fmpy {label}", statistics.median(r["us"] for r in runs),
                     statistics.median(r["cpu_us"] for r in runs),
                     statistics.median(r["first_s"] for r in runs), runs[0]["compiled"]))
    lib = _libpython()
    with tempfile.TemporaryDirectory() as tmp:
        sims = []
        if lib is not None:
            sims.append(("fmusim numba", {"PATH": "/usr/bin:/bin", "HOME": str(Path.home()),
                                          "HYDROSERVO_LIBPYTHON": str(lib), "HYDROSERVO_JIT": "on"}))
            sims.append(("fmusim pure (same Python)", {"PATH": "/usr/bin:/bin", "HOME": str(Path.home()),
                                                       "HYDROSERVO_LIBPYTHON": str(lib),
                                                       "HYDROSERVO_JIT": "off"}))
        sims.append(("fmusim pure (Debian python3)", {"PATH": "/usr/bin:/bin"}))
        for label, env in sims:
            runs = [_fmusim(fmu, args.steps, env, tmp) for _ in range(args.repeat)]
            rows.append((label, statistics.median(r["us"] for r in runs),
                         statistics.median(r["cpu_us"] for r in runs), None, None))
    print(f"HydraulicPlant.fmu, {args.steps} steps of 2 ms, median of {args.repeat}; "
          f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    print(f"{'host / path':32s} {'wall us/step':>13s} {'cpu us/step':>12s} {'first doStep s':>15s}")
    for label, us, cpu, first, compiled in rows:
        f = f"{first:.4f}" if first is not None else "-"
        print(f"{label:32s} {us:13.1f} {cpu:12.1f} {f:>15s}"
              + ("" if compiled is None else f"   (compiled={compiled})"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
