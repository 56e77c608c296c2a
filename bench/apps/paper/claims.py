"""The paper's claims as data: the headline table and the sentences on where
the reproduction differs, each a row of a table with a template.

Headline table (:data:`CLAIMS`, built by :func:`claim_table`): one
:class:`Claim` per row, with the paper's statement, the quantities it
measures (name, unit, format) and a function that reads them, per column,
from a :class:`~bench.apps.paper.catalogue.PaperResult` in the report's
units (:data:`UNITS`: one unit per quantity across the report).  The cells
of the HTML table, ``results.json`` and the command's summary are all
rendered from those values.

Sentences (:data:`SENTENCES`): one :class:`Sentence` per finding, with a
``facts`` function that returns the numbers (per column where the finding
is per column), a ``choose`` function that picks the template, and the
templates themselves (``str.format`` fields name the facts).  The wording
lives in the templates, the decisions in the short ``choose`` functions.
"""
import math
from collections import namedtuple
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from hydroservo.rig import nominal_rig

from bench.emulator import Sensors

from .catalogue import FORCE_FREQS, FRICTION_LEVELS, POSITION_FREQS, TABLE_SLOPE_LIMIT, fmt_freq
from .measures import SETTLE_BAND, WAVE_BAND, WAVE_DETECT, path_ratio, rest_error, settling, step_size
from .studies import TUNE_POSITIONS
from .verdicts import verdict

__all__ = ["PAPER", "UNITS", "Quantity", "Claim", "Sentence", "claim_table", "CLAIMS", "SENTENCES",
           "FRICTION_TABLES", "TABLE_USED",
           "fmt_value", "claims", "differences", "claims_json", "SECTIONS"]

#: The paper's statements, as numbers where it gives numbers.
PAPER = {
    "settling_p": 0.4, "settling_proposed": 0.14, "path_ratio": 0.10, "wave_hz": 195.0,
    "degrade_above_hz": 8.0,
}

#: The report's unit of each kind of quantity (one unit per quantity across the report).
UNITS = {"time": "s", "position": "mm", "force": "N", "ratio": "1", "share": "%", "angle": "deg",
         "gain": "1/m", "frequency": "Hz", "pressure": "kPa", "prominence": "1"}

#: One measured quantity of a claim: key, unit, format of its value.
Quantity = namedtuple("Quantity", "name unit fmt")

#: The report's sections (figure groups), in page order: key, title.
SECTIONS = (
    ("steps", "Step response (Figs. 20-23)"),
    ("tuning", "P tuning along the stroke (section VIII.B)"),
    ("path", "Path tracking (Figs. 24-26)"),
    ("bandwidth", "Bandwidth (Figs. 13, 16-19)"),
    ("friction", "Friction estimates (Figs. 11-13)"),
    ("linear", "P and PD baselines (Figs. 14-15)"),
    ("force", "Force tracking (Figs. 7-10)"),
    ("waves", "Line waves in the pressures"),
    ("identification", "Identification (sections V.A, VI; Fig. 6)"),
    ("sim", "Simulation with the Fig. 6 friction (Figs. 3-4)"),
)


def fmt_value(v, q) -> str:
    """A value with its unit, as the report prints it (settling 0: inside the band).

    Parameters
    ----------
    v : float, str or None
        The value in the quantity's unit.
    q : Quantity
        The quantity.
    """
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    if isinstance(v, float) and math.isnan(v):
        return "n/a"
    if isinstance(v, float) and math.isinf(v):
        return "never (within the run)"
    if q.name.startswith("settling") and v == 0.0:
        return "inside the band when the move ends"
    unit = "" if q.unit == "1" else (q.unit if q.unit == "%" else " " + q.unit)
    return q.fmt.format(v) + unit


@dataclass(frozen=True)
class Claim:
    """One row of the headline table."""

    key: str
    section: str
    claim: str
    paper: str
    quantities: tuple
    measure: Callable          # (res, column) -> {quantity name: value} or None
    columns: tuple = ("nominal", "rig")
    cell: str = ""             # template over the formatted quantities ("" : joined by " / ")

    def values(self, res, col):
        """{quantity: value} of a column (None where the column does not apply)."""
        if col not in self.columns:
            return None
        return self.measure(res, col)

    def render(self, res, col):
        """The table cell of a column."""
        vals = self.values(res, col)
        if vals is None:
            return "-"
        txt = {q.name: fmt_value(vals.get(q.name), q) for q in self.quantities}
        txt.update({k: v for k, v in vals.items() if isinstance(v, str) and k not in txt})
        if self.cell:
            return self.cell.format(**txt)
        return " / ".join(txt[q.name] for q in self.quantities)


def _mm(v):
    return None if v is None else 1e3 * v


def _settle(res, col, ctrl):
    return {"settling": settling(res, col, ctrl)}


def _pc(res):
    return res.p_context or {}


