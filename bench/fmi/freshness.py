"""Build freshness: the FMUs of build/fmus, rebuilt when missing or stale.

:func:`ensure_fmus` checks the FMUs of the default build directory against
their sources (by the builder's source digest, else by file times) and
rebuilds the stale ones with the build machinery; an explicitly given
directory is used as it is.
"""
from pathlib import Path

from hydroservo.errors import BenchError

__all__ = ["DEFAULT_FMU_DIR", "FMU_NAMES", "ROOT", "stale_fmus", "ensure_fmus"]

ROOT = Path(__file__).resolve().parents[2]
#: Where build_fmus.py puts the FMUs.
DEFAULT_FMU_DIR = ROOT / "build" / "fmus"
#: The FMI 2.0 FMUs the bench runs.
FMU_NAMES = ("Trajectory", "HydraulicPlant", "NonlinearController", "LinearController")


def _sources():
    src = ROOT / "fmu_src"
    files = list(src.glob("*.py")) + list((src / "hydroservo").glob("*.py")) \
        + list((src / "hydroservo").glob("*.toml"))
    builder = ROOT / "build_fmus.py"
    if builder.is_file():
        files.append(builder)
    return files


def _import_builder():
    """The build package (fmubuild: build, is_fresh, source_digest), or None."""
    try:
        import fmubuild
    except ImportError:
        return None
    return fmubuild


def _built_digest(fmu):
    import zipfile
    try:
        with zipfile.ZipFile(fmu) as z:
            return z.read("resources/BUILD_DIGEST.txt").decode().strip()
    except (KeyError, OSError, zipfile.BadZipFile):
        return None


def stale_fmus(fmu_dir=None, names=FMU_NAMES, builder=None) -> list:
    """Names of the FMUs that are missing or out of date with their sources:
    by build_fmus.py's source digest when it is there, else by file times.

    Parameters
    ----------
    fmu_dir : path, optional
        Directory of the FMUs (default build/fmus).
    names : sequence of str
        The models to check.
    builder : module, optional
        The build package (``is_fresh``/``source_digest``); None: by file times.
    """
    d = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    digest = getattr(builder, "source_digest", None)
    is_fresh = getattr(builder, "is_fresh", None)
    newest = None
    out = []
    for name in names:
        p = d / f"{name}.fmu"
        if not p.is_file():
            out.append(name)
        elif is_fresh is not None:
            if not is_fresh(name, d):
                out.append(name)
        elif digest is not None:
            if _built_digest(p) != digest(name):
                out.append(name)
        else:
            if newest is None:
                newest = max((f.stat().st_mtime for f in _sources()), default=0.0)
            if p.stat().st_mtime < newest:
                out.append(name)
    return out


def ensure_fmus(fmu_dir=None, names=FMU_NAMES, log=print) -> Path:
    """The FMU directory, after building (build_fmus.py at the repository root)
    the FMUs that are missing or stale there.

    Only the default build directory is (re)built; an explicitly given
    directory is used as it is (it must hold the FMUs).

    Parameters
    ----------
    fmu_dir : path, optional
        Directory of the FMUs (default build/fmus, rebuilt when stale).
    names : sequence of str
        The models needed.
    log : callable
        Progress messages.
    """
    d = Path(fmu_dir) if fmu_dir is not None else DEFAULT_FMU_DIR
    if fmu_dir is not None and d.resolve() != DEFAULT_FMU_DIR.resolve():
        missing = [n for n in names if not (d / f"{n}.fmu").is_file()]
        if missing:
            raise BenchError(f"{d}: no {', '.join(m + '.fmu' for m in missing)}")
        return d
    builder = _import_builder()
    stale = stale_fmus(d, names, builder)
    if not stale:
        return d
    if builder is None or not callable(getattr(builder, "build", None)):
        raise BenchError(f"{d}: FMU(s) {', '.join(stale)} missing or out of date; "
                         f"build them with `python build_fmus.py`")
    log(f"building FMU(s) {', '.join(stale)} (missing or out of date) ...")
    try:
        problems = builder.build(stale, d, quiet=True)
    except BenchError:
        raise
    except (Exception, SystemExit) as exc:
        raise BenchError(f"building the FMUs failed ({exc}); run `python build_fmus.py` "
                         f"to see why") from None
    for model, probs in (problems or {}).items():
        if probs:
            log(f"warning: {model}.fmu has {len(probs)} validation problem(s); "
                f"see `python build_fmus.py {model}`")
    still = [n for n in names if not (d / f"{n}.fmu").is_file()]
    if still:
        raise BenchError(f"{d}: {', '.join(still)} still missing after the build; "
                         f"run `python build_fmus.py`")
    return d
