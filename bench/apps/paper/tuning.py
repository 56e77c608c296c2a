"""The paper's P tuning along the stroke (section VIII.B), and why it goes first at mid-stroke.

The paper raises kP until the rig oscillates and finds the instability
"first near the ends of the cylinder since the nonlinear term z in (6) is
largest at the cylinder ends".  The bench runs the same procedure
(:func:`.studies.tune_p`: a 1 cm smooth step towards mid-stroke, the
smallest oscillating gain of :data:`.studies.TUNE_GAINS`) and finds it first
at mid-stroke.  This module measures why:

- the study (:func:`tuning_study`): the threshold at
  :data:`STROKE_POSITIONS` (15 positions) on the nominal model, and how it
  moves with the step's size and direction (:data:`STEP_VARIANTS`), with the
  Coulomb level (:data:`COULOMB_FACTORS`), with the sensors and with each
  effect of the emulator (:data:`bench.emulator.EFFECTS`) switched on alone
  at its default size (and :data:`EFFECT_VARIANTS`);
  and how hard the tuning step rings the hydraulic mode (:func:`ring_velocity`);
- the linear analysis (:func:`linear_analysis`, :mod:`bench.linearization`):
  omega_h, Kq, Kc, Kv and the sampled loop's growth rate at each position,
  with and without a one-sample delay, spool dynamics and viscous damping.

The linearized loop has no stable gain (Kc = 0 at null, no viscous
friction); what holds it is Coulomb friction, a hard excitation: the mode
outgrows it once its velocity exceeds about 2 Fc / (pi m sigma) (the
describing function of Coulomb friction, 4 Fc / (pi V), as a damping that
balances the growth sigma).  So the scan's number is a friction-limited
threshold for that step, not a linear ultimate gain.

Run sizes: ``quick`` scans the baseline at all positions and the variations
at the ends and mid-stroke (:data:`.studies.TUNE_POSITIONS`); the default
scans the variations at all positions too and each effect alone at the ends
and mid-stroke; ``full`` scans each effect alone at all positions.
"""
import math

import numpy as np

from bench.emulator import EFFECTS, RigEmulator, Sensors
from bench.linearization import linearize, ultimate_gain

from .studies import TUNE_GAINS, TUNE_POSITIONS, paper_gain, run_batch, step_distance, tune_p, tune_scenario

__all__ = ["STROKE_POSITIONS", "STEP", "STEP_VARIANTS", "COULOMB_FACTORS", "VISCOUS_B", "SPOOL_FN",
           "EFFECT_VARIANTS", "END_ZONE", "p_tuning", "tuning_study", "ring_velocity",
           "linear_analysis", "ordering", "study_kP"]

#: Positions of the threshold scan along the stroke, m (0.05 ... 1.17 m every 0.08 m).
STROKE_POSITIONS = tuple(round(0.05 + 0.08 * i, 2) for i in range(15))
#: The tuning step, m (towards mid-stroke).
STEP = 0.01
#: Variations of the step: (label, size in m, direction: 0 towards mid-stroke, +1, -1).
STEP_VARIANTS = (("0.5 cm towards mid-stroke", 0.005, 0), ("2 cm towards mid-stroke", 0.02, 0),
                 ("1 cm extending", 0.01, 1), ("1 cm retracting", 0.01, -1))
#: Coulomb levels of the study, as factors on the rig's (1 is the baseline).
COULOMB_FACTORS = (0.0, 0.5, 2.0)
#: Viscous friction (N s/m) and spool natural frequencies (Hz) of the linear variants:
#: the defaults of the emulator's viscous_friction effect and its valve_dynamics at 100 and 50 Hz.
VISCOUS_B = EFFECTS["viscous_friction"].defaults()["b"]
SPOOL_FN = (EFFECTS["valve_dynamics"].defaults()["fn"], 50.0)
#: Sizes scanned beside each effect's default: a 50 Hz spool and a one-sample delay.
EFFECT_VARIANTS = (
    ("valve_dynamics, fn 50 Hz", "valve_dynamics", {"fn": 50.0}),
    ("sensor_delay, 1 sample", "sensor_delay", {"samples": 1.0}),
)
#: A position closer than this to a stop counts as "near the end" (m): the paper's claim.
END_ZONE = 0.2


def _emulator(rig, effects=None, sensors=None, coulomb=1.0):
    if coulomb != 1.0:
        rig = rig.with_values(coulomb_pos=coulomb * rig["coulomb_pos"],
                              coulomb_neg=coulomb * rig["coulomb_neg"])
    return RigEmulator(rig, effects or {}, sensors or Sensors.ideal())