def _ku_cell(res, col):
    ku = _pc(res).get("ku", {}).get(col)
    if not ku:
        return None
    return {f"ku_{i}": ku[x] for i, x in enumerate(TUNE_POSITIONS)}


def _paper_gain(res, col):
    pc = _pc(res)
    if col not in pc.get("paper_kP", {}):
        return None
    return {"kP": pc["paper_kP"][col], "settling": pc["paper_settling"][col]}


def _seeds(res, col):
    s = _pc(res).get("seeds")
    if not s:
        return None
    return {f"{c}_{k}": f(s[c]) for c in ("p", "proposed")
            for k, f in (("median", np.median), ("max", max))}


def _path_mm(res, col):
    return {"p": _mm(res.m(col, "path_p", "peak_error")),
            "proposed": _mm(res.m(col, "path_proposed", "peak_error"))}


def _sine(f):
    k = f"sine_{fmt_freq(f)}_table"

    def get(res, col):
        return {"ratio": res.m(col, k, "amplitude_ratio"), "lag": res.m(col, k, "phase_lag"),
                "vector": 100 * res.m(col, k, "vector_error"),
                "steady": _mm(res.m(col, k, "steady_peak_error"))}
    return get


def _friction(fr):
    k = f"sine_2hz_{fr}"
    return lambda res, col: {"peak": _mm(res.m(col, k, "peak_error")),
                             "rms": _mm(res.m(col, k, "rms_error"))}


def _linear(ctrl):
    k = f"sine_2hz_{ctrl}"
    return lambda res, col: {"ratio": res.m(col, k, "amplitude_ratio"),
                             "lag": res.m(col, k, "phase_lag")}


def _force(k):
    return lambda res, col: {"rms": res.m(col, k, "rms_error"),
                             "rel": 100 * res.m(col, k, "rel_rms_error"),
                             "ratio": res.m(col, k, "amplitude_ratio")}


def _waves(res, col):
    w = (res.waves or {}).get(col)
    if not w:
        return None
    out = {}
    for kind, lab in (("measured", "measured"), ("true", "true chambers")):
        k = w[kind]
        out[f"{kind}_hz"] = k["hz"]
        out[f"{kind}_prominence"] = k["ratio"]
        if k["found"]:
            out[kind] = f"{lab}: {k['hz']:.0f} Hz (prominence {k['ratio']:.1f})"
        elif math.isfinite(k["hz"]):
            out[kind] = f"{lab}: no peak (largest {k['hz']:.0f} Hz, prominence {k['ratio']:.1f})"
        else:
            out[kind] = f"{lab}: no peak"
    return out


#: Which friction table each column's "table" runs use (``bench run`` uses a third one).
FRICTION_TABLES = {
    "nominal": "the nominal plant's own friction (Coulomb only) sampled at the breakpoints SIM_TABLE_V",
    "rig": "the table identified on the emulated rig (constant-command runs, Fig. 6)",
    "bench run": "the core's default Fig. 6-shaped table (hydroservo.controller.DEFAULT_TABLE_V/_F, "
                 "stiction peaks above the nominal plant's Coulomb level)",
}
TABLE_USED = ("friction tables: nominal model: " + FRICTION_TABLES["nominal"] + "; emulated rig: "
              + FRICTION_TABLES["rig"] + "; 'bench run' uses " + FRICTION_TABLES["bench run"]
              + ", hence its larger error on the nominal plant")

S = Quantity("settling", "s", "{:.3f}")
MM = "{:.3f}"


