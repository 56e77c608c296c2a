"""Just-in-time compilation of the physics kernels, and the array type.

Every kernel of the core is plain Python arithmetic on floats and arrays,
decorated with :func:`kernel`.  With numba the kernels are compiled and
cached; without it they run as ordinary Python and give the same numbers
(IEEE double arithmetic either way), only slower.  Without numpy the core
still runs (the FMU path of a host whose Python has no numpy): :data:`np` is
then :class:`ListNumpy`, a few array constructors over Python lists.

When numba is used (``HYDROSERVO_JIT``):

- ``on`` (the default outside an FMU): compile every kernel (cached);
- ``cached`` (the default inside an unzipped FMU, where ``resources/`` holds
  this package): compile only when the cache of this core is warm, so that a
  first doStep never waits for the compiler; with a cold cache the kernels
  run as plain Python and a background process warms the cache (once; set
  ``HYDROSERVO_JIT_WARM=0`` to not start it), so the next process uses numba;
- ``off`` (or ``HYDROSERVO_NO_JIT=1``): plain Python.

The cache is per user and outside the FMU, keyed by a hash of the core's
kernel modules: ``$HYDROSERVO_CACHE_DIR``, else ``$XDG_CACHE_HOME/hydroservo``,
else ``~/.cache/hydroservo`` (else the temp folder), subfolder
``numba-<hash>``.  numba's own cache is keyed by the source file's path and
time, which differ at every unzip and miss edits of the kernels a function
calls; a cache locator of this module keys it by the hash instead.
"""
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["kernel", "parallel_kernel", "prange", "np", "zeros", "HAVE_NUMBA", "HAVE_NUMPY",
           "JIT", "CACHE_DIR", "CORE_HASH", "warm", "in_fmu"]

_HERE = Path(__file__).resolve().parent

# --- arrays -------------------------------------------------------------------------
try:  # pragma: no cover - depends on the installation
    if os.environ.get("HYDROSERVO_NO_NUMPY"):
        raise ImportError("disabled by HYDROSERVO_NO_NUMPY")
    import numpy as _numpy
    HAVE_NUMPY = True
except ImportError:  # pragma: no cover
    _numpy = None
    HAVE_NUMPY = False


class ListNumpy:
    """The few numpy constructors the core's FMU path uses, over lists.

    ``zeros``/``empty`` (1-d, or 2-d as a list of rows), ``full``, ``array``
    and ``asarray`` (float copies), ``round`` (half to even, as numpy), and
    ``abs``/``diff`` on sequences.  Arithmetic stays Python float arithmetic:
    the same IEEE doubles as numpy's float64.
    """

    float64 = float

    @staticmethod
    def zeros(shape, dtype=float):
        if isinstance(shape, tuple):
            if len(shape) == 1:
                shape = shape[0]
            else:
                rows, cols = shape
                return [[dtype(0)] * cols for _ in range(rows)]
        return [dtype(0)] * int(shape)

    empty = zeros

    @staticmethod
    def full(n, value):
        return [float(value)] * int(n)

    @staticmethod
    def array(seq, dtype=float):
        return [dtype(x) for x in seq]

    asarray = array

    @staticmethod
    def round(x):
        return float(round(x))

    @staticmethod
    def abs(seq):
        return [abs(x) for x in seq]

    @staticmethod
    def diff(seq):
        return [b - a for a, b in zip(seq, seq[1:])]


#: numpy, or :class:`ListNumpy` when numpy is not importable.
np = _numpy if HAVE_NUMPY else ListNumpy


def zeros(n):
    """A float array of n zeros (a list without numpy)."""
    return np.zeros(n)


# --- numba ----------------------------------------------------------------------------
def in_fmu():
    """True when this package runs from an unzipped FMU (``resources/hydroservo``)."""
    res = _HERE.parent
    return res.name == "resources" and (res / "BUILD_DIGEST.txt").is_file()


def _core_hash():
    digest = hashlib.sha1()
    for path in sorted(_HERE.glob("*.py")):
        text = path.read_bytes()
        if b"@kernel" in text or b"@parallel_kernel" in text:
            digest.update(path.name.encode())
            digest.update(text)
    return digest.hexdigest()[:16]


CORE_HASH = _core_hash()


def _cache_bases():
    env = os.environ.get("HYDROSERVO_CACHE_DIR")
    if env:
        yield Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        yield Path(xdg) / "hydroservo"
    try:
        yield Path.home() / ".cache" / "hydroservo"
    except (RuntimeError, KeyError):  # no home directory
        pass
    uid = getattr(os, "getuid", lambda: "user")()
    yield Path(tempfile.gettempdir()) / f"hydroservo-cache-{uid}"


def _cache_dir():
    name = f"numba-{CORE_HASH}"
    for base in _cache_bases():
        try:
            probe = base / name
            probe.mkdir(parents=True, exist_ok=True)
            if os.access(probe, os.W_OK):
                return str(probe)
        except OSError:
            continue
    return None


_WARM_MARK = "WARM"


def _policy():
    if os.environ.get("HYDROSERVO_NO_JIT"):
        return "off"
    p = os.environ.get("HYDROSERVO_JIT", "").strip().lower()
    if p in ("0", "off", "no", "false"):
        return "off"
    if p in ("1", "on", "yes", "true"):
        return "on"
    if p == "cached":
        return "cached"
    return "cached" if in_fmu() else "on"


