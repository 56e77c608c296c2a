"""How fast the FMI loop runs, and what it costs over running the core in process.

Three ways to run the same 10 s position-tracking experiment (the 4 Hz sine
of Fig. 16 extended to 10 s), each timed as the median of several repeats,
after a first warm-up run so that just-in-time compilation is not counted:

- ``fmi``: the three FMUs through fmpy (:mod:`bench.fmi.loop`), loop only
  (instantiation and initialisation excluded); also, in a separately
  instrumented run, the time inside each FMU's calls per step (doStep plus
  the set/get calls addressed to that FMU);
- ``step_loop``: a plain Python loop over the same core objects the FMUs
  wrap, one call each per sample: ``trajectory.evaluate``,
  ``controller.control``, ``Plant.step`` (no FMI).  This is the fair
  baseline for the FMI *overhead*: same granularity, same Python dispatch,
  only the FMI layer (ctypes, pythonfmu's C++ wrapper, value exchange by
  reference) removed;
- ``compiled``: :func:`hydroservo.closed_loop.simulate`, the whole loop in
  one compiled kernel: the fastest the bench can run a closed loop at all.
"""
import os
import statistics
import time
from dataclasses import replace

import numpy as np
from hydroservo import controller as ctl
from hydroservo import trajectory as traj
from hydroservo.closed_loop import simulate
from hydroservo.plant import Plant

from bench.experiment.experiment import experiment, initial_mode, run_in_process
from bench.experiment.scenarios import get_scenario
from bench.fmi.loop import FmuLoop
from bench.schemes import core, drivers

__all__ = ["PERF_SCENARIO", "PERF_DURATION", "perf_experiment", "step_loop", "step_loop_parts",
           "call_floor", "measure", "report"]

PERF_SCENARIO = "position_sine_4hz"
PERF_DURATION = 10.0


def perf_experiment(rig=None, duration=PERF_DURATION, scenario=PERF_SCENARIO):
    sc = get_scenario(scenario)
    return experiment(replace(sc, duration=duration), rig)


def step_loop(exp):
    """The closed loop as Python calls of the core objects, one per sample and part:
    the core's steppers (:mod:`bench.schemes.core`: ``trajectory.evaluate``,
    ``controller.control``, ``Plant.step``) in the Gauss-Seidel driver.

    Returns the record as an array with the columns time, u, x, p1, p2 (for
    checking it against the other runners)."""
    cols = ("time", "u", "x", "p1", "p2")
    bus = drivers.Bus(cols, exp.n)
    tr = core.CoreTrajectory(bus, exp.Pt)
    ctrl = core.CoreController(bus, exp.Pc, ref=tr.ref)
    plant = core.Rk4Plant(bus, exp.P, exp.Ts, exp.n_sub, exp.y0)
    drivers.gauss_seidel(bus, tr, ctrl, plant, *drivers.uniform_clock(exp.n, exp.Ts))
    return bus.data(cols)


def step_loop_parts(exp):
    """Per-sample ns of each part of :func:`step_loop` (evaluate, control, Plant.step)."""
    clock = time.perf_counter_ns
    plant = Plant(exp.P, exp.Ts, exp.n_sub, x0=exp.y0[0], v0=exp.y0[1], p1_0=exp.y0[2],
                  p2_0=exp.y0[3])
    Pc, Pt = exp.Pc, exp.Pt
    cs = ctl.new_state()
    ref = np.zeros(traj.N_OUT)
    evaluate, control = traj.evaluate, ctl.control
    step, outputs = plant.step, plant.outputs
    Ts = exp.Ts
    ns = np.zeros((exp.n, 3))
    for k in range(exp.n):
        a = clock()
        evaluate(k * Ts, Pt, ref)
        b = clock()
        x, v, p1, p2, F = outputs()
        u = control(x, p1, p2, ref, Pc, cs)
        c = clock()
        step(u)
        d = clock()
        ns[k] = (b - a, c - b, d - c)
    return ns