def claim_table() -> list:
    """The rows of the headline table, in order."""
    rows = [
        Claim("settling_p", "steps",
              "settling time, P controller at the matched kP (worst of the 0.15 s and 0.11 s "
              "smooth steps, 2 % band, counted from the end of the move)",
              "about 0.4 s", (S,), lambda r, c: _settle(r, c, "p")),
        Claim("settling_p_paper_gain", "steps",
              "settling time, P controller at the gain the paper's tuning keeps (largest scanned "
              "kP below the first oscillation at any position that also settles both steps)",
              "-", (Quantity("settling", "s", "{:.3f}"), Quantity("kP", "1/m", "{:g}")),
              _paper_gain, cell="{settling} (kP = {kP})"),
        Claim("settling_proposed", "steps", "settling time, proposed controller (same steps and band)",
              "about 0.14 s", (S,), lambda r, c: _settle(r, c, "proposed")),
        Claim("p_tuning", "tuning",
              "P tuning: the friction-limited threshold, the smallest kP at which a 1 cm smooth "
              "step oscillates (not a linear ultimate gain: the linearized loop has no stable "
              "gain), along the stroke (ku_i at x = " + ", ".join(f"{x:g}" for x in TUNE_POSITIONS)
              + " m)",
              "oscillates first near the cylinder ends",
              tuple(Quantity(f"ku_{i}", "1/m", "{:g}") for i in range(len(TUNE_POSITIONS))),
              _ku_cell, cell=", ".join(f"{{ku_{i}}} at {x:g} m" for i, x in enumerate(TUNE_POSITIONS))),
        Claim("settling_seeds", "steps",
              "settling time over sensor-noise realisations (P / proposed)", "-",
              tuple(Quantity(f"{c}_{k}", "s", "{:.3f}") for c in ("p", "proposed")
                    for k in ("median", "max")), _seeds, columns=("rig",),
              cell="median {p_median}, max {p_max} / median {proposed_median}, max {proposed_max}"),
        Claim("path_ratio", "path", "peak path error, proposed / P", "10 %",
              (Quantity("ratio", "%", "{:.1f}"),), lambda r, c: {"ratio": 100 * path_ratio(r, c)}),
        Claim("path_errors", "path", "peak path error, P / proposed", "-",
              (Quantity("p", "mm", "{:.1f}"), Quantity("proposed", "mm", MM)), _path_mm),
    ]
    for f in POSITION_FREQS:
        rows.append(Claim(
            f"sine_{fmt_freq(f)}", "bandwidth",
            f"0.51 cm sine at {f:g} Hz: amplitude ratio / phase lag / |Y/R - 1| / peak error "
            "from the second period on",
            ("small phase shift; fails to reach the peak amplitude above 8 Hz" if f > 8
             else "tracks with a small phase shift"),
            (Quantity("ratio", "1", "{:.3f}"), Quantity("lag", "deg", "{:.1f}"),
             Quantity("vector", "%", "{:.1f}"), Quantity("steady", "mm", MM)), _sine(f)))
    for fr, paper in (("none", "poor (Fig. 11)"), ("coulomb", "greatly improved (Fig. 12)"),
                      ("table", "improved at low speed (Fig. 13)")):
        rows.append(Claim(f"friction_{fr}", "friction",
                          f"2 Hz sine, friction estimate {fr}: peak / rms position error"
                          + (f" ({TABLE_USED})" if fr == "table" else ""), paper,
                          (Quantity("peak", "mm", MM), Quantity("rms", "mm", MM)), _friction(fr)))
    for ctrl, paper in (("p", "large lag (Fig. 14)"), ("pd", "little better than P (Fig. 15)")):
        rows.append(Claim(f"sine_2hz_{ctrl}", "linear",
                          f"2 Hz sine, {ctrl.upper()} controller: amplitude ratio / phase lag", paper,
                          (Quantity("ratio", "1", "{:.3f}"), Quantity("lag", "deg", "{:.1f}")),
                          _linear(ctrl)))
    fq = (Quantity("rms", "N", "{:.3g}"), Quantity("rel", "%", "{:.1f}"),
          Quantity("ratio", "1", "{:.3f}"))
    for f in FORCE_FREQS:
        rows.append(Claim(f"force_{fmt_freq(f)}", "force",
                          f"force sine at {f:g} Hz: rms error (share of the reference's rms) / "
                          "amplitude ratio",
                          "error grows with frequency (valve dynamics)" if f > 6 else "tracks",
                          fq, _force(f"force_{fmt_freq(f)}"), cell="{rms} ({rel}) / {ratio}"))
    rows.append(Claim("force_30hz_continuous", "force",
                      "force sine at 30 Hz with the continuous law of eq. (10) (sampling = 0, "
                      "dF_d/dt held over the sample): rms error / amplitude ratio",
                      "-", fq, _force("force_30hz_continuous"), cell="{rms} ({rel}) / {ratio}"))
    rows.append(Claim("waves", "waves",
                      f"pressure oscillation in force tracking (peak of the pressure spectra, "
                      f"{WAVE_BAND[0]:g}-{WAVE_BAND[1]:g} Hz, drive harmonics masked; found if "
                      f"prominence >= {WAVE_DETECT:g} and >= 1 converter step rms)",
                      "about 195 Hz",
                      tuple(Quantity(f"{k}_{n}", u, "{:.0f}" if n == "hz" else "{:.1f}")
                            for k in ("measured", "true") for n, u in (("hz", "Hz"), ("prominence", "1"))),
                      _waves, cell="{measured}; {true}"))
    return rows


#: The headline table.
CLAIMS = claim_table()


def claims(res) -> list:
    """Rows {key, section, claim, paper, nominal, rig, values} of the headline table.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    out = []
    for c in CLAIMS:
        v = verdict(res, c.key)
        out.append({"key": c.key, "section": c.section, "claim": c.claim, "paper": c.paper,
                    "nominal": c.render(res, "nominal"), "rig": c.render(res, "rig"),
                    "values": {col: c.values(res, col) for col in ("nominal", "rig")},
                    "verdict": v.verdict, "tolerance": v.tolerance, "verdict_note": v.note})
    return out


def _jsonable(v):
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return None if not math.isfinite(v) else v
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def claims_json(res) -> list:
    """The headline table for results.json: values with units (non-finite -> null,
    with the reason in ``note``).

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    out = []
    for c in CLAIMS:
        row = {"key": c.key, "section": c.section, "claim": c.claim, "paper": c.paper,
               "quantities": [{"name": q.name, "unit": q.unit} for q in c.quantities]}
        for col in ("nominal", "rig"):
            vals = c.values(res, col)
            row[col] = (None if vals is None else
                        {q.name: _jsonable(vals.get(q.name)) for q in c.quantities})
            row[f"{col}_text"] = c.render(res, col)
        v = verdict(res, c.key)
        row.update(verdict=v.verdict, tolerance=v.tolerance, verdict_note=v.note)
        out.append(row)
    return out


