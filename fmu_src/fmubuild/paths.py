"""Where the FMU sources are (a checkout or an editable install: fmu_src/)."""
from pathlib import Path

__all__ = ["SRC", "ROOT", "PACKAGE", "COMMON", "FMI2", "FMI3", "SHIM_DIR", "DEFAULT_OUT",
           "FMI2_MODELS", "FMI3_MODELS", "OPTIONAL_MODELS", "MODELS", "script_of", "generation"]

HERE = Path(__file__).resolve().parent
#: fmu_src/ of a checkout or an editable install: the core, the FMI glue and the FMU
#: scripts; in an installed wheel, site-packages (the core) with the scripts and the
#: glue under fmubuild/sources/ (pyproject.toml's package-dir).
SRC = HERE.parent
ROOT = SRC.parent
PACKAGE = SRC / "hydroservo"
_SCRIPTS = SRC if (SRC / "fmi2").is_dir() else HERE / "sources"
COMMON = _SCRIPTS / "common" / "hydroservo_fmu.py"
FMI2 = _SCRIPTS / "fmi2"
FMI3 = _SCRIPTS / "fmi3"
SHIM_DIR = HERE / "c"
DEFAULT_OUT = ROOT / "build" / "fmus"

FMI2_MODELS = ("HydraulicPlant", "NonlinearController", "LinearController", "Trajectory")
OPTIONAL_MODELS = ("HydraulicRig",)
FMI3_MODELS = ("HydraulicPlant3", "HydraulicPlantME")
MODELS = FMI2_MODELS + OPTIONAL_MODELS + FMI3_MODELS


def generation(model: str) -> int:
    """2 or 3: the FMI version of a model (by where its script is).

    Parameters
    ----------
    model : str
        A model name, e.g. "HydraulicPlant".
    """
    if (FMI3 / f"{model}.py").is_file():
        return 3
    if (FMI2 / f"{model}.py").is_file():
        return 2
    raise KeyError(f"no FMU script {model}.py in {FMI2} or {FMI3}")


def script_of(model: str) -> Path:
    """The FMU script of a model."""
    return (FMI3 if generation(model) == 3 else FMI2) / f"{model}.py"
