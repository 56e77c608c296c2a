"""Batch simulation: one scenario on many parameter sets at once.

The closed loop (trajectory, controller, plant) of many cases is run by the
physics core's :func:`hydroservo.closed_loop.simulate_batch`, a numba
``prange`` loop over the cases calling the very kernels of the scalar
:func:`hydroservo.closed_loop.simulate` and of the FMUs; no equation is
restated here.  This module only builds the per-case vectors.

A case is a mapping ``{target: value}`` of changes from the nominal rig.
Targets name *where* a value goes:

- ``plant.NAME``: the plant (the "true" system), NAME a key of
  :data:`hydroservo.parameters.PLANT_INDEX` (``c1`` … ``c4``, ``beta``,
  ``mass``, ``coulomb_pos`` …).  Changing a Coulomb level moves the
  breakaway level with it when the two were equal (no stiction effect).
- ``model.NAME``: the controller's own model copy (section IV of the
  paper studies errors there while the plant stays true): ``c1`` … ``c4``,
  ``beta``, ``mass``, ``coulomb_pos``, ``coulomb_neg``.
- ``gain.NAME``: controller settings ``kF``, ``kp``, ``kv``, ``kP``,
  ``kV``, ``obs_f``, ``v_eps``.

Groups set several slots at once: ``plant.c`` / ``model.c`` are c1..c4,
``plant.coulomb`` / ``model.coulomb`` both Coulomb levels.  Values are
absolute (SI); :func:`nominal_value` and :func:`expand` help to turn a
relative error into absolute values per slot.

Every case is checked before it runs (plant vector with
:func:`hydroservo.plant.check_plant_parameters`, model copy against the
same documented ranges); a case that fails the check keeps its
:class:`~hydroservo.errors.ParameterError` message in :attr:`Batch.errors`
and gets a NaN record, the others run.
"""
from dataclasses import dataclass, field

import numpy as np
from hydroservo import closed_loop
from hydroservo import controller as ctl
from hydroservo.errors import ParameterError
from hydroservo.parameters import PLANT_INDEX, PLANT_PARAMETERS
from hydroservo.plant import check_plant_parameters, substeps
from hydroservo.rig import nominal_rig

#: Controller model-copy slots and gains by name (bench.experiment.slots,
#: derived from the core's tables).
from bench.experiment.slots import GAIN_SLOTS, MODEL_SLOTS  # noqa: E402

#: Groups of slots changed together.
GROUPS = {"c": ("c1", "c2", "c3", "c4"), "coulomb": ("coulomb_pos", "coulomb_neg")}
_BREAKAWAY = {"coulomb_pos": "breakaway_pos", "coulomb_neg": "breakaway_neg"}

#: Columns of a record (hydroservo.closed_loop.COLUMNS) by name.
COL = {name: i for i, name in enumerate(closed_loop.COLUMNS)}


def _split(target):
    kind, sep, name = str(target).partition(".")
    if not sep or kind not in ("plant", "model", "gain"):
        raise ParameterError(f"target '{target}': expected plant.NAME, model.NAME or gain.NAME")
    return kind, name


def expand(target):
    """The single-slot targets a (possibly grouped) target stands for.

    >>> expand("model.c")
    ['model.c1', 'model.c2', 'model.c3', 'model.c4']
    """
    kind, name = _split(target)
    names = GROUPS.get(name, (name,)) if kind != "gain" else (name,)
    known = {"plant": PLANT_INDEX, "model": MODEL_SLOTS, "gain": GAIN_SLOTS}[kind]
    for n in names:
        if n not in known:
            raise ParameterError(f"target '{target}': unknown {kind} parameter '{n}' "
                                 f"(known: {', '.join(known)})")
    return [f"{kind}.{n}" for n in names]


def nominal_value(target, rig=None, scenario=None):
    """The nominal value of a single-slot target (plant, model copy or gain)."""
    rig = rig or nominal_rig()
    singles = expand(target)
    if len(singles) != 1:
        raise ParameterError(f"target '{target}' is a group; use expand() first")
    kind, name = _split(singles[0])
    if kind == "plant":
        return float(rig.plant_vector()[PLANT_INDEX[name]])
    Pc = scenario.controller_vector(rig) if scenario is not None else ctl.controller_vector(rig)
    return float(Pc[(MODEL_SLOTS if kind == "model" else GAIN_SLOTS)[name]])