# --------------------------------------------------------------------------
# sentences
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Sentence:
    """One finding: facts -> choose a template -> a sentence (per fact set)."""

    key: str
    section: str
    facts: Callable                      # res -> [ {name: value} ]  (one sentence each)
    templates: dict = field(default_factory=dict)
    choose: Callable = None              # facts -> template key (None: "default")

    def render(self, res):
        """The sentences of this finding for a result (one per fact set)."""
        out = []
        for f in self.facts(res):
            key = self.choose(f) if self.choose else "default"
            if key is None:
                continue
            out.append(self.templates[key].format(**f))
        return out


def _where(col):
    return "on the nominal model" if col == "nominal" else "on the emulated rig"


def _stxt(v):
    """A settling time as the report says it."""
    return fmt_value(v, S)


def _f_settling_p(res):
    out = []
    pc = _pc(res)
    for col in ("nominal", "rig"):
        sp = settling(res, col, "p")
        kpp = pc.get("paper_kP", {}).get(col)
        out.append({"where": _where(col), "sp": _stxt(sp), "raw": sp, "kP": res.linear_gains["p"],
                    "kPp": kpp if kpp is not None else math.nan,
                    "spp": _stxt(pc.get("paper_settling", {}).get(col))})
    return out


def _c_settling_p(f):
    base = "match" if abs(f["raw"] - PAPER["settling_p"]) <= 0.2 * PAPER["settling_p"] else "differ"
    return base + ("_paper" if math.isfinite(f["kPp"]) else "")


_TAIL_P = ("; the paper's own procedure (raise kP until a step oscillates, keep the largest gain "
           "that works everywhere) keeps kP = {kPp:g} 1/m here, which settles in {spp}: with "
           "it the P controller settles about as fast as the paper's proposed controller. The "
           "headline uses the matched gain.")
SETTLING_P = Sentence(
    "settling_p", "steps", _f_settling_p, choose=_c_settling_p, templates={
        "match": "P settling {where} is {sp}, matching the paper's about 0.4 s (kP = {kP:g} 1/m, "
                 "chosen to match it).",
        "differ": "P settling {where} is {sp} against the paper's about 0.4 s (kP = {kP:g} 1/m).",
        "match_paper": "P settling {where} is {sp}, matching the paper's about 0.4 s at kP = "
                       "{kP:g} 1/m, a gain chosen to match it" + _TAIL_P,
        "differ_paper": "P settling {where} is {sp} against the paper's about 0.4 s at kP = "
                        "{kP:g} 1/m" + _TAIL_P,
    })


def _f_settling_prop(res):
    out = []
    for col in ("nominal", "rig"):
        sn = settling(res, col, "proposed")
        rest = max(abs(rest_error(res, col, r)) for r in ("0.15s", "0.11s"))
        band = SETTLE_BAND * min(step_size(res, r) for r in ("0.15s", "0.11s"))
        out.append({"where": _where(col), "sn": sn, "sn_txt": _stxt(sn), "rest": 1e3 * rest,
                    "band": 1e3 * band})
    return out


def _c_settling_prop(f):
    if f["sn"] == 0.0:
        return "inside"
    if f["sn"] < 0.5 * PAPER["settling_proposed"]:
        return "faster"
    if f["sn"] > 1.5 * PAPER["settling_proposed"]:
        return "slower"
    return "match"


SETTLING_PROPOSED = Sentence(
    "settling_proposed", "steps", _f_settling_prop, choose=_c_settling_prop, templates={
        "inside": "The proposed controller {where} is inside the 2 % band when the move ends "
                  "(the paper: settling about 0.14 s). The bench counts from the end of the move "
                  "on a 2 % band; the paper states neither. Its error at rest is {rest:.3f} mm "
                  "against a band of {band:.3f} mm.",
        "faster": "The proposed controller settles {where} {sn_txt} after the end of the move "
                  "(2 % band), faster than the paper's about 0.14 s; the paper states neither its "
                  "band nor where it starts counting. Its error at rest is {rest:.3f} mm against "
                  "a band of {band:.3f} mm.",
        "slower": "The proposed controller settles {where} in {sn_txt}, slower than the paper's "
                  "about 0.14 s: its error at rest is {rest:.3f} mm against a band of {band:.3f} "
                  "mm; a stuck piston keeps an error up to |delta|/kp (eq. 18).",
        "match": "The proposed controller settles {where} in {sn_txt}, close to the paper's about "
                 "0.14 s.",
    })


