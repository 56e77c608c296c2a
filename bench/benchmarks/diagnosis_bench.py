"""CPU and wall time of ``bench diagnose``: an older commit against this tree, side by side.

Each run is ``python -m bench diagnose EXCITE CHECK --out DIR`` in a child
process (imports, JIT cache load, fitting and report included); its CPU time
is the child's user + system time (``resource.getrusage(RUSAGE_CHILDREN)``,
i.e. time.process_time of the child including its threads), its wall time
the elapsed time.  Old and new runs alternate, after one warm-up run each
(numba compiles into its cache on a first run), so both see the same load;
the load average is printed before and after.  The old code runs from a git
worktree (``git worktree add /tmp/old e0c1242``) with PYTHONPATH pointing at
it; ``--new`` likewise runs the new code from a worktree (e.g. of HEAD, when
the shared working tree is mid-edit).

    python -m bench.benchmarks.diagnosis_bench [--old /tmp/old] [--repeat 3] [--jobs 2]
    python -m bench.benchmarks.diagnosis_bench --long 600   # a 10-minute trace, new code only
"""
import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[3] / "shared" / "data" / "examples" / "valve_dynamics"


def _load():
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f}"


def run_once(src, traces, out, jobs=None, extra=()):
    """(cpu s, wall s, max RSS MB, exit code) of one diagnose run in a child process."""
    env = dict(os.environ)
    src = Path(src).resolve()
    env["PYTHONPATH"] = f"{src}{os.pathsep}{src / 'fmu_src'}"
    cmd = [sys.executable, "-m", "bench", "diagnose", *(str(Path(t).resolve()) for t in traces),
           "--out", str(Path(out).resolve())]
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    cmd += ["--quiet", *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # cwd = the tree: `python -m` puts the working directory first on sys.path
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=src)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode:
        sys.stderr.write(proc.stderr[-2000:])
    return cpu, wall, after.ru_maxrss / 1024.0, proc.returncode, proc.stdout.strip().splitlines()[:1]


def side_by_side(old, traces, repeat, jobs, new=None):
    new_src = Path(new) if new else Path(__file__).resolve().parents[2]
    with tempfile.TemporaryDirectory() as tmp:
        print(_load(), flush=True)
        print("warm-up (JIT caches)...", flush=True)
        run_once(old, traces, Path(tmp) / "old")
        run_once(new_src, traces, Path(tmp) / "new", jobs)
        res = {"old": [], "new": []}
        for i in range(repeat):
            for key, src, j in (("old", old, None), ("new", new_src, jobs)):
                cpu, wall, rss, rc, verdict = run_once(src, traces, Path(tmp) / key, j)
                res[key].append((cpu, wall))
                print(f"  run {i + 1} {key}: CPU {cpu:6.2f} s  wall {wall:6.2f} s  rc {rc}  "
                      f"{verdict[0] if verdict else ''}  ({_load()})", flush=True)
        print(_load())
    med = {k: (statistics.median(c for c, _ in v), statistics.median(w for _, w in v)) for k, v in res.items()}
    print(f"median old ({old}): CPU {med['old'][0]:.2f} s, wall {med['old'][1]:.2f} s")
    print(f"median new ({new_src}, --jobs {jobs}): CPU {med['new'][0]:.2f} s, wall {med['new'][1]:.2f} s")
    print(f"CPU ratio old/new {med['old'][0] / med['new'][0]:.1f}x; wall ratio {med['old'][1] / med['new'][1]:.1f}x")
    return med


def long_trace(seconds, jobs, new=None):
    """Record a long trace on the emulated rig, then diagnose it (new code): CPU, wall, memory."""
    from hydroservo.rig import nominal_rig

    from bench.emulator import RigEmulator, Sensors
    from bench.experiment.scenarios import get_scenario
    from bench.recording import write_record

    rig = nominal_rig()
    emu = RigEmulator(rig, {"leakage": {"C": 1e-12}}, Sensors.for_rig(rig), seed=3, jitter=0.01)
    new_src = Path(new) if new else Path(__file__).resolve().parents[2]
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for name, dur in (("excite", seconds), ("check", 20.0)):
            sc = get_scenario(name)
            rec = emu.run(sc, duration=dur)
            p = Path(tmp) / f"{name}.csv"
            write_record(p, rec, rig, sc)
            paths.append(p)
        n = sum(1 for _ in open(paths[0])) - 1
        print(f"{_load()}; trace {paths[0].name}: {n} rows ({seconds:g} s)", flush=True)
        cpu, wall, rss, rc, verdict = run_once(new_src, paths, Path(tmp) / "out", jobs)
        print(f"long trace: CPU {cpu:.1f} s, wall {wall:.1f} s, max RSS {rss:.0f} MB, rc {rc}, "
              f"{verdict[0] if verdict else ''} ({_load()})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default="/tmp/old", help="worktree of the old commit (default /tmp/old)")
    ap.add_argument("--new", default=None, help="tree of the new code (default: this one; e.g. a worktree of HEAD)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--example", default=str(EXAMPLE), help="folder with excite.csv and check.csv")
    ap.add_argument("--long", type=float, default=None, help="diagnose a trace of this many seconds instead")
    a = ap.parse_args(argv)
    if a.long:
        long_trace(a.long, a.jobs, a.new)
        return 0
    ex = Path(a.example)
    side_by_side(a.old, [ex / "excite.csv", ex / "check.csv"], a.repeat, a.jobs, a.new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
