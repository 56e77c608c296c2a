"""Benchmark of the parameter identification (section V.A, Fig. 6) on emulated data.

Run: ``python -m bench.benchmarks.identification_bench [--quick] [--seeds N]``.

The rig emulator is given known parameter errors (``parameter_error``:
c_scale 0.85, c_skew 1.1, beta_scale 0.8) and the Stribeck friction of the
``stiction`` effect (defaults: breakaway 2.2x / 1.5x Coulomb, v_s 1 cm/s).
Then:

- valve and bulk modulus: the ``open_loop_sweep`` scenario (chirp 0.5-25 Hz
  on u, weak P loop to stay in stroke) is recorded with ideal sensors and
  with the default sensor noise and 16-bit quantisation (several seeds), and
  :func:`bench.identification.identify_valve_and_beta` must find beta and
  every c_i within 1 % (ideal) and 3 % (noisy) of the emulator's values;
- friction: open-loop runs at constant u = +-(0.0025 ... 0.5), each started
  at the stroke end behind it, go through
  :func:`bench.identification.identify_friction`; the table must lie within
  10 % of the true slip friction (hydroservo.friction.slip_force) at every
  breakpoint.  The curve between the breakpoints is reported too (not a
  target): inside the stick-slip band no open-loop constant-command run
  measures it.

Prints the tables and PASS/FAIL per target; ``main`` returns 0 when every
target passes.
"""
import argparse
import math
import sys
import time

import numpy as np
from hydroservo import parameters as prm
from hydroservo.friction import slip_force
from hydroservo.rig import nominal_rig

from bench.emulator import EFFECTS, RigEmulator, Sensors
from bench.experiment.scenarios import Scenario, get_scenario
from bench.identification import identify_friction, identify_valve_and_beta, signals, table_eval

#: The known parameter errors of the benchmark rig.
PARAMETER_ERROR = dict(c_scale=0.85, c_skew=1.1, beta_scale=0.8, mass_scale=1.0, coulomb_scale=1.0)
#: Constant commands of the friction runs (each used with both signs).
LEVELS = (0.0025, 0.005, 0.01, 0.02, 0.04, 0.08, 0.15, 0.3, 0.5)
#: Targets: valve/beta relative error (ideal, noisy); friction at the breakpoints.
TARGET_IDEAL = 0.01
TARGET_NOISY = 0.03
TARGET_FRICTION = 0.10


def benchmark_effects():
    """Effects of the benchmark rig: parameter errors plus Stribeck friction."""
    return {"parameter_error": dict(PARAMETER_ERROR), "stiction": EFFECTS["stiction"].defaults()}


def emulator(rig, noisy, seed=0, effects=None):
    sensors = Sensors.for_rig(rig) if noisy else Sensors.ideal()
    return RigEmulator(rig, benchmark_effects() if effects is None else effects, sensors, seed=seed)


def true_values(P):
    """The emulator's beta and c_i."""
    return {"beta": P[prm.BETA], "c1": P[prm.C1], "c2": P[prm.C2], "c3": P[prm.C3], "c4": P[prm.C4]}


def sweep_record(emu, duration=None):
    """A closed-loop record of the open-loop sine sweep on the emulator."""
    return emu.run(get_scenario("open_loop_sweep"), duration=duration)


def no_load_speed(rig, u):
    """Rough no-load piston speed at command u (nominal orifices), m/s."""
    A1, A2 = rig.A1, rig.A2
    if u >= 0:
        k = rig["ps"] * A1 / (A1 ** 3 / rig["c1"] ** 2 + A2 ** 3 / rig["c3"] ** 2)
    else:
        k = rig["ps"] * A2 / (A2 ** 3 / rig["c4"] ** 2 + A1 ** 3 / rig["c2"] ** 2)
    return abs(u) * math.sqrt(k)


def constant_command_scenario(rig, level, duration):
    """Open-loop run at constant u = level (P law, kP = 0) from the stroke end behind it."""
    x0 = 0.0 if level > 0 else rig["stroke"]
    return Scenario(f"constant_u_{level:+g}", f"open loop, constant valve command u = {level:+g}",
                    "moves", "p", float(duration), x0,
                    {"moves": [], "u_off": float(level), "gains": {"kP": 0.0}})


def run_duration(rig, level, t_max=6.0, fill=0.75):
    """Duration that uses about ``fill`` of the stroke (at most t_max, at least 1 s)."""
    return float(min(t_max, max(1.0, fill * rig["stroke"] / no_load_speed(rig, level))))