def _f_path(res):
    att = res.attribution or {}
    out = []
    for col in ("nominal", "rig"):
        r = path_ratio(res, col)
        ep = res.m(col, "path_p", "peak_error")
        en = res.m(col, "path_proposed", "peak_error")
        e0 = res.m("nominal", "path_proposed", "peak_error")
        sat = res.m(col, "path_proposed", "u_saturated") or 0.0
        extra = ""
        if col == "rig" and sat > 0.01:
            extra += (f"; the valve command is saturated in {100 * sat:.0f}% of the path: the "
                      f"rig's valve cannot give the path's speed")
        if col == "rig" and "path_proposed" in att:
            worst = max(att["path_proposed"].items(), key=lambda kv: kv[1])
            extra += (f"; of the effects on, {worst[0]} alone gives the largest peak error "
                      f"({1e3 * worst[1]:.3f} mm)")
        out.append({"col": col, "where": _where(col), "r": 100 * r, "raw": r, "en": 1e3 * en,
                    "ep": 1e3 * ep, "e0": 1e3 * e0, "add": 1e3 * (en - e0),
                    "need": 1e3 * 0.1 * ep, "extra": extra})
    return out


def _c_path(f):
    if abs(f["raw"] - PAPER["path_ratio"]) <= 0.5 * PAPER["path_ratio"]:
        return "match"
    if f["col"] == "nominal":
        return "nominal"
    return "rig_low" if f["raw"] < PAPER["path_ratio"] else "rig_high"


_PATH = ("Peak path error of the proposed controller {where} is {r:.1f}% of the P controller's "
         "({en:.3f} mm against {ep:.1f} mm), against the paper's 10 %: ")
PATH = Sentence(
    "path", "path", _f_path, choose=_c_path, templates={
        "match": "Peak path error of the proposed controller {where} is {r:.1f}% of the P "
                 "controller's ({en:.3f} mm against {ep:.1f} mm), close to the paper's 10 %.",
        "nominal": _PATH + "the nominal model has none of a real rig's effects, so what is left of "
                           "the proposed controller's error is sampling and observer lag.",
        "rig_low": _PATH + "the emulated rig's effects add only {add:.3f} mm to the proposed "
                           "controller's {e0:.3f} mm on the nominal model, while the P controller's "
                           "error ({ep:.1f} mm) is set by its gain; a paper-like 10 % would need "
                           "about {need:.1f} mm, i.e. effects the emulator does not have or has "
                           "smaller (friction varying along the stroke, supply droop, valve "
                           "overlap; the default run leaves those off){extra}.",
        "rig_high": _PATH + "the emulated rig's effects add {add:.3f} mm to the proposed "
                            "controller's {e0:.3f} mm on the nominal model{extra}.",
    })


