#!/usr/bin/env bash
# Install the project's PyPI packages into a venv whose system site packages hold the distribution's
# numpy, h5py and VTK (used by bootstrap.sh and .ci/trixie.sh):
#   .ci/pypi.sh VENV_PYTHON SYSTEM_PYTHON SPEC...
# numpy and h5py are pinned to the system's (constraints file next to the venv): petsc4py/dolfinx
# are built against that numpy, and an h5py wheel brings its own HDF5, which fails in a process
# that has loaded DOLFINx's. Debian ships h5py and VTK (python3-vtk9) under other distribution
# names (no `vtk` dist-info; a `vtk` wheel would put a second VTK next to Debian's), so the specs
# are installed without dependencies and their requirements other than those in EXCLUDED after them.
# The package index is the one of this machine's pip configuration (pip config list).
set -euo pipefail
venv_py=$1 sys_py=$2
shift 2
EXCLUDED="h5py vtk"          # provided by Debian packages: python3-h5py(-mpi), python3-vtk9
constraints="$(dirname "$(dirname "$venv_py")")/constraints.txt"
"$sys_py" -c "import numpy, h5py; print(f'numpy=={numpy.__version__}'); print(f'h5py=={h5py.__version__}')" \
    > "$constraints"
fail() { echo "pypi.sh: pip install $1 failed (pip config: $("$venv_py" -m pip config list 2>/dev/null | tr '\n' ' '))" >&2; exit 1; }
"$venv_py" -m pip uninstall -y -q h5py vtk >/dev/null 2>&1 || true
"$venv_py" -m pip install -q --no-deps "$@" || fail "$*"
mapfile -t deps < <("$venv_py" - "$EXCLUDED" "$@" <<'EOF'
import re, sys
from importlib.metadata import requires
excluded = set(sys.argv[1].split())
for spec in sys.argv[2:]:
    for r in requires(re.split(r"[<>=!~ \[]", spec, maxsplit=1)[0]) or []:
        if "extra ==" not in r and re.split(r"[<>=!~; \[]", r, maxsplit=1)[0].lower() not in excluded:
            print(r.split(";")[0].strip())
EOF
)
"$venv_py" -m pip install -q -c "$constraints" "${deps[@]}" 2> >(grep -v -e "dependency resolver does not" \
    -e "requires h5py, which is not installed" -e "requires vtk" >&2) || fail "${deps[*]}"
