"""The variable contract of plug-in FMUs (docs/INTERFACES.md, "Plug-in FMUs").

A user's controller or plant FMU replaces the bench's when its variables
follow the contract (``--map OURS=THEIRS`` renames them):

- a **plant** has the input ``u`` [1] and the outputs ``x`` [m] and any of
  ``v`` [m/s], ``p1``, ``p2`` [Pa], ``F`` [N] (those the controller reads
  are required; the others are NaN in the record when missing);
- a **controller** has the output ``u`` [1]; its inputs are any of the
  plant's outputs and the trajectory's ``x_ref`` [m], ``v_ref`` [m/s],
  ``a_ref`` [m/s2], ``j_ref`` [m/s3], ``F_ref`` [N], ``F_ref_dot`` [N/s],
  ``u_ref`` [1]; ``v_est`` [m/s], ``F_d`` [N], ``a_est`` [m/s2] are recorded
  when it has them.  Every input it declares must be a contract name.

:func:`plant_io` and :func:`controller_io` check a unit against the contract
and return what connects; errors name the FMU file, the variable, and what
is wrong (missing, wrong causality, wrong unit, unknown input).
"""
from hydroservo import trajectory as traj
from hydroservo.errors import BenchError

__all__ = ["UNITS", "PLANT_OUTPUTS", "CONTROLLER_EXTRA_OUTPUTS", "plant_io", "controller_io",
           "parse_maps"]

#: Units of the contract's variables.
UNITS = {"u": "1", "x": "m", "v": "m/s", "p1": "Pa", "p2": "Pa", "F": "N",
         "x_ref": "m", "v_ref": "m/s", "a_ref": "m/s2", "j_ref": "m/s3", "F_ref": "N",
         "F_ref_dot": "N/s", "u_ref": "1", "v_est": "m/s", "F_d": "N", "a_est": "m/s2"}
#: Outputs of a plant, in order.
PLANT_OUTPUTS = ("x", "v", "p1", "p2", "F")
#: Optional recorded outputs of a controller.
CONTROLLER_EXTRA_OUTPUTS = ("v_est", "F_d", "a_est")


def _check_unit(unit, name):
    unit.var(name)  # exists
    unit.check_units({name: UNITS[name]})


def plant_io(unit, needed=()) -> tuple:
    """The plant outputs a plug-in plant FMU provides, checked against the contract.

    Parameters
    ----------
    unit : bench.fmi.unit.FmuUnit
        The plug-in plant.
    needed : sequence of str
        Outputs the controller reads (required).

    Returns
    -------
    tuple of str
        The contract outputs it has, in :data:`PLANT_OUTPUTS` order.
    """
    unit.var("u", ("input",))
    unit.check_units({"u": UNITS["u"]})
    for name in ("x",) + tuple(needed):
        unit.var(name, ("output",))
    have = tuple(n for n in PLANT_OUTPUTS if unit.has(n))
    for n in have:
        unit.var(n, ("output",))
        _check_unit(unit, n)
    return have


def controller_io(unit, plant_outputs=PLANT_OUTPUTS) -> tuple:
    """(inputs, outputs) of a plug-in controller FMU, checked against the contract.

    Parameters
    ----------
    unit : bench.fmi.unit.FmuUnit
        The plug-in controller.
    plant_outputs : sequence of str
        The outputs the plant provides.

    Returns
    -------
    tuple
        (inputs: plant-sourced then trajectory-sourced, outputs: ``u`` first).
    """
    unit.var("u", ("output",))
    _check_unit(unit, "u")
    theirs = {unit.rename.get(n, n): n for n in UNITS}
    allowed = set(PLANT_OUTPUTS) | set(traj.OUTPUTS)
    for v in unit.variables.values():
        if v.causality != "input":
            continue
        ours = theirs.get(v.name, v.name)
        if ours not in allowed:
            raise BenchError(
                f"{unit.path}: input '{v.name}' of the controller FMU is not in the variable "
                f"contract (inputs: {', '.join(PLANT_OUTPUTS + traj.OUTPUTS)}); map it with "
                f"--map OURS={v.name} (docs/INTERFACES.md)")
    ins = [n for n in PLANT_OUTPUTS + traj.OUTPUTS if unit.has(n)]
    for n in ins:
        unit.var(n, ("input",))
        _check_unit(unit, n)
        if n in PLANT_OUTPUTS and n not in plant_outputs:
            raise BenchError(f"{unit.path}: controller input '{n}' is not an output of the plant "
                             f"FMU (it has {', '.join(plant_outputs)})")
    outs = ["u"] + [n for n in CONTROLLER_EXTRA_OUTPUTS if unit.has(n, ("output",))]
    for n in outs[1:]:
        _check_unit(unit, n)
    return tuple(ins), tuple(outs)


def parse_maps(items, models=("plant", "controller")) -> dict:
    """``{"plant": {ours: theirs}, "controller": {...}}`` from ``--map`` items.

    Parameters
    ----------
    items : sequence of str
        ``OURS=THEIRS`` (applies to every plug-in FMU) or ``plant.OURS=THEIRS``
        / ``controller.OURS=THEIRS``.
    models : sequence of str
        The prefixes allowed.
    """
    out = {m: {} for m in models}
    for item in items or ():
        ours, sep, theirs = str(item).partition("=")
        ours, theirs = ours.strip(), theirs.strip()
        if not sep or not ours or not theirs:
            raise BenchError(f"--map {item!r}: expected OURS=THEIRS (e.g. --map x=position)")
        model, dot, name = ours.rpartition(".")
        targets = [model] if dot else list(models)
        if dot and model not in models:
            raise BenchError(f"--map {item!r}: prefix '{model}' must be one of {', '.join(models)}")
        if name not in UNITS:
            raise BenchError(f"--map {item!r}: '{name}' is not a contract variable "
                             f"({', '.join(UNITS)})")
        for m in targets:
            out[m][name] = theirs
    return out
