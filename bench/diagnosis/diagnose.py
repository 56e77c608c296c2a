"""The diagnosis pipeline: traces in, verdict and evidence out (see package docstring).

Work per diagnosis (replayed parameter sets over the training windows): the
recalibration by Levenberg-Marquardt (about 5 Jacobians of 11 columns), then
every effect candidate screened on top of it by variable projection (its own
parameters only, the recalibration re-solved linearly), the chosen model
refined jointly (2-3 Jacobians), and, when a gap is left, every other
candidate screened on top of the chosen one (forward selection).  The
windows are capped (:data:`windows.MAX_TRAIN_WINDOWS`), so the cost does not
grow with the trace length beyond reading it.
"""
import math
import os
import time

import numpy as np
from hydroservo.errors import TraceError
from hydroservo.rig import load_rig

from . import analysis, calibration, decision, fitting, floor, replay
from . import candidates as C
from .windows import MAX_HELD_WINDOWS, MAX_TRAIN_WINDOWS, WINDOW, make_windows

__all__ = ["diagnose", "check_excitation", "check_values", "set_jobs", "MIN_DURATION"]

#: traces shorter than this (s) cannot be split or windowed sensibly
MIN_DURATION = 2.0
#: a gap left after the dominant effect above this many floors, or above this share of the
#: recalibrated model's gap, triggers the forward selection
SECOND_SEARCH_EXCESS = 1.0
SECOND_SEARCH_SHARE = 0.25
#: candidates refined jointly before the verdict (the best by training cost)
REFINE_TOP = 2
#: a candidate is tried as a second effect only if alone it improved the training cost by this share
SECOND_ELIGIBLE = 0.02
#: second-effect classes refined jointly with the first (the best by training cost)
SECOND_REFINE = 1
#: Levenberg-Marquardt iterations of that joint refinement
SECOND_ITERATIONS = 2
#: at most this many classes are tried as a second effect (those that alone fitted the training data best)
SECOND_CLASSES = 7
#: Coulomb levels moved in opposite directions by at least this share: a force offset (outside the candidates)
FORCE_OFFSET_SHIFT = 0.25


def set_jobs(jobs):
    """Use ``jobs`` threads for the parallel replays (None: all cores)."""
    try:
        import numba
        n = numba.config.NUMBA_NUM_THREADS
        numba.set_num_threads(max(1, min(int(jobs or os.cpu_count() or 1), n)))
    except ImportError:  # pragma: no cover
        pass


class Split:
    """Training and held-out windows, and what the split was."""

    def __init__(self, traces):
        if len(traces) >= 2:
            self.train = make_windows(traces[:-1], max_windows=MAX_TRAIN_WINDOWS)
            self.held = make_windows(traces[-1:], max_windows=MAX_HELD_WINDOWS)
            self.description = (f"fit on {', '.join(str(t.path) for t in traces[:-1])}; "
                                f"held out: {traces[-1].path}")
            self.held_traces = traces[-1:]
        else:
            tr = traces[0]
            cut = 0.6 * tr.time[-1]
            self.train = make_windows(traces, stop=cut, max_windows=MAX_TRAIN_WINDOWS)
            self.held = make_windows(traces, start=cut, max_windows=MAX_HELD_WINDOWS)
            self.description = f"one trace: fit on t < {cut:.2f} s, held out t >= {cut:.2f} s"
            self.held_traces = traces
        self.subsampled = any(
            len(t) > (MAX_TRAIN_WINDOWS + MAX_HELD_WINDOWS) * WINDOW for t in traces)


