"""Whether each headline claim of the paper is reproduced, and the tolerance that decided it.

A verdict is one of :data:`LEVELS`: "reproduced", "partly" (the paper's
qualitative point holds, its number or a second part of the statement does
not), "not reproduced", or "no paper value" for the bench's own context rows.
A rule that finds its study missing from the result says "not measured".  It is decided on the emulated rig (the paper's
experiments, sections VII-VIII); the P tuning also on the nominal model.
Each rule below names its tolerance in words, and a short note says what
was measured (and, where the claim differs, why).
"""
import math
from collections import namedtuple

from .catalogue import FORCE_FREQS, POSITION_FREQS, fmt_freq
from .measures import WAVE_DETECT, path_ratio, settling
from .tuning import END_ZONE, ordering

__all__ = ["LEVELS", "Verdict", "VERDICT_RULES", "verdict", "SINE_LAG_MAX", "SINE_RATIO_MIN",
           "WAVE_HZ_TOL"]

#: The verdicts, strongest first.
LEVELS = ("reproduced", "partly", "not reproduced", "no paper value")

#: A claim's verdict: level, the tolerance that decided it, what was measured.
Verdict = namedtuple("Verdict", "verdict tolerance note")

#: "Small phase shift": at most this lag, deg.
SINE_LAG_MAX = 10.0
#: "Reaches the peak amplitude": amplitude ratio at least this.
SINE_RATIO_MIN = 0.95
#: The line waves' frequency within this share of the paper's 195 Hz.
WAVE_HZ_TOL = 0.10


def _level(full, part):
    return "reproduced" if full else "partly" if part else "not reproduced"


def _na(res, reason="the paper states no value: a context row of the bench"):
    return Verdict("no paper value", "-", reason)


def _settling_p(res):
    from .claims import PAPER
    v, p = settling(res, "rig", "p"), PAPER["settling_p"]
    err = abs(v - p) / p if math.isfinite(v) else math.inf
    return Verdict(_level(err <= 0.2, err <= 0.5), "within 20 % of 0.4 s (partly: 50 %)",
                   f"{v:.3f} s on the emulated rig at kP = {res.linear_gains['p']:g} 1/m, a gain "
                   f"chosen to match the paper's settling")


def _settling_proposed(res):
    from .claims import PAPER
    v, p = settling(res, "rig", "proposed"), PAPER["settling_proposed"]
    vp = settling(res, "rig", "p")
    near = math.isfinite(v) and abs(v - p) <= 0.5 * p
    faster = math.isfinite(v) and v <= 0.5 * vp
    shown = "inside the band when the move ends" if v == 0.0 else f"{v:.3f} s"
    return Verdict(_level(near, faster),
                   "within 50 % of 0.14 s (partly: at most half the P controller's time)",
                   f"{shown} on the emulated rig against {vp:.3f} s for P")


def _p_tuning(res):
    tu = res.tuning or {}
    ku_rig = ((res.p_context or {}).get("ku") or {}).get("rig")
    stroke = tu.get("stroke", 0.0)
    where = {"nominal model": ordering(tu["baseline"], stroke) if tu.get("baseline") else "none",
             "emulated rig": ordering(ku_rig, stroke) if ku_rig else "none"}
    n_end = sum(v == "ends" for v in where.values())
    note = "; ".join(f"{k}: first {'near an end' if v == 'ends' else 'at mid-stroke' if v == 'mid' else v}"
                     for k, v in where.items())
    return Verdict(_level(n_end == 2, n_end == 1),
                   f"the smallest oscillating kP of the 1 cm step lies within {END_ZONE:g} m of a "
                   f"stop (the paper: 'first near the ends')", note)


def _path_ratio(res):
    from .claims import PAPER
    r, p = path_ratio(res, "rig"), PAPER["path_ratio"]
    e0 = res.m("nominal", "path_proposed", "peak_error")
    en = res.m("rig", "path_proposed", "peak_error")
    return Verdict(_level(abs(r - p) <= 0.5 * p, r <= 0.5),
                   "within 50 % of 10 % (partly: the proposed controller's peak error at most "
                   "half the P controller's)",
                   f"{100 * r:.1f} % on the emulated rig, not 10 %: the rig's effects add only "
                   f"{1e3 * (en - e0):.3f} mm to the proposed controller's {1e3 * e0:.3f} mm on the "
                   f"nominal model, while the P error is set by its gain (see Path tracking)")


def _sine(f):
    key = f"sine_{fmt_freq(f)}_table"

    def rule(res):
        a, lag = res.m("rig", key, "amplitude_ratio"), res.m("rig", key, "phase_lag")
        small = lag <= SINE_LAG_MAX
        if f > 8.0:
            short = a < SINE_RATIO_MIN
            return Verdict(_level(small and short, small or short),
                           f"lag <= {SINE_LAG_MAX:g} deg and amplitude ratio < {SINE_RATIO_MIN:g} "
                           f"(partly: one of the two)",
                           f"ratio {a:.3f}, lag {lag:.1f} deg on the emulated rig")
        reach = a >= SINE_RATIO_MIN
        return Verdict(_level(small and reach, small or reach),
                       f"lag <= {SINE_LAG_MAX:g} deg and amplitude ratio >= {SINE_RATIO_MIN:g} "
                       f"(partly: one of the two)", f"ratio {a:.3f}, lag {lag:.1f} deg on the emulated rig")
    return rule


