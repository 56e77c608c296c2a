"""Blind-test cases drawn on the independent emulator: groups, plan and case recording.

Groups (the sets of issue 21; ``set1``/``set2``/``set3`` name them at once):

- set 1: ``single``, one effect of each class at full strength;
- set 2: ``weak`` (each class at strength 0.5), ``droop`` (supply droop at
  strength 2), ``dominant`` (one class at full strength with a second at
  0.3; right when the dominant one is named), ``outside`` (effects outside
  every class; right when "unexplained"), ``none`` (tolerances and sensors only);
- set 3: ``two`` (two classes at full strength; right when both are named),
  more ``outside`` effects, ``transducers`` (one class at full strength seen
  through realistic transducers: noise, mains hum, offsets, clipping) and
  ``transducers_none`` (no effect, realistic transducers).

Outside effects: set 2 draws friction_patch, backlash, pressure_gain and
external_load, set 3 valve_bias, position_nonlinearity and pressure_snubber.
Every case has a +-1..3 % tolerance on every nominal value; a case's group is
the first word of its id, which selects the transducers.
"""
import json
from pathlib import Path

import numpy as np

from .effects import CLASSES, OUTSIDE, draw
from .rig import IndependentRig, Transducers

__all__ = ["GROUPS", "GROUP_SETS", "PAIRABLE", "expand_groups", "plan", "make_case", "case_rig",
           "gap_to_twin"]

GROUPS = ("single", "weak", "droop", "dominant", "outside", "none", "two", "transducers",
          "transducers_none")
GROUP_SETS = {"set1": ("single",), "set2": ("weak", "droop", "dominant", "outside", "none"),
              "set3": ("two", "outside", "transducers", "transducers_none")}
OUTSIDE_SET2 = OUTSIDE[:4]
OUTSIDE_SET3 = OUTSIDE[4:]
#: classes combined in two-effect and dominant cases (a parameter error is in every rig as tolerance)
PAIRABLE = tuple(c for c in CLASSES if c != "parameter_error")
WEAK_STRENGTH = 0.5
DROOP_STRENGTH = 2.0
SECOND_STRENGTH = 0.3
REALISTIC_GROUPS = ("transducers", "transducers_none")


def expand_groups(names):
    """Group names with set1/set2/set3 expanded; a ValueError names an unknown one."""
    out = []
    for g in names:
        for e in GROUP_SETS.get(g, (g,)):
            if e not in GROUPS:
                raise ValueError(f"unknown group '{g}'; known: {', '.join(GROUPS + tuple(GROUP_SETS))}")
            if e not in out:
                out.append(e)
    return tuple(out)


