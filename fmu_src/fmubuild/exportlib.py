"""pythonfmu's and pythonfmu3's C++ libraries (``libpythonfmu-export.so``),
compiled from their own sources for the platform floor of the FMUs: x86_64
Linux with glibc >= 2.17 (manylinux2014's floor) and no libstdc++ of the host.

The Linux library pythonfmu 0.7.0 ships needs GLIBC_2.32
(``__libc_single_threaded``, from GCC 11+'s libstdc++ headers) and
GLIBCXX_3.4.30 (GCC 12's libstdc++): not on Ubuntu 20.04, Debian 11, RHEL 8;
pythonfmu3 0.3.4's needs GLIBCXX_3.4.22: not on RHEL 7.  fmubuild compiles
the same C++ sources:

- FMI 2.0: pythonfmu 0.7.0's wheel and sdist carry no C++ sources; the sdist
  of pythonfmu 0.6.9 does (``pip download``, SHA-256 pinned, cached).  Its C++
  differs from 0.7.0's in one function: since 0.7.0 ``SetupExperiment``
  passes the stop time and tolerance to the Python ``setup_experiment``
  (:data:`FMI2_PATCHES` applies that);
- FMI 3.0: pythonfmu3's wheel carries its sources (``pythonfmu3/pythonfmu-export/src``);

with the stable Python ABI (``Py_LIMITED_API``, as pythonfmu's own CMake
build), so the library runs with any CPython 3 that provides the C API in the
process; libstdc++ linked statically and hidden (``-static-libstdc++
-Wl,--exclude-libs,ALL``), libgcc_s dynamically (present on every glibc
system: glibc itself loads it); only the FMI functions (and
``finalizePythonInterpreter``, which the FMI 3 shim calls) exported; and
``c/glibc217.c`` binding the references that a newer glibc would version
above 2.17 to their old versions.  Every Linux library the build puts into an
FMU is checked (:func:`floor_problems`); a library above the floor is a build
error naming the symbols.

The compiled libraries are cached per user (the bench's cache folder,
``$HYDROSERVO_CACHE_DIR`` or ``~/.cache/hydroservo``, subfolder
``pythonfmu-export``), keyed by the SHA-256 of the sources, the flags, the
compiler's version and the Python headers.
"""
import hashlib
import io
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import tempfile
import time
from importlib.metadata import PackageNotFoundError, distribution
from importlib.metadata import version as installed_version
from pathlib import Path

from . import elf
from .paths import SHIM_DIR

__all__ = ["library", "libraries", "floor_problems", "requirements", "compiler", "cache_folder",
           "GLIBC_FLOOR", "GCC_FLOOR", "HOST_LIBRARIES", "FMI2_SDIST"]

#: The newest glibc symbol version an FMU's Linux library may need.
GLIBC_FLOOR = (2, 17)
#: The newest libgcc_s symbol version it may need (GCC 4.8's, as glibc 2.17's systems and manylinux2014).
GCC_FLOOR = (4, 8, 0)
#: The libraries an FMU's Linux library may list as needed: glibc's and libgcc_s.
HOST_LIBRARIES = frozenset({"libc.so.6", "libm.so.6", "libdl.so.2", "libpthread.so.0", "librt.so.1",
                            "libgcc_s.so.1", "ld-linux-x86-64.so.2"})

#: (name, version, sha256, folder of the C++ sources in the sdist) of the sdist
#: that carries the C++ sources of pythonfmu's FMI 2.0 library.
FMI2_SDIST = ("pythonfmu", "0.6.9", "13eab981d3c86704ab19b35ebcee9347b2dcc378bbe8d0b43c9ae1fe35bc9fa7",
              "pythonfmu-0.6.9/pythonfmu/pythonfmu-export/src/")
#: The pythonfmu release whose Python side the FMUs carry (pyproject.toml's pin).
PYTHONFMU_VERSION = "0.7.0"
#: pythonfmu 0.7.0's change to the C++ sources of 0.6.9: (file, old text, new text).
FMI2_PATCHES = (
    ("pythonfmu/PySlaveInstance.cpp",
     """        py_safe_run([this, startTime](PyGILState_STATE gilState) {
            auto f = PyObject_CallMethod(pInstance_, "setup_experiment", "(d)", startTime);
""",
     """        py_safe_run([this, startTime, stop, tolerance](PyGILState_STATE gilState) {
            PyObject* pyStop = stop ? Py_BuildValue("d", *stop) : (Py_INCREF(Py_None), Py_None);
            PyObject* pyTol = tolerance ? Py_BuildValue("d", *tolerance) : (Py_INCREF(Py_None), Py_None);
            auto f = PyObject_CallMethod(pInstance_, "setup_experiment", "(dOO)", startTime, pyStop, pyTol);
            Py_DECREF(pyStop);
            Py_DECREF(pyTol);
"""),
)
_UNITS = {2: ("pythonfmu/fmi2.cpp", "pythonfmu/PySlaveInstance.cpp"),
          3: ("cppfmu/cppfmu_cs.cpp", "cppfmu/fmi_functions.cpp", "pythonfmu/PySlaveInstance.cpp")}
