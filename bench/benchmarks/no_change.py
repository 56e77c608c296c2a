"""Proof of no change (issue 13): fingerprints of every loop's numbers, before and after.

    python -m bench.benchmarks.no_change --against e0c1242 [--work /tmp/no_change]
    python -m bench.benchmarks.no_change --out AFTER.json [--quick]
    python -m bench.benchmarks.no_change --compare BEFORE.json AFTER.json

``--against COMMIT`` does the whole proof: a ``git worktree`` of COMMIT, its
FMUs built there by its own build_fmus.py / build_fmus3.py, the fingerprints
of its code ("before"), then those of this checkout's refactored rooms
(bench/experiment, fmi, schemes, verify, interop, metrics, benchmarks/perf,
commands/check) laid over the same old tree, with the old physics core and
the old FMUs ("after"), and the comparison.  Laying the new rooms over the old
core isolates the refactor from changes of the physics made meanwhile (the
controller law of issue 14).

Computes, with whatever ``bench`` and ``hydroservo`` are importable (run it
with ``PYTHONPATH=OLD_CHECKOUT:OLD_CHECKOUT/fmu_src`` for the old code), the
sha256 of the numbers of:

- every stored reference case through the FMUs (``bench check``'s runner) and
  in process, the tube results of both (``bench check`` and
  ``bench check --in-process``), and whether the FMU run is bit-identical to
  the in-process run (the FMU-vs-in-process equality);
- the FMU loop with per-FMU timing (the timed loop of ``bench perf``);
- ``perf.step_loop`` (the Python step loop of ``bench perf``) and its
  difference from the compiled loop;
- the batch of ``batch_bench`` (K cases with changes) and its scalar check;
- the Radau reference solver (first samples of three cases, Gauss-Seidel);
- the Jacobi runs of ``bench ssp`` (libcosim and Ecos clocks), the Jacobi
  reference, and the ME loop (when an ME FMU is given).

Only names that exist both before and after issue 13's refactor are used.
``--compare`` prints ``identical`` or ``different`` per item.
"""
import argparse
import hashlib
import json
import sys
import time
from dataclasses import replace

import numpy as np

__all__ = ["fingerprints", "compare", "against", "main", "REFACTORED"]


def _h(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes())
    return h.hexdigest()[:16]


def _trace_hash(tr: dict) -> str:
    return _h(*[tr[k] for k in sorted(tr)])


def _tube(results) -> list:
    return [[r.reference, r.segment, r.tube.variable, bool(r.passed),
             float(f"{r.tube.max_excursion:.12g}")] for r in results]