def friction_records(emu, levels=LEVELS, t_max=6.0):
    """Constant-command records at +-levels: list of (level, record)."""
    out = []
    for sign in (1.0, -1.0):
        for lev in levels:
            u = sign * lev
            sc = constant_command_scenario(emu.rig, u, run_duration(emu.rig, u, t_max))
            out.append((u, emu.run(sc)))
    return out


def valve_case(rig, noisy, seed, duration=None):
    emu = emulator(rig, noisy, seed)
    res = identify_valve_and_beta(sweep_record(emu, duration), rig)
    truth = true_values(emu.P)
    errors = {k: v / truth[k] - 1.0 for k, v in res.values().items()}
    errors["beta_side1"] = res.beta_side1 / truth["beta"] - 1.0
    errors["beta_side2"] = res.beta_side2 / truth["beta"] - 1.0
    return res, truth, errors


def friction_case(rig, noisy, seed, levels=LEVELS, t_max=6.0):
    emu = emulator(rig, noisy, seed)
    recs = friction_records(emu, levels, t_max)
    table = identify_friction([signals(r, rig, name=f"constant u = {u:+g}") for u, r in recs], rig)
    P = emu.P
    truth = np.array([slip_force(float(v), 1 if v > 0 else -1, P) for v in table.v])
    errors = table.g / truth - 1.0
    # the curve between the breakpoints (not a target), on a log grid per side
    grid = []
    for sign in (-1, 1):
        sv = np.sort(np.abs(table.v[np.sign(table.v) == sign]))
        for v in np.geomspace(sv[0], sv[-1], 25):
            vv = sign * v
            gt = slip_force(float(vv), sign, P)
            grid.append((vv, float(table_eval(vv, table.v, table.g)[0]), gt))
    return table, truth, errors, grid, P


def finite_difference_estimate(rec, rig, dp_min=2e5):
    """The paper's formulation for comparison: eqs. (19)-(21) per sample with
    central-difference derivatives of p and x, w from u and p at the sample,
    no filter (same exclusions as the integral form).  {key: value}."""
    from bench.identification import signals, signed_root
    sig = signals(rec, rig)
    Ts = sig.Ts
    u, x = sig.u[1:-1], sig.x[1:-1]
    xd = (sig.x[2:] - sig.x[:-2]) / (2 * Ts)
    pos = u >= 0
    ok_x = (x > 1e-3) & (x < rig["stroke"] - 1e-3)
    out = {}
    for side, p_all, V, area, keys in (
            (1, sig.p1, rig["V10"] + rig.A1 * x, rig.A1, ("c1", "c2")),
            (2, sig.p2, rig["V20"] + rig.A2 * (rig["stroke"] - x), -rig.A2, ("c3", "c4"))):
        p = p_all[1:-1]
        pd = (p_all[2:] - p_all[:-2]) / (2 * Ts)
        if side == 1:
            d = np.where(pos, rig["ps"] - p, p - rig["pr"])
            w = u * signed_root(d)
        else:
            d = np.where(pos, p - rig["pr"], rig["ps"] - p)
            w = -u * signed_root(d)
        ok = ok_x & (np.abs(d) >= dp_min) & (p >= rig["pr"] + dp_min)
        D = np.c_[-V * pd, np.where(pos, w, 0.0), np.where(pos, 0.0, w)][ok]
        theta = np.linalg.lstsq(D / np.linalg.norm(D, axis=0), (area * xd)[ok], rcond=None)[0]
        theta /= np.linalg.norm(D, axis=0)
        out[f"beta_side{side}"] = 1.0 / theta[0]
        out[keys[0]], out[keys[1]] = theta[1], theta[2]
    return out


def _pf(ok):
    return "PASS" if ok else "FAIL"


