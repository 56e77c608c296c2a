"""The P-tuning study in the report: the explanation paragraph, its tables and its
``results.json`` fields (the study itself: :mod:`.tuning`).

Units as in the rest of the report: positions in mm on the page (m in the
JSON keys), gains in 1/m, frequencies in Hz, pressures in kPa, velocities
in mm/s on the page (m/s in the JSON), growth rates in 1/s.
"""
import html
import math

from .tuning import END_ZONE, STEP_VARIANTS, VISCOUS_B, ordering

__all__ = ["explanation", "ku_simulated", "linear_json", "LINEAR_UNITS", "study_json", "p_tuning_fields",
           "tuning_html", "fmt_ku"]


def fmt_ku(k, lowest=None) -> str:
    """A threshold as the report says it: "none up to 320" for inf, "<= 20" for the lowest gain.

    Parameters
    ----------
    k : float
        Threshold kP, 1/m (inf: none of the scanned gains oscillates).
    lowest : float or None
        The lowest scanned gain (a threshold there is an upper bound).
    """
    if not math.isfinite(k):
        return "none"
    if lowest is not None and k <= lowest:
        return f"<= {k:g}"
    return f"{k:g}"


def _three(ku, lowest=None):
    """'a/b/c' at the first, middle and last position of a scan."""
    xs = sorted(ku)
    return "/".join(fmt_ku(ku[x], lowest) for x in (xs[0], xs[len(xs) // 2], xs[-1]))


def _range(vals, scale=1.0, fmt="{:.0f}"):
    vals = [scale * v for v in vals]
    return f"{fmt.format(min(vals))}-{fmt.format(max(vals))}"


def explanation(res) -> str:
    """The report's paragraph on the P-tuning row: why the bench's threshold is lowest at
    mid-stroke, every figure from the study (empty without one).

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    tu = res.tuning
    if not tu:
        return ""
    base, lin, ring = tu["baseline"], tu["linear"], tu["ring"]
    xs = sorted(base)
    x0, xm, x1 = xs[0], xs[len(xs) // 2], xs[-1]
    low = tu["gains"][0]
    finite = {x: k for x, k in base.items() if math.isfinite(k)}
    kmin = min(finite.values())
    first = [x for x, k in finite.items() if k == kmin]
    where_first = " and ".join(f"{x:g}" for x in first)
    rig = ((res.p_context or {}).get("ku") or {}).get("rig")
    rig_txt = f" (emulated rig: {_three(rig)} 1/m at {_three({x: x for x in rig})} m)" if rig else ""
    kv = [r["Kv"]["mean"] for r in lin.values()]
    g = {k: [r["growth"][k] for r in lin.values()] for k in ("nominal", "delay 1 sample")}
    vf = [r["v_friction"] for r in lin.values()]
    zr = lin[x0]["z"]["mean"] / lin[xm]["z"]["mean"]
    kr = lin[x0]["k_h"] / lin[xm]["k_h"]
    steps = {label: tu["steps"][label]["ku"] for label, _, _ in STEP_VARIANTS}
    step_txt = ", ".join(f"{label}: {_three(ku)}" for label, ku in steps.items())
    cou = tu["coulomb"]
    cou_txt = ", ".join(f"{k:g} Fc: {_three(cou[k], low)}" for k in sorted(cou) if k not in (0.0, 1.0))
    f0 = cou.get(0.0)
    zero_txt = ""
    if f0:
        zero_txt = (f"; with Fc = 0 every position oscillates from {_range(f0.values(), fmt='{:g}')} 1/m "
                    f"(the scan's lowest gain is {low:g} 1/m; the linear loop grows at every gain, so "
                    f"there the threshold is only how fast the oscillation reaches 0.2 mm in the 1.5 s run)")
    eff = tu.get("effects") or {}
    if eff:
        ends = [n for n, ku in eff.items() if ordering(ku, tu["stroke"]) == "ends"]
        eff_txt = (f" Of the emulator's effects, each switched on alone ({len(eff)} scans: every "
                   f"effect at its default size, a 50 Hz spool and a one-sample delay; ideal sensors), "
                   + (f"only {', '.join(ends)} put(s) an end first." if ends else "none puts an end first.")
                   + f" With the sensors' noise and 16-bit steps alone: {_three(tu['sensors'])} 1/m.")
    else:
        eff_txt = " (The effects alone are not scanned in the reduced run, --quick.)"
    visc = eff.get("viscous_friction")
    kuv = {x: lin[x]["ku_viscous"] for x in (x0, xm, x1)}
    visc_txt = (f" With viscous damping of {VISCOUS_B:g} N s/m the linear loop does get an ultimate "
                f"gain, b/(m Kv) = {kuv[x0]:.0f}/{kuv[xm]:.0f}/{kuv[x1]:.0f} 1/m, lowest at the "
                f"rod end")
    visc_txt += (f", but with Coulomb friction the tuning step still oscillates first at "
                 f"mid-stroke ({_three(visc)} 1/m)." if visc else ".")
    return (
        f"The paper raises kP until the rig oscillates and sees the oscillation first near the "
        f"cylinder ends, 'since the nonlinear term z in (6) is largest at the cylinder ends'. The "
        f"bench's tuning step (1 cm smooth step in 0.15 s towards mid-stroke, kP scanned from "
        f"{low:g} to {tu['gains'][-1]:g} 1/m) first oscillates at x = {where_first} m (kP = "
        f"{kmin:g} 1/m) on the nominal model, and at x = {x0:g} m and {x1:g} m only from "
        f"{fmt_ku(base[x0])} and {fmt_ku(base[x1])} 1/m{rig_txt}. z is indeed largest at the ends "
        f"({zr:.1f} times its mid-stroke value at x = {x0:g} m), but the oil stiffness k_h = beta "
        f"(A1^2/V1 + A2^2/V2) grows as much ({kr:.1f} times): both scale as 1/V, so the loop's "
        f"velocity gain Kv = z/k_h stays within {_range(kv, fmt='{:.2f}')} m/s along the stroke "
        f"(mean of the two valve branches) while omega_h rises from {lin[xm]['f_h']:.0f} Hz at "
        f"mid-stroke to {lin[x0]['f_h']:.0f} Hz at x = {x0:g} m and {lin[x1]['f_h']:.0f} Hz at "
        f"{x1:g} m. Linearized about rest the valve is critically centred (Kc = 0) and the model "
        f"has no viscous friction, so the sampled loop kP Kv omega_h^2 / (s (s^2 + omega_h^2)), "
        f"held over 2 ms, has no stable gain at any position, also with a one-sample delay: at "
        f"kP = {tu['kP']:g} 1/m (the largest scanned gain at which no position oscillates) it "
        f"grows at {_range(g['nominal'], fmt='{:.1f}')} 1/s ({_range(g['delay 1 sample'], fmt='{:.1f}')} "
        f"1/s with the delay), about kP Kv / 2. What holds the loop is Coulomb friction, a hard "
        f"excitation: an oscillation outgrows it once the mode's velocity exceeds about 2 Fc / "
        f"(pi m sigma), {_range(vf, 1e3)} mm/s along the stroke, and the tuning step rings the "
        f"mode far less at the stiff ends ({1e3 * ring[x0]:.0f} and {1e3 * ring[x1]:.0f} mm/s) "
        f"than around mid-stroke (up to {1e3 * max(ring.values()):.0f} mm/s). So the bench's "
        f"number is a friction-limited threshold for a 1 cm step, not a linear ultimate gain: it "
        f"moves with the step ({step_txt} 1/m at x = {x0:g}/{xm:g}/{x1:g} m) and with the Coulomb "
        f"level ({cou_txt} 1/m){zero_txt}.{eff_txt}{visc_txt}")


def _key(x):
    return f"{float(x):g}"


def _scan(ku):
    """A scan for the JSON: {position in m (str): kP in 1/m, None for none of the gains}."""
    return {_key(x): (k if math.isfinite(k) else None) for x, k in sorted(ku.items())}


def ku_simulated(res) -> dict:
    """{position in m (str): threshold kP in 1/m, None for none of the scanned gains}
    of the nominal model's baseline scan.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    return _scan((res.tuning or {}).get("baseline") or {})


def linear_json(res) -> dict:
    """{position in m (str): linear analysis in SI}: f_h (Hz), omega_h (rad/s), Kv (m/s, mean
    of the branches, and per branch), growth rate at the study's kP (1/s), with the variants.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    lin = (res.tuning or {}).get("linear") or {}
    out = {}
    for x, r in sorted(lin.items()):
        out[_key(x)] = {
            "f_h": r["f_h"], "omega_h": r["omega_h"], "Kv": r["Kv"]["mean"],
            "Kv_extend": r["Kv"]["extend"], "Kv_retract": r["Kv"]["retract"],
            "growth_rate": r["growth"]["nominal"],
            "growth_rate_variants": {k: v for k, v in r["growth"].items() if k != "nominal"},
            "k_h": r["k_h"], "p1": r["p1"], "p2": r["p2"],
            "Kq1": r["Kq1"], "Kq2": r["Kq2"], "Kc1": r["Kc1"], "Kc2": r["Kc2"],
            "ku_viscous": r["ku_viscous"], "v_friction": r["v_friction"],
            "ring_velocity": (res.tuning.get("ring") or {}).get(x),
        }
    return out


#: Units of :func:`linear_json`'s fields.
LINEAR_UNITS = {"f_h": "Hz", "omega_h": "rad/s", "Kv": "m/s", "Kv_extend": "m/s", "Kv_retract": "m/s",
                "growth_rate": "1/s", "growth_rate_variants": "1/s", "k_h": "N/m", "p1": "Pa",
                "p2": "Pa", "Kq1": "m^3/s", "Kq2": "m^3/s", "Kc1": "m^3/(s*Pa)", "Kc2": "m^3/(s*Pa)",
                "ku_viscous": "1/m", "v_friction": "m/s", "ring_velocity": "m/s"}


def p_tuning_fields(res) -> dict:
    """The fields the ``p_tuning`` claim of results.json carries beside its verdict:
    ``explanation``, ``ku_simulated`` and ``linear_analysis`` (with their units and notes).

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    tu = res.tuning or {}
    return {
        "explanation": explanation(res),
        "ku_simulated": ku_simulated(res),
        "ku_simulated_units": {"position": "m", "kP": "1/m"},
        "ku_simulated_note": ("friction-limited threshold on the nominal model: the smallest scanned "
                              "kP at which a 1 cm smooth step (0.15 s, towards mid-stroke) oscillates "
                              "(null: none up to the largest scanned gain); not a linear ultimate gain"),
        "linear_analysis": linear_json(res),
        "linear_analysis_kP": tu.get("kP"),
        "linear_analysis_units": LINEAR_UNITS,
        "linear_analysis_note": ("nominal plant linearized at rest (equilibrium pressures, valve at "
                                 "null), P loop sampled at Ts with a zero-order hold; growth_rate = "
                                 "ln|lambda|/Ts of the dominant pole at linear_analysis_kP; Kv is the "
                                 "mean of the two valve branches"),
    }


def study_json(res) -> dict:
    """The whole study for results.json: every scan as {position (m, str): kP (1/m) or None}.

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    tu = res.tuning
    if not tu:
        return {}
    scan = _scan
    return {
        "units": {"position": "m", "kP": "1/m", "step": "m"},
        "note": ("smallest oscillating kP of the scanned gains for a smooth step in 0.15 s "
                 "(null: none up to the largest); nominal model and ideal sensors unless named"),
        "gains": tu["gains"], "kP_linear": tu["kP"], "step": tu["step"],
        "baseline": scan(tu["baseline"]),
        "steps": {label: {"size": v["size"], "direction": v["direction"], "ku": scan(v["ku"])}
                  for label, v in tu["steps"].items()},
        "coulomb": {f"{k:g}": scan(v) for k, v in sorted(tu["coulomb"].items())},
        "sensors": scan(tu["sensors"]),
        "effects_alone": {n: scan(v) for n, v in tu["effects"].items()},
        "ordering": {"baseline": ordering(tu["baseline"], tu["stroke"]),
                     **{f"effect {n}": ordering(v, tu["stroke"]) for n, v in tu["effects"].items()}},
        "end_zone": END_ZONE,
    }


def _table(headers, rows):
    h = "".join(f"<th>{html.escape(x)}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td class='num'>{html.escape(str(c))}</td>" if i else
                                    f"<td>{html.escape(str(c))}</td>" for i, c in enumerate(r))
                   + "</tr>" for r in rows)
    return f"<div class='wide'><table><tr>{h}</tr>{body}</table></div>"


def tuning_html(res) -> str:
    """The section's paragraph and tables (HTML).

    Parameters
    ----------
    res : PaperResult
        The measured result.
    """
    tu = res.tuning
    if not tu:
        return ""
    parts = [f"<p><b>Why the paper's claim is not reproduced.</b> {html.escape(explanation(res))}</p>"]
    lin, ring, base = tu["linear"], tu["ring"], tu["baseline"]
    kP = tu["kP"]
    variants = [k for k in next(iter(lin.values()))["growth"] if k != "nominal"]
    heads = (["x [mm]", "p1 [kPa]", "p2 [kPa]", "k_h [MN/m]", "f_h [Hz]",
              "Kq1 ext / retr [cm^3/s]", "Kc [m^3/(s Pa)]", "Kv ext / retr / mean [m/s]",
              f"growth at kP = {kP:g} [1/s]"] + [f"growth, {v} [1/s]" for v in variants]
             + [f"ultimate kP, viscous {VISCOUS_B:g} N s/m [1/m]", "2 Fc/(pi m sigma) [mm/s]",
                "step's ring [mm/s]", "threshold kP [1/m]"])
    rows = []
    for x, r in sorted(lin.items()):
        rows.append([f"{1e3 * x:.0f}", f"{r['p1'] / 1e3:.0f}", f"{r['p2'] / 1e3:.0f}",
                     f"{r['k_h'] / 1e6:.2f}", f"{r['f_h']:.1f}",
                     f"{1e6 * r['Kq1']['extend']:.0f} / {1e6 * r['Kq1']['retract']:.0f}",
                     f"{max(abs(r['Kc1']), abs(r['Kc2'])):.2g}",
                     f"{r['Kv']['extend']:.3f} / {r['Kv']['retract']:.3f} / {r['Kv']['mean']:.3f}",
                     f"{r['growth']['nominal']:.2f}"] + [f"{r['growth'][v]:.2f}" for v in variants]
                    + [f"{r['ku_viscous']:.1f}", f"{1e3 * r['v_friction']:.0f}", f"{1e3 * ring[x]:.1f}",
                       fmt_ku(base.get(x, math.inf))])
    parts.append("<p>The plant linearized at rest (bench.linearization: differences of the core's "
                 "right-hand side; resting pressures: the equilibrium F = 0 the tuning step starts "
                 "from; Kv per valve branch, the loop uses their mean) and the P loop sampled at "
                 "2 ms (zero-order hold), growth rate ln|lambda|/Ts of its dominant pole; the ring "
                 "is the peak of the piston velocity without its slow part during the step at the "
                 "same kP, on the nominal model.</p>")
    parts.append(_table(heads, rows))
    xs = tu["variation_positions"]
    low = tu["gains"][0]
    scans = [("nominal, 1 cm towards mid-stroke", base)]
    scans += [(label, v["ku"]) for label, v in tu["steps"].items()]
    scans += [(f"Coulomb x {k:g}", v) for k, v in sorted(tu["coulomb"].items()) if k != 1.0]
    scans += [("sensors alone (noise, 16 bit)", tu["sensors"])]
    parts.append("<p>Threshold kP [1/m] of the tuning scan (nominal model, ideal sensors unless "
                 f"named; 'none': no scanned gain up to {tu['gains'][-1]:g} 1/m oscillates; "
                 f"'&lt;= {low:g}': the lowest scanned gain already does).</p>")
    parts.append(_table(["scan \\ x [mm]"] + [f"{1e3 * x:.0f}" for x in xs],
                        [[lab] + [fmt_ku(ku.get(x, math.nan), low) for x in xs] for lab, ku in scans]))
    if tu["effects"]:
        ex = tu["effect_positions"]
        parts.append("<p>Each effect of the emulator alone (default size, ideal sensors), threshold "
                     "kP [1/m]:</p>")
        parts.append(_table(["effect \\ x [mm]"] + [f"{1e3 * x:.0f}" for x in ex],
                            [[n] + [fmt_ku(ku[x], low) for x in ex] for n, ku in tu["effects"].items()]))
    return "".join(parts)