def fingerprints(fmu_dir=None, me_fmu=None, quick=False, log=print) -> dict:
    """{item: fingerprint} of every loop (see the module docstring).

    Parameters
    ----------
    fmu_dir : path, optional
        Directory of the FMI 2.0 FMUs (default: the bench's build/fmus).
    me_fmu : path, optional
        HydraulicPlantME.fmu for the ME loop (skipped without it).
    quick : bool
        Only the fast subset of the references.
    log : callable
        Progress messages.
    """
    from bench.benchmarks import perf
    from bench.experiment.scenarios import get_scenario
    try:
        from bench.experiment.experiment import experiment, run_in_process
        from bench.fmi.freshness import DEFAULT_FMU_DIR
        from bench.fmi.loop import FmuLoop, run_fmus
    except ImportError:  # the tree before issue 13's split: one module held them all
        from bench.fmi.master import DEFAULT_FMU_DIR, FmuLoop, experiment, run_fmus, run_in_process
    from bench.verify import reference as ref
    from bench.verify import tube

    out = {}
    names = ref.stored_references()
    if quick:
        names = [n for n in ("force_sine_20hz", "position_sine_8.5hz", "step_rise_0.15s_p")
                 if n in names]
    traces_fmu, traces_ip = {}, {}

    def fmu_runner(case):
        t0 = time.perf_counter()
        tr = tube.fmu_runner(case, fmu_dir)
        traces_fmu[case.name] = tr
        rec_f = run_fmus(case.scenario, controller=case.controller, fmu_dir=fmu_dir)
        rec_i = run_in_process(case.scenario, controller=case.controller)
        out[f"fmu_vs_in_process/{case.name}"] = {
            "columns": list(rec_i.columns),
            "bit_identical": all(np.array_equal(rec_f[c], rec_i[c]) for c in rec_i.columns),
            "fmu": _h(rec_f.data), "in_process": _h(rec_i.data)}
        log(f"  {case.name}: {time.perf_counter() - t0:.1f} s")
        return tr

    def ip_runner(case):
        tr = tube.in_process_runner(case)
        traces_ip[case.name] = tr
        return tr

    log(f"check: {len(names)} references through the FMUs")
    res_f = tube.check_scenarios(names, fmu_runner)
    res_i = tube.check_scenarios(names, ip_runner)
    out["check/fmu"] = _tube(res_f)
    out["check/in_process"] = _tube(res_i)
    for n in names:
        out[f"trace/fmu/{n}"] = _trace_hash(traces_fmu[n])
        out[f"trace/in_process/{n}"] = _trace_hash(traces_ip[n])

    log("perf: timed FMU loop, step loop")
    exp = perf.perf_experiment(duration=1.0)
    loop = FmuLoop(exp, fmu_dir)
    try:
        timed = loop.run(timing=True)
    finally:
        loop.close()
    ip = run_in_process(exp)
    out["perf/timed_fmu_loop"] = {"data": _h(timed.data), "equals_in_process":
                                  all(np.array_equal(timed[c], ip[c]) for c in ip.columns)}
    sl = perf.step_loop(exp)
    out["perf/step_loop"] = {"data": _h(sl), "max_rel_diff": float(np.max(np.abs(
        sl[:, 1:] - np.column_stack([ip["u"], ip["x"], ip["p1"], ip["p2"]]))
        / np.max(np.abs(sl[:, 1:]), axis=0)))}

    log("batch")
    from bench.sweep.batch import make_batch
    sc = get_scenario("position_sine_4hz")
    cases = [{}, {"plant.beta": 6e8}, {"model.c": 2.1e-8}, {"gain.kF": 200.0},
             {"plant.coulomb": 300.0}, {"model.mass": 1.0e6}]
    b = make_batch(sc, cases, duration=0.5)
    rec = b.run()
    ok = [k for k, e in enumerate(b.errors) if e is None]
    out["batch"] = {"data": _h(np.nan_to_num(rec, nan=12345.0)), "errors": list(b.errors),
                    "scalar_equal": all(np.array_equal(rec[k], b.run_scalar(k)) for k in ok)}

    log("reference solver (first 150 samples of three cases)")
    for n in ("force_sine_20hz", "position_sine_4hz", "step_rise_0.15s_p"):
        s = ref.get_case(n).setup()
        r = ref.solve_reference(s["P"], s["Pc"], s["Pt"], s["y0"], s["mode0"], 150, s["Ts"])
        out[f"reference/{n}"] = _h(r)

    log("ssp: Jacobi runs and reference")
    from bench.interop import ssp
    jexp = experiment(replace(get_scenario("position_sine_4hz"), duration=0.3))
    for clock in ("libcosim", "ecos"):
        out[f"ssp/jacobi_{clock}"] = _h(ssp.run_jacobi(jexp, fmu_dir=fmu_dir, clock=clock).data)
    jr = ssp.jacobi_reference(jexp)
    out["ssp/jacobi_reference"] = _h(*[jr[k] for k in sorted(jr)])
    lexp = experiment(replace(get_scenario("step_rise_0.15s"), duration=0.3), controller="p")
    out["ssp/jacobi_linear"] = _h(ssp.run_jacobi(lexp, fmu_dir=fmu_dir).data)
    if me_fmu:
        log("ME loop")
        mexp = experiment(replace(get_scenario("position_sine_8.5hz"), duration=0.3))
        a, st = ssp.run_me_loop(mexp, me_fmu)
        b2, _ = ssp.run_me_loop(mexp, me_fmu, fmu_dir=fmu_dir or DEFAULT_FMU_DIR)
        out["ssp/me_loop"] = {"data": _h(a.data), "with_fmus": _h(b2.data),
                              "events": [st["state_events"], st["input_events"]]}
    return out


def compare(before: dict, after: dict) -> list:
    """Lines ``item: identical|different`` for every item of either run.

    Parameters
    ----------
    before, after : dict
        Outputs of :func:`fingerprints`.
    """
    lines = []
    for k in sorted(set(before) | set(after)):
        a, b = before.get(k), after.get(k)
        if a is None or b is None:
            lines.append(f"{k}: only {'after' if a is None else 'before'}")
        else:
            lines.append(f"{k}: {'identical' if a == b else 'different'}")
    return lines


