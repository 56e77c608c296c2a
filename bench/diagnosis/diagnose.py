"""The diagnosis pipeline: traces in, verdict and evidence out (see package docstring)."""
import math
import time

import numpy as np

from hydroservo import parameters as prm
from hydroservo.errors import TraceError
from hydroservo.rig import load_rig

from . import analysis, candidates as C, decision, fitting, floor, replay
from .windows import WINDOW, make_windows

#: traces shorter than this (s) cannot be split or windowed sensibly
MIN_DURATION = 2.0


class Split:
    """Training and held-out windows, and what the split was."""

    def __init__(self, traces):
        if len(traces) >= 2:
            self.train = make_windows(traces[:-1])
            self.held = make_windows(traces[-1:])
            self.description = (f"fit on {', '.join(str(t.path) for t in traces[:-1])}; "
                                f"held out: {traces[-1].path}")
            self.held_traces = traces[-1:]
        else:
            tr = traces[0]
            cut = 0.6 * tr.time[-1]
            self.train = make_windows(traces, stop=cut)
            self.held = make_windows(traces, start=cut)
            self.description = f"one trace: fit on t < {cut:.2f} s, held out t >= {cut:.2f} s"
            self.held_traces = traces


def check_excitation(traces, rig):
    """Raise TraceError (naming file and column) for data the diagnosis cannot use."""
    for tr in traces:
        dur = tr.time[-1] - tr.time[0]
        if dur < MIN_DURATION:
            raise TraceError(f"{tr.path}: {dur:.2f} s of data; the diagnosis needs at least "
                             f"{MIN_DURATION:g} s per trace (windows of {WINDOW / tr.rate:.2f} s)")
        if abs(tr.rate - rig["rate"]) > 1e-6 * rig["rate"]:
            raise TraceError(f"{tr.path}: column 'time': sampled at {tr.rate:g} Hz but the rig "
                             f"{rig.source} samples at {rig['rate']:g} Hz")
        if np.std(tr.u) < 1e-3 * rig["u_max"]:
            raise TraceError(f"{tr.path}: column 'u': the valve command is constant "
                             f"(std {np.std(tr.u):.2g}): no excitation to diagnose from")
        if np.ptp(tr.x) < 1e-4 and np.ptp(tr.p1) < 1e5:
            raise TraceError(f"{tr.path}: columns 'x', 'p1': the piston does not move and the "
                             f"pressures do not change: no excitation to diagnose from")


def _fmt(values):
    return {k: float(v) for k, v in values.items()}


