#!/usr/bin/env bash
# One-command set-up on Debian 12 (as root): installs what is missing, then runs
#   ./bootstrap.sh demo   -> the main demo (writes results/)
#   ./bootstrap.sh test   -> the test suite
# Idempotent: a second run only checks and goes straight to the demo or the tests.
set -euo pipefail
cd "$(dirname "$0")"

DEBIAN_PACKAGES=(python3-dolfinx python3-petsc4py python3-mpi4py python3-gmsh python3-numba
                 python3-meshio python3-pytest python3-matplotlib python3-scipy python3-venv
                 python3-setuptools python3-wheel python3-pip python3-nbclient python3-nbformat
                 python3-ipykernel python3-h5py-mpi openmpi-bin python3-vtk9 xvfb lammps)
# into .venv, without their dependencies vtk / h5py (Debian's, .ci/pypi.sh): SurfaceTopography: the
# newest release that runs on numpy 1.24 (Debian 12); pyvista 0.44: VTK >= 9.0 and < 9.4 (Debian 12
# has 9.1, Debian 13 9.3), numpy >= 1.21 (1.24 here, 2.2 on Debian 13)
PYPI_PACKAGES=(SurfaceTopography==1.18.2 pyvista==0.44.2)
SYS_PY=/usr/bin/python3
VENV=.venv

missing=()
for p in "${DEBIAN_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
    echo "bootstrap: installing Debian packages: ${missing[*]}"
    [ "$(id -u)" -eq 0 ] || { echo "bootstrap: run as root to install ${missing[*]}" >&2; exit 2; }
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

stamp="$VENV/.hybrid-installed"
if [ ! -x "$VENV/bin/python" ]; then
    echo "bootstrap: creating $VENV (system site packages: Debian's DOLFINx, numpy, numba)"
    "$SYS_PY" -m venv --system-site-packages "$VENV"
fi
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    "$SYS_PY" -c "import numpy; print(f'numpy=={numpy.__version__}')" > "$VENV/constraints.txt"
    "$VENV/bin/python" -m pip install -q --no-build-isolation --no-deps -c "$VENV/constraints.txt" -e . \
        || { echo "bootstrap: pip install -e . failed" >&2; exit 1; }
    touch "$stamp"
fi
if ! "$VENV/bin/python" -c "import dolfinx, SurfaceTopography.Generation, vtkmodules, pyvista" 2>/dev/null; then
    echo "bootstrap: installing ${PYPI_PACKAGES[*]} from the package index of this machine's pip configuration"
    .ci/pypi.sh "$VENV/bin/python" "$SYS_PY" "${PYPI_PACKAGES[@]}"
fi
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
PY="$VENV/bin/python"

case "${1:-}" in
    demo) shift; exec "$PY" demos/lamb_hybrid.py "$@" ;;
    test) shift; exec "$PY" -m pytest -q --durations=25 tests "$@" ;;
    *) echo "usage: $0 demo|test [args]" >&2; exit 2 ;;
esac
