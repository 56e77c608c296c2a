"""Building the FMUs, in this process (see :func:`fmubuild.build` for the
child-process entry point the rest of the bench uses).

Per FMU:

1. pythonfmu (FMI 2) or pythonfmu3 (FMI 3) builds it from a staging folder
   holding the script, its FMI glue (``hydroservo_fmi2`` / ``hydroservo_fmi3``),
   the FMI-neutral ``hydroservo_fmu`` and a clean copy of the ``hydroservo``
   core, all of which go into ``resources/`` (the FMU is self-contained);
2. the model description is rewritten (:mod:`fmubuild.modeldesc`);
3. pythonfmu's Linux library is replaced by the one compiled from its sources
   for the glibc 2.17 floor (:mod:`fmubuild.exportlib`), and the status shim
   is installed in front of it (and of pythonfmu's win64 DLL when mingw-w64
   is installed), :mod:`fmubuild.shim`; every Linux library is checked
   against the floor;
4. ``documentation/index.html`` and ``resources/BUILD_DIGEST.txt`` are added;
5. ``fmpy.validation.validate_fmu``: any problem is reported.
"""
import io
import os
import shutil
import tempfile
import time
import zipfile
from pathlib import Path

from . import docs, exportlib, modeldesc, shim
from .digest import source_digest
from .paths import COMMON, FMI2, FMI3, PACKAGE, ROOT, generation, script_of

__all__ = ["build_here", "user_script_digest"]

FMI2_PLATFORMS = {"linux64": ("pythonfmu-export.so", False), "win64": ("pythonfmu-export.dll", True)}
FMI3_PLATFORMS = {"x86_64-linux": ("pythonfmu3-export.so", False),
                  "x86_64-windows": ("pythonfmu3-export.dll", True)}


