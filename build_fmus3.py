#!/usr/bin/env python3
"""Build only the FMI 3.0 plant FMUs (HydraulicPlant3, HydraulicPlantME).

    python build_fmus3.py [--out DIR] [--if-stale] [-q] [MODEL ...]

The same as ``python build_fmus.py HydraulicPlant3 HydraulicPlantME``
(:mod:`fmubuild`, which builds both FMI generations).
"""
import sys
from pathlib import Path

try:
    import fmubuild  # noqa: F401
except ImportError:  # a checkout without the editable install
    sys.path.insert(0, str(Path(__file__).resolve().parent / "fmu_src"))
    import fmubuild  # noqa: F401

from fmubuild import FMI3_MODELS, built_digest, is_fresh, source_digest  # noqa: F401,E402
from fmubuild.__main__ import main as _main  # noqa: E402

MODELS = FMI3_MODELS


def build(models=MODELS, out=fmubuild.DEFAULT_OUT, quiet=False, if_stale=False):
    """Build FMI 3.0 FMUs (fmubuild.build)."""
    return fmubuild.build(models, out, quiet, if_stale)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if not [a for a in argv if not a.startswith("-") and a not in _option_values(argv)]:
        argv += list(MODELS)
    return _main(argv)


def _option_values(argv):
    return {argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--out"}


if __name__ == "__main__":
    sys.exit(main())
