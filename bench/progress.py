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

Interruption: the command line (:func:`bench.cli.main`) takes SIGINT and
SIGTERM alike (:func:`catch_signals`): either raises at once, SIGINT as
KeyboardInterrupt, SIGTERM as :class:`Terminated` (a KeyboardInterrupt, so
every cleanup written for Ctrl-C runs for a kill as well), and is also
remembered.  Code that a KeyboardInterrupt may not reach -- an FMU's Python
code called through its C interface swallows exceptions -- is left by the
next :func:`check_interrupt` of the loop around it, which raises the
remembered signal.
"""
from __future__ import annotations

import os
import signal
import sys
from typing import Any

__all__ = ["Progress", "note", "set_verbosity", "verbosity", "DEFAULT_DELAY", "Terminated",
           "catch_signals", "deferred_signals", "check_interrupt", "interrupt_status"]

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


# --- SIGINT and SIGTERM ---------------------------------------------------------------

class Terminated(KeyboardInterrupt):
    """SIGTERM: raised where SIGINT raises KeyboardInterrupt (exit status 143)."""

    signum = signal.SIGTERM


#: The signal received and not yet raised by :func:`check_interrupt` (None: none).
_received = None


def _on_signal(signum, frame):
    global _received
    _received = signum
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def check_interrupt() -> None:
    """Raise the SIGINT/SIGTERM received since the last check (a loop that runs
    code which may swallow a KeyboardInterrupt calls this once per step)."""
    global _received
    if _received is not None:
        signum, _received = _received, None
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def interrupt_status(exc: BaseException) -> tuple:
    """(message, exit status) of an interruption that has been handled:
    ``interrupted``/130 for SIGINT, ``terminated``/143 for SIGTERM.

    CPython marks the interpreter to end by killing itself with SIGINT when
    a KeyboardInterrupt leaves the ``exec``/``eval`` of a string (dataclasses
    and namedtuples are made so: a Ctrl-C while modules are imported lands
    there), whatever the program did with it -- ``python -m bench`` would
    end with status -2 instead of its own.  The next string ``eval`` clears
    the mark, so it is made here, where the interruption is handled.

    Parameters
    ----------
    exc : BaseException
        The KeyboardInterrupt (or :class:`Terminated`) raised.
    """
    eval("None")  # clears CPython's "die of SIGINT at exit" mark (see above)
    if isinstance(exc, Terminated):
        return "terminated", 128 + int(signal.SIGTERM)
    return "interrupted", 128 + int(signal.SIGINT)


def _record_signal(signum, frame):
    global _received
    _received = signum


class deferred_signals:
    """Context manager: SIGINT and SIGTERM only remembered inside the block (code
    that must not be cut half-way, such as starting a Dask cluster), raised at its
    end; inside :class:`catch_signals` only (elsewhere a no-op)."""

    def __enter__(self) -> deferred_signals:
        self.old = {}
        try:
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is _on_signal:
                    self.old[sig] = signal.signal(sig, _record_signal)
        except ValueError:
            self.old = {}
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self.old.items():
            signal.signal(sig, handler)
        if self.old and exc[0] is None:
            check_interrupt()


class catch_signals:
    """Context manager: SIGINT and SIGTERM raise (see the module docstring); the
    previous handlers come back at the end.  A no-op outside the main thread."""

    def __enter__(self) -> catch_signals:
        global _received
        _received = None
        self.old = {}
        try:
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is not signal.SIG_IGN:   # nohup & co. stay obeyed
                    self.old[sig] = signal.signal(sig, _on_signal)
        except ValueError:   # not the main thread: signals are not ours to take
            self.old = {}
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        global _received
        pending, _received = _received, None
        for sig, handler in self.old.items():
            signal.signal(sig, handler)
        if pending is not None and exc_type is not None and issubclass(exc_type, Exception):
            # the error is what the signal did (an FMU's code turns the KeyboardInterrupt
            # raised inside it into an error status): the news is the interruption
            raise (Terminated() if pending == signal.SIGTERM else KeyboardInterrupt()) from None
