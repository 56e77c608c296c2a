#!/usr/bin/env bash
# Install the optional FMI importers the tool tests use (tests/test_ssp.py,
# tests/test_importers.py, tests/test_fmi3.py): the Python packages of the
# `tools` extra and, for Ecos (ecospy), Debian's libtbb12.  Tests skip, with
# the reason, where an importer is missing; this script only adds what it can.
#
#   bash .ci/install-tools.sh          # from the repository root
set -u
cd "$(dirname "$0")/.."

have_tbb() { ldconfig -p 2>/dev/null | grep -q 'libtbb\.so\.12'; }

if ! have_tbb; then
    if command -v apt-get >/dev/null 2>&1; then
        SUDO=""
        [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo"
        echo "install-tools: installing libtbb12 (Ecos needs libtbb.so.12)"
        $SUDO apt-get update -qq || echo "install-tools: apt-get update failed"
        $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libtbb12 \
            || echo "install-tools: could not install libtbb12; the Ecos tests will skip"
    else
        echo "install-tools: no apt-get; install libtbb12 (libtbb.so.12) by hand for Ecos"
    fi
else
    echo "install-tools: libtbb.so.12 present"
fi

PY="${PYTHON:-python}"
# the `tools` extra of pyproject.toml, by name (no reinstall of the project)
"$PY" -m pip install -q "libcosimpy>=0.0.6" "ecospy>=0.7.2" "fmu-manipulation-toolbox>=2.0" \
    "pythonfmu3==0.3.4" \
    || echo "install-tools: pip could not install the tools; their tests will skip"
"$PY" - <<'PY'
for mod in ("libcosimpy.CosimExecution", "ecospy.EcosSimulation", "fmu_manipulation_toolbox",
            "pythonfmu3"):
    try:
        __import__(mod)
        print(f"install-tools: {mod}: ok")
    except Exception as exc:
        print(f"install-tools: {mod}: NOT usable ({type(exc).__name__}: {exc})")
PY
exit 0