def _friction(fr):
    def rule(res):
        pk = {k: res.m("rig", f"sine_2hz_{k}", "peak_error") for k in ("none", "coulomb", "table")}
        rms = {k: res.m("rig", f"sine_2hz_{k}", "rms_error") for k in ("none", "coulomb", "table")}
        note = (f"peak {1e3 * pk[fr]:.3f} mm (none {1e3 * pk['none']:.3f}, Coulomb "
                f"{1e3 * pk['coulomb']:.3f}, table {1e3 * pk['table']:.3f} mm) on the emulated rig")
        if fr == "none":
            worst = pk["none"] >= max(pk.values())
            return Verdict(_level(worst and pk["none"] >= 2 * pk["table"], worst),
                           "the largest peak error of the three and at least twice the table's "
                           "(partly: the largest)", note)
        if fr == "coulomb":
            return Verdict(_level(pk["coulomb"] <= 0.5 * pk["none"], pk["coulomb"] < pk["none"]),
                           "peak error at most half of the run without an estimate (partly: lower)",
                           note)
        both = pk["table"] < pk["coulomb"] and rms["table"] < rms["coulomb"]
        one = pk["table"] < pk["coulomb"] or rms["table"] < rms["coulomb"]
        return Verdict(_level(both, one), "peak and rms error below Coulomb-only (partly: one of "
                       "the two)", note)
    return rule


def _linear(ctrl):
    def rule(res):
        a = {c: res.m("rig", f"sine_2hz_{c}", "amplitude_ratio") for c in ("p", "pd")}
        lag = res.m("rig", f"sine_2hz_{ctrl}", "phase_lag")
        if ctrl == "p":
            return Verdict(_level(lag >= 20.0, lag >= 10.0), "phase lag >= 20 deg (partly: 10 deg)",
                           f"lag {lag:.1f} deg, amplitude ratio {a['p']:.3f} on the emulated rig")
        d = a["pd"] - a["p"]
        return Verdict(_level(d <= 0.05, d <= 0.15),
                       "amplitude ratio at most 0.05 above the P controller's (partly: 0.15)",
                       f"ratio {a['pd']:.3f} against {a['p']:.3f} for P on the emulated rig")
    return rule


def _force(f):
    key = f"force_{fmt_freq(f)}"

    def rule(res):
        rel = res.m("rig", key, "rel_rms_error")
        if f <= 6.0:
            return Verdict(_level(rel <= 0.10, rel <= 0.25),
                           "rms error at most 10 % of the reference's rms (partly: 25 %)",
                           f"{100 * rel:.1f} % on the emulated rig")
        r6 = res.m("rig", "force_6hz", "rel_rms_error")
        att = (res.attribution or {}).get("force_30hz") or {}
        cause = (f"; alone, {max(att, key=att.get)} gives the largest 30 Hz error" if att else "")
        return Verdict(_level(rel >= 2 * r6, rel > r6),
                       "rms error at least twice the 6 Hz run's (partly: larger)",
                       f"{100 * rel:.1f} % against {100 * r6:.1f} % at 6 Hz on the emulated rig{cause}")
    return rule


def _waves(res):
    from .claims import PAPER
    w = (res.waves or {}).get("rig")
    if not w:
        return Verdict("not reproduced", "-", "not measured")
    near = {k: w[k]["found"] and abs(w[k]["hz"] - PAPER["wave_hz"]) <= WAVE_HZ_TOL * PAPER["wave_hz"]
            for k in ("measured", "true")}
    if near["measured"]:
        note = f"{w['measured']['hz']:.0f} Hz in the measured pressures"
    elif near["true"]:
        note = (f"no peak in the measured pressures (prominence {w['measured']['ratio']:.1f}); the "
                f"chamber pressures ring at {w['true']['hz']:.0f} Hz with only "
                f"{w['rms_true'] / 1e3:.2f} kPa rms, below the sensor noise: the emulated lines are "
                f"excited far less than the paper's (see Line waves)")
    else:
        note = "no peak stands out, neither in the measured nor in the chamber pressures"
    return Verdict(_level(near["measured"], near["true"]),
                   f"a peak of prominence >= {WAVE_DETECT:g} within {100 * WAVE_HZ_TOL:g} % of "
                   f"195 Hz in the measured pressures (partly: only in the chamber pressures)", note)


#: The rule of each headline claim (key of :data:`.claims.CLAIMS`).
VERDICT_RULES = {
    "settling_p": _settling_p, "settling_p_paper_gain": _na, "settling_proposed": _settling_proposed,
    "p_tuning": _p_tuning, "settling_seeds": _na, "path_ratio": _path_ratio, "path_errors": _na,
    **{f"sine_{fmt_freq(f)}": _sine(f) for f in POSITION_FREQS},
    **{f"friction_{fr}": _friction(fr) for fr in ("none", "coulomb", "table")},
    "sine_2hz_p": _linear("p"), "sine_2hz_pd": _linear("pd"),
    **{f"force_{fmt_freq(f)}": _force(f) for f in FORCE_FREQS},
    "force_30hz_continuous": _na, "waves": _waves,
}


def verdict(res, key) -> Verdict:
    """The verdict of headline claim ``key`` on a result.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    key : str
        The claim's key.
    """
    rule = VERDICT_RULES.get(key)
    if rule is None:
        raise KeyError(f"no verdict rule for claim '{key}'")
    try:
        return rule(res)
    except (KeyError, TypeError) as exc:   # a study not run (e.g. a reduced result)
        return Verdict("not measured", "-", f"not measured in this run ({exc})")
