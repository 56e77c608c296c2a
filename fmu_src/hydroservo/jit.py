"""Just-in-time compilation of the physics kernels.

Every kernel of the core is plain Python arithmetic on floats and numpy
arrays, decorated with :func:`kernel`.  With numba installed the kernels are
compiled and cached; without it they run as ordinary Python and give the
same numbers, only slower.  Set ``HYDROSERVO_NO_JIT=1`` to force the
pure-Python path (useful for debugging).

numba's own cache is invalidated only when the file defining a function
changes, not when a kernel it calls (in another module) does.  So the cache
lives in a directory named after a hash of all the core's modules that
define kernels: any edit to one of them gives a fresh cache.
"""
import hashlib
import os
import tempfile
from pathlib import Path

try:  # pragma: no cover - depends on the installation
    if os.environ.get("HYDROSERVO_NO_JIT"):
        raise ImportError("disabled by HYDROSERVO_NO_JIT")
    import numba as _numba
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    _numba = None
    HAVE_NUMBA = False

_HERE = Path(__file__).parent


def _cache_dir():
    digest = hashlib.sha1()
    for path in sorted(_HERE.glob("*.py")):
        text = path.read_bytes()
        if b"@kernel" in text or b"@parallel_kernel" in text:
            digest.update(path.name.encode())
            digest.update(text)
    name = f"numba-{digest.hexdigest()[:16]}"
    for base in (_HERE / "__pycache__", Path(tempfile.gettempdir()) / "hydroservo-cache"):
        try:
            base.mkdir(parents=True, exist_ok=True)
            probe = base / name
            probe.mkdir(exist_ok=True)
            if os.access(probe, os.W_OK):
                return str(probe)
        except OSError:
            continue
    return None


CACHE_DIR = _cache_dir() if HAVE_NUMBA else None


def _compile(fn, **options):
    old = _numba.config.CACHE_DIR
    if CACHE_DIR is not None:
        _numba.config.CACHE_DIR = CACHE_DIR
    try:
        return _numba.njit(cache=CACHE_DIR is not None, error_model="numpy", **options)(fn)
    finally:
        _numba.config.CACHE_DIR = old


def kernel(fn):
    """Compile ``fn`` in nopython mode (cached) when numba is available."""
    return _compile(fn) if HAVE_NUMBA else fn


def parallel_kernel(fn):
    """Like :func:`kernel`, with ``prange`` loops run on all cores."""
    return _compile(fn, parallel=True) if HAVE_NUMBA else fn


if HAVE_NUMBA:
    prange = _numba.prange
else:  # pragma: no cover
    prange = range
