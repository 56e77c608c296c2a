"""The diagnosed model as a rig TOML: recalibrated parameters plus the named effects.

The file has the layout of ``rig/nominal.toml`` (every section and key), with
the chosen model's recalibrated values in place of the nominal ones, and an
``[effects.NAME]`` table per named effect with its fitted values, in the
parameter names of ``record --effects`` (:data:`bench.emulator.EFFECTS`).
``bench run --rig``, ``bench record --rig`` and the HydraulicRig FMU read the
rig sections; the effects tables are read by
:func:`bench.emulator.rig_effects` (``record --rig`` switches them on).
"""
import math

from hydroservo.rig import RIG_LAYOUT

__all__ = ["rig_toml", "effect_settings"]


def effect_settings(result):
    """{effect: {param: value}} of the chosen model, in record --effects names."""
    from bench.emulator import EFFECTS
    params = result["parameters"]
    out = {}
    for eff in result["model"]["effects"]:
        if eff == "sensor_delay":
            out[eff] = {"samples": float(result["model"]["delay_samples"])}
            continue
        if eff not in EFFECTS:
            continue
        vals = {}
        for p in EFFECTS[eff].parameters:
            if p.name in params and params[p.name]["role"] == "effect":
                vals[p.name] = float(params[p.name]["value"])
            elif p.name == "rate":
                vals[p.name] = 0.0
        if eff == "stiction":
            vals = {k: vals[k] for k in ("ratio_pos", "ratio_neg", "v_s", "sigma0", "zeta_b") if k in vals}
        if eff == "entrained_air" and "kappa" in vals:
            vals["kappa"] = float(min(max(vals["kappa"], EFFECTS[eff].spec("kappa").hard_lo),
                                      EFFECTS[eff].spec("kappa").hard_hi))
        out[eff] = vals
    return out


def rig_toml(result, rig=None):
    """The TOML text of the diagnosed rig (``rig``: the nominal Rig; default the one diagnosed)."""
    from hydroservo.rig import load_rig, nominal_rig
    src = result["data"]["rig"]
    if rig is None:
        rig = nominal_rig() if src.startswith("<") else load_rig(src)
    values = dict(rig.values)
    for k, v in result["parameters"].items():
        if v["role"] == "recalibrated" and k in values:
            values[k] = float(v["value"])
    lines = [f"# Rig diagnosed by `bench diagnose` from {', '.join(result['data']['traces'])}",
             f"# nominal rig: {src}; verdict: {result['effect']} (confidence {result['confidence']:.2f})",
             "# recalibrated parameters of the chosen model in the nominal layout; effects below", ""]
    for section, keys in RIG_LAYOUT.items():
        lines.append(f"[{section}]")
        for k in keys:
            val = values[k]
            lines.append(f"{k} = {int(val) if k == 'adc_bits' else repr(float(val))}")
        lines.append("")
    for eff, vals in effect_settings(result).items():
        lines.append(f"[effects.{eff}]")
        for k, v in vals.items():
            lines.append(f"{k} = {repr(float(v)) if math.isfinite(v) else 0.0}")
        lines.append("")
    return "\n".join(lines)
