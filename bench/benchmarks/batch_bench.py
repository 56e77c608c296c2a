"""Batch simulation throughput: simulated seconds per wall-clock second.

    python -m bench.benchmarks.batch_bench [--scenario position_sine_4hz]
        [--batch 64 256] [--repeats 5] [--threads N] [--json FILE]

Runs the nominal closed loop of a scenario for a batch of K identical cases
through :meth:`bench.sweep.batch.Batch.run` (hydroservo.closed_loop.simulate_batch,
numba prange over the cases, n_sub = hydroservo.plant.substeps sub-steps per
sample).  One warm-up call first (compilation or cache load excluded), then
the median of ``repeats`` timed calls.  Figure: K * duration / median wall
time.  The process CPU time is measured too: on a machine shared with
other work, sim-s per CPU-s times the threads estimates the figure with
the cores to itself.  The scalar loop (closed_loop.simulate, one core) is timed too, for the
parallel efficiency.  Target: >= 1000 sim-s per wall-s on 2 cores.
"""
import argparse
import json
import os
import statistics
import sys
import time

__all__ = ["TARGET", "measure", "main"]

TARGET = 1000.0


def measure(scenario_name="position_sine_4hz", batches=(64, 256), repeats=5, threads=None,
            duration=None, n_sub=None):
    """{'rows': [...], ...}: throughput per batch size and of the scalar loop."""
    import numba
    from hydroservo import closed_loop
    from hydroservo.rig import nominal_rig

    from bench.experiment.scenarios import get_scenario
    from bench.sweep.batch import make_batch

    if threads:
        numba.set_num_threads(int(threads))
    rig = nominal_rig()
    sc = get_scenario(scenario_name)
    t0 = time.perf_counter()
    make_batch(sc, [{}] * 2, rig, duration=0.01).run()
    warmup = time.perf_counter() - t0
    rows = []
    for K in batches:
        b = make_batch(sc, [{}] * K, rig, duration=duration)
        if n_sub:
            b.n_sub[:] = n_sub
        sim = K * (b.n_samples - 1) * b.Ts
        walls, cpus = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            b.run()
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        med = statistics.median(walls)
        cpu = statistics.median(cpus)
        rows.append(dict(batch=K, sim_s=sim, median_wall_s=med, min_wall_s=min(walls),
                         sim_per_wall=sim / med, best_sim_per_wall=sim / min(walls),
                         median_cpu_s=cpu, sim_per_cpu=sim / cpu))
    b = make_batch(sc, [{}], rig, duration=duration)
    if n_sub:
        b.n_sub[:] = n_sub
    walls = []
    for _ in range(max(3, repeats)):
        t0 = time.perf_counter()
        closed_loop.simulate(b.P[0], b.Pc[0], b.Pt, b.y0[0], 0, b.n_samples, b.Ts, int(b.n_sub[0]))
        walls.append(time.perf_counter() - t0)
    scalar = (b.n_samples - 1) * b.Ts / statistics.median(walls)
    return dict(scenario=scenario_name, n_sub=int(b.n_sub[0]), samples=int(b.n_samples),
                Ts=b.Ts, threads=numba.get_num_threads(), threading_layer=_layer(),
                cpus=os.cpu_count(), load_average=os.getloadavg(), warmup_s=warmup,
                scalar_sim_per_wall=scalar, rows=rows, target=TARGET)


def _layer():
    import numba
    try:
        return numba.threading_layer()
    except ValueError:  # no parallel region run yet
        return "unknown"


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m bench.benchmarks.batch_bench", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="position_sine_4hz")
    p.add_argument("--batch", type=int, nargs="+", default=[64, 256], help="batch sizes K")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=None, help="numba threads (default: all cores)")
    p.add_argument("--duration", type=float, default=None, help="override the scenario's duration, s")
    p.add_argument("--n-sub", type=int, default=None,
                   help="what-if: sub-steps per sample instead of hydroservo.plant.substeps")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    a = p.parse_args(argv)
    r = measure(a.scenario, a.batch, a.repeats, a.threads, a.duration, a.n_sub)
    print(f"scenario {r['scenario']}: {r['samples']} samples at Ts = {r['Ts']:g} s, "
          f"n_sub = {r['n_sub']} RK4 sub-steps per sample"
          + (" (--n-sub what-if, not the default)" if a.n_sub else " (hydroservo.plant.substeps)"))
    print(f"numba: {r['threads']} threads, layer {r['threading_layer']}; {r['cpus']} cpus; "
          f"load average {r['load_average'][0]:.2f} (shared machine: other load lowers the figure)")
    print(f"warm-up (compile or cache load, excluded): {r['warmup_s']:.2f} s")
    print(f"{'batch':>6} {'sim s':>8} {'median wall s':>14} {'sim-s/wall-s':>13} {'best':>8} "
          f"{'sim-s/cpu-s':>12} {'x threads':>10}")
    for row in r["rows"]:
        print(f"{row['batch']:>6} {row['sim_s']:>8.1f} {row['median_wall_s']:>14.4f} "
              f"{row['sim_per_wall']:>13.0f} {row['best_sim_per_wall']:>8.0f} "
              f"{row['sim_per_cpu']:>12.0f} {row['sim_per_cpu'] * r['threads']:>10.0f}")
    print("(sim-s/cpu-s x threads: what the batch would give with the cores to itself; "
          "on a loaded machine the wall-clock figure is lower)")
    print(f"scalar loop (1 core): {r['scalar_sim_per_wall']:.0f} sim-s/wall-s; "
          f"parallel efficiency at the largest batch: "
          f"{r['rows'][-1]['sim_per_wall'] / (r['scalar_sim_per_wall'] * r['threads']):.0%}")
    best = max(row["sim_per_wall"] for row in r["rows"])
    print(f"target >= {TARGET:.0f} sim-s/wall-s: {'met' if best >= TARGET else 'NOT met'} "
          f"(best median {best:.0f})")
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(r, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