_EXPORTS = {2: "fmi2*", 3: "fmi3*"}
COMPAT = SHIM_DIR / "glibc217.c"
CXXFLAGS = ("-std=c++17", "-O2", "-DNDEBUG", "-DPy_LIMITED_API", "-fPIC", "-fstack-protector-strong",
            "-ffunction-sections", "-fdata-sections", "-w")
CFLAGS = ("-std=c11", "-O2", "-fPIC", "-Wall", "-Wextra", "-Werror")
LDFLAGS = ("-shared", "-static-libstdc++", "-Wl,--gc-sections", "-Wl,--exclude-libs,ALL",
           "-Wl,-soname,libpythonfmu-export.so", "-Wl,--no-as-needed", "-l:libpthread.so.0", "-Wl,--as-needed")
_HINT_CXX = "Debian: apt-get install g++; or set CXX"


def _wrapped():
    """The functions c/glibc217.c replaces (its ``__wrap_NAME`` definitions)."""
    return sorted(set(re.findall(r"^\S.*\b__wrap_(\w+)\(", COMPAT.read_text(), re.M)))


def compiler() -> str:
    """The C++ compiler: ``$CXX``, else g++, else c++; RuntimeError if there is none."""
    env = os.environ.get("CXX")
    found = shutil.which(env) if env else (shutil.which("g++") or shutil.which("c++"))
    if found is None:
        what = f"CXX={env} not found" if env else "no C++ compiler (g++) found"
        raise RuntimeError(f"{what}: fmubuild compiles pythonfmu's library from its sources for the "
                           f"glibc 2.17 floor of the FMUs ({_HINT_CXX})")
    return found