_numba = None
CACHE_DIR = None
JIT = _policy()
if JIT != "off":
    try:  # pragma: no cover - depends on the installation
        import numba as _numba
    except ImportError:  # pragma: no cover
        _numba = None
HAVE_NUMBA = _numba is not None and HAVE_NUMPY
if HAVE_NUMBA:
    CACHE_DIR = _cache_dir()
    if JIT == "cached" and (CACHE_DIR is None or not (Path(CACHE_DIR) / _WARM_MARK).is_file()):
        _COLD = True
    else:
        _COLD = False
else:
    _COLD = False
#: True when the kernels are compiled (numba importable, policy allows it).
COMPILED = HAVE_NUMBA and not _COLD


def _install_locator():
    """Key numba's cache of this package's kernels by CORE_HASH, in CACHE_DIR."""
    try:
        from numba.core import caching
    except ImportError:  # pragma: no cover
        return False
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    base = getattr(caching, "_CacheLocator", None)
    if impl is None or base is None:  # pragma: no cover - numba internals changed
        return False

    class HashLocator(base):
        def __init__(self, py_file):
            self._stem = Path(py_file).stem

        def get_cache_path(self):
            return CACHE_DIR

        def get_source_stamp(self):
            return CORE_HASH

        def get_disambiguator(self):
            return self._stem

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                if Path(py_file).resolve().parent != _HERE:
                    return None
            except OSError:
                return None
            return cls(py_file)

    if not any(getattr(c, "__name__", "") == "HashLocator" for c in impl._locator_classes):
        impl._locator_classes.insert(0, HashLocator)
    return True


_CACHE_OK = COMPILED and CACHE_DIR is not None and _install_locator()


def _compile(fn, **options):
    return _numba.njit(cache=_CACHE_OK, error_model="numpy", **options)(fn)


def kernel(fn):
    """Compile ``fn`` in nopython mode (cached) when numba is used."""
    return _compile(fn) if COMPILED else fn


def parallel_kernel(fn):
    """Like :func:`kernel`, with ``prange`` loops run on all cores."""
    return _compile(fn, parallel=True) if COMPILED else fn


if COMPILED:
    prange = _numba.prange
else:  # pragma: no cover
    prange = range


def warm():
    """Compile (into the cache) every kernel an FMU calls, then mark the
    cache warm.  Run in a fresh process with ``HYDROSERVO_JIT=on``."""
    if not COMPILED:
        return False
    from . import closed_loop, controller, friction, plant, trajectory
    from .rig import nominal_rig
    rig = nominal_rig()
    P = rig.plant_vector()
    pl = plant.Plant(P, Ts=rig.Ts)
    pl.step(0.1)
    pl.outputs()
    y = pl.y
    dy = np.zeros(len(y))
    plant.rhs(y, 1, 0.1, pl.P, dy)
    plant.fluid_force(y, pl.P)
    friction.stick_band(float(y[0]), pl.P)
    friction.mode_at_rest(0.0, float(y[0]), pl.P)
    closed_loop.quantise(0.1, 1e-3)
    Pc = controller.controller_vector(rig)
    cs = controller.new_state()
    controller.control(0.1, 1e6, 1e6, np.zeros(7), Pc, cs)
    Pt = trajectory.sine(0.1, 0.01, 1.0)
    trajectory.evaluate(0.0, Pt, np.zeros(trajectory.N_OUT))
    (Path(CACHE_DIR) / _WARM_MARK).write_text(f"{CORE_HASH} {time.time():.0f}\n")
    return True


def _start_warming():
    """Start one background process that warms the cache (cold cache, FMU)."""
    if os.environ.get("HYDROSERVO_JIT_WARM", "1") in ("0", "off", "no") or CACHE_DIR is None:
        return
    lock = Path(CACHE_DIR) / "WARMING"
    try:
        if lock.exists() and time.time() - lock.stat().st_mtime < 600:
            return  # another process is at it
        lock.write_text(str(os.getpid()))
    except OSError:
        return
    exe = None
    ver = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    for cand in (sys.executable, os.path.join(sys.base_exec_prefix, "bin", ver),
                 os.path.join(sys.base_exec_prefix, "bin", "python3")):
        if cand and os.path.basename(cand).startswith("python") and os.access(cand, os.X_OK):
            exe = cand
            break
    if exe is None:
        lock.unlink(missing_ok=True)
        return
    import shutil
    import subprocess
    # the warm-up runs on a copy of this package: the FMU's unzipped folder
    # may be gone before it has finished (fmpy deletes it after a run)
    core = Path(CACHE_DIR) / "core"
    try:
        tmp = Path(CACHE_DIR) / f"core.{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(_HERE, tmp / "hydroservo",
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        shutil.rmtree(core, ignore_errors=True)
        tmp.rename(core)
    except OSError:
        lock.unlink(missing_ok=True)
        return
    env = dict(os.environ, HYDROSERVO_JIT="on", HYDROSERVO_JIT_WARM="0",
               PYTHONPATH=os.pathsep.join([str(core)] + [p for p in sys.path
                                                         if p and Path(p) != _HERE.parent]))
    code = ("import os, hydroservo.jit as j\n"
            "try:\n    j.warm()\nfinally:\n"
            f"    try: os.remove({str(lock)!r})\n"
            "    except OSError: pass\n")
    try:
        subprocess.Popen([exe, "-c", code], env=env, stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True, close_fds=True)
    except OSError:
        pass


if _COLD:
    _start_warming()
