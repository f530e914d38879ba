#!/usr/bin/env bash
# Set up the parallel (MPI + PETSc) environment for fipy_seg on Debian/Ubuntu.
#
#   bash scripts/setup-mpi.sh [VENV]        (default VENV: .venv-mpi)
#
# PETSc does not build practically from PyPI, so the stack comes from Debian: petsc4py and
# mpi4py (Open MPI) for Debian's own Python and numpy. The venv sees them through
# --system-site-packages; numpy is held at Debian's version because petsc4py is compiled
# against it. Needs root (or sudo) for apt-get when the packages are missing.
set -euo pipefail
VENV=${1:-.venv-mpi}
cd "$(dirname "$0")/.."
PY=/usr/bin/python3

if ! "$PY" -c "import mpi4py" 2>/dev/null || ! ls /usr/lib/petscdir/petsc*/*-real/lib/python3/dist-packages/petsc4py >/dev/null 2>&1; then
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO=sudo
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
        python3-petsc4py python3-mpi4py python3-venv openmpi-bin >/dev/null
fi

"$PY" -m venv --system-site-packages "$VENV"
SITE=$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
# Debian finds petsc4py through PETSC_DIR or the /usr/lib/petsc alternative, which only the
# -dev package creates; a .pth file makes it importable without either.
ls -d /usr/lib/petscdir/petsc*/*-real/lib/python3/dist-packages | tail -1 > "$SITE/fipy_seg_petsc.pth"
NUMPY=$("$PY" -c "import numpy; print(numpy.__version__)")
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e '.[test]' "numpy==$NUMPY"
"$VENV/bin/python" -c "
from petsc4py import PETSc; import mpi4py, fipy
print('fipy', fipy.__version__, '| PETSc', '.'.join(map(str, PETSc.Sys.getVersion())),
      '| mpi4py', mpi4py.__version__)"
echo "parallel environment ready: $VENV (run with: mpirun -np 2 $VENV/bin/python ...)"