def _compiler_identity(cxx):
    def ask(*args):
        proc = subprocess.run([cxx, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        return proc.stdout.strip()
    static = ask("-print-file-name=libstdc++.a")
    if not os.path.isabs(static):
        raise RuntimeError(f"{cxx} has no static libstdc++ (libstdc++.a), which pythonfmu's library "
                           f"links for the glibc 2.17 floor (Debian: apt-get install g++, or libstdc++-12-dev)")
    return f"{ask('--version').splitlines()[0]} {ask('-dumpmachine')}"


def _python_include():
    inc = Path(sysconfig.get_paths()["include"])
    if not (inc / "Python.h").is_file():
        raise RuntimeError(f"{inc / 'Python.h'} not found: the Python headers are needed to compile "
                           f"pythonfmu's library (Debian: apt-get install python3-dev)")
    return inc


def cache_folder() -> Path:
    """The folder of the compiled libraries (and pythonfmu's sdist), in the
    bench's per-user cache (the first writable of :mod:`hydroservo.jit`'s)."""
    from hydroservo.jit import _cache_bases
    for base in _cache_bases():
        folder = base / "pythonfmu-export"
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            return folder
    raise RuntimeError("no writable cache folder for pythonfmu's library (set HYDROSERVO_CACHE_DIR)")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _sdist(quiet):
    """pythonfmu 0.6.9's sdist (cached; pip downloads it once)."""
    name, version, digest, _ = FMI2_SDIST
    dest = cache_folder() / f"{name}-{version}.tar.gz"
    if dest.is_file() and _sha256(dest.read_bytes()) == digest:
        return dest.read_bytes()
    if not quiet:
        print(f"fmubuild: downloading {name} {version}'s sdist (the C++ sources of pythonfmu's library)")
    with tempfile.TemporaryDirectory(prefix="fmubuild_sdist_") as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", name,
               "--disable-pip-version-check", "-q", "-d", tmp, f"{name}=={version}"]
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        got = Path(tmp) / f"{name}-{version}.tar.gz"
        if proc.returncode != 0 or not got.is_file():
            tail = "\n".join(proc.stdout.strip().splitlines()[-3:])
            raise RuntimeError(f"pip could not download the sdist {name}=={version} (the C++ sources of "
                               f"pythonfmu's FMI 2 library; pip's --find-links/--index-url settings apply): {tail}")
        data = got.read_bytes()
    if _sha256(data) != digest:
        raise RuntimeError(f"the sdist {name}=={version} from the package index has SHA-256 {_sha256(data)}, "
                           f"not {digest}: not the sources fmubuild was written for")
    part = dest.with_name(f".{dest.name}.{os.getpid()}.part")
    part.write_bytes(data)
    part.replace(dest)
    return data


def _installed(dist, path):
    """A file or folder of an installed distribution (not whatever copy of the
    package a loaded FMU put on sys.path)."""
    try:
        return Path(distribution(dist).locate_file(path))
    except PackageNotFoundError:
        raise RuntimeError(f"{dist} is not installed (pip install '.[tools]')") from None


def _sources(gen, quiet):
    """{path below src/: bytes} of the C++ sources of the FMI ``gen`` library."""
    if gen == 3:
        src = _installed("pythonfmu3", "pythonfmu3/pythonfmu-export/src")
        files = {p.relative_to(src).as_posix(): p.read_bytes() for p in sorted(src.rglob("*"))
                 if p.suffix in (".cpp", ".hpp", ".h")}
        if not files:
            raise RuntimeError(f"{src}: no C++ sources in the installed pythonfmu3")
        return files
    installed = installed_version("pythonfmu")
    if installed != PYTHONFMU_VERSION:
        raise RuntimeError(f"pythonfmu {installed} is installed; fmubuild builds the library of "
                           f"pythonfmu {PYTHONFMU_VERSION} (pip install pythonfmu=={PYTHONFMU_VERSION})")
    prefix = FMI2_SDIST[3]
    files = {}
    with tarfile.open(fileobj=io.BytesIO(_sdist(quiet)), mode="r:gz") as tar:
        for member in tar.getmembers():
            if member.isfile() and member.name.startswith(prefix) and member.name.endswith((".cpp", ".hpp", ".h")):
                files[member.name[len(prefix):]] = tar.extractfile(member).read()
    for path, old, new in FMI2_PATCHES:
        text = files[path].decode()
        if text.count(old) != 1:
            raise RuntimeError(f"{FMI2_SDIST[0]} {FMI2_SDIST[1]}'s {path} does not read as expected: "
                               f"pythonfmu {PYTHONFMU_VERSION}'s change cannot be applied")
        files[path] = text.replace(old, new).encode()
    return files


def _plan(gen, cxx, identity, include, quiet):
    """(cache path, sources, link flags) of the FMI ``gen`` library."""
    sources = _sources(gen, quiet)
    wraps = tuple(f"-Wl,--wrap={name}" for name in _wrapped())
    h = hashlib.sha256()
    for part in (f"fmi{gen}", identity, " ".join(CXXFLAGS), " ".join(CFLAGS), " ".join(LDFLAGS), " ".join(wraps),
                 _EXPORTS[gen], (include / "patchlevel.h").read_text(errors="replace")):
        h.update(part.encode() + b"\0")
    for path in sorted(sources):
        h.update(path.encode() + b"\0" + sources[path] + b"\0")
    h.update(COMPAT.read_bytes())
    return cache_folder() / f"fmi{gen}-{h.hexdigest()[:20]}.so", sources, wraps


def libraries(gens, quiet: bool = False) -> dict:
    """{gen: path} of the compiled FMI ``gen`` (2, 3) libraries, compiling the
    ones not in the cache (their translation units in parallel).

    Parameters
    ----------
    gens : iterable of int
        FMI versions, 2 (pythonfmu) and/or 3 (pythonfmu3).
    quiet : bool
        No progress lines.
    """
    gens = sorted(set(gens))
    if not gens:
        return {}
    cxx = compiler()
    identity = _compiler_identity(cxx)
    include = _python_include()
    plans = {g: _plan(g, cxx, identity, include, quiet) for g in gens}
    out = {g: plan[0] for g, plan in plans.items() if plan[0].is_file()}
    todo = [g for g in gens if g not in out]
    if not todo:
        return out
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fmubuild_lib_") as tmp:
        jobs, objects = [], {}
        cc = shutil.which("cc") or shutil.which("gcc") or cxx
        compat_obj = Path(tmp) / "glibc217.o"
        jobs.append((COMPAT.name, subprocess.Popen([cc, *CFLAGS, "-c", str(COMPAT), "-o", str(compat_obj)],
                                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)))
        for g in todo:
            src = Path(tmp) / f"fmi{g}"
            for rel, data in plans[g][1].items():
                (src / rel).parent.mkdir(parents=True, exist_ok=True)
                (src / rel).write_bytes(data)
            objects[g] = []
            for unit in _UNITS[g]:
                obj = src / (unit.replace("/", "_") + ".o")
                objects[g].append(obj)
                cmd = [cxx, *CXXFLAGS, "-I", str(include), "-I", str(src), "-c", str(src / unit), "-o", str(obj)]
                jobs.append((f"FMI {g} {unit}", subprocess.Popen(cmd, stdout=subprocess.PIPE,
                                                                  stderr=subprocess.STDOUT, text=True)))
        failures = []
        for what, proc in jobs:
            log, _ = proc.communicate()
            if proc.returncode != 0:
                failures.append(f"compiling {what} failed:\n{log.strip()}")
        if failures:
            raise RuntimeError("\n".join(failures))
        for g in todo:
            lib, _, wraps = plans[g]
            script = Path(tmp) / f"exports{g}.map"
            script.write_text(f"{{ global: {_EXPORTS[g]}; finalizePythonInterpreter; local: *; }};\n")
            built = Path(tmp) / f"fmi{g}.so"
            cmd = [cxx, *map(str, objects[g]), str(compat_obj), *LDFLAGS, *wraps,
                   f"-Wl,--version-script={script}", "-o", str(built)]
            proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"linking pythonfmu's FMI {g} library failed:\n{proc.stdout.strip()}")
            data = built.read_bytes()
            problems = floor_problems(data)
            if problems:
                raise RuntimeError(f"pythonfmu's FMI {g} library as compiled here is above the platform floor: "
                                   + "; ".join(problems) + f" (add the functions to {COMPAT})")
            part = lib.with_name(f".{lib.name}.{os.getpid()}.part")
            part.write_bytes(data)
            part.replace(lib)
            out[g] = lib
    if not quiet:
        print(f"fmubuild: compiled pythonfmu's FMI {' and '.join(map(str, todo))} "
              f"librar{'ies' if len(todo) > 1 else 'y'} from source "
              f"({time.perf_counter() - t0:.1f} s; cached in {cache_folder()})")
    return out


