"""Name <-> slot: the FMUs' parameter names and the core's vectors, in one place.

The physics core works on float vectors (plant ``P``, controller ``Pc``,
trajectory ``Pt``); the FMUs, the SSP files, the batch targets and the
``--set NAME=VALUE`` overrides name the same numbers.  Every mapping
between the two is derived here from the core's own tables and slot
constants:

- the plant's FMU parameters are the rig keys of the nominal model: the
  names of :data:`hydroservo.parameters.PLANT_PARAMETERS` from ``stroke``
  to ``viscous``, with the areas ``A1``/``A2`` given by the rig keys
  ``bore``/``rod`` (:data:`PLANT_RIG_KEYS`);
- the controller's model copy occupies the slots ``C_STROKE .. C_UMAX`` of
  ``Pc`` in the order of the plant's slots ``STROKE .. U_MAX``, plus the
  Coulomb pair (:data:`MODEL_COPY`);
- the controller settings and the trajectory slots are named as the FMUs
  name them (:data:`CONTROLLER_SLOTS`, :data:`TRAJECTORY_SLOTS`).

``bench.fmi`` (parameter values of an experiment), ``bench.interop.ssp``
(the parameter sets), ``bench.sweep.batch`` (``model.NAME``/``gain.NAME``
targets) and :func:`bench.experiment.experiment.experiment` (``--set``) all
read these tables.
"""
from collections import namedtuple

from hydroservo import controller as ctl
from hydroservo import parameters as _parameters
from hydroservo import trajectory as traj
from hydroservo.parameters import A1, A2, EFFECTS_OFF, FC_NEG, FC_POS, PLANT_PARAMETERS, STROKE, U_MAX, VISCOUS

__all__ = ["Slot", "PLANT_RIG_KEYS", "PLANT_NUMERICS", "PLANT_INITIAL", "MODEL_COPY",
           "MODEL_SLOTS", "GAIN_SLOTS", "CONTROLLER_SLOTS", "TRAJECTORY_SLOTS",
           "OPTIONAL_TRAJECTORY", "OPTIONAL_SETTINGS", "plant_parameters", "controller_parameters",
           "trajectory_parameters", "fmu_parameters"]

#: One named slot of a core vector: FMU variable name, index, Integer variable?
Slot = namedtuple("Slot", "name index integer")

_RIG_NAME = {"A1": "bore", "A2": "rod"}
#: Rig keys that define the plant (the TOML names, in the contract's order):
#: the nominal-model slots of PLANT_PARAMETERS, the areas as bore and rod.
PLANT_RIG_KEYS = tuple(_RIG_NAME.get(p.name, p.name) for p in PLANT_PARAMETERS[:VISCOUS + 1])
assert PLANT_RIG_KEYS == tuple(getattr(_parameters, "PLANT_RIG_KEYS", PLANT_RIG_KEYS))
#: Numerical plant parameters of the FMU, with their (effects-off) values.
PLANT_NUMERICS = {"dp_lam": EFFECTS_OFF["dp_lam"], "p_floor": EFFECTS_OFF["p_floor"]}
#: Initial-state parameters of the plant FMU, in the order of the state y0.
PLANT_INITIAL = ("x0", "v0", "p1_0", "p2_0")

# The controller's model copy: Pc[C_STROKE + i] mirrors P[STROKE + i] for the
# slots up to U_MAX (asserted), plus the Coulomb levels.
assert ctl.C_UMAX - ctl.C_STROKE == U_MAX - STROKE
_COPY = {PLANT_PARAMETERS[i].name: ctl.C_STROKE + (i - STROKE) for i in range(STROKE, U_MAX + 1)}
_COPY.update({PLANT_PARAMETERS[FC_POS].name: ctl.C_FC_POS,
              PLANT_PARAMETERS[FC_NEG].name: ctl.C_FC_NEG})
#: {plant parameter name: Pc slot} of the controller's model copy (A1, A2 included).
MODEL_COPY = dict(_COPY)
#: Model-copy slots a study may change apart from the plant (batch ``model.NAME``).
MODEL_SLOTS = {k: MODEL_COPY[k] for k in ("c1", "c2", "c3", "c4", "beta", "mass",
                                          "coulomb_pos", "coulomb_neg")}
#: Controller gains and settings by name (batch ``gain.NAME``).
GAIN_SLOTS = {"kF": ctl.KF, "kp": ctl.KP, "kv": ctl.KV, "kP": ctl.KP_LIN,
              "kV": ctl.KV_LIN, "obs_f": ctl.OBS_F, "v_eps": ctl.V_EPS}


def _settings():
    """[(name, Pc slot, integer, default)] of the controller settings: the core's
    table CONTROLLER_SETTINGS (or its DEFAULTS for a core without the table).
    A setting NAME sits in slot ``NAME.upper()`` of the controller module, the
    linear gains kP, kV in KP_LIN, KV_LIN."""
    table = getattr(ctl, "CONTROLLER_SETTINGS", None)
    rows = ([(s.name, bool(s.integer), s.default) for s in table] if table is not None else
            [(k, k in ("law", "friction"), v) for k, v in ctl.DEFAULTS.items()])
    special = {"kP": "KP_LIN", "kV": "KV_LIN"}
    return [(name, getattr(ctl, special.get(name, name.upper())), integer, default)
            for name, integer, default in rows]


_SETTINGS = _settings()
#: Gains of the linear laws only (not parameters of the nonlinear controller).
_LINEAR_ONLY = ("kP", "kV")
#: Controller settings ``{name: default}`` an FMU may lack while the value is
#: the default (a setting the core's table gained after the FMU was built, or
#: one of the other law family).
OPTIONAL_SETTINGS = {name: default for name, _, _, default in _SETTINGS}