def call_floor(loop, calls=2000):
    """Median us of one fmi2GetReal of a single value (the Trajectory's x_ref):
    the cost of crossing the FMI boundary once (ctypes, pythonfmu's wrapper)."""
    import ctypes
    clock = time.perf_counter_ns
    unit = loop.traj
    vr, _ = unit.vr_array(["x_ref"])
    buf = (ctypes.c_double * 1)()
    addr = ctypes.addressof(buf)
    get, c = unit.get_real, unit.c
    ns = []
    for _ in range(calls):
        a = clock()
        get(c, vr, 1, addr)
        ns.append(clock() - a)
    return float(np.median(ns)) * 1e-3


def _median_time(fn, repeats):
    times = []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, result


def measure(repeats=5, rig=None, fmu_dir=None, duration=PERF_DURATION, fmus=None, maps=None):
    """All the figures as a dict (seconds unless named otherwise).

    ``fmus``/``maps``: plug-in FMUs in the FMI loop (bench.fmi.loop.run_fmus);
    the comparisons with the in-process loops then measure the user's FMU
    against the bench's core."""
    exp = perf_experiment(rig, duration)
    sim_time = (exp.n - 1) * exp.Ts
    res = {"scenario": f"{PERF_SCENARIO} extended to {sim_time:g} s", "samples": exp.n,
           "Ts": exp.Ts, "n_sub": exp.n_sub, "repeats": repeats, "sim_time": sim_time}

    # compiled in-process loop (warm-up first: numba compile or cache load)
    args = (exp.P, exp.Pc, exp.Pt, exp.y0, initial_mode(exp), exp.n, exp.Ts, exp.n_sub)
    ref = run_in_process(exp)
    res["compiled"], res["compiled_all"], _ = _median_time(
        lambda: simulate(*args), max(repeats, 5))

    # Python loop over the core objects
    step_loop(replace(exp, n=10))
    res["step_loop"], res["step_loop_all"], sl = _median_time(lambda: step_loop(exp), repeats)
    res["step_loop_max_rel_diff"] = float(np.max(np.abs(sl[:, 1:] - np.column_stack(
        [ref["u"], ref["x"], ref["p1"], ref["p2"]])) / np.max(np.abs(sl[:, 1:]), axis=0)))

    parts = step_loop_parts(exp)
    res["step_loop_parts_us_median"] = dict(zip(("evaluate", "control", "Plant.step"),
                                                (float(v) for v in np.median(parts, axis=0) * 1e-3)))

    # the FMUs: warm-up run, then repeats of the loop alone
    fmi_times, fmi_cpu = [], []
    rec = None
    for i in range(repeats + 1):
        loop = FmuLoop(exp, fmu_dir, fmus=fmus, maps=maps)
        try:
            c0 = time.process_time()
            rec = loop.run()
            cpu = time.process_time() - c0
        finally:
            loop.close()
        if i:
            fmi_times.append(rec.meta["wall_time"])
            fmi_cpu.append(cpu)
    res["fmi"] = statistics.median(fmi_times)
    res["fmi_cpu"] = statistics.median(fmi_cpu)
    res["fmi_all"] = fmi_times
    if fmus:
        res["plug_in_fmus"] = {k: str(v) for k, v in fmus.items()}
    diffs = [float(np.max(np.abs(rec[c] - ref[c])) / max(np.max(np.abs(ref[c])), 1e-300))
             for c in ref.columns if c in rec.columns and np.all(np.isfinite(rec[c]))]
    res["fmi_max_rel_diff"] = max(diffs)
    res["fmi_bit_identical"] = all(np.array_equal(rec[c], ref[c]) for c in ref.columns)

    # per-FMU share, from an instrumented run; then the cost of one bare FMI call
    loop = FmuLoop(exp, fmu_dir, fmus=fmus, maps=maps)
    try:
        timed = loop.run(timing=True)
        res["fmi_call_floor_us"] = call_floor(loop)
    finally:
        loop.close()
    ft = timed.meta["fmu_time"]
    res["per_fmu_us"] = {name: float(np.mean(ns)) * 1e-3 for name, ns in ft.items()}
    res["per_fmu_us_median"] = {name: float(np.median(ns)) * 1e-3 for name, ns in ft.items()}
    res["timed_wall"] = timed.meta["wall_time"]

    res["fmi_best"] = min(fmi_times)
    res["fmi_from_medians"] = sum(res["per_fmu_us_median"].values()) * 1e-6 * (exp.n - 1)
    res["load_average"] = os.getloadavg()
    res["compiled_best"] = min(res["compiled_all"])
    res["step_loop_best"] = min(res["step_loop_all"])
    res["rt_factor"] = sim_time / res["fmi"]
    res["ratio_fmi_compiled"] = res["fmi"] / res["compiled"]
    res["ratio_fmi_step_loop"] = res["fmi"] / res["step_loop"]
    res["ratio_best_fmi_compiled"] = res["fmi_best"] / res["compiled_best"]
    res["ratio_best_fmi_step_loop"] = res["fmi_best"] / res["step_loop_best"]
    res["ratio_medians_fmi_step_loop"] = (sum(res["per_fmu_us_median"].values())
                                          / sum(res["step_loop_parts_us_median"].values()))
    return res


