"""Compilation of the independent emulator's kernels, with a numba cache that cannot go stale.

numba keys a cached function by its own file's time stamp only, so a kernel
would keep calling an old version of a kernel in another file (this package's
plant, or the core's controller and trajectory).  :func:`kernel` compiles
with a cache keyed by a hash of this package's sources and the core's
``hydroservo.jit.CORE_HASH``, kept beside the core's cache.
"""
import hashlib
from pathlib import Path

import numba
from hydroservo import jit as core_jit

_HERE = Path(__file__).resolve().parent


def _source_hash():
    digest = hashlib.sha1(core_jit.CORE_HASH.encode())
    for path in sorted(_HERE.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


SOURCE_HASH = _source_hash()
CACHE_DIR = (str(Path(core_jit.CACHE_DIR).parent / f"independent-emulator-{SOURCE_HASH}")
             if core_jit.CACHE_DIR else None)


def _install_locator():
    from numba.core import caching
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    base = getattr(caching, "_CacheLocator", None)
    if impl is None or base is None or CACHE_DIR is None:  # pragma: no cover - numba internals changed
        return False

    class IndependentEmulatorLocator(base):
        def __init__(self, py_file):
            self._stem = Path(py_file).stem

        def get_cache_path(self):
            return CACHE_DIR

        def get_source_stamp(self):
            return SOURCE_HASH

        def get_disambiguator(self):
            return self._stem

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                return cls(py_file) if Path(py_file).resolve().parent == _HERE else None
            except OSError:
                return None

    if not any(c.__name__ == "IndependentEmulatorLocator" for c in impl._locator_classes):
        impl._locator_classes.insert(0, IndependentEmulatorLocator)
    Path(CACHE_DIR).mkdir(parents=True, exist_ok=True)
    return True


_CACHE_OK = _install_locator()


def kernel(fn):
    """numba.njit with the hash-keyed cache."""
    return numba.njit(cache=_CACHE_OK)(fn)
