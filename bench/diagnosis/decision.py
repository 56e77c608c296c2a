"""Which effect: the decision rule and its thresholds.

Every candidate has been fitted on the training data and judged on the
held-out data.  Let g_nom be the held-out gap of the nominal model as given,
g_rec that of the recalibrated nominal model and g_e that of effect e (on
top of its own recalibration), all as excess over the noise floor.

- An effect is named when the best one improves the held-out excess gap of
  the recalibrated model by at least ``EFFECT_GAIN`` (relative) and by at
  least ``MIN_GAIN_FLOOR`` noise floors (absolute: near the floor a relative
  gain means nothing).
- Otherwise ``parameter_error`` when the recalibration moved a valve
  coefficient, the bulk modulus or the supply pressure by more than
  ``PARAM_DEVIATION`` and removed at least ``PARAM_GAIN`` of the nominal
  model's held-out gap.
- Otherwise ``none`` when what is left is small (excess gap of the
  recalibrated model below ``NONE_EXCESS`` of the floor), else
  ``unexplained``: no candidate explains the gap.

Then (:func:`second_effect`, :func:`explained`): a second effect is added
when it improves the dominant model's held-out excess gap by
``SECOND_GAIN`` and ``MIN_GAIN_FLOOR`` floors; and a named effect (or pair)
that leaves more than ``UNEXPLAINED_SHARE`` of the recalibrated model's
excess gap, and more than ``NONE_EXCESS`` floors, is not the explanation:
the verdict is ``unexplained``, with the candidate reported as a partial one.

The thresholds were set on simulated no-effect rigs of the blind test
(``python -m bench blindtest``): tolerances of 1-3 % on every parameter,
sensor noise and quantisation, so that false attributions stay <= 5 %.
Candidates within ``AMBIGUITY`` of the best improvement are reported as
ambiguous with it, with the reason the data cannot separate them.

The confidence returned here is a raw score in [0, 1]; the one reported is
mapped through the calibration table of :mod:`calibration`.
"""
import numpy as np

EFFECT_GAIN = 0.15
MIN_GAIN_FLOOR = 0.3
PARAM_DEVIATION = 0.06
SECOND_GAIN = 0.25
UNEXPLAINED_SHARE = 0.5
PARAM_GAIN = 0.5
NONE_EXCESS = 1.5
AMBIGUITY = 0.8

#: why two candidates can look alike
_REASONS = {
    frozenset(("valve_dynamics", "sensor_delay")):
        "below a quarter of the valve frequency a 2nd-order valve looks like a delay of 2*zeta/wn; "
        "they separate only with command content near the valve frequency",
    frozenset(("line_dynamics", "entrained_air")):
        "both soften the oil column; the line shows as a narrow pressure peak near c/(4L)",
    frozenset(("line_dynamics", "parameter_error")):
        "at low frequency a line mimics extra volume (a lower bulk modulus)",
    frozenset(("entrained_air", "parameter_error")):
        "air and a bulk-modulus error differ only in how stiffness changes with pressure",
    frozenset(("stiction", "parameter_error")):
        "a Coulomb level absorbs Stribeck friction unless the data hold slow motion and reversals",
    frozenset(("leakage", "parameter_error")):
        "valve gain absorbs leakage unless the data hold standstill with a pressure difference",
    frozenset(("valve_deadband", "parameter_error")):
        "a lower valve gain mimics overlap unless the command dwells near null",
    frozenset(("supply_droop", "parameter_error")):
        "droop is a flow-dependent valve gain; it separates only in fast moves at high flow",
}


#: effect pairs that fit alike until their fits are refined (a 2nd-order valve and a delay; a line and air)
CONFUSABLE = (frozenset(("valve_dynamics", "sensor_delay")), frozenset(("line_dynamics", "entrained_air")))


def confusable(a, b):
    """True when effects a and b are a pair the data can confuse (:data:`CONFUSABLE`)."""
    return frozenset((a, b)) in CONFUSABLE


#: two confusable effects whose held-out gaps lie within this share of each other: the training fit decides
CONFUSION_TIE = 0.2


def break_tie(best, gaps, train_costs):
    """``best``, or its confusable partner when the held-out data cannot tell the two apart (gaps
    within :data:`CONFUSION_TIE` of each other) and the partner fits the training data better: the
    training trace has the richer excitation (a chirp to 50 Hz and more) that separates them."""
    for k in gaps:
        if k == best or not confusable(k, best) or k not in train_costs or best not in train_costs:
            continue
        hi = max(gaps[k], gaps[best])
        if abs(gaps[k] - gaps[best]) <= CONFUSION_TIE * hi and train_costs[k] < train_costs[best]:
            return k
    return best


