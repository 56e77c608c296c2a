"""Effect families of the independent emulator: what a case draws, and how it enters the rig.

Every effect has a family of shapes; :func:`draw` picks one shape and its
sizes (uniform, or log-uniform where they span decades) at a strength s that
scales the effect towards "off" in its natural coordinate (listed per effect
below), and :func:`apply_effects` writes the settings into the plant and
acquisition vectors (:mod:`.layout`).  Sizes are within what real rigs show;
docs/blindtest/INDEPENDENT.md gives the sources and the gap each one opens.

Classes of the diagnosis (truth = the class name):
  parameter_error, valve_dynamics, line_dynamics, stiction, leakage,
  valve_deadband, entrained_air, supply_droop, sensor_delay.
Outside every class (truth "unexplained"): :data:`OUTSIDE`.
"""
import math

from . import layout as L

#: effects that no diagnosis class names
OUTSIDE = ("friction_patch", "backlash", "pressure_gain", "external_load", "valve_bias",
           "position_nonlinearity", "pressure_snubber")
CLASSES = ("parameter_error", "valve_dynamics", "line_dynamics", "stiction", "leakage",
           "valve_deadband", "entrained_air", "supply_droop", "sensor_delay")
EFFECTS = CLASSES + OUTSIDE
#: fine step of the plant (s): dead times are whole fine steps
_H = 2e-3 / 40
#: oil density, kg/m^3
RHO = 870.0


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _log(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _sign(rng):
    return float(rng.choice([-1.0, 1.0]))


def draw(name, rng, strength=1.0):
    """Settings {name: {...}} of one effect of the family ``name`` at strength s."""
    s = float(strength)
    if name == "parameter_error":
        # valve coefficients (all four, a little skew) and bulk modulus off by 12-35 %: deviation * s
        return {name: {"c_scale": 1.0 + _sign(rng) * s * _u(rng, 0.12, 0.35),
                       "c_skew": [_u(rng, -0.04, 0.04) * s for _ in range(4)],
                       "beta_scale": 1.0 + _sign(rng) * s * _u(rng, 0.12, 0.35)}}
    if name == "valve_dynamics":
        # spool of 1st order (corner 25-60 Hz) or 2nd order (45-110 Hz, zeta 0.5-0.9), optional
        # slew-rate limit (40-120 1/s) and dead time (0.2-0.8 ms): lags and dead time * s
        order = int(rng.choice([1, 2]))
        d = {"order": order}
        if order == 1:
            d["corner_hz"] = _u(rng, 25.0, 60.0) / s
        else:
            d["fn_hz"] = _u(rng, 45.0, 110.0) / s
            d["zeta"] = _u(rng, 0.5, 0.9)
        d["rate"] = _u(rng, 40.0, 120.0) / s if rng.random() < 0.5 else 0.0
        d["dead_time"] = round(_u(rng, 0.2e-3, 0.8e-3) * s / _H) * _H if rng.random() < 0.5 else 0.0
        return {name: d}
    if name == "line_dynamics":
        # transmission lines with quarter-wave frequency c/(4L) 175-280 Hz (the loaded first mode,
        # lowered by the losses and the chamber's compliance, lies near 0.85 c/(4L): 150-240 Hz),
        # wave speed 900-1300 m/s, loss damping 0.01-0.05, 50-90 % of V10/V20 in the lines: share * s
        return {name: {"f1_hz": _u(rng, 175.0, 280.0), "wave_speed": _u(rng, 900.0, 1300.0),
                       "zeta": _u(rng, 0.01, 0.05), "frac": s * _u(rng, 0.5, 0.9),
                       "length_ratio": _u(rng, 0.9, 1.1),
                       "tap": "manifold" if rng.random() < 0.75 else "port"}}
    if name == "stiction":
        # Stribeck exp(-(|v|/v_s)^delta) per direction, static/kinetic 1.2-2.4 (asymmetric),
        # hybrid stick-slip or GMS pre-sliding: (ratio - 1) * s
        big, small = _u(rng, 1.5, 2.4), _u(rng, 1.2, 1.8)
        rp, rn = (big, small) if rng.random() < 0.6 else (small, big)
        d = {"model": "hybrid" if rng.random() < 0.5 else "gms",
             "ratio_pos": 1.0 + s * (rp - 1.0), "ratio_neg": 1.0 + s * (rn - 1.0),
             "vs_pos": _log(rng, 2e-3, 15e-3), "vs_neg": _log(rng, 2e-3, 15e-3),
             "delta_pos": _u(rng, 0.5, 2.0), "delta_neg": _u(rng, 0.5, 2.0)}
        if d["model"] == "gms":
            d.update(k=_log(rng, 3e6, 3e7), tau=_u(rng, 0.5e-3, 2e-3), zeta=_u(rng, 0.1, 0.3))
        return {name: d}
    if name == "leakage":
        # laminar C 3e-13..3e-12 m^3/(s Pa) (log), plus a turbulent part (10-40 % of the laminar
        # flow at 2 MPa) or a worn band along the stroke (2-6 x over 3-10 cm): C * s
        cl = s * _log(rng, 3e-13, 3e-12)
        d = {"shape": "turbulent" if rng.random() < 0.5 else "band", "C": cl}
        if d["shape"] == "turbulent":
            d["Ct"] = _u(rng, 0.1, 0.4) * cl * math.sqrt(2e6)
        else:
            d.update(band=_u(rng, 2.0, 6.0), x=_u(rng, 0.52, 0.78), width=_u(rng, 0.03, 0.10))
        return {name: d}
    if name == "valve_deadband":
        # overlap 2-5 % of the command: sharp with null leakage (0.5-2 % of c), flow gain rising
        # quadratically over a band, or tanh-shaped: overlap * s
        shape = str(rng.choice(["sharp_leak", "quadratic", "tanh"]))
        d = {"shape": shape, "overlap": s * _u(rng, 0.02, 0.05)}
        if shape == "sharp_leak":
            d["null_leak"] = _u(rng, 0.005, 0.02)
        return {name: d}
    if name == "entrained_air":
        # mixture laws: Merritt linear mixture, polytropic free gas (n 1..1.4), the same with
        # dissolution up to p_c 2.5-6 MPa; 0.5-3 % air at atmospheric pressure: air * s
        law = str(rng.choice(["merritt", "polytropic", "dissolving"]))
        d = {"law": law, "air": s * _u(rng, 0.005, 0.03), "n": _u(rng, 1.0, 1.4)}
        if law == "merritt":
            d["p_ref"] = _u(rng, 1.0e6, 3.0e6)
        elif law == "dissolving":
            d["p_c"] = _u(rng, 2.5e6, 6.0e6)
        return {name: d}
    if name == "supply_droop":
        # pressure sagging with the flow drawn (5-15 % of ps at rated flow), recovering with its
        # own time constant 5-20 ms: feed resistance + accumulator, or compensated pump: droop * s
        return {name: {"model": "feed_line" if rng.random() < 0.5 else "pump",
                       "droop": s * _u(rng, 0.05, 0.15), "tau": _u(rng, 5e-3, 20e-3),
                       "turbulent_share": _u(rng, 0.0, 0.7), "zeta": _u(rng, 0.6, 1.0)}}
    if name == "sensor_delay":
        # 1.3-4.5 samples on every channel: a pure fractional delay, or an anti-alias low-pass
        # (zeta 0.87, group delay 0.5-1.2 samples) plus the rest as transport delay: delay * s
        total = s * _u(rng, 1.3, 4.5)
        d = {"shape": "transport" if rng.random() < 0.5 else "anti_alias", "samples": total}
        if d["shape"] == "anti_alias":
            d["filter_samples"] = min(_u(rng, 0.5, 1.2), 0.8 * total)
        return {name: d}
    if name == "friction_patch":
        # a rough patch (300-700 N over 2-6 cm) or a ripple (150-400 N, 5-15 cm) along the stroke
        if rng.random() < 0.5:
            return {name: {"shape": "bump", "force": s * _u(rng, 300.0, 700.0), "x": _u(rng, 0.55, 0.78),
                           "width": _u(rng, 0.02, 0.06)}}
        return {name: {"shape": "ripple", "force": s * _u(rng, 150.0, 400.0), "x": _u(rng, 0.0, 0.15),
                       "width": _u(rng, 0.05, 0.15)}}
    if name == "backlash":
        return {name: {"play": s * _u(rng, 0.3e-3, 1.0e-3)}}
    if name == "pressure_gain":
        # one transducer's gain 5-12 % off (outside its spec)
        return {name: {"channel": int(rng.choice([1, 2])), "gain": 1.0 + _sign(rng) * s * _u(rng, 0.05, 0.12)}}
    if name == "external_load":
        if rng.random() < 0.5:
            return {name: {"shape": "spring_mass", "mass": s * _u(rng, 20.0, 60.0), "f_hz": _u(rng, 12.0, 35.0),
                           "zeta": _u(rng, 0.02, 0.1)}}
        return {name: {"shape": "sine_force", "force": s * _u(rng, 150.0, 400.0), "f_hz": _u(rng, 15.0, 40.0),
                       "phase": _u(rng, 0.0, 2 * math.pi)}}
    if name == "valve_bias":
        return {name: {"bias": _sign(rng) * s * _u(rng, 0.01, 0.03)}}
    if name == "position_nonlinearity":
        return {name: {"amplitude": s * _u(rng, 0.3e-3, 1.0e-3), "wavelength": _u(rng, 0.3, 0.8),
                       "phase": _u(rng, 0.0, 2 * math.pi)}}
    if name == "pressure_snubber":
        return {name: {"tau": s * _u(rng, 1.5e-3, 5e-3)}}
    raise ValueError(f"unknown effect '{name}' (known: {', '.join(EFFECTS)})")


def rated_flow(v):
    """Valve flow at full opening with half the supply across each land, m^3/s."""
    return v["c1"] * math.sqrt(v["ps"] / 2.0)


def apply_effects(effects, P, S, v):
    """Write effect settings into plant vector P and acquisition vector S (rig values v)."""
    for name, d in effects.items():
        _APPLY[name](d, P, S, v)


def _parameter_error(d, P, S, v):
    for i, slot in enumerate((L.C1, L.C2, L.C3, L.C4)):
        P[slot] *= d["c_scale"] * (1.0 + d["c_skew"][i])
    P[L.BETA] *= d["beta_scale"]


def _valve_dynamics(d, P, S, v):
    P[L.SPOOL_ORDER] = d["order"]
    if d["order"] == 1:
        P[L.SPOOL_TAU] = 1.0 / (2 * math.pi * d["corner_hz"])
    else:
        P[L.SPOOL_WN] = 2 * math.pi * d["fn_hz"]
        P[L.SPOOL_ZETA] = d["zeta"]
    P[L.SPOOL_RATE] = d["rate"]
    P[L.SPOOL_DEAD] = d["dead_time"]


def _line_dynamics(d, P, S, v):
    c = d["wave_speed"]
    for side, (zslot, vslot, v0) in enumerate(((L.LINE_ZC1, L.LINE_V1, v["V10"]), (L.LINE_ZC2, L.LINE_V2, v["V20"]))):
        length = c / (4.0 * d["f1_hz"]) * (d["length_ratio"] if side else 1.0)
        area = d["frac"] * v0 / length
        P[zslot] = RHO * c / area
        P[vslot] = d["frac"] * v0
    P[L.LINE_ON] = 1.0 if d["frac"] > 0 else 0.0
    P[L.LINE_T] = c / (4.0 * d["f1_hz"]) / c
    # losses: the characteristics' low-pass damps the quarter-wave mode by about (w tau)^2/(2 pi)
    P[L.LINE_TAUF] = math.sqrt(2 * math.pi * d["zeta"]) / (2 * math.pi * d["f1_hz"])
    S[L.S_TAP] = 1.0 if d["tap"] == "manifold" else 0.0


def _stiction(d, P, S, v):
    P[L.FS_POS] = P[L.FC_POS] * d["ratio_pos"]
    P[L.FS_NEG] = P[L.FC_NEG] * d["ratio_neg"]
    P[L.VS_POS], P[L.VS_NEG] = d["vs_pos"], d["vs_neg"]
    P[L.DELTA_POS], P[L.DELTA_NEG] = d["delta_pos"], d["delta_neg"]
    if d["model"] == "gms":
        P[L.FR_MODEL] = 1
        P[L.GMS_K], P[L.GMS_TAU], P[L.GMS_ZETA] = d["k"], d["tau"], d["zeta"]


def _leakage(d, P, S, v):
    P[L.LEAK_CL] = d["C"]
    if d["shape"] == "turbulent":
        P[L.LEAK_CT] = d["Ct"]
    else:
        P[L.LEAK_BAND], P[L.LEAK_X], P[L.LEAK_W] = d["band"], d["x"], d["width"]


def _valve_deadband(d, P, S, v):
    P[L.OVL_KIND] = {"sharp_leak": 1, "quadratic": 2, "tanh": 3}[d["shape"]]
    P[L.OVL_U] = d["overlap"]
    if d["shape"] == "sharp_leak":
        P[L.OVL_CN] = d["null_leak"] * P[L.C1]


def _entrained_air(d, P, S, v):
    P[L.AIR_LAW] = {"merritt": 1, "polytropic": 2, "dissolving": 3}[d["law"]]
    P[L.AIR_N] = d["n"]
    if d["law"] == "merritt":
        # the gas share at the reference pressure, held fixed (Merritt's linear mixture)
        P[L.AIR_X] = d["air"] * P[L.P_ATM] / (d["p_ref"] + P[L.P_ATM])
    else:
        P[L.AIR_X] = d["air"]
        if d["law"] == "dissolving":
            P[L.AIR_PC] = d["p_c"]


def _supply_droop(d, P, S, v):
    qr = rated_flow(v)
    dp = d["droop"] * v["ps"]
    if d["droop"] <= 0:
        return
    if d["model"] == "feed_line":
        share = d["turbulent_share"]
        P[L.SUP_MODEL] = 1
        P[L.SUP_R_LAM] = (1.0 - share) * dp / qr
        P[L.SUP_R_TURB] = share * dp / qr ** 2
        r_inc = P[L.SUP_R_LAM] + P[L.SUP_R_TURB] * qr   # incremental resistance at half rated flow
        P[L.SUP_CAP] = d["tau"] / r_inc
    else:
        P[L.SUP_MODEL] = 2
        gain = qr / dp
        P[L.SUP_GAIN] = gain
        P[L.SUP_TAU] = d["tau"]
        P[L.SUP_CAP] = 4.0 * d["zeta"] ** 2 * gain * d["tau"]
        P[L.SUP_QMAX] = 1.3 * qr
        P[L.SUP_RELIEF] = 1.08 * v["ps"]
        P[L.SUP_K_RELIEF] = 10.0 * qr / v["ps"]


def _sensor_delay(d, P, S, v):
    if d["shape"] == "anti_alias":
        zeta = 0.87
        fs = d["filter_samples"]
        S[L.S_AA_ON] = 1.0
        S[L.S_AA_ZETA] = zeta
        S[L.S_AA_WN] = 2.0 * zeta / (fs * 2e-3)
        S[L.S_DELAY] = d["samples"] - fs
    else:
        S[L.S_DELAY] = d["samples"]


def _friction_patch(d, P, S, v):
    P[L.PATCH_KIND] = 1 if d["shape"] == "bump" else 2
    P[L.PATCH_F], P[L.PATCH_X], P[L.PATCH_W] = d["force"], d["x"], d["width"]


def _backlash(d, P, S, v):
    S[L.S_BACKLASH] = d["play"]


def _pressure_gain(d, P, S, v):
    S[L.S_G1 if d["channel"] == 1 else L.S_G2] *= d["gain"]


def _external_load(d, P, S, v):
    if d["shape"] == "spring_mass":
        w = 2 * math.pi * d["f_hz"]
        P[L.EXT_KIND] = 1
        P[L.EXT_M] = d["mass"]
        P[L.EXT_K] = d["mass"] * w * w
        P[L.EXT_C] = 2 * d["zeta"] * d["mass"] * w
    else:
        P[L.EXT_KIND] = 2
        P[L.EXT_F], P[L.EXT_FREQ], P[L.EXT_PHASE] = d["force"], d["f_hz"], d["phase"]


def _valve_bias(d, P, S, v):
    P[L.U_BIAS] = d["bias"]


def _position_nonlinearity(d, P, S, v):
    S[L.S_XNL_AMP], S[L.S_XNL_LEN], S[L.S_XNL_PHASE] = d["amplitude"], d["wavelength"], d["phase"]


def _pressure_snubber(d, P, S, v):
    S[L.S_SNUB_TAU] = d["tau"]


_APPLY = {"parameter_error": _parameter_error, "valve_dynamics": _valve_dynamics,
          "line_dynamics": _line_dynamics, "stiction": _stiction, "leakage": _leakage,
          "valve_deadband": _valve_deadband, "entrained_air": _entrained_air,
          "supply_droop": _supply_droop, "sensor_delay": _sensor_delay,
          "friction_patch": _friction_patch, "backlash": _backlash, "pressure_gain": _pressure_gain,
          "external_load": _external_load, "valve_bias": _valve_bias,
          "position_nonlinearity": _position_nonlinearity, "pressure_snubber": _pressure_snubber}