def report(res):
    """The figures as text lines."""
    us = lambda s: 1e6 * s / res["samples"]  # noqa: E731 - per-sample microseconds
    lines = [
        f"scenario: {res['scenario']} ({res['samples']} samples at Ts = {res['Ts'] * 1e3:g} ms, "
        f"plant n_sub = {res['n_sub']} RK4 sub-steps), median of {res['repeats']} repeats",
        "",
        f"FMI loop (3 FMUs through fmpy):   {res['fmi']:.3f} s wall, {res['fmi_cpu']:.3f} s CPU"
        f"  = {res['rt_factor']:.1f}x real time by wall, {res['sim_time'] / res['fmi_cpu']:.1f}x by CPU"
        f"  ({us(res['fmi']):.1f} us per sample; best of the repeats {res['fmi_best']:.3f} s "
        f"= {res['sim_time'] / res['fmi_best']:.1f}x)",
        "  per FMU, doStep + its set/get calls (instrumented run, "
        f"{res['timed_wall']:.3f} s):",
    ]
    for name, v in res["per_fmu_us"].items():
        lines.append(f"    {name:<20s} {v:7.1f} us per step (mean), "
                     f"{res['per_fmu_us_median'][name]:7.1f} (median)")
    lines += [
        f"  sum of the per-step medians: {1e6 * res['fmi_from_medians'] / (res['samples'] - 1):.1f} us "
        f"per sample = {res['sim_time'] / res['fmi_from_medians']:.1f}x real time (robust to preemption)",
        f"  one bare FMI call (fmi2GetReal of 1 value): {res['fmi_call_floor_us']:.2f} us (median); "
        f"the loop makes 8 calls per sample",
        f"Python step loop (Plant.step, control, evaluate; no FMI): {res['step_loop']:.3f} s"
        f"  ({us(res['step_loop']):.1f} us per sample; best {res['step_loop_best']:.3f} s)",
        "  per part (median): " + ", ".join(f"{k} {v:.1f} us" for k, v in
                                            res["step_loop_parts_us_median"].items()),
        f"compiled loop (closed_loop.simulate):                      {res['compiled']:.4f} s"
        f"  ({us(res['compiled']):.2f} us per sample; best {res['compiled_best']:.4f} s)",
        "",
        f"FMI overhead vs. the Python step loop (same calls, no FMI): {res['ratio_fmi_step_loop']:.2f}x"
        f" (best of repeats {res['ratio_best_fmi_step_loop']:.2f}x, per-step medians "
        f"{res['ratio_medians_fmi_step_loop']:.2f}x)",
        f"FMI vs. the compiled in-process loop:                       {res['ratio_fmi_compiled']:.1f}x"
        f" (best of repeats {res['ratio_best_fmi_compiled']:.1f}x)",
        "",
        f"floor: 8 FMI calls per sample x {res['fmi_call_floor_us']:.2f} us = "
        f"{8 * res['fmi_call_floor_us']:.1f} us of boundary crossing alone, against "
        f"{us(res['step_loop']):.1f} us for the whole Python step loop and "
        f"{us(res['compiled']):.1f} us compiled",
        "",
        f"load average at the end: {', '.join(f'{v:.1f}' for v in res['load_average'])} "
        f"on {os.cpu_count()} cores (other processes inflate the wall times)",
        f"FMU run vs. in-process run: max relative difference {res['fmi_max_rel_diff']:.3g}"
        f"{' (bit-identical)' if res['fmi_bit_identical'] else ''}; Python step loop "
        f"{res['step_loop_max_rel_diff']:.3g}",
    ]
    return lines