def check_values(traces, rig):
    """Raise TraceError naming file, row and column for a sample no sensor of the rig can give.

    Bounds: position within [-5 %, 105 %] of the sensor range and the stroke;
    pressures between -1.1 bar gauge (below vacuum) and 1.5 x the transducer
    range; commands within [-1.5, 1.5] x u_max.
    """
    x_lo, x_hi = -0.05 * rig["position_range"], max(1.05 * rig["stroke"], 1.05 * rig["position_range"])
    p_lo, p_hi = -1.1e5, 1.5 * rig["pressure_range"]
    u_lim = 1.5 * rig["u_max"]
    for tr in traces:
        for col, arr, lo, hi, unit in (("x", tr.x, x_lo, x_hi, "m"), ("p1", tr.p1, p_lo, p_hi, "Pa"),
                                       ("p2", tr.p2, p_lo, p_hi, "Pa"), ("u", tr.u, -u_lim, u_lim, "1")):
            bad = np.nonzero((arr < lo) | (arr > hi))[0]
            if bad.size:
                k = int(bad[0])
                raise TraceError(f"{tr.path}: data row {k + 1} (time {tr.time[k]:.6g} s), column '{col}': "
                                 f"{float(arr[k]):.6g} {unit} is outside what the rig's sensors give "
                                 f"[{lo:.4g}, {hi:.4g}] {unit}"
                                 + (f" ({bad.size} such rows)" if bad.size > 1 else ""))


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
    check_values(traces, rig)
    for tr in traces:
        if np.std(tr.u) < 1e-3 * rig["u_max"]:
            raise TraceError(f"{tr.path}: column 'u': the valve command is constant "
                             f"(std {np.std(tr.u):.2g}): no excitation to diagnose from")
        if np.ptp(tr.x) < 1e-4 and np.ptp(tr.p1) < 1e5:
            raise TraceError(f"{tr.path}: columns 'x', 'p1': the piston does not move and the "
                             f"pressures do not change: no excitation to diagnose from")


def _shrink(b, a):
    return float(1.0 - a / b) if b > 0 else 0.0


def _parameter_table(fit, nominal_free, P0):
    """The chosen model's parameters: value, nominal, change, 95 % interval, plausible range, flag."""
    ci = fit.intervals() or {}
    out = {}
    findings = []
    for i, (f, v) in enumerate(zip(fit.free, fit.values)):
        name = f.name if f.name not in out else f"{f.name}_2"
        recal = i < C.N_RECAL
        nom = nominal_free[i].start if recal else None
        entry = {"value": float(v), "unit": f.unit, "role": "recalibrated" if recal else "effect"}
        if recal:
            entry["nominal"] = float(nom)
            entry["change"] = float(v / nom - 1.0) if nom else None
        lo_ci, hi_ci = ci.get(name, (None, None))
        entry["ci95"] = [lo_ci, hi_ci] if lo_ci is not None else None
        flags = []
        if f.plausible is not None:
            entry["plausible"] = [float(f.plausible[0]), float(f.plausible[1])]
            if not f.plausible[0] <= v <= f.plausible[1]:
                flags.append("outside its plausible range")
        span = f.hi - f.lo
        if v <= f.lo + 1e-6 * span or v >= f.hi - 1e-6 * span:
            flags.append("at its search bound")
        if recal and lo_ci is not None and v > 0:
            half = 0.5 * (hi_ci - lo_ci) / abs(v)
            entry["ci_half_width"] = float(half)
            if half > 0.05:
                flags.append("poorly determined by these data (95 % interval wider than +-5 %)")
        entry["flags"] = flags
        out[name] = entry
        if flags and recal:
            ch = f"{100 * entry['change']:+.1f} %" if entry.get("change") is not None else ""
            findings.append(f"{name} = {v:.4g} {f.unit} ({ch} from nominal): " + "; ".join(flags))
    return out, findings


def _train_cost(fit):
    """Mean-square training residual of a fit (its screening cost when it has no residual vector)."""
    return float(np.mean(fit.r ** 2)) if fit.r is not None else float(fit.extra.get("cost", np.inf))


def _pair_start(chosen, cand, single):
    """Fit vector of chosen + cand from the two fits: the chosen one's recalibration and effect
    parameters, the candidate's own (single-effect) parameters, and its single fit's values of the
    recalibration parameters that absorb it (``cand.reset``, e.g. the Coulomb levels for stiction)."""
    z = np.concatenate([chosen.z, single.z[C.N_RECAL:]])
    for name in cand.reset:
        i = C.RECAL_NAMES.index(name)
        z[i] = single.z[i]
    return z


