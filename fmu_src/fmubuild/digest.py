"""Source digests: is a built FMU up to date with its sources?"""
import hashlib
import zipfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from .paths import COMMON, DEFAULT_OUT, FMI2, FMI3, HERE, PACKAGE, SRC, generation, script_of

__all__ = ["source_digest", "built_digest", "is_fresh", "source_files"]


def _package_files():
    return sorted(p for p in PACKAGE.rglob("*") if p.is_file() and "__pycache__" not in p.parts)


def _builder_files():
    return sorted(p for p in HERE.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                  and p.suffix in (".py", ".c", ".h"))


def source_files(model: str):
    """Every file an FMU is built from: its script, the FMI glue, the neutral
    helpers, the core package and this build package (Python and C).

    Parameters
    ----------
    model : str
        The model name.
    """
    glue = FMI3 / "hydroservo_fmi3.py" if generation(model) == 3 else FMI2 / "hydroservo_fmi2.py"
    return [script_of(model), glue, COMMON] + _package_files() + _builder_files()


def _tool_version(gen):
    name = "pythonfmu3" if gen == 3 else "pythonfmu"
    try:
        return f"{name} {version(name)}"
    except PackageNotFoundError:
        return f"{name} missing"


def source_digest(model: str) -> str:
    """SHA-256 over the source files (path below fmu_src and content) and the
    pythonfmu/pythonfmu3 version.

    Parameters
    ----------
    model : str
        The model name.
    """
    h = hashlib.sha256()
    for p in source_files(model):
        h.update(str(Path(p).relative_to(SRC)).encode())
        h.update(Path(p).read_bytes())
    h.update(_tool_version(generation(model)).encode())
    return h.hexdigest()


def built_digest(fmu) -> "str | None":
    """The source digest recorded in a built FMU, or None."""
    try:
        with zipfile.ZipFile(fmu) as z:
            return z.read("resources/BUILD_DIGEST.txt").decode().strip()
    except (OSError, KeyError, zipfile.BadZipFile):
        return None


def is_fresh(model: str, out=DEFAULT_OUT) -> bool:
    """True if out/<model>.fmu was built from the current sources.

    Parameters
    ----------
    model : str
        The model name.
    out : path
        The FMU folder (default build/fmus).
    """
    return built_digest(Path(out) / f"{model}.fmu") == source_digest(model)
