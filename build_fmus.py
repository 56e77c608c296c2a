#!/usr/bin/env python3
"""Build the bench's FMUs into build/fmus/ (a thin entry point of :mod:`fmubuild`).

    python build_fmus.py [--out DIR] [--if-stale] [-q] [MODEL ...]

Without MODEL: the FMI 2.0 co-simulation FMUs (HydraulicPlant,
NonlinearController, LinearController, Trajectory, HydraulicRig) and, when
pythonfmu3 is installed, the FMI 3.0 plants (HydraulicPlant3,
HydraulicPlantME).  ``--if-stale`` rebuilds only FMUs whose recorded source
digest (``resources/BUILD_DIGEST.txt``) differs from the sources.  The steps
and the C shims are in ``fmu_src/fmubuild/`` (``python -m fmubuild`` is the
same command).  Exit status 1 when an FMU has validation problems.

The names ``build``, ``is_fresh``, ``source_digest``, ``built_digest`` are
fmubuild's (for code that still loads this file).
"""
import sys
from pathlib import Path

try:
    import fmubuild  # noqa: F401
except ImportError:  # a checkout without the editable install
    sys.path.insert(0, str(Path(__file__).resolve().parent / "fmu_src"))
    import fmubuild  # noqa: F401

from fmubuild import build, built_digest, is_fresh, source_digest  # noqa: F401,E402
from fmubuild.__main__ import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
