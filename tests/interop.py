"""Where the third-party reference tools of ../shared/interop are, for the tests.

``tools/install-test-tools.sh`` builds them (fmusim, fmi4c, DCPLib's peers,
OMSimulator) into ``$HYDROSERVO_INTEROP``
(default ``~/.cache/hydroservo-interop``).  When ``../shared/interop`` is
beside the checkout (as in CI) a missing tool fails the test instead of
skipping it: a skipped interop test proves nothing.
"""
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
INTEROP_SRC = SHARED / "interop"
INTEROP = Path(os.environ.get("HYDROSERVO_INTEROP", Path.home() / ".cache" / "hydroservo-interop"))

TOOLS = {
    "fmusim": INTEROP / "importers" / "fmusim",
    "host": INTEROP / "importers" / "host",      # fmi4c FMI 2 CS host
    "host3": INTEROP / "importers" / "host3",    # fmi4c FMI 3 CS host
    "xmaster": INTEROP / "dcp" / "xmaster",      # DCPLib master
    "xslave": INTEROP / "dcp" / "xslave",        # DCPLib slave
    "probe": INTEROP / "dcp" / "probe.py",       # raw-PDU probe (a script, installed beside the peers)
    "omsimulator": INTEROP / "omsimulator" / "bin" / "OMSimulator",   # OMSimulator's command line
    # its Python package (libOMSimulator.so inside), beside bin/ in the same build
    "omsimulator-python": INTEROP / "omsimulator" / "python" / "OMSimulator" / "libOMSimulator.so",
}


def tool(name: str) -> Path:
    """The path of interop tool ``name``; fail (shared/ present) or skip (absent) if it is missing."""
    path = TOOLS[name]
    if path.exists():
        return path
    msg = f"{name} not found at {path}: run `bash tools/install-test-tools.sh`"
    if INTEROP_SRC.is_dir() or os.environ.get("CI"):
        pytest.fail(msg)
    pytest.skip(msg)