def diagnose(traces, rig=None, progress=None):
    """Diagnose the gap between the nominal rig and recorded traces; returns a dict.

    ``traces``: bench.traces.Trace objects from one rig; ``rig``: the nominal
    rig (hydroservo.rig.Rig or a path; default the shipped nominal).
    """
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    rig = rig if hasattr(rig, "plant_vector") else load_rig(rig)
    P0 = rig.plant_vector()
    check_excitation(traces, rig)
    split = Split(traces)
    recal = C.recalibration(P0)
    names = [f.name for f in recal]
    nominal_values = np.array([f.start for f in recal])
    nominal = fitting.Fit(C.NOMINAL, names, nominal_values, 0, float("nan"), 0)
    levels = floor.noise_levels(split.held_traces)

    say(f"{split.train.K} training and {split.held.K} held-out windows of {WINDOW} samples")
    S_train = replay.state_sensitivities(split.train, P0, 0, C.NOMINAL.n_sub)
    S_held = replay.state_sensitivities(split.held, P0, 0, C.NOMINAL.n_sub)
    say("recalibrating the nominal parameters (c1..c4, beta, mass, Coulomb, ps, V10, V20)")
    recal_fit = fitting.fit_candidate(split.train, P0, C.NOMINAL, recal, nominal_values,
                                      joint_nfev=15, S=S_train)
    fits = {"parameter_error": recal_fit}
    for cand in C.EFFECT_CANDIDATES:
        say(f"fitting {cand.name}")
        fits[cand.name] = fitting.fit_candidate(split.train, P0, cand, recal,
                                                recal_fit.values[:len(recal)], S=S_train)

    # held-out residuals and gaps
    r_nom, g_nom = fitting.evaluate(split.held, P0, nominal, S_held)
    held = {name: fitting.evaluate(split.held, P0, f, S_held) for name, f in fits.items()}
    g_floor = floor.floor_gap(split.held, recal_fit.P(P0), 0, C.NOMINAL.n_sub, levels)
    ex = lambda g: floor.excess(g, g_floor)  # noqa: E731

    idx = [names.index(n) for n in C.DEVIATION_PARAMETERS]
    dev = float(np.max(np.abs(np.log(recal_fit.values[idx] / nominal_values[idx]))))
    # per effect class, its best candidate (on the training data: held-out data only judge)
    klass = {c.name: c.effect_class for c in C.EFFECT_CANDIDATES}
    best_of = {}
    for n, f in fits.items():
        if n == "parameter_error":
            continue
        k = klass[n]
        if k not in best_of or f.train_gap < fits[best_of[k]].train_gap:
            best_of[k] = n
    effect_gaps = {k: ex(held[n][1]) for k, n in best_of.items()}
    u_all = np.concatenate([t.u for t in traces])
    spec = np.abs(np.fft.rfft(u_all - u_all.mean())) ** 2
    fq = np.fft.rfftfreq(u_all.size, 1.0 / traces[0].rate)
    u_hf = float(spec[fq > 50.0].sum() / max(spec.sum(), 1e-300))
    ifr = [names.index("coulomb_pos"), names.index("coulomb_neg")]
    fdev = float(np.max(np.abs(np.log(np.maximum(recal_fit.values[ifr], 1e-9)
                                      / np.maximum(nominal_values[ifr], 1e-9)))))
    effect, confidence, ambiguous, notes, gains, param_gain = decision.decide(
        ex(g_nom), ex(held["parameter_error"][1]), effect_gaps, dev, g_floor, u_hf, fdev)

    chosen = best_of.get(effect, "parameter_error") if effect not in ("none", "unexplained") else "parameter_error"
    if effect == "stiction" and ex(held[best_of["stiction"]][1]) > ex(held["parameter_error"][1]):
        chosen = "parameter_error"  # named from the friction level: the recalibrated model is the better fit
    r_after, g_after = held[chosen]
    masks = analysis.regime_masks(split.held, rig["stroke"], rig["u_max"])
    Ts = split.held.Ts

    def gap_block(r, g):
        return {"overall": g, "excess": ex(g),
                "signals": analysis.per_signal(r),
                "bands": analysis.per_band(r, Ts),
                "regimes": {k: v["rms"] for k, v in analysis.per_regime(r, masks).items()}}

    before = gap_block(r_nom, g_nom)
    after = gap_block(r_after, g_after)

    def shrink(b, a):
        return float(1.0 - a / b) if b > 0 else 0.0

    shrink_block = {
        "overall": shrink(before["excess"], after["excess"]),
        "overall_raw": shrink(before["overall"], after["overall"]),
        "signals": {s: shrink(before["signals"][s], after["signals"][s]) for s in analysis.SIGNALS},
        "bands": {b: shrink(math.sqrt(sum(v ** 2 for v in before["bands"][b].values())),
                            math.sqrt(sum(v ** 2 for v in after["bands"][b].values())))
                  for b in before["bands"]},
        "regimes": {k: shrink(before["regimes"][k], after["regimes"][k]) for k in before["regimes"]},
    }

    ranking = []
    for name, f in fits.items():
        g = held[name][1]
        cand = next((c for c in C.EFFECT_CANDIDATES if c.name == name), None)
        free = tuple(recal) + (tuple(cand.free) if cand else ())
        cls = cand.effect_class if cand else "parameter_error"
        params = f.params(free)
        if name == "sensor_delay":
            params["samples"] = float(f.delay)
        gain = (param_gain if name == "parameter_error"
                else 1.0 - ex(g) / ex(held["parameter_error"][1]) if ex(held["parameter_error"][1]) > 0 else 0.0)
        if name == "parameter_error":
            evidence = (f"re-identified parameters move up to {100 * (math.exp(dev) - 1):.1f} %; "
                        f"held-out excess gap {ex(g_nom):.3f} -> {ex(g):.3f}")
        else:
            evidence = (f"held-out excess gap {ex(held['parameter_error'][1]):.3f} (recalibrated) -> "
                        f"{ex(g):.3f}: {'improves' if gain > 0 else 'worsens'} it by "
                        f"{100 * abs(gain):.0f} %; training gap {f.train_gap:.3f}")
        ranking.append({"effect": cls, "candidate": name, "parameters": params,
                        "held_out_gap": g, "held_out_excess": ex(g),
                        "shrink": shrink(ex(g_nom), ex(g)),
                        "improvement_over_recalibrated": float(gain),
                        "train_gap": f.train_gap, "evidence": evidence})
    ranking.sort(key=lambda e: e["held_out_excess"])

    where = analysis.where(r_nom, Ts, masks)
    P_rec = recal_fit.P(P0)
    identified = {
        "c1": P_rec[prm.C1], "c2": P_rec[prm.C2], "c3": P_rec[prm.C3], "c4": P_rec[prm.C4],
        "beta": P_rec[prm.BETA], "mass": P_rec[prm.MASS],
        "coulomb_pos": P_rec[prm.FC_POS], "coulomb_neg": P_rec[prm.FC_NEG],
        "ps": P_rec[prm.PS], "V10": P_rec[prm.V10], "V20": P_rec[prm.V20],
    }
    nominal_params = dict(zip(names, nominal_values))
    result = {
        "effect": effect,
        "confidence": confidence,
        "ambiguous_with": ambiguous,
        "summary": "; ".join(notes),
        "gap_before": before,
        "gap_after": after,
        "shrink": shrink_block,
        "noise_floor": {"gap": g_floor, "levels": {s: {"sigma": lv[0], "step": lv[1]}
                                                   for s, lv in zip(analysis.SIGNALS, levels)}},
        "where": where,
        "ranking": ranking,
        "parameters": {k: {"identified": float(v), "nominal": float(nominal_params[k]),
                           "change": float(v / nominal_params[k] - 1.0) if nominal_params[k] else None}
                       for k, v in identified.items()},
        "data": {"traces": [str(t.path) for t in traces], "split": split.description,
                 "train_windows": int(split.train.K), "held_out_windows": int(split.held.K),
                 "window_s": WINDOW * Ts, "rig": rig.source},
        "units": {"gap": "RMS of residuals scaled by 1e-4 m (x) and 3e4 Pa (p1, p2)"},
        "seconds": time.perf_counter() - t0,
    }
    result["_arrays"] = {"r_before": r_nom, "r_after": r_after, "masks": masks, "Ts": Ts,
                         "held": split.held, "chosen": chosen}
    return result
