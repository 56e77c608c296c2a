#!/usr/bin/env bash
# Everything the test suite needs beyond `pip install -e ".[test]"`: Debian's
# libtbb12 (Ecos), and the third-party reference implementations of
# ../shared/interop built from source: fmusim and fmi4c (FMI importers), the
# two DCPLib peers (xmaster, xslave) and OMSimulator (OpenModelica's SSP engine:
# its command line and Python package).  They are built once into
# ${HYDROSERVO_INTEROP:-~/.cache/hydroservo-interop} and reused (OMSimulator's
# build is the longest: about 3.5 min on 2 cores; the others 1-2 min each).
#
#   bash tools/install-test-tools.sh        # from the repository root, as root (apt-get)
#
# The interop tests find the tools there (tests/interop.py); with
# ../shared/interop present they fail, not skip, when a tool is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${HYDROSERVO_INTEROP:-$HOME/.cache/hydroservo-interop}"
SHARED="$(cd .. && pwd)/shared/interop"
SUDO=""
[ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo"

# libtbb12: Ecos.  python3 + libpython3.11: the plain Debian CPython (no numpy)
# that the FMU host tests run the FMUs under, with env -i.  mingw-w64: the
# win64 shims (built, not run).  binutils: objdump for the glibc-floor check.
# python3-lxml: OMSimulator's Python package, run under that same python3.
# g++: build_fmus.py compiles pythonfmu's C++ library (static libstdc++).
need_apt=""
for pkg in libtbb12 python3 libpython3.11 python3-lxml gcc-mingw-w64-x86-64 binutils unzip g++; do
    dpkg -s "$pkg" >/dev/null 2>&1 || need_apt="$need_apt $pkg"
done
if [ -n "$need_apt" ] && command -v apt-get >/dev/null 2>&1; then
    echo "install-test-tools: apt-get install $need_apt"
    $SUDO apt-get update -qq
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $need_apt >/dev/null
fi

if [ -d "$SHARED" ]; then
    mkdir -p "$OUT"
    if [ ! -x "$OUT/importers/fmusim" ] || [ ! -x "$OUT/importers/host" ] || [ ! -x "$OUT/importers/host3" ]; then
        echo "install-test-tools: building fmusim and fmi4c into $OUT/importers"
        $SUDO bash "$SHARED/build-importers.sh" "$OUT/importers"
    else
        echo "install-test-tools: fmusim, fmi4c hosts present in $OUT/importers"
    fi
    if [ ! -x "$OUT/dcp/xmaster" ] || [ ! -x "$OUT/dcp/xslave" ]; then
        echo "install-test-tools: building the DCPLib peers into $OUT/dcp"
        $SUDO bash "$SHARED/dcp/build.sh" "$OUT/dcp"
    else
        echo "install-test-tools: DCPLib peers present in $OUT/dcp"
    fi
    if [ ! -x "$OUT/omsimulator/bin/OMSimulator" ]; then
        echo "install-test-tools: building OMSimulator into $OUT/omsimulator"
        $SUDO bash "$SHARED/omsimulator/build.sh" "$OUT/omsimulator"
    else
        echo "install-test-tools: OMSimulator present in $OUT/omsimulator"
    fi
    # the raw-PDU probe is a script: installed beside the peers, so a clone elsewhere finds it too
    $SUDO install -D -m 644 "$SHARED/dcp/probe.py" "$OUT/dcp/probe.py"
else
    echo "install-test-tools: $SHARED not found: fmusim, fmi4c, DCPLib and OMSimulator tests will skip"
fi