def reason(a, b, u_hf_share=None):
    text = _REASONS.get(frozenset((a, b)), "the held-out data fit both about equally well")
    if u_hf_share is not None and frozenset((a, b)) == frozenset(("valve_dynamics", "sensor_delay")):
        text += f" (command power above 50 Hz: {100 * u_hf_share:.2f} % of the total)"
    return text


def decide(g_nom, g_rec, effect_gaps, recal_deviation, g_floor, u_hf_share=None):
    """The verdict: (effect, raw confidence, ambiguous_with, reasons, gains, param_gain).

    ``effect_gaps``: {effect: held-out excess gap}; gaps are excess over the floor.
    ``recal_deviation``: largest |log(value/nominal)| of c1..c4, beta and ps.
    """
    gains = {e: 1.0 - g / g_rec if g_rec > 0 else 0.0 for e, g in effect_gaps.items()}
    ranked = sorted(gains, key=lambda e: -gains[e])
    best = ranked[0] if ranked else None
    param_gain = 1.0 - g_rec / g_nom if g_nom > 0 else 0.0
    notes = []
    if (best is not None and gains[best] >= EFFECT_GAIN
            and g_rec - effect_gaps[best] >= MIN_GAIN_FLOOR * g_floor):
        effect = best
        second = gains[ranked[1]] if len(ranked) > 1 else 0.0
        strength = min(1.0, gains[best] / (2.0 * EFFECT_GAIN))
        margin = 1.0 - max(second, 0.0) / gains[best]
        confidence = 0.5 * strength + 0.5 * margin
        ambiguous = [e for e in ranked[1:] if gains[e] >= max(EFFECT_GAIN, AMBIGUITY * gains[best])]
        notes.append(f"{best} removes {100 * gains[best]:.0f} % of the recalibrated model's "
                     f"held-out excess gap (threshold {100 * EFFECT_GAIN:.0f} %)")
    elif recal_deviation >= PARAM_DEVIATION and param_gain >= PARAM_GAIN:
        effect = "parameter_error"
        confidence = min(1.0, 0.5 * recal_deviation / PARAM_DEVIATION) * 0.5 + 0.5 * min(1.0, param_gain)
        if best is not None and gains[best] > 0:
            confidence *= 1.0 - 0.5 * gains[best] / EFFECT_GAIN
        ambiguous = []
        notes.append(f"re-identification moves parameters by up to {100 * (np.exp(recal_deviation) - 1):.0f} % "
                     f"and removes {100 * param_gain:.0f} % of the nominal model's held-out excess gap; "
                     f"no effect adds {100 * EFFECT_GAIN:.0f} %")
    elif g_rec <= NONE_EXCESS * g_floor:
        effect = "none"
        worst = max(gains[best] / EFFECT_GAIN if best else 0.0, recal_deviation / PARAM_DEVIATION)
        confidence = float(np.clip(1.0 - 0.7 * worst, 0.05, 1.0))
        ambiguous = []
        notes.append(f"the recalibrated nominal model leaves {g_rec:.3f} above the noise floor "
                     f"({g_floor:.3f}); no candidate improves it by {100 * EFFECT_GAIN:.0f} %")
    else:
        effect = "unexplained"
        confidence = float(np.clip(g_rec / (g_rec + NONE_EXCESS * g_floor), 0.0, 1.0))
        ambiguous = []
        notes.append(f"a gap of {g_rec:.3f} above the noise floor ({g_floor:.3f}) remains and no "
                     f"candidate removes {100 * EFFECT_GAIN:.0f} % of it")
    amb = [{"effect": e, "reason": reason(effect, e, u_hf_share),
            "improvement": float(gains[e])} for e in ambiguous]
    return effect, float(np.clip(confidence, 0.0, 1.0)), amb, notes, gains, param_gain


def second_effect(g_first, second_gaps, g_floor):
    """The second effect to add, or None: (name, gain) of the best one over the threshold.

    ``g_first``: held-out excess gap of the dominant model; ``second_gaps``:
    {effect: held-out excess gap of dominant + effect}.
    """
    if not second_gaps or g_first <= 0:
        return None, 0.0
    best = min(second_gaps, key=second_gaps.get)
    gain = 1.0 - second_gaps[best] / g_first
    if gain >= SECOND_GAIN and g_first - second_gaps[best] >= MIN_GAIN_FLOOR * g_floor:
        return best, float(gain)
    return None, float(gain)


def explained(g_rec, g_final, g_floor):
    """True when the named model leaves little enough of the recalibrated model's gap."""
    return g_final <= max(UNEXPLAINED_SHARE * g_rec, NONE_EXCESS * g_floor)
