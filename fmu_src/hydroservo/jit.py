"""Just-in-time compilation of the physics kernels.

Every kernel of the core is plain Python arithmetic on floats and numpy
arrays, decorated with :func:`kernel`.  With numba installed the kernels are
compiled (and cached beside the source); without it they run as ordinary
Python and give the same numbers, only slower.  Set ``HYDROSERVO_NO_JIT=1``
to force the pure-Python path (useful for debugging).
"""
import os

try:  # pragma: no cover - depends on the installation
    if os.environ.get("HYDROSERVO_NO_JIT"):
        raise ImportError("disabled by HYDROSERVO_NO_JIT")
    import numba as _numba
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    _numba = None
    HAVE_NUMBA = False


def kernel(fn):
    """Compile ``fn`` in nopython mode (cached) when numba is available."""
    if HAVE_NUMBA:
        return _numba.njit(cache=True, fastmath=False, error_model="numpy")(fn)
    return fn


def parallel_kernel(fn):
    """Like :func:`kernel`, with ``prange`` loops run on all cores."""
    if HAVE_NUMBA:
        return _numba.njit(cache=True, parallel=True, error_model="numpy")(fn)
    return fn


if HAVE_NUMBA:
    prange = _numba.prange
else:  # pragma: no cover
    prange = range
