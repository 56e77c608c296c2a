"""Build a controller or plant FMU from a user's pythonfmu script.

    python examples/build_fmu.py examples/pi_controller/PIController.py [--out build/examples]

The same machinery as the bench's own FMUs (``python build_fmus.py --script
SCRIPT``, the package fmubuild): the status shim (the FMU finds libpython
itself, errors are statuses with messages), the model-description fixes,
documentation/index.html and fmpy's validation.  The build runs in a child
process so that no FMU code is loaded into the caller.  The FMU is named after
the script's class (the file name by convention).  Returns / prints the path
of the .fmu.
"""
import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "build" / "examples"


def build(script, out=DEFAULT_OUT) -> Path:
    """Build ``script`` into ``out``; the path of the FMU.

    Parameters
    ----------
    script : path
        A pythonfmu script whose class has the file's name.
    out : path
        The output folder.
    """
    import fmubuild
    script, out = Path(script).resolve(), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    problems = fmubuild.build(out=out, quiet=True, scripts=[script])
    fmu = out / f"{script.stem}.fmu"
    if problems.get(script.stem) or not fmu.is_file():
        raise RuntimeError(f"build of {script} failed: {problems.get(script.stem, 'no FMU written')}")
    return fmu


def main(argv=None) -> int:
    """Command line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("script")
    p.add_argument("--out", default=str(DEFAULT_OUT))
    a = p.parse_args(argv)
    print(build(a.script, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