def library(gen: int, quiet: bool = False) -> Path:
    """The compiled FMI ``gen`` (2 or 3) library (see :func:`libraries`)."""
    return libraries([gen], quiet)[gen]


def _version_key(version):
    return tuple(int(x) for x in re.findall(r"\d+", version))


def floor_problems(data: bytes) -> list:
    """Why a Linux library does not load on every x86_64 glibc >= 2.17 system
    without a libstdc++: glibc symbol versions above 2.17 or libgcc_s versions
    above GCC 4.8 (with the symbols), libstdc++ (GLIBCXX_/CXXABI_) versions,
    needed libraries other than glibc's and libgcc_s; [] when it does.

    Parameters
    ----------
    data : bytes
        The library's bytes.
    """
    problems = []
    for (file, version), symbols in sorted(elf.version_needs(data).items()):
        prefix, _, number = version.rpartition("_")
        floor = {"GLIBC": GLIBC_FLOOR, "GCC": GCC_FLOOR}.get(prefix)
        if floor is not None and _version_key(number) > floor:
            problems.append(f"{version} ({', '.join(sorted(symbols)) or 'no symbol'})")
        elif prefix in ("GLIBCXX", "CXXABI"):
            problems.append(f"{version} of {file} ({len(symbols)} symbols)")
    extra = [n for n in elf.needed(data) if n not in HOST_LIBRARIES]
    if extra:
        problems.append(f"needs {', '.join(extra)}")
    return problems


def requirements(data: bytes) -> str:
    """The newest symbol version a Linux library needs per provider, as text,
    glibc first, e.g. ``"GLIBC 2.14, GCC 4.2.0"``."""
    best = {}
    for _, version in elf.version_needs(data):
        prefix, _, number = version.rpartition("_")
        if prefix and _version_key(number) > best.get(prefix, ((),))[0]:
            best[prefix] = (_version_key(number), number)
    return ", ".join(f"{k} {v[1]}" for k, v in sorted(best.items(), key=lambda kv: (kv[0] != "GLIBC", kv[0])))