def _second_effects(train, held, chosen, effect, screens, recal_cost, ex):
    """Forward selection: every other class on top of the chosen model; ({class: held-out excess},
    {class: fit}).

    Each candidate starts twice: screened on top of the chosen fit (variable projection), and from
    the pair of single fits (:func:`_pair_start`), whichever fits the training data better.  The
    best :data:`SECOND_REFINE` classes by training cost are then refined jointly (every parameter of
    both effects and the recalibration): an effect fitted alone may have absorbed part of the other.
    """
    fits2 = {}
    # the classes tried: the SECOND_CLASSES whose candidates alone fitted the training data best, if
    # they improved it by SECOND_ELIGIBLE
    alone = {}
    for name, f in screens.items():
        k = C.CANDIDATES[name].effect_class
        if k != effect and f.extra["cost"] <= (1.0 - SECOND_ELIGIBLE) * recal_cost:
            alone[k] = min(alone.get(k, np.inf), f.extra["cost"])
    classes = sorted(alone, key=alone.get)[:SECOND_CLASSES]
    for cand in C.EFFECT_CANDIDATES:
        if cand.effect_class not in classes or (cand.name == "sensor_delay" and chosen.delay):
            continue
        if screens[cand.name].extra["cost"] > (1.0 - SECOND_ELIGIBLE) * recal_cost:
            continue
        f2 = fitting.screen(train, chosen, cand)
        if cand.free:
            model = f2.model
            z = np.clip(_pair_start(chosen, cand, screens[cand.name]), *fitting.bounds(model.free(train.recal)))
            c = fitting.cost_at(train, model, z)
            if c < f2.extra["cost"]:
                f2 = fitting.Fit(model, model.free(train.recal), z, float("nan"), extra={"cost": c})
        k2 = cand.effect_class
        if k2 in fits2 and fits2[k2].extra["cost"] <= f2.extra["cost"]:
            continue
        fits2[k2] = f2
    gaps2 = {}
    top = sorted(fits2, key=lambda k: fits2[k].extra["cost"])[:SECOND_REFINE]
    # a class the data can confuse with one of those is refined too: the held-out data decide
    top += [k for k in fits2 if k not in top and any(decision.confusable(k, t) for t in top)]
    for k2, f2 in fits2.items():
        f2.extra["held"] = fitting.evaluate(held, f2)      # (residuals, gap): the caller reuses them
        if k2 in top:
            rf = fitting.refine(train.at_fit(f2), f2.model, f2.z, iterations=SECOND_ITERATIONS)
            rf.extra["held"] = fitting.evaluate(held, rf)
            if rf.extra["held"][1] <= f2.extra["held"][1]:
                fits2[k2] = rf
        gaps2[k2] = ex(fits2[k2].extra["held"][1])
    return gaps2, fits2


def _pair_when_unexplained(refined, held, screens, recal_cost, effect_gaps, gains, ex, g_rec_ex, g_floor, say):
    """No single effect explains the gap: the best training fit may be one of two effects.

    The refined candidate that fits the training data best is taken as the first of a pair and
    every other class screened on top (:func:`_second_effects`).  The pair is named when it
    removes :data:`decision.EFFECT_GAIN` of the recalibrated model's held-out excess gap, leaves
    no more than the "explained" share, and adds :data:`decision.SECOND_GAIN` to its first effect.
    Returns (dominant effect, steps, (fit, residuals, gap), raw confidence, note) or None.
    """
    k1 = min(refined, key=lambda k: float(np.mean(refined[k][0].r ** 2)))
    f1, (_, g1), prob1 = refined[k1]
    say(f"no single effect explains the gap: candidates on top of {k1}, the best training fit")
    gaps2, fits2 = _second_effects(prob1, held, f1, k1, screens, recal_cost, ex)
    if not gaps2 or g_rec_ex <= 0:
        return None
    e2 = decision.break_tie(min(gaps2, key=gaps2.get), gaps2, {k: _train_cost(f) for k, f in fits2.items()})
    gp = gaps2[e2]
    gain = 1.0 - gp / g_rec_ex
    if not (gain >= decision.EFFECT_GAIN and g_rec_ex - gp >= decision.MIN_GAIN_FLOOR * g_floor
            and decision.explained(g_rec_ex, gp, g_floor) and gp <= (1.0 - decision.SECOND_GAIN) * ex(g1)):
        return None
    f2 = fits2[e2]
    r2, g2 = f2.extra["held"]
    names = {k1: f1.model.candidates[-1].name if f1.model.candidates else "sensor_delay",
             e2: f2.model.candidates[-1].name if e2 != "sensor_delay" else "sensor_delay"}
    # the dominant effect is the one that alone leaves less of the gap
    first, other = sorted((k1, e2), key=lambda k: effect_gaps.get(k, np.inf))
    g_first = effect_gaps.get(first, g_rec_ex)
    steps = [{"effect": first, "candidate": names[first], "held_out_excess": float(g_first),
              "gain_over_previous": float(gains.get(first, 0.0))},
             {"effect": other, "candidate": names[other], "held_out_excess": ex(g2),
              "gain_over_previous": _shrink(g_first, ex(g2))}]
    best_single = max([g for g in gains.values()] + [0.0])
    raw = 0.5 * min(1.0, gain / (2.0 * decision.EFFECT_GAIN)) + 0.5 * float(np.clip(1.0 - best_single / gain, 0, 1))
    note = (f"no single effect removes {100 * decision.EFFECT_GAIN:.0f} % of the recalibrated model's held-out "
            f"excess gap; {first} + {other} together remove {100 * gain:.0f} % (forward selection from "
            f"{k1}, the best training fit)")
    return first, steps, (f2, r2, g2), float(raw), note