def tuning_study(rig, quick=False, full=False, say=None) -> dict:
    """The threshold kP (1/m, inf: none of the scanned gains) along the stroke and its variations.

    Parameters
    ----------
    rig : Rig
        The nominal rig.
    quick : bool
        Variations at the ends and mid-stroke only, no effects alone.
    full : bool
        Each effect alone at every position (default: at the ends and mid-stroke).
    say : callable or None
        A print-like progress function.

    Returns
    -------
    dict
        ``positions`` (m), ``baseline`` {x: kP}, ``steps`` {label: {"size",
        "direction", "ku"}}, ``coulomb`` {factor: {x: kP}}, ``sensors``
        {x: kP}, ``effects`` {name: {x: kP}} with ``effect_positions``,
        ``gains`` (the scanned kP).
    """
    say = say or (lambda *a, **k: None)
    var_pos = TUNE_POSITIONS if quick else STROKE_POSITIONS
    eff_pos = STROKE_POSITIONS if full else TUNE_POSITIONS
    nominal = _emulator(rig)
    out = {"positions": list(STROKE_POSITIONS), "variation_positions": list(var_pos),
           "effect_positions": list(eff_pos), "gains": list(TUNE_GAINS), "step": STEP,
           "stroke": float(rig["stroke"]), "coulomb_N": float(rig["coulomb_pos"])}
    out["baseline"] = tune_p(nominal, positions=STROKE_POSITIONS, step=STEP)
    s = rig["stroke"]
    out["steps"] = {}
    for label, size, d in STEP_VARIANTS:
        # where a direction variant takes the baseline's step, it has the baseline's threshold
        same = [x for x in var_pos if size == STEP
                and step_distance(x, s, size, d) == step_distance(x, s, STEP, 0)]
        ku = tune_p(nominal, positions=[x for x in var_pos if x not in same], step=size, direction=d)
        ku.update({x: out["baseline"][x] for x in same})
        out["steps"][label] = {"size": size, "direction": d, "ku": {x: ku[x] for x in var_pos}}
    out["coulomb"] = {k: tune_p(_emulator(rig, coulomb=k), positions=var_pos, step=STEP)
                      for k in COULOMB_FACTORS}
    out["coulomb"][1.0] = {x: out["baseline"][x] for x in var_pos}
    out["sensors"] = tune_p(_emulator(rig, sensors=Sensors.for_rig(rig)), positions=var_pos, step=STEP)
    out["effects"] = {}
    if not quick:
        say(f"paper: P tuning with each effect alone ({len(EFFECTS)} effects and "
            f"{len(EFFECT_VARIANTS)} more sizes at "
            f"{len(eff_pos)} positions) ...", flush=True)
        runs = [(name, name, {}) for name in EFFECTS] + list(EFFECT_VARIANTS)
        for label, name, size in runs:
            out["effects"][label] = tune_p(_emulator(rig, {name: {**EFFECTS[name].defaults(), **size}}),
                                           positions=eff_pos, step=STEP)
    return out


def p_tuning(rig, quick=False, full=False, say=None) -> dict:
    """The study (:func:`tuning_study`) with, at its gain (:func:`study_kP`), the linear
    analysis (``kP``, ``linear``: :func:`linear_analysis`) and the ring velocities
    (``ring``: :func:`ring_velocity`).

    Parameters
    ----------
    rig : Rig
        The nominal rig.
    quick : bool
        Reduced study (:func:`tuning_study`).
    full : bool
        Each effect alone at every position.
    say : callable or None
        A print-like progress function.
    """
    out = tuning_study(rig, quick, full, say)
    out["kP"] = study_kP(out)
    out["linear"] = linear_analysis(rig, out["kP"])
    out["ring"] = ring_velocity(rig, out["kP"])
    return out


def study_kP(study) -> float:
    """The gain of the linear analysis and the ring velocities: the one the paper's
    procedure keeps on the nominal model, the largest scanned kP below the smallest
    threshold along the stroke (:func:`.studies.paper_gain`), 1/m.

    Parameters
    ----------
    study : dict
        :func:`tuning_study`'s result.
    """
    return paper_gain(study["baseline"]) or TUNE_GAINS[0]


