"""The memory a run needs, checked before anything is allocated.

A run holds its record in memory: the samples times the columns of every
array a runner keeps (the work bus or the compiled loop's record, the
record handed back, the noise of the sensors, the text of the CSV while it
is written).  Measured peak of ``bench run`` (FMUs and ``--in-process``)
over 1e5 extra samples on this code: 1.3-1.4 KiB a sample, so
:data:`BYTES_PER_SAMPLE` = 1.5 KiB.  :func:`check_samples` refuses a run
whose samples need more than the memory the system has available now
(:func:`available_memory`: MemAvailable, bounded by a cgroup limit and the
address-space rlimit where set), with one line that says how much and what
limit applies -- instead of numpy's "Unable to allocate 61.8 TiB" halfway
through a command.
"""
from __future__ import annotations

import os
from pathlib import Path

from hydroservo.errors import BenchError

__all__ = ["BYTES_PER_SAMPLE", "SizeError", "available_memory", "format_bytes",
           "check_samples", "samples_of"]

#: Memory of one sample of a run, bytes (measured peak of `bench run`, rounded up).
BYTES_PER_SAMPLE = 1536


class SizeError(BenchError):
    """A run larger than the memory it may use."""


def format_bytes(n: float) -> str:
    """``1.5 KiB``, ``61.8 TiB`` ... (binary prefixes, 3 significant digits).

    Parameters
    ----------
    n : float
        A number of bytes.
    """
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if abs(n) < 1024 or unit == "EiB":
            return f"{n:.0f} B" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024.0
    return f"{n:.3g} EiB"  # pragma: no cover


def _meminfo_available() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_available() -> int | None:
    """memory.max - memory.current of this process's cgroup (v2), if limited."""
    try:
        rel = next(line.split(":", 2)[2] for line in
                   Path("/proc/self/cgroup").read_text().splitlines() if line.startswith("0::"))
        d = Path("/sys/fs/cgroup") / rel.strip().lstrip("/")
        limit = (d / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return max(0, int(limit) - int((d / "memory.current").read_text()))
    except (OSError, ValueError, StopIteration, IndexError):
        return None


def _rlimit_available() -> int | None:
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft == resource.RLIM_INFINITY:
            return None
        vm = next(int(line.split()[1]) * 1024 for line in
                  Path("/proc/self/status").read_text().splitlines() if line.startswith("VmSize:"))
        return max(0, soft - vm)
    except (ImportError, OSError, ValueError, StopIteration):
        return None


def available_memory() -> tuple:
    """(bytes, what limits them): the memory a run may use now.

    The smallest of the system's available memory (``MemAvailable`` of
    /proc/meminfo, else the free physical pages), the room left under this
    process's cgroup ``memory.max`` and under its ``RLIMIT_AS``.
    """
    found = []
    avail = _meminfo_available()
    if avail is not None:
        found.append((avail, "available on this machine (MemAvailable)"))
    else:
        try:
            found.append((os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"),
                          "of free physical memory"))
        except (ValueError, OSError, AttributeError):
            pass
    cg = _cgroup_available()
    if cg is not None:
        found.append((cg, "left under this process's cgroup memory.max"))
    rl = _rlimit_available()
    if rl is not None:
        found.append((rl, "left under this process's address-space limit (ulimit -v)"))
    if not found:
        return float("inf"), "no limit known"
    return min(found)


def samples_of(duration: float, rate: float) -> int:
    """Samples of a run of ``duration`` s at ``rate`` Hz, both ends included
    (:meth:`bench.experiment.scenarios.Scenario.n_samples`).

    Parameters
    ----------
    duration : float
        Seconds.
    rate : float
        Hz.
    """
    return int(round(duration * rate)) + 1


def check_samples(n: int, what: str, per_sample: int = BYTES_PER_SAMPLE, copies: int = 1) -> int:
    """Raise :class:`SizeError` unless ``n`` samples fit in the available memory.

    Parameters
    ----------
    n : int
        Samples of the run.
    what : str
        What asks for them, for the message (``--duration 1e+09 s at 500 Hz``).
    per_sample : int
        Bytes of one sample.
    copies : int
        Runs held at once (a batch task of several cases).

    Returns
    -------
    int
        The bytes needed.
    """
    need = float(n) * per_sample * copies
    avail, limit = available_memory()
    if need > avail:
        cases = f" x {copies} runs" if copies > 1 else ""
        raise SizeError(f"{what}: {n} samples{cases} need about {format_bytes(need)} of memory "
                        f"({format_bytes(per_sample)} a sample), more than the "
                        f"{format_bytes(avail)} {limit}; shorten the run or lower the rate")
    return int(need)