def diagnose(traces, rig=None, progress=None, jobs=None, second=True):
    """Diagnose the gap between the nominal rig and recorded traces; returns a dict.

    Parameters
    ----------
    traces : list of bench.traces.Trace
        Recorded traces of one rig; fitted on all but the last, judged on the last.
    rig : hydroservo.rig.Rig or path, optional
        The nominal rig (default the shipped nominal).
    progress : callable, optional
        Called with progress messages.
    jobs : int, optional
        Threads for the parallel replays (default all cores).
    second : bool
        Run the forward selection of a second effect.

    Returns
    -------
    dict
        The verdict and its evidence (see README, "The diagnosis").
    """
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    say = progress or (lambda msg: None)
    set_jobs(jobs)
    rig = rig if hasattr(rig, "plant_vector") else load_rig(rig)
    P0 = rig.plant_vector()
    check_excitation(traces, rig)
    split = Split(traces)
    recal = C.recalibration(P0)
    nominal_model = C.Model()
    z_nom = np.array([f.to_z(f.start) for f in recal])
    levels = floor.noise_levels(split.held_traces)
    g0 = math.sqrt(np.mean([(levels[0][0] / replay.SIGMA_X) ** 2, (levels[1][0] / replay.SIGMA_P) ** 2,
                            (levels[2][0] / replay.SIGMA_P) ** 2])) + 1e-3
    say(f"{split.train.K} training and {split.held.K} held-out windows of {WINDOW} samples"
        + (" (subsampled: long traces)" if split.subsampled else ""))
    S_train = replay.state_sensitivities(split.train, P0, 0, C.NOMINAL.n_sub)
    S_held = replay.state_sensitivities(split.held, P0, 0, C.NOMINAL.n_sub)
    train = fitting.Problem(split.train, S_train, P0, recal, g0 ** 2 / split.train.K)
    held = fitting.Problem(split.held, S_held, P0, recal, 0.0)

    say("recalibrating the nominal parameters (c1..c4, beta, mass, Coulomb, ps, V10, V20)")
    nominal = fitting.Fit(nominal_model, recal, z_nom, float("nan"))
    recal_fit = fitting.refine(train, nominal_model, z_nom, iterations=4)
    # the start-state directions re-taken at the recalibrated plant, and its Jacobian with them
    train = train.at_fit(recal_fit)
    recal_fit = fitting.refine(train, nominal_model, recal_fit.z, iterations=1)
    P_rec = recal_fit.P(P0)
    g_floor = floor.floor_gap(split.held, P_rec, 0, C.NOMINAL.n_sub, levels)
    ex = lambda g: floor.excess(g, g_floor)  # noqa: E731
    r_nom, g_nom = fitting.evaluate(held, nominal)
    r_rec, g_rec = fitting.evaluate(held, recal_fit)

    say(f"screening the effect candidates on top of the recalibration [{train.replays} sets replayed]")
    screens, held_gap = {}, {}
    for cand in C.EFFECT_CANDIDATES:
        say(f"screening {cand.name}")
        screens[cand.name] = fitting.screen(train, recal_fit, cand)
        held_gap[cand.name] = fitting.evaluate(held, screens[cand.name])
    # per effect class, its best candidate (on the training data: held-out data only judge)
    best_of = {}
    for cand in C.EFFECT_CANDIDATES:
        k = cand.effect_class
        if k not in best_of or screens[cand.name].extra["cost"] < screens[best_of[k]].extra["cost"]:
            best_of[k] = cand.name
    effect_gaps = {k: ex(held_gap[n][1]) for k, n in best_of.items()}
    for k, n in best_of.items():
        say(f"  {k:16s} training cost {screens[n].extra['cost']:.4f}  held-out excess {effect_gaps[k]:.3f}")
    idx = [C.RECAL_NAMES.index(n) for n in C.DEVIATION_PARAMETERS]
    dev = float(np.max(np.abs(np.log(recal_fit.values[idx] / np.array([recal[i].start for i in idx])))))
    u_all = np.concatenate([t.u for t in traces])
    spec = np.abs(np.fft.rfft(u_all - u_all.mean())) ** 2
    fq = np.fft.rfftfreq(u_all.size, 1.0 / traces[0].rate)
    u_hf = float(spec[fq > 50.0].sum() / max(spec.sum(), 1e-300))
    # the two classes that fit the training data best are refined jointly before the verdict
    recal_cost = float(np.mean(recal_fit.r ** 2))
    top = sorted(best_of, key=lambda k: screens[best_of[k]].extra["cost"])[:REFINE_TOP]
    refined = {}
    for k in top:
        name = best_of[k]
        if screens[name].extra["cost"] >= 0.98 * recal_cost:
            continue
        say(f"refining {name} jointly with the recalibration [{train.replays} sets replayed]")
        sc = screens[name]
        prob_k = train.at_fit(sc)
        rf = fitting.refine(prob_k, sc.model, sc.z, iterations=3, J0=recal_fit.J)
        rh = fitting.evaluate(held, rf)
        if rh[1] <= held_gap[name][1]:
            refined[k] = (rf, rh, prob_k)
        else:                                  # the screened point judged better: keep it (and rf's Jacobian)
            rf.z = sc.z.copy()
            refined[k] = (rf, held_gap[name], prob_k)
        effect_gaps[k] = ex(refined[k][1][1])
    effect, raw_conf, ambiguous, notes, gains, param_gain = decision.decide(
        ex(g_nom), ex(g_rec), effect_gaps, dev, g_floor, u_hf)
    if effect in refined:
        tie = decision.break_tie(effect, {k: effect_gaps[k] for k in refined},
                                 {k: _train_cost(f[0]) for k, f in refined.items()})
        if tie != effect:
            notes.append(f"{tie} and {effect} fit the held-out data alike (within "
                         f"{100 * decision.CONFUSION_TIE:.0f} %); {tie} fits the training data better")
            effect = tie

    steps = []
    chosen = recal_fit
    chosen_prob = train
    r_after, g_after = r_rec, g_rec
    partial = None
    if effect not in ("none", "unexplained", "parameter_error"):
        name = best_of[effect]
        if effect in refined:
            chosen, (r_after, g_after), chosen_prob = refined[effect]
        else:
            chosen_prob = train.at_fit(screens[name])
            chosen = fitting.refine(chosen_prob, screens[name].model, screens[name].z, iterations=3,
                                    J0=recal_fit.J)
            r_after, g_after = fitting.evaluate(held, chosen)
        steps.append({"effect": effect, "candidate": name, "held_out_excess": ex(g_after),
                      "shrink": _shrink(ex(g_nom), ex(g_after)),
                      "gain_over_previous": float(gains[effect])})
        if second and (ex(g_after) > SECOND_SEARCH_EXCESS * g_floor
                       or ex(g_after) > SECOND_SEARCH_SHARE * ex(g_rec)):
            say(f"forward selection: every other candidate on top of {name} [{train.replays} sets replayed]")
            gaps2, fits2 = _second_effects(chosen_prob, held, chosen, effect, screens, recal_cost, ex)
            e2, gain2 = decision.second_effect(ex(g_after), gaps2, g_floor)
            if e2 is not None:
                tie = decision.break_tie(e2, gaps2, {k: _train_cost(f) for k, f in fits2.items()})
                if tie != e2 and decision.second_effect(ex(g_after), {tie: gaps2[tie]}, g_floor)[0] == tie:
                    e2, gain2 = tie, 1.0 - gaps2[tie] / ex(g_after)
            notes.append("forward selection: best second effect "
                         + (f"{e2 or min(gaps2, key=gaps2.get)} improves the held-out excess gap by "
                            f"{100 * gain2:.0f} % (threshold {100 * decision.SECOND_GAIN:.0f} %)" if gaps2 else "none"))
            if e2 is not None:
                f2 = fits2[e2]
                r2, g2 = f2.extra["held"]
                prev = ex(g_after)
                chosen, r_after, g_after = f2, r2, g2
                steps.append({"effect": e2, "candidate": (f2.model.candidates[-1].name
                                                          if e2 != "sensor_delay" else "sensor_delay"),
                              "held_out_excess": ex(g2),
                              "shrink": _shrink(ex(g_nom), ex(g2)), "gain_over_previous": _shrink(prev, ex(g2))})
        if not decision.explained(ex(g_rec), ex(g_after), g_floor):
            partial = {"effect": effect, "effects": [s["effect"] for s in steps],
                       "leaves": float(ex(g_after) / max(ex(g_rec), 1e-300))}
            notes.append(f"but {' + '.join(partial['effects'])} leaves {100 * partial['leaves']:.0f} % of the "
                         f"recalibrated model's excess gap (more than {100 * decision.UNEXPLAINED_SHARE:.0f} %): "
                         "the gap has a cause outside the candidates")
            effect = "unexplained"
            raw_conf = float(np.clip(partial["leaves"], 0.0, 1.0))
            ambiguous = []
    elif effect == "unexplained" and second and refined:
        pair = _pair_when_unexplained(refined, held, screens, recal_cost, effect_gaps, gains, ex,
                                      ex(g_rec), g_floor, say)
        if pair is not None:
            effect, steps, (chosen, r_after, g_after), raw_conf, note = pair
            for s in steps:
                s["shrink"] = _shrink(ex(g_nom), s["held_out_excess"])
            notes = [note]
            ambiguous = []
    # a friction band shifted rather than scaled (one Coulomb level up, the other down) is the mark
    # of a constant force on the piston or a pressure-transducer offset: no candidate has it
    fc_nom = np.array([recal[C.RECAL_NAMES.index(n)].start for n in ("coulomb_pos", "coulomb_neg")])
    fc_rec = np.array([recal_fit.values[C.RECAL_NAMES.index(n)] for n in ("coulomb_pos", "coulomb_neg")])
    d_fc = fc_rec / np.maximum(fc_nom, 1e-9) - 1.0
    force_offset = bool(d_fc[0] * d_fc[1] < 0 and np.min(np.abs(d_fc)) >= FORCE_OFFSET_SHIFT)
    if force_offset:
        shift = 0.5 * (fc_rec[0] - fc_nom[0] - (fc_rec[1] - fc_nom[1]))
        notes.append(f"the recalibration shifts the friction band by {shift:+.0f} N (Coulomb levels "
                     f"{100 * d_fc[0]:+.0f} % / {100 * d_fc[1]:+.0f} %): a constant force on the piston or a "
                     f"pressure-transducer offset, which no candidate models")
        if effect in ("none", "parameter_error"):
            effect = "unexplained"
            raw_conf = float(np.clip(np.min(np.abs(d_fc)) / (2 * FORCE_OFFSET_SHIFT), 0.0, 1.0))
            ambiguous = []
            partial = {"effect": "force_offset", "effects": [], "leaves": 1.0}
    confidence = calibration.calibrate(effect, raw_conf)
    say(f"verdict {effect} [{train.replays} sets replayed]")

    masks = analysis.regime_masks(split.held, rig["stroke"], rig["u_max"])
    Ts = split.held.Ts

    def gap_block(r, g):
        return {"overall": g, "excess": ex(g),
                "signals": analysis.per_signal(r),
                "bands": analysis.per_band(r, Ts),
                "regimes": {k: v["rms"] for k, v in analysis.per_regime(r, masks).items()}}

    before = gap_block(r_nom, g_nom)
    after = gap_block(r_after, g_after)
    shrink_block = {
        "overall": _shrink(before["excess"], after["excess"]),
        "overall_raw": _shrink(before["overall"], after["overall"]),
        "signals": {s: _shrink(before["signals"][s], after["signals"][s]) for s in analysis.SIGNALS},
        "bands": {b: _shrink(math.sqrt(sum(v ** 2 for v in before["bands"][b].values())),
                             math.sqrt(sum(v ** 2 for v in after["bands"][b].values())))
                  for b in before["bands"]},
        "regimes": {k: _shrink(before["regimes"][k], after["regimes"][k]) for k in before["regimes"]},
    }

    # one ranking entry per effect class (its best candidate), plus the recalibration
    ranking = []
    g_rec_ex = ex(g_rec)
    for cls, name in list(best_of.items()) + [("parameter_error", None)]:
        if name is None:
            f, g = recal_fit, g_rec
            gain = param_gain
            evidence = (f"re-identified parameters move up to {100 * (math.exp(dev) - 1):.1f} %; "
                        f"held-out excess gap {ex(g_nom):.3f} -> {ex(g):.3f}")
            params = {}
        else:
            f, g = screens[name], held_gap[name][1]
            gain = 1.0 - ex(g) / g_rec_ex if g_rec_ex > 0 else 0.0
            evidence = (f"held-out excess gap {g_rec_ex:.3f} (recalibrated) -> {ex(g):.3f}: "
                        f"{'improves' if gain > 0 else 'worsens'} it by {100 * abs(gain):.0f} %; "
                        f"training gap {f.train_gap:.3f}")
            params = {k: v for k, v in f.params().items() if k not in C.RECAL_NAMES}
        ranking.append({"effect": cls, "candidate": name or "recalibration", "parameters": params,
                        "held_out_gap": g, "held_out_excess": ex(g),
                        "shrink": _shrink(ex(g_nom), ex(g)),
                        "improvement_over_recalibrated": float(gain),
                        "train_gap": f.train_gap, "evidence": evidence})
    ranking.sort(key=lambda e: e["held_out_excess"])

    where_before = analysis.where(r_nom, Ts, masks)
    where_after = analysis.where(r_after, Ts, masks)
    params, findings = _parameter_table(chosen, recal, P0)
    result = {
        "effect": effect,
        "effects": steps if effect not in ("unexplained", "none", "parameter_error") else [],
        "confidence": confidence,
        "raw_confidence": raw_conf,
        "confidence_meaning": (
            "the share of blind-test verdicts of this kind (an effect named, parameter_error, none, "
            "unexplained) with about this confidence that were right (isotonic calibration, "
            "docs/blindtest/)" if calibration.calibrate(effect, 0.5) != 0.5 or calibration._TABLE
            else "a raw score (no calibration table)"),
        "ambiguous_with": ambiguous,
        "summary": "; ".join(notes),
        "gap_before": before,
        "gap_after": after,
        "shrink": shrink_block,
        "noise_floor": {"gap": g_floor, "levels": {s: {"sigma": lv[0], "step": lv[1]}
                                                   for s, lv in zip(analysis.SIGNALS, levels)}},
        "where": where_before,
        "remaining": {"where": where_after, "excess": ex(g_after),
                      "share_of_recalibrated": float(ex(g_after) / g_rec_ex) if g_rec_ex > 0 else 0.0,
                      "partial": partial},
        "ranking": ranking,
        "model": {"name": chosen.model.name, "effects": list(chosen.model.classes)
                  + (["sensor_delay"] if chosen.delay else []), "delay_samples": int(chosen.delay)},
        "parameters": params,
        "findings": findings,
        "data": {"traces": [str(t.path) for t in traces], "split": split.description,
                 "train_windows": int(split.train.K), "held_out_windows": int(split.held.K),
                 "window_s": WINDOW * Ts, "rig": rig.source, "subsampled": bool(split.subsampled),
                 "max_windows": {"train": MAX_TRAIN_WINDOWS, "held_out": MAX_HELD_WINDOWS}},
        "units": {"gap": "RMS of residuals scaled by 1e-4 m (x) and 3e4 Pa (p1, p2)"},
        "work": {"replayed_sets_train": train.replays, "replayed_sets_held": held.replays},
        "seconds": time.perf_counter() - t0,
        "cpu_seconds": time.process_time() - cpu0,
    }
    result["_arrays"] = {"r_before": r_nom, "r_after": r_after, "masks": masks, "Ts": Ts,
                         "held": split.held, "chosen": chosen.model.name, "P0": P0,
                         "P_nominal": P0, "P_chosen": chosen.P(P0), "delay": chosen.delay,
                         "n_sub": chosen.model.n_sub, "fit": chosen}
    return result
