"""Command-line options that say what to run: scenario files, ``--set``, plug-in FMUs.

Shared by ``bench run``, ``check``, ``perf`` and ``ssp``:

- ``--scenario-file FILE.toml``: scenarios of the user's own, in the schema of
  scenarios.toml (errors name the file, the line and the key);
- ``--set NAME=VALUE`` (repeatable): any controller, trajectory or plant
  parameter named as in the FMUs (``kF``, ``kp``, ``amp``, ``beta``,
  ``HydraulicPlant.beta`` ...), or a parameter that only a plug-in FMU
  declares (``Ti``, or ``controller.Ti`` / ``plant.NAME``);
- ``--controller-fmu MY.fmu``, ``--plant-fmu MY.fmu``: a user's FMU in place of
  the bench's, connected by the variable contract (docs/INTERFACES.md);
  ``--map OURS=THEIRS`` (repeatable; ``plant.``/``controller.`` prefix to
  address one of them) for other variable names.
"""
from pathlib import Path

from hydroservo.errors import BenchError, ParameterError

__all__ = ["add_scenario_arguments", "add_plugin_arguments", "parse_sets", "plugin_fmus",
           "split_sets"]


def add_scenario_arguments(p) -> None:
    """Add ``--scenario-file`` and ``--set`` to an argparse parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The command's parser.
    """
    p.add_argument("--scenario-file", default=None, metavar="FILE.toml",
                   help="scenarios of your own, in the schema of bench/experiment/scenarios.toml")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="sets",
                   help="override a parameter named as in the FMUs (kF=200, kp=1e6, amp=0.01, "
                        "beta=6e8, HydraulicPlant.beta=6e8 ...); repeatable")


def add_plugin_arguments(p) -> None:
    """Add ``--controller-fmu``, ``--plant-fmu`` and ``--map`` to an argparse parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The command's parser.
    """
    p.add_argument("--controller-fmu", default=None, metavar="MY.fmu",
                   help="your controller FMU instead of the bench's (variable contract: "
                        "docs/INTERFACES.md)")
    p.add_argument("--plant-fmu", default=None, metavar="MY.fmu",
                   help="your plant FMU instead of HydraulicPlant (variable contract: "
                        "docs/INTERFACES.md)")
    p.add_argument("--map", action="append", default=[], metavar="OURS=THEIRS", dest="maps",
                   help="connect the contract variable OURS to your FMU's THEIRS (prefix plant. "
                        "or controller. to address one FMU); repeatable")


def parse_sets(items) -> dict:
    """``{NAME: value}`` of ``--set NAME=VALUE`` items (values as numbers).

    Parameters
    ----------
    items : sequence of str
        The ``--set`` arguments.
    """
    out = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        name, value = name.strip(), value.strip()
        if not sep or not name or not value:
            raise ParameterError(f"--set {item!r}: expected NAME=VALUE (e.g. --set kF=200)")
        try:
            out[name] = float(value)
        except ValueError:
            raise ParameterError(f"--set {name}={value}: {value!r} is not a number") from None
    return out


def plugin_fmus(args) -> tuple:
    """(fmus, maps) of the plug-in options: ``{"plant"|"controller": path}`` and
    ``{"plant"|"controller": {ours: theirs}}``.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options of :func:`add_plugin_arguments`.
    """
    from bench.fmi.contract import parse_maps
    fmus = {}
    for role, path in (("controller", getattr(args, "controller_fmu", None)),
                       ("plant", getattr(args, "plant_fmu", None))):
        if path:
            p = Path(path)
            if not p.is_file():
                raise BenchError(f"--{role}-fmu {path}: no such file")
            fmus[role] = p
    maps = parse_maps(getattr(args, "maps", None))
    if any(maps.values()) and not fmus:
        raise BenchError("--map needs --controller-fmu or --plant-fmu (the bench's own FMUs "
                         "follow the contract)")
    maps = {role: m for role, m in maps.items() if role in fmus and m}
    return fmus, maps


def _declared_parameters(path, rename):
    from fmpy import read_model_description
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for broken archives
        raise BenchError(f"{path}: not a readable FMU ({exc})") from None
    theirs = {v: k for k, v in (rename or {}).items()}
    return {theirs.get(v.name, v.name) for v in md.modelVariables if v.causality == "parameter"}


def split_sets(sets: dict, controller_fmu: str, fmus=None, maps=None) -> tuple:
    """(overrides for the experiment, extra parameters of plug-in FMUs).

    A name the bench's tables know goes to the experiment
    (:func:`bench.experiment.experiment.experiment`); a name only a plug-in
    FMU declares (bare, or ``controller.NAME`` / ``plant.NAME``) is set on
    that FMU.  Anything else is an error naming the parameter.

    Parameters
    ----------
    sets : dict
        ``{NAME: value}`` from :func:`parse_sets`.
    controller_fmu : str
        The experiment's controller model (NonlinearController or LinearController).
    fmus, maps : dict, optional
        From :func:`plugin_fmus`.
    """
    from bench.experiment.experiment import parameter_names
    known = parameter_names(controller_fmu)
    models = {"Trajectory", "HydraulicPlant", controller_fmu}
    declared = {role: _declared_parameters(p, (maps or {}).get(role)) for role, p in (fmus or {}).items()}
    overrides, extra = {}, {}
    for key, value in sets.items():
        prefix, dot, name = key.rpartition(".")
        if dot and prefix in declared and name in declared[prefix]:
            extra.setdefault(prefix, {})[name] = value
            continue
        if (name in known and (not dot or prefix in models)):
            overrides[key] = value
            continue
        owners = [role for role, names in declared.items() if name in names and not dot]
        if len(owners) == 1:
            extra.setdefault(owners[0], {})[name] = value
            continue
        overrides[key] = value  # experiment() names what is wrong with it
    return overrides, extra
