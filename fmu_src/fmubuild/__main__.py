"""python -m fmubuild: build the bench's FMUs (the CLI of build_fmus.py)."""
import argparse
import json
import sys

from . import default_models, have_pythonfmu3, is_fresh
from .paths import DEFAULT_OUT, generation

__all__ = ["main"]

DESCRIPTION = "Build the bench's FMUs (FMI 2.0 co-simulation, FMI 3.0 plants) into build/fmus/."


def _warm_cache(quiet):
    """Compile the core's kernels into the per-user numba cache and mark it warm, so
    that FMUs run on this machine use numba from their first process on."""
    try:
        from hydroservo import jit
        if jit.COMPILED and jit.warm() and not quiet:
            print(f"numba cache warm: {jit.CACHE_DIR}")
    except Exception as exc:  # never fail a build for the cache
        if not quiet:
            print(f"note: numba cache not warmed ({exc!r})")


def main(argv=None) -> int:
    """The command line; returns the exit status (1: validation problems, 2: bad arguments)."""
    ap = argparse.ArgumentParser(prog="build_fmus.py", description=DESCRIPTION)
    ap.add_argument("models", nargs="*", help=f"models to build (default: {' '.join(default_models())})")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default build/fmus)")
    ap.add_argument("--if-stale", action="store_true",
                    help="build only FMUs whose recorded source digest differs from the sources")
    ap.add_argument("--script", action="append", default=[], metavar="MyFmu.py",
                    help="also build a pythonfmu (FMI 2.0) script of your own, e.g. "
                         "examples/pi_controller/PIController.py; repeatable")
    ap.add_argument("-q", "--quiet", action="store_true")
    ap.add_argument("--json", action="store_true",
                    help="print {model: [problems]} as JSON on the last line (for fmubuild.build())")
    args = ap.parse_args(argv)
    models = args.models or ([] if args.script else default_models())
    for m in models:
        try:
            gen = generation(m)
        except KeyError as exc:
            ap.error(str(exc).strip("'\""))
        if gen == 3 and not have_pythonfmu3():
            ap.error(f"{m} is an FMI 3.0 FMU: pythonfmu3 is not installed (pip install '.[tools]')")
    if args.if_stale:
        fresh = [m for m in models if is_fresh(m, args.out)]
        models = [m for m in models if m not in fresh]
        if fresh and not args.quiet:
            print(f"up to date: {', '.join(fresh)}")
    from .build import build_here
    try:
        results = build_here(models, args.out, args.quiet, args.script) if models or args.script else {}
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"build_fmus: error: {exc}", file=sys.stderr)
        return 2
    if models:
        _warm_cache(args.quiet)
    if args.json:
        print(json.dumps(results))
    bad = {m: p for m, p in results.items() if p}
    if bad:
        print(f"build_fmus: validation problems in {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
