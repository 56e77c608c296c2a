"""Compiling the status shims (c/status_shim2.c, c/status_shim3.c).

linux64 with the system C compiler (``cc``), bound to glibc 2.2.5-era
symbol versions (c/glibc_compat.h) so that the shims load on glibc >= 2.17;
win64 with mingw-w64 (``x86_64-w64-mingw32-gcc``, Debian package
gcc-mingw-w64-x86-64) when it is installed: built, not tested on Windows.
"""
import shutil
import subprocess
from pathlib import Path

from . import elf
from .paths import SHIM_DIR

__all__ = ["compile_shim", "mingw", "shim_sources", "pystate_offset"]

CFLAGS = ["-std=c11", "-O2", "-Wall", "-Wextra", "-Wno-unused-parameter", "-Werror"]
MINGW = "x86_64-w64-mingw32-gcc"


def shim_sources():
    """The C files of the shims (for the source digest)."""
    return sorted(p for p in SHIM_DIR.iterdir() if p.suffix in (".c", ".h"))


def mingw():
    """The mingw-w64 compiler, or None."""
    return shutil.which(MINGW)


def compile_shim(gen: int, out: Path, real_lib: str, include=None, windows: bool = False,
                 pystate=None) -> Path:
    """Compile the status shim of FMI version ``gen`` (2 or 3) into ``out``.

    Parameters
    ----------
    gen : int
        2 (pythonfmu) or 3 (pythonfmu3).
    out : Path
        The shared library to write.
    real_lib : str
        File name of the wrapped pythonfmu library beside the shim.
    include : Path, optional
        Folder of the FMI 3 headers (fmi3Functions.h), for gen 3.
    windows : bool
        Cross-compile a win64 DLL with mingw-w64.
    pystate : int, optional
        Offset of pythonfmu's static ``pyState`` in its library (exit fix).
    """
    src = SHIM_DIR / f"status_shim{gen}.c"
    args = [*CFLAGS, "-shared", f'-DREAL_LIB="{real_lib}"', "-I", str(SHIM_DIR)]
    if include is not None:
        args += ["-I", str(include)]
    if pystate is not None:
        args.append(f"-DPYSTATE_OFFSET={pystate:#x}")
    if windows:
        cc = mingw()
        if cc is None:
            raise RuntimeError(f"{MINGW} not found (Debian: apt-get install gcc-mingw-w64-x86-64)")
        cmd = [cc, *args, "-static-libgcc", "-o", str(out), str(src)]
    else:
        cc = shutil.which("cc") or shutil.which("gcc")
        if cc is None:
            raise RuntimeError("a C compiler (cc) is needed for the status shim")
        cmd = [cc, *args, "-fPIC", "-o", str(out), str(src), "-Wl,--no-as-needed", "-l:libdl.so.2"]
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling {src.name} failed:\n{proc.stdout}")
    return Path(out)


#: pythonfmu's static ``std::shared_ptr<PyState>`` (anonymous namespace, PySlaveInstance.cpp).
PYSTATE_SYMBOL = "_ZN12_GLOBAL__N_17pyStateE"


def pystate_offset(real_lib: bytes):
    """Offset of pythonfmu's ``pyState`` in its library (for the shim's exit fix), or None."""
    sym = elf.symbol(real_lib, PYSTATE_SYMBOL)
    if sym is None or sym[1] != 16:   # a std::shared_ptr is two pointers
        return None
    return sym[0]
