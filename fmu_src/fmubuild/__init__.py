"""fmubuild: the build package of the bench's FMUs.

Builds the FMI 2.0 co-simulation FMUs (pythonfmu: HydraulicPlant,
NonlinearController, LinearController, Trajectory, HydraulicRig) and the
FMI 3.0 plants (pythonfmu3: HydraulicPlant3, HydraulicPlantME) from
``fmu_src/``, with the status shims of ``fmubuild/c/`` (real C files,
package data) in front of the pythonfmu libraries.

    python -m fmubuild [--out DIR] [--if-stale] [-q] [MODEL ...]
    python build_fmus.py ...          (the same, from the checkout)

API: :func:`build` (in a child process), :func:`source_digest`,
:func:`built_digest`, :func:`is_fresh`, :func:`stale`, :data:`MODELS`,
:data:`DEFAULT_OUT`.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

from .digest import built_digest, is_fresh, source_digest
from .paths import DEFAULT_OUT, FMI2_MODELS, FMI3_MODELS, MODELS, OPTIONAL_MODELS, ROOT, SRC, generation

__all__ = ["build", "source_digest", "built_digest", "is_fresh", "stale", "default_models",
           "MODELS", "FMI2_MODELS", "FMI3_MODELS", "OPTIONAL_MODELS", "DEFAULT_OUT", "SRC",
           "generation", "have_pythonfmu3"]


def have_pythonfmu3() -> bool:
    """True if pythonfmu3 (needed for the FMI 3.0 FMUs) is importable."""
    import importlib.util
    return importlib.util.find_spec("pythonfmu3") is not None


def default_models() -> list:
    """The models ``build_fmus.py`` builds without arguments: the FMI 2.0 FMUs,
    HydraulicRig if its script is there, the FMI 3.0 FMUs if pythonfmu3 is installed."""
    models = list(FMI2_MODELS)
    for m in OPTIONAL_MODELS:
        try:
            generation(m)
            models.append(m)
        except KeyError:
            pass
    if have_pythonfmu3():
        models += list(FMI3_MODELS)
    return models


def stale(models=None, out=DEFAULT_OUT) -> list:
    """The models whose FMU in ``out`` is missing or not built from the current sources.

    Parameters
    ----------
    models : list of str, optional
        Default: :func:`default_models`.
    out : path
        The FMU folder.
    """
    models = default_models() if models is None else list(models)
    return [m for m in models if not is_fresh(m, out)]


def build(models=None, out=DEFAULT_OUT, quiet: bool = False, if_stale: bool = False, scripts=()) -> dict:
    """Build FMUs in a child process; returns {model: [validation problems]}.

    A child process, because pythonfmu's builders import the FMU scripts by
    module name: the calling process would afterwards run those modules
    instead of the FMUs' copies.

    Parameters
    ----------
    models : list of str, optional
        Model names (default :func:`default_models`).
    out : path
        Output folder (default build/fmus).
    quiet : bool
        No progress output.
    if_stale : bool
        Build only the models whose FMU is missing or stale.
    scripts : sequence of path
        A user's own pythonfmu (FMI 2.0) scripts to build the same way (only
        these when ``models`` is not given).
    """
    cmd = [sys.executable, "-m", "fmubuild", "--out", str(out), "--json"]
    if quiet:
        cmd.append("--quiet")
    if if_stale:
        cmd.append("--if-stale")
    cmd += list(models or [])
    for script in scripts:
        cmd += ["--script", str(Path(script).resolve())]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, cwd=str(ROOT), env=env)
    lines = proc.stdout.splitlines()
    if not quiet and lines[:-1]:
        print("\n".join(lines[:-1]))
    try:
        return json.loads(lines[-1])
    except (IndexError, ValueError):
        raise RuntimeError(f"fmubuild failed (exit status {proc.returncode})") from None