def _stage(model, tmp, user_script=None):
    """A folder with the FMU script and the files it runs with.  A user's script
    (``user_script``) goes in alone: the FMU carries what the script imports
    from pythonfmu, nothing of the bench."""
    stage = Path(tmp) / model
    stage.mkdir()
    script = stage / f"{model}.py"
    if user_script is not None:
        shutil.copy2(user_script, script)
        return stage, script, []
    pkg = stage / "hydroservo"
    shutil.copytree(PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    gen = generation(model)
    glue = (FMI3 / "hydroservo_fmi3.py") if gen == 3 else (FMI2 / "hydroservo_fmi2.py")
    files = [pkg]
    for f in (glue, COMMON):
        shutil.copy2(f, stage / f.name)
        files.append(stage / f.name)
    shutil.copy2(script_of(model), script)
    return stage, script, files


def user_script_digest(script) -> str:
    """SHA-256 of a user's FMU script and the pythonfmu version (recorded in the FMU).

    Parameters
    ----------
    script : path
        The pythonfmu script.
    """
    import hashlib

    import pythonfmu
    h = hashlib.sha256(Path(script).read_bytes())
    h.update(pythonfmu.__version__.encode())
    return h.hexdigest()


def _postprocess(fmu, model, gen, shims, linux_lib, digest=None, strict=True):
    """Rewrite the model description, install pythonfmu's library compiled here
    and the shims, check the Linux libraries, add the documentation."""
    platforms = FMI3_PLATFORMS if gen == 3 else FMI2_PLATFORMS
    buf = io.BytesIO()
    notes = []
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zout:
        names = zin.namelist()
        md = zin.read("modelDescription.xml")
        md, notes = modeldesc.rewrite_fmi3(md, model) if gen == 3 else modeldesc.rewrite_fmi2(md, strict)
        linux = next(p for p, (_, win) in platforms.items() if not win)
        if f"binaries/{linux}/{model}.so" not in names:
            raise RuntimeError(f"{fmu}: no binaries/{linux}/{model}.so (pythonfmu layout changed?)")
        for name in names:
            data = zin.read(name)
            if name == "modelDescription.xml":
                data = md
            else:
                for plat, (real, win) in platforms.items():
                    if name == f"binaries/{plat}/{model}{'.dll' if win else '.so'}" and plat in shims:
                        zout.writestr(f"binaries/{plat}/{real}", data if win else linux_lib)
                        data = shims[plat].read_bytes()
            if name.startswith("binaries/") and name.endswith(".so"):
                _check_floor(model, name, data)
            zout.writestr(name, data)
        zout.writestr("documentation/index.html",
                      docs.index_html(model, md, gen == 3, exportlib.requirements(linux_lib), user=not strict))
        zout.writestr("resources/BUILD_DIGEST.txt", digest or source_digest(model))
    fmu.write_bytes(buf.getvalue())
    return notes


def _check_floor(model, name, data):
    """RuntimeError when a Linux library of the FMU is above the platform floor."""
    problems = exportlib.floor_problems(data)
    if problems:
        raise RuntimeError(f"{model}.fmu: {name} does not load on glibc "
                           f"{'.'.join(map(str, exportlib.GLIBC_FLOOR))}: {'; '.join(problems)}")


def _compile_shims(gen, tmp, quiet, linux_lib):
    out = {}
    include = None
    if gen == 3:
        import pythonfmu3
        include = Path(pythonfmu3.__file__).parent / "pythonfmu-export" / "src" / "fmi"
    pystate = shim.pystate_offset(linux_lib)
    if pystate is None and not quiet:
        print(f"note: no pyState symbol in pythonfmu{'3' if gen == 3 else ''}'s library: the "
              f"exit-time fix of the FMI {gen} shim is off")
    platforms = FMI3_PLATFORMS if gen == 3 else FMI2_PLATFORMS
    for plat, (real, win) in platforms.items():
        if win and shim.mingw() is None:
            if not quiet:
                print(f"note: {shim.MINGW} not found: the {plat} binary stays pythonfmu's own "
                      f"(no status shim); Debian: apt-get install gcc-mingw-w64-x86-64")
            continue
        ext = ".dll" if win else ".so"
        try:
            out[plat] = shim.compile_shim(gen, Path(tmp) / f"shim{gen}_{plat}{ext}", real, include, win,
                                          None if win else pystate)
        except RuntimeError as exc:
            if not win:
                raise
            print(f"warning: the {plat} status shim did not compile; the {plat} binary stays "
                  f"pythonfmu's own: {exc}")
    return out


def build_here(models, out, quiet=False, scripts=()):
    """Build, post-process and validate the FMUs in this process; {model: problems}.

    Parameters
    ----------
    models : list of str
        Model names (FMI 2 and FMI 3 alike).
    out : path
        The output folder.
    quiet : bool
        No progress lines.
    scripts : sequence of path
        A user's own pythonfmu (FMI 2.0) scripts, built by the same machinery
        (status shim, model-description fixes, documentation, validation); the
        FMU is named after the file, whose class must have the same name.
    """
    scripts = {Path(s).stem: Path(s).resolve() for s in scripts}
    for path in scripts.values():
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such FMU script")
        if "pythonfmu3" in path.read_text(encoding="utf-8", errors="replace"):
            raise ValueError(f"{path}: a user's script must be an FMI 2.0 (pythonfmu) script")
    models = list(models) + [m for m in scripts if m not in models]
    import hydroservo  # noqa: F401  the installed core, before any staged copy
    from fmpy.validation import validate_fmu
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    with tempfile.TemporaryDirectory(prefix="fmubuild_") as tmp:
        gens = {model: 2 if model in scripts else generation(model) for model in models}
        libs = {g: path.read_bytes() for g, path in exportlib.libraries(set(gens.values()), quiet).items()}
        shims = {}
        for model in models:
            t0 = time.perf_counter()
            gen = gens[model]
            if gen not in shims:
                shims[gen] = _compile_shims(gen, tmp, quiet, libs[gen])
            if gen == 3:
                from pythonfmu3 import FmuBuilder
                options = modeldesc.FMI3_OPTIONS[model]
            else:
                from pythonfmu import FmuBuilder
                options = modeldesc.FMI2_OPTIONS
            stage, script, files = _stage(model, tmp, scripts.get(model))
            built = Path(FmuBuilder.build_FMU(script, dest=stage, project_files=files, **options))
            digest = user_script_digest(scripts[model]) if model in scripts else None
            notes = _postprocess(built, model, gen, shims[gen], libs[gen], digest, strict=model not in scripts)
            dest = out / f"{model}.fmu"
            # a name of this process's own: builds of the same folder may run at once
            tmp_dest = dest.with_name(f".{dest.name}.{os.getpid()}.part")
            shutil.copyfile(built, tmp_dest)
            tmp_dest.replace(dest)   # atomic: readers never see half an FMU
            problems = validate_fmu(str(dest))
            results[model] = problems
            if not quiet:
                status = "ok" if not problems else f"{len(problems)} PROBLEM(S)"
                rel = dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest
                print(f"{rel}: {status} ({time.perf_counter() - t0:.2f} s)"
                      + (f"; fixed: {', '.join(notes)}" if notes else ""))
                for p in problems:
                    print(f"    {p}")
    return results
