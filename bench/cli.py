"""``python -m bench COMMAND`` (or ``hydroservo-bench COMMAND``): a thin layer over the library.

Every command lives in its own module under :mod:`bench.commands`, which
defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args)``
(returning an exit status).  Modules are discovered, so a new command is a
new file.

Conventions shared by every command (the common parent parser here):

- ``-q``/``--quiet`` and ``-v``/``--verbose`` (repeatable) set the verbosity
  of :mod:`bench.progress`: progress lines and notes go to stderr, results
  to stdout;
- ``--out`` is a directory (each command documents its default);
- user mistakes and unusable output locations
  (:class:`hydroservo.errors.BenchError`, and OSErrors naming a file such as
  a full or read-only disk) become one line ``error: ...`` on stderr and exit
  status 2; anything else is a bug and keeps its traceback;
- numbers in messages print as plain numbers (``1.0``, never
  ``np.float64(1.0)``);
- SIGINT and SIGTERM are alike (:func:`bench.progress.catch_signals`): the
  command stops, its cleanup runs (no half output, no temporary folder),
  and one line ``interrupted`` (exit 130) or ``terminated`` (exit 143).

The trace format is described in docs/FORMAT.md.
"""
from __future__ import annotations

import argparse
import errno
import importlib
import pkgutil
import re
import sys

from hydroservo.errors import BenchError

from . import __version__, commands

__all__ = ["build_parser", "main", "format_error", "FORMAT_DOC"]

#: Where the trace format is described (in the repository).
FORMAT_DOC = "docs/FORMAT.md"
#: OSErrors that are about the user's files or disk rather than a bug.
_USER_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EXDEV, errno.EISDIR,
                errno.ENOTDIR, errno.EEXIST, errno.ENOENT, errno.EDQUOT, errno.ENAMETOOLONG,
                errno.EFBIG}
_NP_REPR = re.compile(r"\bnp\.(?:float|int|uint|complex|bool|str|bytes)\w*\(([^()]*)\)")


def _command_modules():
    mods = []
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"{commands.__name__}.{info.name}"))
    return mods


def _common() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("output")
    g.add_argument("-q", "--quiet", action="store_true",
                   help="no progress lines or notes on stderr (results still go to stdout)")
    g.add_argument("-v", "--verbose", action="count", default=0,
                   help="more detail (repeatable)")
    return common


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command.

    Returns
    -------
    argparse.ArgumentParser
        With one sub-parser per module of :mod:`bench.commands`, each with
        the common ``-q``/``-v`` options.
    """
    parser = argparse.ArgumentParser(
        prog="python -m bench",
        description="FMI test bench for hydraulic servo control (Sohl & Bobrow 1999). "
                    "Also installed as the command 'hydroservo-bench'.",
        epilog=f"Trace files (CSV + JSON sidecar): {FORMAT_DOC}. "
               "Each COMMAND has --help.")
    parser.add_argument("--version", action="version", version=f"hydroservo-bench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in _command_modules():
        # a parent per command: "resolve" edits the parent's actions when a command
        # defines one of the options itself
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP, parents=[_common()],
                           conflict_handler="resolve")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def format_error(exc: BaseException) -> str:
    """The one line shown for a user error: numpy scalar reprs become plain numbers.

    Parameters
    ----------
    exc : BaseException
        A :class:`BenchError` or an OSError about a user's file.

    Returns
    -------
    str
        ``error: ...`` on one line.
    """
    if isinstance(exc, OSError) and not isinstance(exc, BenchError):
        where = exc.filename if exc.filename is not None else ""
        if exc.filename2 is not None:
            where = f"{where} -> {exc.filename2}"
        reason = (exc.strerror or str(exc)).lower()
        text = f"{where}: {reason}" if where else reason
    else:
        text = str(exc)
    prev = None
    while prev != text:  # nested reprs: np.float64(np.float64(1)) cannot occur, but lists can
        prev, text = text, _NP_REPR.sub(r"\1", text)
    text = " ".join(text.split())
    return f"error: {text}"


def _set_numpy_printing() -> dict | None:
    try:
        import numpy as np
        old = np.get_printoptions()
        np.set_printoptions(legacy="1.25")  # repr(np.float64(1.0)) == '1.0' in messages
        return old
    except (ImportError, TypeError, ValueError):  # pragma: no cover - numpy < 2
        return None


def _restore_numpy_printing(old: dict | None) -> None:
    if old is not None:
        import numpy as np
        np.set_printoptions(**old)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """Python warnings as one line each on stderr (none with -q; the location with -v)."""
    from bench.progress import verbosity
    if verbosity() < 0:
        return
    text = _NP_REPR.sub(r"\1", " ".join(str(message).split()))
    where = f" ({category.__name__} at {filename}:{lineno})" if verbosity() > 0 else ""
    print(f"warning: {text}{where}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    """Run one command.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 success, 1 a check failed, 2 a user error, 130
        interrupted (SIGINT), 143 terminated (SIGTERM); either prints one line.
    """
    import warnings

    from bench.progress import catch_signals, interrupt_status, set_verbosity
    shown = warnings.showwarning
    printing = None
    try:
        with catch_signals():   # from here on SIGINT and SIGTERM print one line
            parser = build_parser()
            args = parser.parse_args(argv)
            quiet = getattr(args, "quiet", False)
            set_verbosity(-1 if quiet is True else min(int(getattr(args, "verbose", 0) or 0), 3))
            printing = _set_numpy_printing()
            warnings.showwarning = _show_warning
            status = args._run(args)
    except BenchError as exc:
        print(format_error(exc), file=sys.stderr)
        return 2
    except BrokenPipeError:  # `bench list | head`: the reader left; not an error of ours
        import os
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except OSError as exc:
        if exc.errno in _USER_ERRNOS and (exc.filename is not None or exc.errno in
                                          (errno.ENOSPC, errno.EROFS, errno.EDQUOT)):
            print(format_error(exc), file=sys.stderr)
            return 2
        raise
    except KeyboardInterrupt as exc:   # SIGINT, or SIGTERM (bench.progress.Terminated)
        message, code = interrupt_status(exc)
        print(message, file=sys.stderr)
        return code
    finally:
        warnings.showwarning = shown
        set_verbosity(0)
        _restore_numpy_printing(printing)
    return 0 if status is None else int(status)