#: The rooms of this checkout laid over the old tree for the "after" run.
REFACTORED = ("bench/experiment", "bench/fmi", "bench/schemes", "bench/verify", "bench/interop",
              "bench/metrics.py", "bench/benchmarks/perf.py", "bench/benchmarks/no_change.py",
              "bench/commands/check.py")


def against(commit: str, work, log=print) -> int:
    """The whole before/after proof against ``commit`` (see the module docstring).

    Parameters
    ----------
    commit : str
        The old commit (e.g. ``e0c1242``).
    work : path
        Scratch directory (the worktree, the FMUs, the overlay, the JSON files).
    log : callable
        Progress and result lines.
    """
    import os
    import shutil
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    old, new = work / "old", work / "new"
    env_old = dict(os.environ, PYTHONPATH=f"{old}{os.pathsep}{old / 'fmu_src'}")
    if not (old / "bench").is_dir():
        subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(old), commit],
                       check=True)
    fmus, fmus3 = old / "build" / "fmus", old / "build" / "fmus3"
    if not (fmus / "NonlinearController.fmu").is_file():
        log(f"building the FMUs of {commit} ...")
        subprocess.run([sys.executable, "build_fmus.py", "--out", str(fmus)], cwd=old, env=env_old,
                       check=True)
    if not (fmus3 / "HydraulicPlantME.fmu").is_file() and (old / "build_fmus3.py").is_file():
        subprocess.run([sys.executable, "build_fmus3.py", "--out", str(fmus3), "HydraulicPlantME"],
                       cwd=old, env=env_old, check=True)
    shutil.rmtree(new, ignore_errors=True)
    shutil.copytree(old, new, symlinks=True, ignore=shutil.ignore_patterns(".git", "build"))
    for rel in REFACTORED:  # the Python files only: data (scenarios, references) stay old
        src = root / rel
        files = sorted(src.rglob("*.py")) if src.is_dir() else [src]
        for f in files:
            if "__pycache__" in f.parts:
                continue
            dst = new / f.relative_to(root)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, dst)
    env_new = dict(os.environ, PYTHONPATH=f"{new}{os.pathsep}{old / 'fmu_src'}")
    args = ["--fmu-dir", str(fmus)]
    if (fmus3 / "HydraulicPlantME.fmu").is_file():
        args += ["--me-fmu", str(fmus3 / "HydraulicPlantME.fmu")]
    script = "bench/benchmarks/no_change.py"
    for tree, env, out in ((old, env_old, "before.json"), (new, env_new, "after.json")):
        if not (tree / script).is_file():  # the old commit has no such script: run ours
            shutil.copy2(root / script, tree / script)
        subprocess.run([sys.executable, str(tree / script), *args, "--out", str(work / out)],
                       cwd=work, env=env, check=True)
    before, after = (json.load(open(work / f, encoding="utf-8")) for f in ("before.json", "after.json"))
    lines = compare(before, after)
    for line in lines:
        log(line)
    n_same = sum(line.endswith(": identical") for line in lines)
    log(f"{n_same}/{len(lines)} identical ({commit} vs this checkout's rooms on {commit}'s core)")
    return 0 if n_same == len(lines) else 1


def main(argv=None) -> int:
    """Command line (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m bench.benchmarks.no_change",
                                description=__doc__.split("\n")[0])
    p.add_argument("--out", help="write the fingerprints to this JSON file")
    p.add_argument("--fmu-dir", default=None)
    p.add_argument("--me-fmu", default=None)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    p.add_argument("--against", metavar="COMMIT", help="the whole before/after proof")
    p.add_argument("--work", default="/tmp/no_change", help="scratch directory of --against")
    a = p.parse_args(argv)
    if a.against:
        return against(a.against, a.work)
    if a.compare:
        before, after = (json.load(open(f, encoding="utf-8")) for f in a.compare)
        lines = compare(before, after)
        for line in lines:
            print(line)
        n_same = sum(line.endswith(": identical") for line in lines)
        print(f"{n_same}/{len(lines)} identical")
        return 0 if n_same == len(lines) else 1
    t0, c0 = time.perf_counter(), time.process_time()
    res = fingerprints(a.fmu_dir, a.me_fmu, a.quick, log=lambda m: print(m, file=sys.stderr))
    print(f"{len(res)} items in {time.perf_counter() - t0:.0f} s wall, "
          f"{time.process_time() - c0:.0f} s CPU", file=sys.stderr)
    text = json.dumps(res, indent=1, sort_keys=True)
    if a.out:
        with open(a.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