def run(seeds=3, quick=False, out=sys.stdout):
    """Run the benchmark, print the report; returns {name: passed}."""
    rig = nominal_rig()
    say = lambda *a: print(*a, file=out)  # noqa: E731
    passed = {}
    t0 = time.time()
    duration = 5.0 if quick else None
    say("== Valve coefficients and bulk modulus: open_loop_sweep on the emulator ==")
    say(f"   effects: parameter_error {PARAMETER_ERROR}, stiction {EFFECTS['stiction'].defaults()}")
    cases = [("ideal", False, 0)] + [(f"noisy seed {s}", True, s) for s in range(seeds)]
    worst = {"ideal": 0.0, "noisy": 0.0}
    for label, noisy, seed in cases:
        res, truth, err = valve_case(rig, noisy, seed, duration)
        say(f"-- {label}: filter Hann {res.filter_length} taps, dp_min {res.dp_min:g} Pa, "
            f"rows side1 {res.samples['side1']} side2 {res.samples['side2']}, "
            f"residual {res.residual['side1']:.2e} / {res.residual['side2']:.2e}")
        say(f"   {'parameter':<11} {'true':>12} {'identified':>12} {'error':>9} {'rel. s.e.':>9}")
        ident = dict(res.values(), beta_side1=res.beta_side1, beta_side2=res.beta_side2)
        for k in ("beta", "beta_side1", "beta_side2", "c1", "c2", "c3", "c4"):
            tv = truth["beta" if k.startswith("beta") else k]
            se = res.rel_stderr.get(k, math.nan)
            say(f"   {k:<11} {tv:>12.5g} {ident[k]:>12.5g} {100 * err[k]:>+8.3f}% {100 * se:>8.3f}%")
        emu = emulator(rig, noisy, seed)
        fd = finite_difference_estimate(sweep_record(emu, duration), rig)
        say("   for comparison, the paper's per-sample finite differences (central, unfiltered): "
            + ", ".join(f"{k} {100 * (v / truth['beta' if k.startswith('beta') else k] - 1):+.2f}%"
                        for k, v in fd.items()))
        key = "noisy" if noisy else "ideal"
        worst[key] = max(worst[key], max(abs(e) for e in err.values()))
    passed["valve_ideal"] = worst["ideal"] <= TARGET_IDEAL
    passed["valve_noisy"] = worst["noisy"] <= TARGET_NOISY
    say(f"   worst |error| ideal {100 * worst['ideal']:.3f}% (target {100 * TARGET_IDEAL:g}%): "
        f"{_pf(passed['valve_ideal'])}")
    say(f"   worst |error| noisy {100 * worst['noisy']:.3f}% over {seeds} seed(s) "
        f"(target {100 * TARGET_NOISY:g}%): {_pf(passed['valve_noisy'])}")

    say("")
    say("== Friction-velocity curve (Fig. 6): constant-command open-loop runs ==")
    levels = LEVELS if not quick else (0.005, 0.02, 0.08, 0.3)
    say(f"   |u| levels {levels}, both signs, each from the stroke end behind it")
    for label, noisy, seed in (("ideal", False, 0), ("noisy", True, 0)):
        table, truth, err, grid, P = friction_case(rig, noisy, seed, levels, 3.0 if quick else 6.0)
        say(f"-- {label}: runs (v, g = F - m a); stick-slip runs are time averages")
        say(f"   {'u':>7} {'v m/s':>10} {'g N':>9} {'true slip N':>11} {'diff':>8}  state")
        for p in sorted(table.points, key=lambda p: p.v):
            gt = slip_force(p.v, 1 if p.v > 0 else -1, P)
            state = ("steady" if p.steady else "stick-slip") + ("" if p.used else " (not used)")
            say(f"   {p.u:>+7.4f} {p.v:>+10.5f} {p.g:>+9.1f} {gt:>+11.1f} {100 * (p.g / gt - 1):>+7.1f}%  {state}")
        say(f"   table: {'v m/s':>10} {'g_hat N':>9} {'true N':>9} {'error':>8}")
        for v, g, gt, e in zip(table.v, table.g, truth, err):
            say(f"          {v:>+10.5f} {g:>+9.1f} {gt:>+9.1f} {100 * e:>+7.2f}%")
        worst_bp = float(np.max(np.abs(err)))
        gerr = [abs(g / gt - 1) for _, g, gt in grid]
        i = int(np.argmax(gerr))
        say(f"   coulomb_pos {table.coulomb_pos:.1f} N (true {P[prm.FC_POS]:.1f}), "
            f"coulomb_neg {table.coulomb_neg:.1f} N (true {P[prm.FC_NEG]:.1f})")
        say(f"   between breakpoints (info): worst {100 * gerr[i]:.1f}% at v = {grid[i][0]:+.4f} m/s "
            f"(table {grid[i][1]:+.0f} N, true {grid[i][2]:+.0f} N)")
        passed[f"friction_{label}"] = worst_bp <= TARGET_FRICTION
        say(f"   worst |error| at the breakpoints {100 * worst_bp:.2f}% (target "
            f"{100 * TARGET_FRICTION:g}%): {_pf(passed[f'friction_{label}'])}")
    say("")
    say(f"== {'ALL PASS' if all(passed.values()) else 'SOME FAIL'} "
        f"({', '.join(f'{k} {_pf(v)}' for k, v in passed.items())}); {time.time() - t0:.1f} s ==")
    return passed


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bench.benchmarks.identification_bench",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="noisy sweep seeds (default 3)")
    ap.add_argument("--quick", action="store_true", help="shorter runs, fewer levels")
    args = ap.parse_args(argv)
    passed = run(args.seeds, args.quick)
    return 0 if all(passed.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
