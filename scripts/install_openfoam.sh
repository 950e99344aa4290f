#!/usr/bin/env bash
# Install OpenFOAM (Debian/Ubuntu package `openfoam`, v1912 on Debian 12) for the
# cylinder full-order model of dualest (src/dualest/systems/cylinder.py).
#
# Idempotent: does nothing if the solvers are already on PATH.  Run as root
# (CI runs it as root); uses sudo when started by another user and sudo exists.
#
# The binaries land in /usr/bin; dualest sets WM_PROJECT_DIR=/usr/share/openfoam
# for the processes it starts when that variable is not already set.
# Also installs the Python driver foamlib (with its table reader) if missing,
# unless DUALEST_SKIP_PIP=1.
set -euo pipefail

have_openfoam() {
    command -v blockMesh >/dev/null 2>&1 &&
    command -v postProcess >/dev/null 2>&1 &&
    { command -v pimpleFoam >/dev/null 2>&1 || command -v simpleFoam >/dev/null 2>&1; }
}

if have_openfoam; then
    echo "OpenFOAM already installed: $(command -v pimpleFoam || command -v simpleFoam)"
else
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then
        if command -v sudo >/dev/null 2>&1; then
            SUDO="sudo"
        else
            echo "error: need root (or sudo) to run: apt-get install -y openfoam" >&2
            exit 1
        fi
    fi
    if ! command -v apt-get >/dev/null 2>&1; then
        echo "error: apt-get not found; install OpenFOAM (v1912 or later) by other means" >&2
        exit 1
    fi
    export DEBIAN_FRONTEND=noninteractive
    $SUDO apt-get update
    $SUDO apt-get install -y openfoam
    have_openfoam || { echo "error: OpenFOAM solvers still not on PATH after install" >&2; exit 1; }
    echo "OpenFOAM installed: $(command -v pimpleFoam)"
fi

if [ "${DUALEST_SKIP_PIP:-0}" != "1" ]; then
    PY="${PYTHON:-python3}"
    if ! "$PY" -c "import foamlib.postprocessing.table_reader" >/dev/null 2>&1; then
        "$PY" -m pip install "foamlib[postprocessing]>=1.7"
    fi
fi