def _f_tuning(res):
    pc = _pc(res)
    out = []
    for col in ("nominal", "rig"):
        ku = pc.get("ku", {}).get(col)
        if not ku:
            continue
        pos = sorted(ku)
        first = min(pos, key=lambda x: ku[x])
        mid = pos[len(pos) // 2]
        unique = ku[first] < min(ku[x] for x in pos if x != first)
        out.append({"where": _where(col), "list": ", ".join(
            f"{fmt_value(ku[x], Quantity('ku', '1/m', '{:g}'))} at x = {x:g} m" for x in pos),
            "first": ("none" if not unique else "mid" if first == mid else "end")})
    return out


TUNING = Sentence(
    "p_tuning", "tuning", _f_tuning, choose=lambda f: f["first"], templates={
        "mid": "The paper's P tuning (raise kP until the response oscillates) {where}: a 1 cm "
               "smooth step oscillates from kP = {list}; this friction-limited threshold is "
               "lowest at mid-stroke, unlike the paper, which saw the oscillation first near the "
               "ends (where z of eq. 7 is largest).",
        "end": "The paper's P tuning (raise kP until the response oscillates) {where}: a 1 cm "
               "smooth step oscillates from kP = {list}; the loop goes unstable first near an "
               "end, as in the paper.",
        "none": "The paper's P tuning (raise kP until the response oscillates) {where}: a 1 cm "
                "smooth step oscillates from kP = {list}.",
    })


def _f_seeds(res):
    pc = _pc(res)
    if not pc.get("seeds"):
        return []
    sp, sn = pc["seeds"]["p"], pc["seeds"]["proposed"]
    frac = float(np.mean(np.asarray(sn) >= 0.5 * np.median(sp)))
    return [{"n": len(sp), "m": len(sp) - 1, "sp0": min(sp), "sp1": max(sp), "sn0": _stxt(min(sn)),
             "sn1": _stxt(max(sn)), "snm": _stxt(float(np.median(sn))), "frac": 100 * frac}]


SEEDS = Sentence(
    "seeds", "steps", _f_seeds, templates={
        "default": "Over {n} sensor-noise realisations on the emulated rig (the catalogue's own "
                   "run and {m} seeded reruns) the P controller "
                   "settles in {sp0:.3f}-{sp1:.3f} s and the proposed controller from {sn0} to "
                   "{sn1} (median {snm}); {frac:.0f}% of the proposed runs take half the P time "
                   "or more. The proposed controller sticks at rest with an error of up to "
                   "(breakaway - g_hat(0))/kp (eq. 18), a few tenths of a millimetre against the "
                   "0.300 mm band of the 1.5 cm step, so its settling time depends on where it "
                   "sticks."})


def _f_stiff(res):
    st = _pc(res).get("stiff")
    if not st:
        return []
    from hydroservo.controller import DEFAULTS
    f0 = math.sqrt(DEFAULTS["kp"] / nominal_rig()["mass"]) / (2 * math.pi)
    return [{"hz": st["hz"], "f0": f0, "kp": st["kp"], "kv": st["kv"], "n": len(st["seeds"]),
             "s0": _stxt(min(st["seeds"])), "s1": _stxt(max(st["seeds"])),
             "sm": _stxt(float(np.median(st["seeds"]))),
             "all_inside": max(st["seeds"]) == 0.0}]


_STIFF = ("With the outer loop at {hz:g} Hz instead of the default {f0:.0f} Hz (kp = {kp:.3g} "
          "N/m, kv = {kv:.3g} N s/m) ")
STIFF = Sentence(
    "stiff", "steps", _f_stiff,
    choose=lambda f: "inside" if f["all_inside"] else "default", templates={
        "default": _STIFF + "the {n} seeded reruns settle from {s0} to {s1} (median {sm}); "
                            "the catalogue keeps the bench's default gains.",
        "inside": _STIFF + "all {n} seeded reruns are inside the band when the move ends; the "
                           "catalogue keeps the bench's default gains."})


def _f_bandwidth(res):
    att = res.attribution or {}
    out = []
    for col in ("nominal", "rig"):
        g = {f: {n: res.m(col, f"sine_{fmt_freq(f)}_table", n)
                 for n in ("amplitude_ratio", "phase_lag", "u_saturated", "steady_peak_error")}
             for f in POSITION_FREQS}
        extra = ""
        if col == "rig":
            lag0 = {f: res.m("nominal", f"sine_{fmt_freq(f)}_table", "phase_lag")
                    for f in POSITION_FREQS}
            extra = (f"; {max(g[f]['phase_lag'] - lag0[f] for f in POSITION_FREQS):.1f} deg more "
                     f"than the nominal model at most")
            if "sine_11.5hz_table" in att:
                extra += ("; at 11.5 Hz each effect alone gives amplitude ratios "
                          + ", ".join(f"{k} {v:.3f}" for k, v in att["sine_11.5hz_table"].items()))
        out.append({"where": _where(col), "a4": g[4.0]["amplitude_ratio"],
                    "a85": g[8.5]["amplitude_ratio"], "a115": g[11.5]["amplitude_ratio"],
                    "s4": 100 * g[4.0]["u_saturated"], "s85": 100 * g[8.5]["u_saturated"],
                    "s115": 100 * g[11.5]["u_saturated"],
                    "e85": 1e3 * g[8.5]["steady_peak_error"],
                    "lag0": min(g[f]["phase_lag"] for f in POSITION_FREQS),
                    "lag1": max(g[f]["phase_lag"] for f in POSITION_FREQS), "extra": extra})
    return out


def _c_bandwidth(f):
    if f["a115"] < 0.95 and f["a4"] >= 0.97:
        return "as_paper"
    return "holds" if f["a115"] >= 0.95 else "short"


BANDWIDTH = Sentence(
    "bandwidth", "bandwidth", _f_bandwidth, choose=_c_bandwidth, templates={
        "as_paper": "As in the paper, the amplitude falls short above 8 Hz {where}: ratio "
                    "{a85:.3f} at 8.5 Hz and {a115:.3f} at 11.5 Hz against {a4:.3f} at 4 Hz; the "
                    "valve command is saturated in {s115:.0f}% of the samples at 11.5 Hz ({s85:.0f}% "
                    "at 8.5 Hz, {s4:.0f}% at 4 Hz). From the second period on the peak error at "
                    "8.5 Hz is {e85:.3f} mm.",
        "holds": "Unlike the paper, the amplitude {where} holds up at 11.5 Hz (ratio {a115:.3f}).",
        "short": "Unlike the paper, the amplitude {where} is already short at 4 Hz (ratio "
                 "{a4:.3f}; {a115:.3f} at 11.5 Hz).",
    })
PHASE = Sentence(
    "phase", "bandwidth", _f_bandwidth, templates={
        "default": "Phase lag {where} stays between {lag0:.1f} and {lag1:.1f} deg from 2 to 11.5 Hz "
                   "(the paper: only a small phase shift){extra}."})


def _f_friction(res):
    pk = {fr: 1e3 * res.m("rig", f"sine_2hz_{fr}", "peak_error") for fr in ("none", "coulomb", "table")}
    idn = res.identification
    return [{"none": pk["none"], "coulomb": pk["coulomb"], "table": pk["table"],
             "order": pk["table"] < pk["coulomb"] < pk["none"], "umin": min(FRICTION_LEVELS),
             "vslow": min(abs(p.v) for p in idn.table.points) * 1e3, "slope": idn.slope_number,
             "limit": TABLE_SLOPE_LIMIT}]


FRICTION = Sentence(
    "friction", "friction", _f_friction, choose=lambda f: "order" if f["order"] else "other",
    templates={k: ("On the emulated rig the 2 Hz peak error is {none:.3f} mm without a friction "
                   "estimate, {coulomb:.3f} mm with Coulomb only and {table:.3f} mm with the "
                   "identified table (" + w + " Figs. 11-13). The table was identified from "
                   "constant-command runs down to |u| = {umin:g} (slowest run {vslow:.1f} mm/s); "
                   "its observer number Ts*S/m is {slope:.2f} (limit {limit:g}, "
                   "hydroservo.controller.TABLE_SLOPE_LIMIT): slower runs resolve more of the "
                   "stiction peak but make the controller's observer ring.")
               for k, w in (("order", "the order of the paper's"),
                            ("other", "not the order of the paper's"))})


def _f_linear(res):
    a_p, a_pd = res.m("rig", "sine_2hz_p", "amplitude_ratio"), res.m("rig", "sine_2hz_pd", "amplitude_ratio")
    return [{"a_p": a_p, "a_pd": a_pd, "l_p": res.m("rig", "sine_2hz_p", "phase_lag"),
             "l_pd": res.m("rig", "sine_2hz_pd", "phase_lag"), "kP": res.linear_gains["p"],
             "kV": res.linear_gains["pd"]}]


_LIN = ("P and PD at 2 Hz on the emulated rig: amplitude ratio {a_p:.3f} / {a_pd:.3f}, phase lag "
        "{l_p:.0f} / {l_pd:.0f} deg: ")
LINEAR = Sentence(
    "linear", "linear", _f_linear,
    choose=lambda f: "little" if f["a_pd"] <= f["a_p"] + 0.05 else "more", templates={
        "little": _LIN + "the derivative term cuts the lag but not the amplitude loss, in line "
                         "with the paper's 'does little to increase the performance'. (kP = "
                         "{kP:g} 1/m, kV = {kV:g} s/m.)",
        "more": _LIN + "the derivative term helps more than in the paper. (kP = {kP:g} 1/m, "
                       "kV = {kV:g} s/m.)",
    })


def _f_force(res):
    att = (res.attribution or {}).get("force_30hz", {})
    f = {"rel2": 100 * res.m("rig", "force_2hz", "rel_rms_error"),
         "rel30": 100 * res.m("rig", "force_30hz", "rel_rms_error"),
         "reln2": 100 * res.m("nominal", "force_2hz", "rel_rms_error"),
         "reln30": 100 * res.m("nominal", "force_30hz", "rel_rms_error"),
         "ar20": res.m("rig", "force_20hz", "amplitude_ratio"),
         "ar30": res.m("rig", "force_30hz", "amplitude_ratio"),
         "arn30": res.m("nominal", "force_30hz", "amplitude_ratio"),
         "arc30": res.m("nominal", "force_30hz_continuous", "amplitude_ratio"),
         "rmsc30": res.m("nominal", "force_30hz_continuous", "rms_error"),
         "rmsn30": res.m("nominal", "force_30hz", "rms_error"),
         "rigc30": res.m("rig", "force_30hz_continuous", "rms_error"),
         "rig30": res.m("rig", "force_30hz", "rms_error"), "att": ""}
    if att:
        worst = max(att.items(), key=lambda kv: kv[1])
        f["att"] = ("; at 30 Hz each effect alone gives rms errors "
                    + ", ".join(f"{k} {v:.0f} N" for k, v in att.items())
                    + f", so {worst[0]} is the main cause"
                    + (" - the paper's own explanation (valve dynamics)" if worst[0] == "valve_dynamics"
                       else " (the paper blames the valve dynamics)"))
    return [f]


FORCE = Sentence(
    "force", "force", _f_force, templates={
        "default": "Force tracking error on the emulated rig grows from {rel2:.1f}% at 2 Hz to "
                   "{rel30:.1f}% at 30 Hz (rms error over the reference's rms), against "
                   "{reln2:.1f}% to {reln30:.1f}% on the nominal model; on the rig the force "
                   "overshoots (amplitude ratio {ar20:.2f} at 20 Hz, {ar30:.2f} at 30 Hz){att}. "
                   "The sampling adds nothing to it with the held-input law: on the nominal model "
                   "it tracks 30 Hz with amplitude ratio {arn30:.3f} ({rmsn30:.3g} N rms), where "
                   "the continuous law of eq. (10), its dF_d/dt held over each sample, "
                   "overshoots to {arc30:.3f} ({rmsc30:.3g} N rms) and gives {rigc30:.3g} N "
                   "against {rig30:.3g} N rms on the rig."})


def _f_waves(res):
    wv = res.waves["rig"]
    line_f = res.effects.get("line_dynamics", {}).get("f", math.nan)
    kind = ("measured" if wv["measured"]["found"] else "true" if wv["true"]["found"] else
            ("off" if "line_dynamics" not in res.effects else "weak"))
    w = wv["measured"]["hz"] if kind == "measured" else wv["true"]["hz"]
    return [{"kind": kind, "w": w, "dw": w - PAPER["wave_hz"], "line_f": line_f,
             "pm": wv["measured"]["ratio"], "pt": wv["true"]["ratio"],
             "rms": wv["rms_true"] / 1e3, "noise": Sensors.for_rig(nominal_rig()).noise_p / 1e3,
             "detect": WAVE_DETECT}]


_NOPEAK = ("No pressure oscillation between 100 and 250 Hz stands out in the force tests on the "
           "emulated rig, neither in the measured nor in the true chamber pressures (largest "
           "chamber peak {w:.0f} Hz, prominence {pt:.1f}, {rms:.2f} kPa rms), unlike the paper's "
           "195 Hz standing waves")
WAVES = Sentence(
    "waves", "waves", _f_waves, choose=lambda f: f["kind"], templates={
        "measured": "The pressure oscillation in force tracking on the emulated rig peaks at "
                    "{w:.0f} Hz in the measured pressures ({dw:+.0f} Hz from the paper's 195 Hz; "
                    "the emulator's line mode is set to {line_f:g} Hz at mid-stroke, where the "
                    "force tests hold the piston).",
        "true": "Unlike the paper, the line waves do not stand out in the measured pressures of "
                "the force tests (prominence {pm:.1f}, threshold {detect:g}): in the chambers "
                "they oscillate at {w:.0f} Hz ({dw:+.0f} Hz from the paper's 195 Hz; the "
                "emulator's line mode is {line_f:g} Hz) with only {rms:.2f} kPa rms, below the "
                "{noise:g} kPa sensor noise: the emulated lines are excited much less than the "
                "paper's were.",
        "off": _NOPEAK + " (the line_dynamics effect is off).",
        "weak": _NOPEAK + "; the emulated line mode ({line_f:g} Hz) is excited far below the "
                          "{noise:g} kPa sensor noise.",
    })


def _f_travel(res):
    return [{"travel": 1e3 * max(res.m("rig", f"force_{fmt_freq(f)}", "x_travel")
                                 for f in FORCE_FREQS)}]


TRAVEL = Sentence(
    "travel", "force", _f_travel, choose=lambda f: "still" if f["travel"] == 0.0 else "default",
    templates={
        "default": "In the force tests the piston moves at most {travel:.2g} mm on the emulated "
                   "rig: 350 N is below the breakaway force, as in the paper.",
        "still": "In the force tests the piston does not move on the emulated rig: 350 N is "
                 "below the breakaway force, as in the paper."})


def _f_ident(res):
    idn = res.identification
    keys = ("beta", "c1", "c2", "c3", "c4")
    kw = max(keys, key=lambda k: abs(idn.identified[k] / idn.true[k] - 1))
    return [{"worst": 100 * abs(idn.identified[kw] / idn.true[kw] - 1), "kw": kw}]


IDENT = Sentence(
    "identification", "identification", _f_ident, templates={
        "default": "The identified beta and c1..c4 are within {worst:.1f}% of the emulator's true "
                   "values (largest: {kw}); eqs. (19)-(21) assume an ideal valve and no lines, "
                   "and the identification benchmark finds < 0.05 % with noise alone, so this "
                   "bias comes from the spool and line dynamics. The controller uses these "
                   "identified values."})


def _f_sim(res):
    s0 = 1e3 * res.m("sim", "sim_2hz_none", "peak_error")
    s75 = 1e3 * res.m("sim", "sim_2hz_table75", "peak_error")
    return [{"s0": s0, "s75": s75, "lower": s75 < s0}]


SIM = Sentence(
    "sim", "sim", _f_sim, choose=lambda f: "lower" if f["lower"] else "not", templates={
        k: ("Figs. 3-4 (simulation with the Fig. 6 friction): peak error {s0:.3f} mm with "
            "g_hat = 0 and {s75:.3f} mm with 75 % of the actual friction (" + w + ").")
        for k, w in (("lower", "lower, as in the paper"), ("not", "not lower, unlike the paper"))})

#: The findings, in the order of the report.
SENTENCES = (SETTLING_P, SETTLING_PROPOSED, TUNING, SEEDS, STIFF, PATH, BANDWIDTH, PHASE, FRICTION,
             LINEAR, FORCE, WAVES, TRAVEL, IDENT, SIM)


def differences(res) -> list:
    """[(section, sentence)] on where the reproduction differs from the paper, and why.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    return [(s.section, txt) for s in SENTENCES for txt in s.render(res)]