def _check_model(Pc):
    for name, slot in MODEL_SLOTS.items():
        spec = PLANT_PARAMETERS[PLANT_INDEX[name]]
        val = Pc[slot]
        if not np.isfinite(val):
            raise ParameterError(f"controller model {name} = {val!r} is not a finite number")
        if not spec.lo <= val <= spec.hi:
            raise ParameterError(f"controller model {name} = {val!r} {spec.unit} is outside "
                                 f"[{spec.lo:g}, {spec.hi:g}] ({spec.description})")
    for name, slot in GAIN_SLOTS.items():
        if not np.isfinite(Pc[slot]):
            raise ParameterError(f"controller gain {name} = {Pc[slot]!r} is not a finite number")


def case_vectors(scenario, rig, changes, controller=None, friction=None):
    """(P, Pc, y0) of one case: the nominal rig and scenario with ``changes``."""
    P = rig.plant_vector()
    Pc = scenario.controller_vector(rig, controller, friction)
    for target, value in dict(changes).items():
        value = float(value)
        for single in expand(target):
            kind, name = _split(single)
            if kind == "plant":
                i = PLANT_INDEX[name]
                if name in _BREAKAWAY:
                    j = PLANT_INDEX[_BREAKAWAY[name]]
                    if P[j] == P[i]:
                        P[j] = value
                P[i] = value
            elif kind == "model":
                Pc[MODEL_SLOTS[name]] = value
            else:
                Pc[GAIN_SLOTS[name]] = value
    check_plant_parameters(P)
    _check_model(Pc)
    y0 = scenario.initial_state(P)
    return P, Pc, y0


@dataclass
class Batch:
    """The vectors of K cases of one scenario, ready for simulate_batch.

    Rows of ``P``, ``Pc``, ``y0`` belong to the cases; a case whose check
    failed has its message in ``errors[k]`` (None otherwise) and nominal
    vectors as placeholders (it is not simulated).
    """

    scenario: object
    rig: object
    changes: list
    P: np.ndarray
    Pc: np.ndarray
    Pt: np.ndarray
    y0: np.ndarray
    n_sub: np.ndarray
    n_samples: int
    errors: list = field(default_factory=list)

    @property
    def Ts(self):
        return self.rig.Ts

    def __len__(self):
        return len(self.changes)

    def run(self):
        """Records (K, n_samples, len(COLUMNS)); NaN rows for failed cases.

        Cases are grouped by their number of sub-steps (all equal for the
        nominal model) and each group is one simulate_batch call.
        """
        K = len(self)
        rec = np.full((K, self.n_samples, closed_loop.N_COLUMNS), np.nan)
        ok = np.array([e is None for e in self.errors], dtype=bool)
        for ns in np.unique(self.n_sub[ok]):
            idx = np.flatnonzero(ok & (self.n_sub == ns))
            rec[idx] = closed_loop.simulate_batch(
                self.P[idx], self.Pc[idx], self.Pt, self.y0[idx], 0, self.n_samples,
                self.Ts, int(ns))
        return rec

    def run_scalar(self, k):
        """Case k through the scalar hydroservo.closed_loop.simulate (reference)."""
        if self.errors[k] is not None:
            raise ParameterError(self.errors[k])
        return closed_loop.simulate(self.P[k], self.Pc[k], self.Pt, self.y0[k], 0,
                                    self.n_samples, self.Ts, int(self.n_sub[k]))


def make_batch(scenario, cases, rig=None, controller=None, friction=None, duration=None):
    """A :class:`Batch` of ``scenario`` for each mapping of changes in ``cases``.

    ``duration`` (s) overrides the scenario's; ``controller``/``friction``
    override its law and friction estimate (names as in scenarios.toml).
    """
    rig = rig or nominal_rig()
    cases = [dict(c) for c in cases]
    P0 = rig.plant_vector()
    Pc0 = scenario.controller_vector(rig, controller, friction)
    y00 = scenario.initial_state(P0)
    K = len(cases)
    P = np.tile(P0, (K, 1))
    Pc = np.tile(Pc0, (K, 1))
    y0 = np.tile(y00, (K, 1))
    n_sub = np.full(K, substeps(P0, rig.Ts), dtype=np.int64)
    errors = []
    for k, changes in enumerate(cases):
        try:
            P[k], Pc[k], y0[k] = case_vectors(scenario, rig, changes, controller, friction)
            n_sub[k] = substeps(P[k], rig.Ts)
            errors.append(None)
        except ParameterError as exc:
            errors.append(str(exc))
    Ts = rig.Ts
    n = scenario.n_samples(Ts) if duration is None else int(round(float(duration) / Ts)) + 1
    return Batch(scenario, rig, cases, P, Pc, scenario.trajectory_vector(), y0, n_sub, n, errors)


def simulate_cases(scenario, cases, rig=None, controller=None, friction=None, duration=None):
    """Run ``scenario`` for every case: (records (K, n, len(COLUMNS)), errors)."""
    batch = make_batch(scenario, cases, rig, controller, friction, duration)
    return batch.run(), batch.errors
