"""``python -m bench COMMAND``: a thin layer over the bench's library functions.

Every command lives in its own module under :mod:`bench.commands`, which
defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args)``
(returning an exit status).  Modules are discovered, so a new command is a
new file.  User mistakes (:class:`hydroservo.errors.BenchError`) become one
line on stderr and exit status 2; anything else is a bug and keeps its
traceback.
"""
import argparse
import importlib
import pkgutil
import sys

from hydroservo.errors import BenchError

from . import commands


def _command_modules():
    mods = []
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"{commands.__name__}.{info.name}"))
    return mods


def build_parser():
    parser = argparse.ArgumentParser(
        prog="python -m bench",
        description="FMI test bench for hydraulic servo control (Sohl & Bobrow 1999).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args._run(args)
    except BenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0 if status is None else int(status)