def ring_velocity(rig, kP, positions=STROKE_POSITIONS, step=STEP) -> dict:
    """How hard the tuning step rings the hydraulic mode: the peak of the piston
    velocity without its slow part (minus its mean over one period of omega_h)
    from the start of the move to 0.6 s, m/s, on the nominal model at ``kP``.

    Parameters
    ----------
    rig : Rig
        The nominal rig.
    kP : float
        P gain, 1/m.
    positions : sequence of float
        Start positions, m.
    step : float
        Step size, m (towards mid-stroke).
    """
    from bench.metrics import COL
    emu = _emulator(rig)
    Ts = rig.Ts
    recs = run_batch(emu, [tune_scenario(x, step_distance(x, rig["stroke"], step), kP)
                           for x in positions])
    out = {}
    for x, rec in zip(positions, recs):
        n = max(1, int(round(1.0 / (linearize(emu.P, float(x)).f_h * Ts))))
        v = rec[:, COL["v"]]
        fast = v - np.convolve(v, np.ones(n) / n, mode="same")
        t = rec[:, COL["time"]]
        w = (t >= 0.1) & (t <= 0.6)
        out[float(x)] = float(np.abs(fast[w]).max())
    return out


def linear_analysis(rig, kP, positions=STROKE_POSITIONS) -> dict:
    """The plant linearized at rest at each position and the sampled P loop at ``kP``.

    Parameters
    ----------
    rig : Rig
        The nominal rig.
    kP : float
        P gain, 1/m.
    positions : sequence of float
        Positions, m.

    Returns
    -------
    dict
        {x: row}, row with (SI units) ``p1``, ``p2`` (Pa), ``k_h`` (N/m), ``f_h``
        (Hz), ``omega_h`` (rad/s), ``Kq1``/``Kq2`` per branch (m^3/s), ``Kc1``,
        ``Kc2`` (m^3/(s Pa)), ``Kv`` per branch and mean (m/s), ``z`` per
        branch (N/s), ``growth`` (1/s) and ``growth_hz`` (Hz) of the dominant
        pole: nominal, one-sample delay, spool at :data:`SPOOL_FN`, viscous
        :data:`VISCOUS_B`; ``ku_viscous`` (the linear ultimate gain with
        it, 1/m) and ``v_friction`` (2 Fc / (pi m sigma), m/s).
    """
    from bench.emulator import apply_effects
    Ts = rig.Ts
    P0 = rig.plant_vector()
    Pv, _ = apply_effects(P0, {"viscous_friction": {"b": VISCOUS_B}})
    spools = {fn: apply_effects(P0, {"valve_dynamics": dict(EFFECTS["valve_dynamics"].defaults(),
                                                            fn=fn)})[0] for fn in SPOOL_FN}
    fc = 0.5 * (rig["coulomb_pos"] + rig["coulomb_neg"])
    out = {}
    for x in positions:
        x = float(x)
        lin = linearize(P0, x)
        poles = {"nominal": lin.poles(kP, Ts), "delay 1 sample": lin.poles(kP, Ts, 1)}
        for fn, Ps in spools.items():
            poles[f"spool {fn:g} Hz"] = linearize(Ps, x).poles(kP, Ts)
        lin_v = linearize(Pv, x)
        poles[f"viscous {VISCOUS_B:g} N s/m"] = lin_v.poles(kP, Ts)
        sigma = poles["nominal"].growth_rate
        out[x] = {
            "p1": lin.p1, "p2": lin.p2, "k_h": lin.k_h, "f_h": lin.f_h, "omega_h": lin.omega_h,
            "Kq1": {b: q[0] for b, q in lin.Kq.items()}, "Kq2": {b: q[1] for b, q in lin.Kq.items()},
            "Kc1": lin.Kc[0], "Kc2": lin.Kc[1], "Kv": dict(lin.Kv), "z": dict(lin.z),
            "growth": {k: p.growth_rate for k, p in poles.items()},
            "growth_hz": {k: p.frequency for k, p in poles.items()},
            "ku_viscous": ultimate_gain(lin_v, Ts),
            "v_friction": 2.0 * fc / (math.pi * lin.mass * sigma) if sigma > 0 else math.inf,
        }
    return out


def ordering(ku, stroke) -> str:
    """Where a scan oscillates first: "ends" (every position with the smallest threshold
    lies within :data:`END_ZONE` of a stop), "mid" (none does), "mixed", or "none".

    Parameters
    ----------
    ku : dict
        {position: threshold kP}.
    stroke : float
        Cylinder stroke, m.
    """
    finite = {x: k for x, k in ku.items() if math.isfinite(k)}
    if not finite:
        return "none"
    kmin = min(finite.values())
    near = [min(x, stroke - x) <= END_ZONE for x, k in finite.items() if k == kmin]
    if all(near):
        return "ends"
    return "mid" if not any(near) else "mixed"
