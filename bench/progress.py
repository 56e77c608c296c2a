"""Progress on stderr for long commands: one elapsed/ETA line (tqdm), and notes.

Results go to stdout; everything here goes to stderr, so ``cmd > result.txt``
keeps only results.  The command line sets the verbosity once from
``-q``/``-v`` (:func:`set_verbosity`); library code just opens a
:class:`Progress` or calls :func:`note`.

Usage::

    from bench.progress import Progress, note

    with Progress(total=len(cases), desc="sweep", unit="case") as bar:
        for c in cases:
            ...
            bar.update()              # or bar.update(n), bar.set_postfix(failed=3)
    note("wrote report.md")           # a line on stderr unless -q

A bar appears only after ``delay`` seconds (default 5 s, so short commands
print nothing), shows elapsed time, rate and ETA when ``total`` is known
(elapsed only otherwise), and is off with ``-q``, with ``enabled=False`` or
when ``BENCH_PROGRESS=0`` is in the environment (``BENCH_PROGRESS_DELAY=S``
changes the delay, e.g. 0 in tests).
"""
from __future__ import annotations

import os
import sys
from typing import Any

__all__ = ["Progress", "note", "set_verbosity", "verbosity", "DEFAULT_DELAY"]

#: Seconds before a bar appears.
DEFAULT_DELAY = 5.0
_level = 0


def set_verbosity(level: int) -> None:
    """Set the verbosity: -1 quiet (no progress, no notes), 0 normal, 1 verbose.

    Parameters
    ----------
    level : int
        ``-q`` gives -1, ``-v`` gives 1 (``-vv`` 2 ...).
    """
    global _level
    _level = int(level)


def verbosity() -> int:
    """The level set by :func:`set_verbosity` (0 by default).

    Returns
    -------
    int
        -1 quiet, 0 normal, >= 1 verbose.
    """
    return _level


def note(message: str, level: int = 0) -> None:
    """Print a line on stderr when the verbosity is at least ``level``.

    Parameters
    ----------
    message : str
        The line.
    level : int
        0: shown unless ``-q``; 1: shown only with ``-v``.
    """
    if _level >= level:
        print(message, file=sys.stderr, flush=True)


class Progress:
    """An elapsed/ETA progress line on stderr (a thin wrapper of ``tqdm``).

    Parameters
    ----------
    total : int or float, optional
        Units of work; None for an open-ended count (elapsed only).
    desc : str
        Label in front of the bar.
    unit : str
        Name of one unit ("case", "s", "run").
    enabled : bool, optional
        False: no output at all.  Default: on unless ``-q`` or
        ``BENCH_PROGRESS=0``.
    delay : float
        Seconds before the line first appears.
    """

    def __init__(self, total: float | None = None, desc: str = "", unit: str = "it",
                 enabled: bool | None = None, delay: float = DEFAULT_DELAY) -> None:
        if enabled is None or enabled:
            enabled = _level >= 0 and os.environ.get("BENCH_PROGRESS", "1") != "0"
        self._bar = None
        delay = float(os.environ.get("BENCH_PROGRESS_DELAY", delay))
        if enabled:
            from tqdm import tqdm
            self._bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, delay=delay,
                             dynamic_ncols=True, mininterval=0.5, leave=False)

    def update(self, n: float = 1) -> None:
        """Count ``n`` more units done."""
        if self._bar is not None:
            self._bar.update(n)

    def set_postfix(self, **values: Any) -> None:
        """Show ``key=value`` items after the bar (e.g. ``failed=2``)."""
        if self._bar is not None:
            self._bar.set_postfix(values, refresh=False)

    def close(self) -> None:
        """Remove the line."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