_NONLINEAR = ([Slot(_RIG_NAME.get(name, name), MODEL_COPY[name], False)
               for name in (p.name for p in PLANT_PARAMETERS[STROKE:U_MAX + 1])]
              + [Slot(name, slot, integer) for name, slot, integer, _ in _SETTINGS
                 if name not in _LINEAR_ONLY]
              + [Slot("coulomb_pos", ctl.C_FC_POS, False), Slot("coulomb_neg", ctl.C_FC_NEG, False)]
              + [s for i in range(ctl.N_TABLE)
                 for s in (Slot(f"g_v_{i}", ctl.G_V + i, False), Slot(f"g_f_{i}", ctl.G_F + i, False))])
_LINEAR = ([Slot("kP", ctl.KP_LIN, False), Slot("kV", ctl.KV_LIN, False),
            Slot("u_max", ctl.C_UMAX, False), Slot("obs_f", ctl.OBS_F, False)]
           + [Slot(name, slot, integer) for name, slot, integer, _ in _SETTINGS
              if name not in _LINEAR_ONLY + ("obs_f", "kF", "kp", "kv", "law", "friction",
                                             "v_eps", "dp_min")])
#: Parameters of each controller FMU and their Pc slots.  ``bore``/``rod`` of
#: the NonlinearController stand for the slots of A1/A2 (the FMU takes the
#: rig's diameters; the areas follow from them as in hydroservo.rig).
CONTROLLER_SLOTS = {"NonlinearController": tuple(_NONLINEAR), "LinearController": tuple(_LINEAR)}

#: Parameters of the Trajectory FMU and their Pt slots.
TRAJECTORY_SLOTS = tuple(
    [Slot("kind", traj.KIND, True), Slot("x0", traj.X0, False), Slot("amp", traj.AMP, False),
     Slot("freq", traj.FREQ, False), Slot("f0", traj.F0, False), Slot("famp", traj.FAMP, False),
     Slot("ffreq", traj.FFREQ, False), Slot("n_moves", traj.N_MOVES, True),
     Slot("u_off", traj.U_OFF, False), Slot("u_amp", traj.U_AMP, False),
     Slot("u_f0", traj.U_F0, False), Slot("u_f1", traj.U_F1, False), Slot("u_T", traj.U_T, False),
     Slot("u_prbs", traj.U_PRBS, False), Slot("u_prbs_dt", traj.U_PRBS_DT, False)]
    + [s for i in range(traj.MAX_MOVES)
       for s in (Slot(f"move_t_{i}", traj.MOVES + 3 * i, False),
                 Slot(f"move_d_{i}", traj.MOVES + 3 * i + 1, False),
                 Slot(f"move_T_{i}", traj.MOVES + 3 * i + 2, False))])
#: Trajectory parameters an older FMU may lack (then only the value 0 is accepted).
OPTIONAL_TRAJECTORY = {"u_prbs": 0.0, "u_prbs_dt": 0.0}

# A1/A2 slots are named by the rig keys in CONTROLLER_SLOTS; their values come
# from the rig (the FMU recomputes the areas from the diameters).
_AREA_SLOTS = {MODEL_COPY["A1"]: "bore", MODEL_COPY["A2"]: "rod"}
assert A1 == STROKE + 1 and A2 == STROKE + 2


def _value(vec, slot):
    v = vec[slot.index]
    return int(v) if slot.integer else v


def plant_parameters(exp) -> dict:
    """HydraulicPlant parameters ``{name: value}`` of an experiment.

    Parameters
    ----------
    exp : bench.experiment.experiment.Experiment
        The experiment (its rig, initial state and number of sub-steps).

    Returns
    -------
    dict
        Rig keys, numerics and initial state, ints for Integer variables.
    """
    r = exp.rig
    out = {k: r[k] for k in PLANT_RIG_KEYS}
    out.update(PLANT_NUMERICS)
    out["n_sub"] = int(exp.n_sub)
    for name, v in zip(PLANT_INITIAL, exp.y0[:4]):
        out[name] = float(v)
    return out


def controller_parameters(exp) -> dict:
    """Parameters of the experiment's controller FMU, from its ``Pc``.

    Parameters
    ----------
    exp : bench.experiment.experiment.Experiment
        The experiment; ``exp.controller_fmu`` names the FMU.

    Returns
    -------
    dict
        ``{FMU parameter name: value}`` (the same numbers as in process).
    """
    Pc = exp.Pc
    slots = CONTROLLER_SLOTS[exp.controller_fmu]
    out = {}
    for s in slots:
        if s.index in _AREA_SLOTS and exp.controller_fmu == "NonlinearController":
            rig = getattr(exp, "controller_rig", None) or exp.rig
            out[s.name] = rig[_AREA_SLOTS[s.index]]
        else:
            out[s.name] = _value(Pc, s)
    if exp.controller_fmu == "LinearController" and int(Pc[ctl.LAW]) != ctl.PD_LAW:
        out["kV"] = 0.0  # the P law: no velocity term
    return out


def trajectory_parameters(exp) -> dict:
    """Trajectory FMU parameters ``{name: value}`` from the experiment's ``Pt``.

    Parameters
    ----------
    exp : bench.experiment.experiment.Experiment
        The experiment.
    """
    return {s.name: _value(exp.Pt, s) for s in TRAJECTORY_SLOTS}


def fmu_parameters(exp) -> dict:
    """``{model: {parameter: value}}`` of the three FMUs of an experiment.

    Parameters
    ----------
    exp : bench.experiment.experiment.Experiment
        The experiment.
    """
    return {"Trajectory": trajectory_parameters(exp),
            exp.controller_fmu: controller_parameters(exp),
            "HydraulicPlant": plant_parameters(exp)}