def plan(per_effect=4, n_none=4, n_two=6, n_outside=7, per_weak=1, seed=0, groups=GROUPS, classes=CLASSES):
    """The campaign's cases [(case_id, group, [effects], strength(s), seed)].

    Counts: ``per_effect`` single cases per class; ``per_weak`` weak and
    transducer cases per class; ``n_none`` no-effect rigs (and half as many,
    at least 2, behind realistic transducers); ``n_two`` two-effect cases (and
    half as many, at least 2, dominant + weak); ``n_outside`` outside cases
    (cycling through set 2's four effects and set 3's three); max(2,
    per_effect // 2) strong supply-droop cases.  Seeds are spawned for every
    group whether it runs or not, so a subset of groups draws the same cases.
    """
    groups = expand_groups(groups)
    ss = np.random.SeedSequence([seed, 21])
    pick = np.random.default_rng([seed, 17])
    jobs = []

    def seeds(n):
        return [int(v) for v in ss.spawn(1)[0].generate_state(max(n, 1))][:n]

    def add(group, cid, effects, strength, sd):
        if group in groups and all(e in classes or e in OUTSIDE for e in effects):
            jobs.append((f"{group}-{cid}", group, list(effects), strength, sd))

    for c in CLASSES:
        for i, sd in enumerate(seeds(per_effect)):
            add("single", f"{c}-{i:03d}", [c], 1.0, sd)
    for c in CLASSES:
        for i, sd in enumerate(seeds(per_weak)):
            add("weak", f"{c}-{i:03d}", [c], WEAK_STRENGTH, sd)
    for i, sd in enumerate(seeds(max(2, per_effect // 2))):
        add("droop", f"supply_droop-{i:03d}", ["supply_droop"], DROOP_STRENGTH, sd)
    for i, sd in enumerate(seeds(max(2, n_two // 2))):
        a, b = (str(e) for e in pick.choice(PAIRABLE, 2, replace=False))
        add("dominant", f"{a}+{b}-{i:03d}", [a, b], [1.0, SECOND_STRENGTH], sd)
    order = OUTSIDE_SET2 + OUTSIDE_SET3
    for i, sd in enumerate(seeds(n_outside)):
        e = order[i % len(order)]
        add("outside", f"{e}-{i:03d}", [e], 1.0, sd)
    for i, sd in enumerate(seeds(n_none)):
        add("none", f"{i:03d}", [], 1.0, sd)
    for i, sd in enumerate(seeds(n_two)):
        a, b = (str(e) for e in pick.choice(PAIRABLE, 2, replace=False))
        add("two", f"{a}+{b}-{i:03d}", [a, b], 1.0, sd)
    for c in CLASSES:
        for i, sd in enumerate(seeds(per_weak)):
            add("transducers", f"{c}-{i:03d}", [c], 1.0, sd)
    for i, sd in enumerate(seeds(max(2, n_none // 2))):
        add("transducers_none", f"{i:03d}", [], 1.0, sd)
    return jobs


def case_rig(effect, seed, strength=1.0, realistic=False, rig=None):
    """The emulated rig of one case: effects drawn at strength(s), tolerance, transducers."""
    from hydroservo.rig import nominal_rig
    rig = rig or nominal_rig()
    rng = np.random.default_rng(seed)
    names = [effect] if isinstance(effect, str) else list(effect)
    names = [n for n in names if n != "none"]
    strengths = list(strength) if isinstance(strength, (list, tuple)) else [strength] * len(names)
    effects = {}
    for n, s in zip(names, strengths):
        effects.update(draw(n, rng, s))
    tolerance = float(rng.uniform(0.01, 0.03))
    tr = Transducers.realistic_set(rng) if realistic else Transducers.lab(rng)
    return IndependentRig(rig, effects, tr, seed=int(rng.integers(1 << 31)), tolerance=tolerance), names


def make_case(case_id, effect, seed, folder, strength=1.0):
    """Record the two traces (``excite``, ``check``) of one case into folder.

    Returns (paths, truth record, rig).  ``effect``: an effect name, "none" or
    a list; ``strength``: one number or one per effect.  Realistic
    transducers when the id's group (its first word) is one of
    :data:`REALISTIC_GROUPS`.
    """
    from hydroservo.rig import nominal_rig

    from bench.experiment.scenarios import get_scenario
    from bench.recording import write_record

    rig = nominal_rig()
    group = str(case_id).split("-")[0]
    emu, names = case_rig(effect, seed, strength, group in REALISTIC_GROUPS, rig)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in ("excite", "check"):
        sc = get_scenario(name)
        rec, _ = emu.run(sc)
        path = folder / f"{name}.csv"
        write_record(path, rec, rig, sc)
        paths.append(str(path))
    truth = {"case": case_id, "emulator": "independent", "effects": names, "strength": strength,
             "settings": emu.describe()}
    (folder / "withheld.json").write_text(json.dumps(truth, indent=2, default=float) + "\n")
    return paths, truth, emu


def gap_to_twin(effect, seed, strength=1.0, scenario="excite", realistic=False):
    """RMS of (with effect - without) in the measured x, p1, p2 of one scenario, over the noise std.

    The twin has the same tolerances, transducers and noise draws, no effect.
    Returns {"x": ratio, "p1": ratio, "p2": ratio, "max": largest}.
    """
    from bench.experiment.scenarios import get_scenario
    sc = get_scenario(scenario)
    emu, _ = case_rig(effect, seed, strength, realistic)
    twin = IndependentRig(emu.rig, {}, emu.transducers, seed=emu.seed, tolerance=emu.tolerance)
    a, _ = emu.run(sc)
    b, _ = twin.run(sc)
    tr = emu.transducers
    out = {}
    for col, i, sd in (("x", 2, tr.x_noise), ("p1", 3, tr.p_noise), ("p2", 4, tr.p_noise)):
        out[col] = float(np.sqrt(np.mean((a[:, i] - b[:, i]) ** 2)) / sd)
    out["max"] = max(out.values())
    return out
